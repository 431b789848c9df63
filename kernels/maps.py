"""Bilinear lookup of the interleaved feature map (twin: drive_irl.world.maps.bilinear)."""

import warp as wp

from .layout import vecC, vecCh


@wp.func
def sample_map(
    fmap: wp.array2d(dtype=vecCh), nx: int, ny: int, ox: float, oy: float, inv_res: float, x: float, y: float
) -> vecC:
    """All C channels at world position (x, y) [m], bilinear between cell centres, clamped at the border.

    fmap: vecCh cells, of which the map's (ny, nx) from the corner are read (an array may hold a smaller map),
    cell (0, 0) centred at (ox, oy); inv_res = 1 / resolution [1/m]. Texels are stored in half precision (22
    bytes each) and interpolated in float32."""
    fx = wp.clamp((x - ox) * inv_res, 0.0, float(nx - 1))
    fy = wp.clamp((y - oy) * inv_res, 0.0, float(ny - 1))
    i0 = wp.min(int(wp.floor(fx)), nx - 2)
    j0 = wp.min(int(wp.floor(fy)), ny - 2)
    wx = fx - float(i0)
    wy = fy - float(j0)
    return (
        vecC(fmap[j0, i0]) * ((1.0 - wx) * (1.0 - wy))
        + vecC(fmap[j0, i0 + 1]) * (wx * (1.0 - wy))
        + vecC(fmap[j0 + 1, i0]) * ((1.0 - wx) * wy)
        + vecC(fmap[j0 + 1, i0 + 1]) * (wx * wy)
    )


@wp.kernel(enable_backward=False)
def sample_map_points(
    fmap: wp.array2d(dtype=vecCh),
    ox: float,
    oy: float,
    inv_res: float,
    xs: wp.array(dtype=float),
    ys: wp.array(dtype=float),
    out: wp.array(dtype=vecC),
):
    """out[i] = sample_map(xs[i], ys[i]); used by tests and tools."""
    i = wp.tid()
    out[i] = sample_map(fmap, fmap.shape[1], fmap.shape[0], ox, oy, inv_res, xs[i], ys[i])
