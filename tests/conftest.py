"""Shared fixtures: devices, small configurations and tiny scenarios (Warp CPU backend)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

import drive_irl.kernels  # noqa: F401  (quiet Warp)
from drive_irl.config import Config, PlannerConfig
from drive_irl.planner_warp.warp_init import init_warp

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
DATA = Path(__file__).resolve().parent.parent / "world" / "data"  # the packaged CommonRoad sample

init_warp()
CUDA_DEVICES = [str(d) for d in wp.get_cuda_devices()] if wp.is_cuda_available() else []
DEVICES = ["cpu", *CUDA_DEVICES[:1]]


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def small_config(**kw) -> Config:
    base = {"budget": 64, "actions_lon": 4, "actions_lat": 4, "horizon_steps": 4, "substeps": 5}
    base.update(kw)
    return Config(PlannerConfig(**base))


@pytest.fixture
def small_cfg() -> Config:
    return small_config()


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    """Run the drive-irl entry point in-process; returns (exit code, stdout, stderr)."""
    from drive_irl.cli.main import main

    old = sys.argv
    sys.argv = ["drive-irl", *map(str, args)]
    code = 0
    try:
        main()
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        sys.argv = old
    out = capsys.readouterr()
    return code, out.out, out.err
