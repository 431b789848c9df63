"""Bilinear lookup of the interleaved feature map (twin: drive_irl.world.maps.bilinear)."""

import warp as wp

from .layout import N_CHANNELS, texel, vecC, vecCh


@wp.func
def sample_map(
    fmap: wp.array2d(dtype=texel), nx: int, ny: int, ox: float, oy: float, inv_res: float, x: float, y: float
) -> vecC:
    """All C channels at world position (x, y) [m], bilinear between cell centres, clamped at the border.

    fmap: texels, of which the map's (ny, nx) from the corner are read (an array may hold a smaller map), cell
    (0, 0) centred at (ox, oy); inv_res = 1 / resolution [1/m]. Texels hold the channels in half precision,
    read as 8-byte words and interpolated in float32 (each channel's four corners weighed in this order)."""
    fx = wp.clamp((x - ox) * inv_res, 0.0, float(nx - 1))
    fy = wp.clamp((y - oy) * inv_res, 0.0, float(ny - 1))
    i0 = wp.min(int(wp.floor(fx)), nx - 2)
    j0 = wp.min(int(wp.floor(fy)), ny - 2)
    wx = fx - float(i0)
    wy = fy - float(j0)
    h00 = wp.cast(fmap[j0, i0], vecCh)
    h01 = wp.cast(fmap[j0, i0 + 1], vecCh)
    h10 = wp.cast(fmap[j0 + 1, i0], vecCh)
    h11 = wp.cast(fmap[j0 + 1, i0 + 1], vecCh)
    w00 = (1.0 - wx) * (1.0 - wy)
    w01 = wx * (1.0 - wy)
    w10 = (1.0 - wx) * wy
    w11 = wx * wy
    out = vecC()
    for c in range(N_CHANNELS):
        out[c] = float(h00[c]) * w00 + float(h01[c]) * w01 + float(h10[c]) * w10 + float(h11[c]) * w11
    return out


@wp.kernel(enable_backward=False)
def sample_map_points(
    fmap: wp.array2d(dtype=texel),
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
