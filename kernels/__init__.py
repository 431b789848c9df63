"""Warp kernels and functions of drive-irl (only ``@wp.kernel`` / ``@wp.func`` code lives here)."""

import warp as wp

# Keep Warp's greeting and per-module load lines off the CLI's output (errors still show).
if hasattr(wp, "LOG_ERROR"):
    wp.config.log_level = wp.LOG_ERROR
else:  # older Warp
    wp.config.quiet = True
