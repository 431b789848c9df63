"""Real map coordinates: a scenario moved to UTM-sized coordinates plans, drives and records the same as at the
origin (the kernels compute in a local frame at the map's origin; scenarios and outputs stay in float64 world
coordinates)."""

from __future__ import annotations

import numpy as np
import pytest

from drive_irl.config import configs_dir, load_weights
from drive_irl.irl.buffer import read_buffer
from drive_irl.irl.record import record
from drive_irl.planner_warp.mpc import drive_closed_loop
from drive_irl.planner_warp.planner import Planner
from drive_irl.planner_warp.reference import plan_reference
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize

from .conftest import DEVICES, small_config

OFFSET = (5.0e5, 4.2e6)  # [m] a UTM easting and northing
EXPERT = load_weights(configs_dir() / "weights" / "expert.toml")


@pytest.fixture(scope="module")
def pair():
    sc = make("urban", 3, length_m=250.0)
    return sc, sc.shifted(*OFFSET)


def _start(sc, t):
    s = sc.demonstrations[0].odometry.at(t)
    return {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}


@pytest.mark.parametrize("device", DEVICES)
def test_a_cycle_plans_the_same_policies_far_from_the_origin(pair, device):
    base, far = pair
    cfg = small_config()
    w = EXPERT.as_array()
    out = []
    for sc in (base, far):
        fmap = rasterize(sc)
        pl = Planner(cfg, fmap, sc.stop_lines, device)
        out.append(pl.plan(_start(sc, 4.0), w, t0=4.0, cycle=2, odometry=sc.demonstrations[0].odometry))
    a, b = out
    assert a.n == b.n > 10
    np.testing.assert_allclose(b.xy() - np.array(OFFSET), a.xy(), atol=1e-3)  # 1 mm
    np.testing.assert_allclose(b.distance, a.distance, atol=1e-3)
    np.testing.assert_allclose(b.features, a.features, rtol=1e-5, atol=1e-6)
    assert a.selected == b.selected
    assert b.nodes["x"].dtype == np.float64


def test_the_reference_works_in_the_same_local_frame(pair):
    base, far = pair
    cfg = small_config(budget=32, actions_lon=3, actions_lat=3, horizon_steps=3)
    w = EXPERT.as_array()
    a, b = (
        plan_reference(cfg, rasterize(sc), sc.stop_lines, _start(sc, 4.0), w, 4.0, 1, sc.demonstrations[0].odometry)
        for sc in (base, far)
    )
    np.testing.assert_allclose(b.xy() - np.array(OFFSET), a.xy(), atol=1e-3)
    np.testing.assert_allclose(b.distance, a.distance, atol=1e-3)


def test_closed_loop_drive_and_recording_match_far_from_the_origin(pair, tmp_path):
    base, far = pair
    cfg = small_config()
    w = EXPERT.as_array()
    drives = []
    for sc in (base, far):
        fmap = rasterize(sc)
        res = drive_closed_loop(sc, fmap, cfg, w, Planner(cfg, fmap, sc.stop_lines, "cpu"), cycles=25)
        drives.append(res.trajectory())
    a, b = drives
    assert len(a) == len(b) > 50
    np.testing.assert_allclose(b[:, 1:3] - np.array(OFFSET), a[:, 1:3], atol=1e-3)
    for name, sc in (("base", base), ("far", far)):
        record([(sc, None)], cfg, EXPERT, str(tmp_path / f"{name}.h5"), max_cycles=12)
    ra, rb = read_buffer(tmp_path / "base.h5"), read_buffer(tmp_path / "far.h5")
    assert ra.n_cycles == rb.n_cycles == 12
    np.testing.assert_array_equal(rb.demo_count, ra.demo_count)  # every demonstration kept
    np.testing.assert_allclose(rb.best_distance, ra.best_distance, atol=1e-3)
