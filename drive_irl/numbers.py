"""One number check for the files drive-irl reads: numbers of any size parse without an exception of Python's own,
so every reader reports an out-of-range value as its key's error (one line naming the file and the key)."""

from __future__ import annotations

import json
import math

COORD_MAX_M = 1e8
"""the largest world coordinate any scenario may hold [m] (projected coordinates reach a few 1e6 m)"""

FILE_MAX_BYTES = {
    "scenario": 512 << 20,
    "odometry": 256 << 20,
    "configuration": 64 << 20,
    "commonroad": 1 << 30,
    "archive member": 1 << 30,
}
"""the largest file of each kind a reader reads (checked before reading; a larger one is refused in one line)"""

_DIGITS_MAX = 300
"""integers of more digits than this read as infinite (float64 ends near 1.8e308; Python refuses 4,300 digits)"""


def _int(text: str) -> int | float:
    return int(text) if len(text.lstrip("-")) <= _DIGITS_MAX else math.copysign(math.inf, -1 if text[0] == "-" else 1)


def _float(text: str) -> float:
    return float(text)  # beyond float64 reads as inf, which every reader refuses by key


def finite_ints(value):
    """A parsed file (TOML) with its integers beyond float64 as signed infinity, so every key's finite-number
    check names them (float() of such an integer would raise OverflowError)."""
    if isinstance(value, dict):
        return {k: finite_ints(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_ints(v) for v in value]
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 2**1023:
        return math.inf if value > 0 else -math.inf
    return value


def loads_json(text: str):
    """``json.loads`` whose huge integers become infinite floats, so a reader's finite-number check names the key
    instead of an OverflowError or Python's integer-digit limit escaping."""
    return json.loads(text, parse_int=_int, parse_float=_float)


def check_size(path, kind: str) -> None:
    """A regular file of at most FILE_MAX_BYTES[kind] bytes; anything else (a device such as /dev/zero, a pipe,
    a file too large to be one of these) is an InputError naming it. Missing files are left to the reader."""
    import os
    import stat

    from drive_irl.errors import InputError

    try:
        st = os.stat(path)
    except OSError:
        return
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"not a regular file; {kind} files are read whole", path)
    if st.st_size > FILE_MAX_BYTES[kind]:
        raise InputError(
            f"{st.st_size / 2**20:.0f} MiB, larger than any {kind} file read ({FILE_MAX_BYTES[kind] >> 20} MiB)", path
        )
