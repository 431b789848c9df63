"""The ``drive-irl`` command line (the only place that imports typer)."""
