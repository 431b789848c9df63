"""Free space checked before HDF5 writes: HDF5 reports a full disk only when its caches are flushed (as
tracebacks from object deallocation, a segmentation fault at worst), after the write that caused it returned."""

from __future__ import annotations

import os
from pathlib import Path

from drive_irl.errors import InputError

RESERVE = 1 << 20
"""bytes a write leaves free on the device besides its own estimate (HDF5's metadata, counters, attributes)"""


def require_space(path: str | Path, need: int, what: str) -> None:
    """An InputError naming ``path`` when its device has fewer than ``need`` + RESERVE bytes free; ``what`` says
    what was kept and how to go on."""
    p = Path(path)
    st = os.statvfs(p.parent if not p.is_dir() else p)
    free = st.f_bavail * st.f_frsize
    if free < need + RESERVE:
        raise InputError(
            f"no space left on its device ({free >> 10} KiB free, {(need + RESERVE) >> 10} KiB needed); {what}", p
        )
