import numpy as np
import pytest
import warp as wp

from drive_irl.kernels.trig import sin_cos_points
from drive_irl.world.trig import sin_cos

from .conftest import DEVICES


def _points(rng):
    quarter = np.pi / 4 * np.arange(-64, 65)
    return np.concatenate(
        [
            rng.uniform(-50, 50, 4000),
            rng.uniform(-1, 1, 1000),
            quarter,
            quarter + 1e-6,
            quarter - 1e-6,
            [0.0, -0.0, 1e-30],
        ]
    ).astype(np.float32)


def test_numpy_twin_is_accurate(rng):
    x = _points(rng)
    s, c = sin_cos(x)
    xd = x.astype(np.float64)
    assert np.max(np.abs(s - np.sin(xd))) < 3e-7
    assert np.max(np.abs(c - np.cos(xd))) < 3e-7
    assert s.dtype == np.float32 and c.dtype == np.float32


@pytest.mark.parametrize("device", DEVICES)
def test_kernel_matches_numpy_twin(device, rng):
    x = _points(rng)
    out = wp.zeros(len(x), dtype=wp.vec2, device=device)
    wp.launch(sin_cos_points, dim=len(x), inputs=[wp.array(x, dtype=float, device=device), out], device=device)
    got = out.numpy()
    s, c = sin_cos(x)
    # the same float32 operations; CUDA may fuse multiply-adds, so allow a few ulp
    np.testing.assert_allclose(got[:, 0], s, atol=2e-7, rtol=0)
    np.testing.assert_allclose(got[:, 1], c, atol=2e-7, rtol=0)
