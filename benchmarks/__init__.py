"""``drive-irl bench``: kernel and pipeline timings, written as JSON."""
