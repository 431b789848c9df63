import numpy as np
import pytest
import warp as wp

from drive_irl.kernels.vehicle import drive_constant
from drive_irl.world.vehicle import bicycle_step, integrate_transition

from .conftest import DEVICES


def drive_numpy(v, delta, steps, dt, L=2.8):
    x = y = yaw = 0.0
    out = []
    for _ in range(steps):
        x, y, yaw = bicycle_step(x, y, yaw, v, delta, L, dt)
        out.append((x, y, yaw))
    return np.array(out)


@pytest.mark.parametrize("device", DEVICES)
def test_warp_vehicle_matches_numpy(device):
    out = wp.zeros(200, dtype=wp.vec3, device=device)
    wp.launch(drive_constant, dim=1, device=device, inputs=[0.0, 0.0, 0.0, 8.0, 0.1, 2.8, 0.05, 200, out])
    np.testing.assert_allclose(out.numpy(), drive_numpy(8.0, 0.1, 200, 0.05), rtol=1e-4, atol=1e-3)


def test_straight_motion_covers_v_t():
    p = drive_numpy(20.0, 0.0, 100, 0.02)  # 20 m/s for 2 s
    assert p[-1, 0] == pytest.approx(40.0, rel=1e-6) and abs(p[-1, 1]) < 1e-9


def test_constant_wheel_angle_drives_a_circle():
    L, delta = 2.8, 0.2
    p = drive_numpy(5.0, delta, 2000, 0.01, L)
    radius = L / np.tan(delta)
    r = np.hypot(p[:, 0], p[:, 1] - radius)
    np.testing.assert_allclose(r, radius, rtol=1e-4)


def test_speed_never_negative_and_stops_and_holds():
    s = {"x": 0.0, "y": 0.0, "yaw": 0.0, "v": 1.0, "a": -2.0, "delta": 0.0}
    tr = integrate_transition(s, -6.0, 0.0, 0.5, 10, 2.8)
    assert tr["v"].min() >= 0 and tr["v"][-1] == 0 and tr["a"][-1] == 0
    tr2 = integrate_transition({**s, "v": 0.0, "a": 0.0}, -3.0, 0.0, 0.5, 10, 2.8)
    assert np.all(tr2["v"] == 0) and np.all(tr2["x"] == 0)
