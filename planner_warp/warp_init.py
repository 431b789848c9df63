"""Warp initialization without the native 'no CUDA driver' warning on machines that have no GPU.

Warp's native library prints that warning to the process's stderr (file descriptor 2) during ``wp.init()``;
for a CPU user it is noise on every command. Everything else printed during initialization passes through."""

from __future__ import annotations

import os
import sys
import tempfile

import warp as wp

import drive_irl.kernels  # noqa: F401  (sets Warp's log level)

_NOISE = "Could not find or load the NVIDIA CUDA driver"
_done = False


def init_warp() -> None:
    global _done
    if _done:
        return
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # stderr replaced (e.g. captured by a test runner)
        wp.init()
        _done = True
        return
    sys.stderr.flush()
    saved = os.dup(fd)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), fd)
        try:
            wp.init()
        finally:
            os.dup2(saved, fd)
            os.close(saved)
        tmp.seek(0)
        text = tmp.read().decode(errors="replace")
    for line in text.splitlines():
        if _NOISE not in line:
            print(line, file=sys.stderr)
    _done = True


def warp_device(name: str):
    """The Warp device called ``name`` (cpu, cuda, cuda:N); one that this machine lacks is an InputError naming
    those it has, checked before Warp is asked for it (which would print raw CUDA errors first)."""
    from drive_irl.errors import InputError

    init_warp()
    have = [str(d) for d in wp.get_devices()]
    alias = {"cuda": next((d for d in have if d.startswith("cuda")), None)}
    if name not in have and alias.get(name) is None:
        raise InputError(f"device {name!r} is not available; available: {', '.join(have)}", key="--device")
    return wp.get_device(alias.get(name) or name)
