import numpy as np
import pytest
import warp as wp

from drive_irl.config import FeatureConfig
from drive_irl.kernels.layout import texel, vecC
from drive_irl.kernels.maps import sample_map_points
from drive_irl.layout import CH_COS, CH_CURB, CH_DRIVABLE, CH_LANE_CENTER, CH_SIN, CH_TARGET_SPEED
from drive_irl.planner_warp.planner import device_texels
from drive_irl.world.maps import bilinear, rasterize, speed_profile
from drive_irl.world.scenario import Lane, Scenario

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
    m = wp.array(device_texels(fmap.data), dtype=texel, device=device)
    out = wp.zeros(500, dtype=vecC, device=device)
    wp.launch(
        sample_map_points,
        dim=500,
        device=device,
        inputs=[
            m,
            fmap.origin[0],
            fmap.origin[1],
            1.0 / fmap.resolution,
            wp.array(xs, device=device),
            wp.array(ys, device=device),
            out,
        ],
    )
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


@pytest.mark.parametrize("kind", ["highway", "curvy"])
def test_the_seam_between_neighbouring_lanes_is_road_without_a_curb(kind):
    """Where two lanes meet, the map is drivable and far from a curb: a lane change crosses road, not a gap
    (a cell owned by the other lane's sample was left undrivable, and its curb channel near 1)."""
    from scipy.spatial import cKDTree

    from drive_irl.world.generators import make
    from drive_irl.world.maps import RoadMap

    sc = make(kind, 3, length_m=300.0)
    fmap = RoadMap(sc).dense()
    seam = []
    for i, la in enumerate(sc.lanes):
        for lb in sc.lanes[i + 1 :]:
            t = np.linspace(0, len(la.centerline) - 1, 10 * len(la.centerline))
            a = np.stack([np.interp(t, np.arange(len(la.centerline)), la.centerline[:, k]) for k in (0, 1)], axis=1)
            d, j = cKDTree(lb.centerline).query(a)
            side = np.abs(d - 0.5 * (la.width_m[0] + lb.width_m[0])) < 0.2  # neighbours, side by side
            seam.append(0.5 * (a[side] + lb.centerline[j[side]]))
    seam = np.concatenate(seam)
    assert len(seam) > 500
    m = bilinear(fmap, seam[:, 0], seam[:, 1])
    assert np.all(m[:, CH_DRIVABLE] >= 0.5)
    assert np.mean(m[:, CH_CURB]) < 0.05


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


def test_speed_profile_anticipates_curves():
    """Backward pass: a comfortable deceleration reaches each curve's speed; forward pass: speed rises with the
    comfortable acceleration after it; pointwise limits are never exceeded; rate 0 disables a pass."""
    ds = 0.5
    v_max = np.full(400, 20.0)
    v_max[200:240] = 8.0  # a curve 100 m .. 120 m
    v = speed_profile(v_max, ds, decel=1.0, accel=0.5)
    assert np.all(v <= v_max + 1e-9)
    np.testing.assert_allclose(v[200:240], 8.0)
    s = np.arange(400) * ds
    before = np.sqrt(8.0**2 + 2 * 1.0 * (100.0 - s[:200]))
    np.testing.assert_allclose(v[:200], np.minimum(20.0, before), rtol=1e-9)
    after = np.sqrt(8.0**2 + 2 * 0.5 * (s[240:] - s[239]))
    np.testing.assert_allclose(v[240:], np.minimum(20.0, after), rtol=1e-9)
    np.testing.assert_array_equal(speed_profile(v_max, ds, 0.0, 0.0), v_max)


def test_target_speed_map_slows_before_a_curve():
    """On the map, the target speed is already below the limit on the straight before the curve."""
    r = 30.0
    straight = np.stack([np.linspace(-80.0, 0.0, 81), np.zeros(81)], axis=1)
    a = np.linspace(-np.pi / 2, 0.5, 120)[1:]
    arc = np.stack([r * np.cos(a), r * np.sin(a) + r], axis=1)
    c = np.concatenate([straight, arc])
    lane = Lane("a", c, np.full(len(c), 3.5), 20.0)
    sc = Scenario("bend", (lane,))
    limit = lane.speed_limit_mps
    flat = rasterize(sc, FeatureConfig(curve_decel_mps2=0.0, curve_accel_mps2=0.0))
    ant = rasterize(sc, FeatureConfig())
    p = lane.centerline
    pv_flat = bilinear(flat, p[:, 0], p[:, 1])[:, CH_TARGET_SPEED]
    pv_ant = bilinear(ant, p[:, 0], p[:, 1])[:, CH_TARGET_SPEED]
    assert np.all(pv_ant <= pv_flat + 1e-2)
    assert pv_ant.min() == pytest.approx(pv_flat.min(), rel=0.02)
    # 10 m before the curve: the limit without anticipation, sqrt(v_curve^2 + 2 b d) with it
    i = 70
    assert pv_flat[i] == pytest.approx(limit, rel=1e-3)
    v_curve = np.sqrt(FeatureConfig().curve_lat_accel_mps2 * r)
    assert pv_ant[i] == pytest.approx(np.sqrt(v_curve**2 + 2 * FeatureConfig().curve_decel_mps2 * 10.0), rel=0.1)


def test_style_channels_sign_and_scale():
    """lane_offset is signed (left of the lane's direction +, in half lane widths), curve is the lane's signed
    curvature (a left turn +) times curve_radius_m, speed_limit is the lane's limit, not lowered in the curve."""
    from drive_irl.layout import CH_CURVE, CH_LANE_OFFSET, CH_SPEED_LIMIT

    fm = rasterize(straight_scenario(width=3.5, limit=12.0))
    m = bilinear(fm, np.array([50.0, 50.0, 50.0]), np.array([1.0, -0.5, 0.0]))
    np.testing.assert_allclose(m[:, CH_LANE_OFFSET], [1.0 / 1.75, -0.5 / 1.75, 0.0], atol=2e-3)
    np.testing.assert_allclose(m[:, CH_CURVE], 0.0, atol=1e-3)
    np.testing.assert_allclose(m[:, CH_SPEED_LIMIT], 12.0, atol=1e-2)
    r, feat = 30.0, FeatureConfig()
    fm = rasterize(arc_scenario(radius=r, limit=20.0))
    a = -0.6  # a point on the arc, then 1 m towards its centre (the inside: left of a left turn)
    x, y = np.array([r * np.cos(a), (r - 1) * np.cos(a)]), np.array([r * np.sin(a) + r, (r - 1) * np.sin(a) + r])
    m = bilinear(fm, x, y)
    assert m[0, CH_CURVE] == pytest.approx(min(feat.curve_radius_m / r, 1.0), abs=0.02)
    assert m[1, CH_LANE_OFFSET] == pytest.approx(1.0 / 1.75, abs=0.02) and abs(m[0, CH_LANE_OFFSET]) < 0.02
    assert m[0, CH_SPEED_LIMIT] == pytest.approx(20.0, abs=0.02) and m[0, CH_TARGET_SPEED] < 10.0
