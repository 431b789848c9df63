"""Rasterization of a scenario into one interleaved float32 feature map, and its NumPy bilinear lookup.

Channel order and meaning: :data:`drive_irl.layout.MAP_CHANNELS`. The map stores values at cell
centres ``origin + (ix, iy) * resolution``; the Warp twin of :func:`bilinear` is ``drive_irl.kernels.maps.sample_map``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as MplPath
from scipy import ndimage

from drive_irl.config import FeatureConfig
from drive_irl.errors import InputError
from drive_irl.layout import (
    CH_CONFLICT,
    CH_COS,
    CH_CURB,
    CH_DRIVABLE,
    CH_LANE_CENTER,
    CH_LANE_COST,
    CH_SIN,
    CH_TARGET_SPEED,
    C,
)

from .scenario import Lane, Scenario

MAX_MAP_CELLS = 40_000_000  # 40 M cells x 8 channels x 4 B = 1.28 GB: refuse larger maps up front


@dataclass(frozen=True)
class FeatureMap:
    """Interleaved feature map; values are exactly representable in float16 (the device format)."""

    data: np.ndarray
    """(ny, nx, C) float32, channels MAP_CHANNELS"""
    origin: tuple[float, float]
    """[m] world position of cell (0, 0)'s centre"""
    resolution: float
    """[m] cell size"""

    @property
    def shape(self) -> tuple[int, int]:
        return self.data.shape[0], self.data.shape[1]

    def contains(self, x: float, y: float) -> bool:
        ny, nx = self.shape
        fx = (x - self.origin[0]) / self.resolution
        fy = (y - self.origin[1]) / self.resolution
        return 0 <= fx <= nx - 1 and 0 <= fy <= ny - 1

    def extent(self) -> tuple[float, float, float, float]:
        ny, nx = self.shape
        r = self.resolution
        return (
            self.origin[0] - r / 2,
            self.origin[0] + (nx - 0.5) * r,
            self.origin[1] - r / 2,
            self.origin[1] + (ny - 0.5) * r,
        )


def bilinear(fmap: FeatureMap, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """NumPy twin of ``kernels.maps.sample_map``: (...,) positions -> (..., C) float32, clamped at the border."""
    f32 = np.float32
    data = fmap.data
    ny, nx = data.shape[:2]
    inv = f32(1.0) / f32(fmap.resolution)
    # relative to the map in float64 first: world coordinates may be UTM-sized (the planner's kernels look up in
    # a local frame whose origin is the map's, where both orders give the same float32 numbers)
    fx = (np.asarray(x, dtype=np.float64) - fmap.origin[0]).astype(f32) * inv
    fy = (np.asarray(y, dtype=np.float64) - fmap.origin[1]).astype(f32) * inv
    fx = np.clip(fx, f32(0.0), f32(nx - 1))
    fy = np.clip(fy, f32(0.0), f32(ny - 1))
    i0 = np.minimum(np.floor(fx).astype(np.int32), nx - 2)
    j0 = np.minimum(np.floor(fy).astype(np.int32), ny - 2)
    wx = (fx - i0.astype(f32))[..., None]
    wy = (fy - j0.astype(f32))[..., None]
    one = f32(1.0)
    return (
        data[j0, i0] * ((one - wx) * (one - wy))
        + data[j0, i0 + 1] * (wx * (one - wy))
        + data[j0 + 1, i0] * ((one - wx) * wy)
        + data[j0 + 1, i0 + 1] * (wx * wy)
    ).astype(f32)


def lane_curvature(c: np.ndarray, smooth_m: float = 6.0) -> np.ndarray:
    """(n,) signed curvature [1/m] along a polyline, smoothed over about ``smooth_m``."""
    d = np.diff(c, axis=0)
    seg = np.linalg.norm(d, axis=1)
    if np.any(seg < 1e-9):
        keep = np.concatenate([[True], seg >= 1e-9])
        k = lane_curvature(c[keep], smooth_m) if keep.sum() >= 2 else np.zeros(int(keep.sum()))
        return np.interp(np.arange(len(c)), np.flatnonzero(keep), k) if len(k) else np.zeros(len(c))
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    if len(heading) < 2:
        return np.zeros(len(c))
    s_mid = np.concatenate([[0.0], np.cumsum(seg)])[:-1] + seg / 2
    k = np.gradient(heading, s_mid)
    step = max(float(np.median(seg)), 1e-3)
    win = max(1, int(round(smooth_m / step)))
    if win > len(k):
        k = np.full(len(k), float(k.mean()))
    elif win > 1:
        k = np.convolve(k, np.ones(win) / win, mode="same")
    k = np.concatenate([k, k[-1:]])
    return k


def speed_profile(v_max: np.ndarray, ds: float, decel: float, accel: float) -> np.ndarray:
    """The comfortable speed profile under the pointwise limits ``v_max`` (samples ``ds`` metres apart): a backward
    pass lowers the speed ahead of every curve so that ``decel`` reaches it (v^2 <= v_next^2 + 2 b ds), a forward
    pass lets it rise after a curve with ``accel``; a rate of 0 skips its pass."""
    v2 = np.asarray(v_max, dtype=np.float64) ** 2
    if decel > 0.0:
        for i in range(len(v2) - 2, -1, -1):
            v2[i] = min(v2[i], v2[i + 1] + 2.0 * decel * ds)
    if accel > 0.0:
        for i in range(1, len(v2)):
            v2[i] = min(v2[i], v2[i - 1] + 2.0 * accel * ds)
    return np.sqrt(v2)


def _lane_samples(lane: Lane, step: float, feat: FeatureConfig) -> dict[str, np.ndarray]:
    c, w = lane.centerline, lane.width_m
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    n = max(2, int(np.ceil(s[-1] / step)) + 1)
    q = np.linspace(0.0, s[-1], n)
    px, py = np.interp(q, s, c[:, 0]), np.interp(q, s, c[:, 1])
    pts = np.stack([px, py], axis=1)
    kappa = np.interp(q, s, lane_curvature(c))
    tang = np.gradient(pts, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
    vt = np.minimum(lane.speed_limit_mps, np.sqrt(feat.curve_lat_accel_mps2 / np.maximum(np.abs(kappa), 1e-9)))
    vt = speed_profile(vt, float(q[1] - q[0]) if n > 1 else 0.0, feat.curve_decel_mps2, feat.curve_accel_mps2)
    end = np.zeros(n, dtype=bool)
    end[0] = end[-1] = True
    return {"p": pts, "t": tang, "w": np.interp(q, s, w), "v": vt, "cost": np.full(n, lane.cost), "end": end}


def map_shape(sc: Scenario, feat: FeatureConfig | None = None, resolution: float | None = None) -> tuple[int, int]:
    """(nx, ny) cells of the scenario's feature map; an InputError when it exceeds MAX_MAP_CELLS."""
    feat = feat or FeatureConfig()
    res = float(resolution or feat.map_resolution_m)
    x0, y0, x1, y1 = sc.bounds(feat.map_margin_m)
    nx = int(np.ceil((x1 - x0) / res)) + 1
    ny = int(np.ceil((y1 - y0) / res)) + 1
    if nx * ny > MAX_MAP_CELLS:
        raise InputError(
            f"the feature map would have {nx} x {ny} cells ({nx * ny * C * 4 / 2**30:.1f} GiB) at {res} m, more "
            f"than the {MAX_MAP_CELLS / 1e6:.0f} M cells allowed; use a coarser map_resolution_m or a smaller scenario"
        )
    return nx, ny


def rasterize(sc: Scenario, feat: FeatureConfig | None = None, resolution: float | None = None) -> FeatureMap:
    """Rasterize a scenario into a :class:`FeatureMap` (method.md section 3, the infrastructural maps)."""
    feat = feat or FeatureConfig()
    res = float(resolution or feat.map_resolution_m)
    x0, y0, _, _ = sc.bounds(feat.map_margin_m)
    nx, ny = map_shape(sc, feat, res)
    samples = [_lane_samples(ln, res / 2, feat) for ln in sc.lanes]
    cat = {k: np.concatenate([s[k] for s in samples]) for k in samples[0]}
    ix = np.clip(np.round((cat["p"][:, 0] - x0) / res).astype(np.int64), 0, nx - 1)
    iy = np.clip(np.round((cat["p"][:, 1] - y0) / res).astype(np.int64), 0, ny - 1)
    owner = np.full((ny, nx), -1, dtype=np.int64)
    owner[iy, ix] = np.arange(len(ix))
    _, (ny_idx, nx_idx) = ndimage.distance_transform_edt(owner < 0, return_indices=True)
    nearest = owner[ny_idx, nx_idx]
    gx = x0 + np.arange(nx) * res
    gy = y0 + np.arange(ny) * res
    dx = gx[None, :] - cat["p"][nearest, 0]
    dy = gy[:, None] - cat["p"][nearest, 1]
    tx, ty = cat["t"][nearest, 0], cat["t"][nearest, 1]
    along = dx * tx + dy * ty
    lat = np.abs(dx * ty - dy * tx)
    # Beyond a lane's end the distance is euclidean, so the drivable area ends with the lane.
    dist = np.where(cat["end"][nearest] & (np.abs(along) > res), np.hypot(dx, dy), lat)
    half = cat["w"][nearest] / 2
    data = np.zeros((ny, nx, C), dtype=np.float32)
    data[..., CH_LANE_CENTER] = np.clip(dist / half, 0.0, 1.0)
    drivable = dist <= half + 1e-6
    data[..., CH_LANE_COST] = np.where(drivable, cat["cost"][nearest], 1.0)
    data[..., CH_COS] = tx
    data[..., CH_SIN] = ty
    data[..., CH_TARGET_SPEED] = cat["v"][nearest]
    # Curb: distance to the edge of the drivable area and to every explicit road edge.
    d_edge = ndimage.distance_transform_edt(drivable) * res
    if sc.road_edges:
        edge_mask = np.zeros((ny, nx), dtype=bool)
        for e in sc.road_edges:
            q = _densify(e, res / 2)
            edge_mask[
                np.clip(np.round((q[:, 1] - y0) / res).astype(int), 0, ny - 1),
                np.clip(np.round((q[:, 0] - x0) / res).astype(int), 0, nx - 1),
            ] = True
        d_edge = np.minimum(d_edge, ndimage.distance_transform_edt(~edge_mask) * res)
    curb = np.clip(1.0 - d_edge / feat.curb_range_m, 0.0, 1.0)
    data[..., CH_CURB] = np.where(drivable, curb, 1.0)
    data[..., CH_DRIVABLE] = drivable.astype(np.float32)
    for ca in sc.conflict_areas:
        m = _polygon_mask(ca.polygon, x0, y0, res, nx, ny)
        data[..., CH_CONFLICT] = np.maximum(data[..., CH_CONFLICT], m)
    for ob in sc.obstacles:
        m = _polygon_mask(ob.polygon, x0, y0, res, nx, ny)
        data[..., CH_DRIVABLE] = np.where(m > 0, -1.0, data[..., CH_DRIVABLE])
    # The device stores the map in half precision (one 16-byte load per texel); round here so that the NumPy
    # twin and every device read exactly the same values.
    data = data.astype(np.float16).astype(np.float32)
    return FeatureMap(np.ascontiguousarray(data), (float(x0), float(y0)), res)


def _densify(p: np.ndarray, step: float) -> np.ndarray:
    out = [p[:1]]
    for a, b in zip(p[:-1], p[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        u = np.linspace(0, 1, n + 1)[1:, None]
        out.append(a + (b - a) * u)
    return np.concatenate(out)


def _polygon_mask(poly: np.ndarray, x0: float, y0: float, res: float, nx: int, ny: int) -> np.ndarray:
    m = np.zeros((ny, nx), dtype=np.float32)
    i0 = max(0, int(np.floor((poly[:, 0].min() - x0) / res)))
    i1 = min(nx - 1, int(np.ceil((poly[:, 0].max() - x0) / res)))
    j0 = max(0, int(np.floor((poly[:, 1].min() - y0) / res)))
    j1 = min(ny - 1, int(np.ceil((poly[:, 1].max() - y0) / res)))
    if i1 < i0 or j1 < j0:
        return m
    gx, gy = np.meshgrid(x0 + np.arange(i0, i1 + 1) * res, y0 + np.arange(j0, j1 + 1) * res)
    inside = MplPath(poly).contains_points(np.stack([gx.ravel(), gy.ravel()], axis=1))
    m[j0 : j1 + 1, i0 : i1 + 1] = inside.reshape(gx.shape)
    return m
