"""One number check for the files drive-irl reads: numbers of any size parse without an exception of Python's own,
so every reader reports an out-of-range value as its key's error (one line naming the file and the key)."""

from __future__ import annotations

import json
import math

COORD_MAX_M = 1e8
"""the largest world coordinate any scenario may hold [m] (projected coordinates reach a few 1e6 m)"""

_DIGITS_MAX = 300
"""integers of more digits than this read as infinite (float64 ends near 1.8e308; Python refuses 4,300 digits)"""


def _int(text: str) -> int | float:
    return int(text) if len(text.lstrip("-")) <= _DIGITS_MAX else math.copysign(math.inf, -1 if text[0] == "-" else 1)


def _float(text: str) -> float:
    return float(text)  # beyond float64 reads as inf, which every reader refuses by key


def loads_json(text: str):
    """``json.loads`` whose huge integers become infinite floats, so a reader's finite-number check names the key
    instead of an OverflowError or Python's integer-digit limit escaping."""
    return json.loads(text, parse_int=_int, parse_float=_float)
