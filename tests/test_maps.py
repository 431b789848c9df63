import numpy as np
import pytest
import warp as wp

from kernels.maps import sample_map_points, vec8, vec8h
from planner_warp.config import FeatureConfig
from planner_warp.features import CH_COS, CH_CURB, CH_DRIVABLE, CH_LANE_CENTER, CH_SIN, CH_TARGET_SPEED
from planner_warp.maps import bilinear, rasterize
from planner_warp.scenario import Lane, Scenario

from .conftest import DEVICES


def straight_scenario(width=3.5, limit=12.0):
    c = np.stack([np.linspace(0, 100, 21), np.zeros(21)], axis=1)
    edges = (c + [0, -width / 2], c + [0, width / 2])
    return Scenario("s", (Lane("a", c, np.full(21, width), limit),), edges)


def arc_scenario(radius=30.0, limit=20.0):
    a = np.linspace(-np.pi / 2, 0.3, 200)
    c = np.stack([radius * np.cos(a), radius * np.sin(a) + radius], axis=1)
    return Scenario("arc", (Lane("a", c, np.full(200, 3.5), limit),))


@pytest.mark.parametrize("device", DEVICES)
def test_warp_lookup_matches_numpy(device, rng):
    fmap = rasterize(arc_scenario())
    xs = rng.uniform(fmap.extent()[0] - 3, fmap.extent()[1] + 3, 500).astype(np.float32)
    ys = rng.uniform(fmap.extent()[2] - 3, fmap.extent()[3] + 3, 500).astype(np.float32)
    m = wp.array(fmap.data.astype(np.float16), dtype=vec8h, device=device)
    out = wp.zeros(500, dtype=vec8, device=device)
    wp.launch(sample_map_points, dim=500, device=device,
              inputs=[m, fmap.origin[0], fmap.origin[1], 1.0 / fmap.resolution,
                      wp.array(xs, device=device), wp.array(ys, device=device), out])
    np.testing.assert_allclose(out.numpy(), bilinear(fmap, xs, ys), rtol=1e-5, atol=1e-5)


def test_maps_mean_what_they_say():
    sc = straight_scenario()
    fmap = rasterize(sc)
    on_center = bilinear(fmap, np.array([20.0, 50.3]), np.array([0.0, 0.0]))
    assert np.all(on_center[:, CH_LANE_CENTER] < 0.02)
    np.testing.assert_allclose(on_center[:, CH_COS], 1.0, atol=1e-3)
    np.testing.assert_allclose(on_center[:, CH_SIN], 0.0, atol=1e-3)
    np.testing.assert_allclose(on_center[:, CH_TARGET_SPEED], 12.0, atol=1e-3)
    assert np.all(on_center[:, CH_DRIVABLE] == 1)
    at_curb = bilinear(fmap, np.array([30.0]), np.array([1.75]))[0]
    assert at_curb[CH_CURB] > 0.95 and at_curb[CH_LANE_CENTER] > 0.95
    off = bilinear(fmap, np.array([30.0]), np.array([4.0]))[0]
    assert off[CH_DRIVABLE] == 0 and off[CH_CURB] == 1
    mid = bilinear(fmap, np.array([30.0]), np.array([0.875]))[0]  # half-way to the edge
    assert mid[CH_LANE_CENTER] == pytest.approx(0.5, abs=0.05)


def test_target_speed_follows_curvature():
    feat = FeatureConfig()
    r = 30.0
    fmap = rasterize(arc_scenario(r, 20.0), feat)
    a = -0.6
    x, y = r * np.cos(a), r * np.sin(a) + r
    s = bilinear(fmap, np.array([x]), np.array([y]))[0]
    assert s[CH_TARGET_SPEED] == pytest.approx(np.sqrt(feat.curve_lat_accel_mps2 * r), rel=0.05)
    # direction along the lane: tangent of the circle
    assert np.arctan2(s[CH_SIN], s[CH_COS]) == pytest.approx(a + np.pi / 2, abs=0.02)
