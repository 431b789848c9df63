"""Rasterization of a scenario into one interleaved float32 feature map, and its NumPy bilinear lookup.

Channel order and meaning: :data:`drive_irl.layout.MAP_CHANNELS`. The map stores values at cell
centres ``origin + (ix, iy) * resolution``; the Warp twin of :func:`bilinear` is ``drive_irl.kernels.maps.sample_map``.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as MplPath
from scipy import ndimage
from scipy.spatial import cKDTree

from drive_irl.config import FeatureConfig
from drive_irl.errors import InputError
from drive_irl.layout import (
    CH_CONFLICT,
    CH_COS,
    CH_CURB,
    CH_CURVE,
    CH_DRIVABLE,
    CH_LANE_CENTER,
    CH_LANE_COST,
    CH_LANE_OFFSET,
    CH_SIN,
    CH_SPEED_LIMIT,
    CH_TARGET_SPEED,
    C,
)

from .scenario import Lane, Scenario

MAX_MAP_CELLS = 40_000_000  # 40 M cells x 11 channels x 4 B = 1.76 GB: refuse larger whole maps up front
JOIN_M = 0.5  # [m] a lane's end within this of another lane's centreline joins it (no end of the road)
TILE = 128  # cells on a side of a RoadMap tile (32 m at 0.25 m)
SMALL_MAP_CELLS = 4_000_000  # whole maps up to this size are rasterized once and kept (RoadMap.sample)


@dataclass(frozen=True)
class FeatureMap:
    """Interleaved feature map; values are exactly representable in float16 (the device format)."""

    data: np.ndarray
    """(ny, nx, C) float32 (float16 for a planner's window), channels MAP_CHANNELS"""
    origin: tuple[float, float]
    """[m] world position of cell (0, 0)'s centre"""
    resolution: float
    """[m] cell size"""

    @property
    def shape(self) -> tuple[int, int]:
        return self.data.shape[0], self.data.shape[1]

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:func:`bilinear` at world positions."""
        return bilinear(self, x, y)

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
    """(n,) signed curvature [1/m] (left +) along a polyline, smoothed over about ``smooth_m``."""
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
    return {
        "p": pts,
        "t": tang,
        "w": np.interp(q, s, w),
        "v": vt,
        "lim": np.full(n, lane.speed_limit_mps),
        "k": np.clip(kappa * feat.curve_radius_m, -1.0, 1.0),
        "cost": np.full(n, lane.cost),
        "end": end,
    }


def rasterize(sc: Scenario, feat: FeatureConfig | None = None, resolution: float | None = None) -> FeatureMap:
    """Rasterize a whole scenario into one :class:`FeatureMap` (method.md section 3, the infrastructural maps);
    an InputError when it would exceed MAX_MAP_CELLS. Planning uses :class:`RoadMap`, which needs no such cap."""
    return RoadMap(sc, feat, resolution).dense()


OFF_ROAD = np.zeros(C, dtype=np.float32)
"""The texel of a cell far from every lane: centred 1, cost 1, heading (1, 0), target speed and limit 0, curb 1,
offset and curve 0, not drivable"""
OFF_ROAD[[CH_LANE_CENTER, CH_LANE_COST, CH_COS, CH_CURB]] = 1.0


class RoadMap:
    """The feature map of a scenario on one global grid of cells (cell (0, 0) centred at ``origin``, which is the
    scenario's bounding box less the margin), rasterized by rectangular regions of cells on request, so that memory
    follows the region asked for, never the road's length or shape.

    A region's cells equal the same cells of the whole-scenario raster: every lane sample, road edge and polygon
    within ``pad`` cells of the region takes part, and ``pad`` exceeds the widest lane plus the curb range, so every
    cell a drivable cell's value depends on is in reach. Cells farther than ``pad`` from every lane sample are
    :data:`OFF_ROAD` (the same value except heading and target speed, which matter only on the road)."""

    def __init__(self, sc: Scenario, feat: FeatureConfig | None = None, resolution: float | None = None):
        self.scenario = sc
        self.feat = feat = feat or FeatureConfig()
        self.resolution = res = float(resolution or feat.map_resolution_m)
        x0, y0, x1, y1 = sc.bounds(feat.map_margin_m)
        self.origin = (float(x0), float(y0))
        """[m] world position of global cell (0, 0)'s centre"""
        self.cells = (int(np.ceil((x1 - x0) / res)) + 1, int(np.ceil((y1 - y0) / res)) + 1)
        """(nx, ny) cells of the whole scenario's bounding box"""
        samples = [_lane_samples(ln, res / 2, feat) for ln in sc.lanes]
        self._s = {k: np.concatenate([s[k] for s in samples]) for k in samples[0]}
        # A lane end where another lane goes on (a lanelet's successor) is no end of the road.
        lane_of = np.concatenate([np.full(len(s["p"]), i) for i, s in enumerate(samples)])
        ends = np.flatnonzero(self._s["end"])
        near = cKDTree(self._s["p"]).query_ball_point(self._s["p"][ends], r=JOIN_M)
        for e, hits in zip(ends, near, strict=True):
            if np.any(lane_of[hits] != lane_of[e]):
                self._s["end"][e] = False
        self._s_ij = self._cells_of(self._s["p"])
        self._tree = cKDTree(self._s["p"])
        self._edges = [self._cells_of(_densify(e, res / 2)) for e in sc.road_edges]
        wmax = float(self._s["w"].max())
        self.pad = int(np.ceil((wmax + feat.curb_range_m) / res)) + 8
        """cells around a region whose samples, edges and distances take part in it"""
        self._dense: FeatureMap | None = None
        self._tiles: OrderedDict[tuple[int, int], np.ndarray | None] = OrderedDict()
        self.max_tiles = 1024
        """tiles kept (least recently used go first); float16 tiles of TILE^2 x C cells, 256 KiB each at TILE 128"""

    def _in_a_lane(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(n,) bool: whether each point lies within some lane, by the rule of a cell's own sample: at most half
        the lane's width across a sample's tangent where the point lies beside that sample (within a cell along
        it), at most half the width from the sample beyond a lane's end."""
        s, res = self._s, self.resolution
        pts = np.stack([x, y], axis=1)
        near = self._tree.query_ball_point(pts, r=float(s["w"].max()) / 2 + res)
        cell = np.repeat(np.arange(len(pts)), [len(h) for h in near])
        smp = np.fromiter((i for h in near for i in h), dtype=np.int64, count=len(cell))
        d = pts[cell] - s["p"][smp]
        tx, ty = s["t"][smp, 0], s["t"][smp, 1]
        along, lat = d[:, 0] * tx + d[:, 1] * ty, np.abs(tx * d[:, 1] - ty * d[:, 0])
        half = s["w"][smp] / 2 + 1e-6
        ok = np.where(s["end"][smp], np.hypot(d[:, 0], d[:, 1]) <= half, (np.abs(along) <= res) & (lat <= half))
        out = np.zeros(len(pts), bool)
        out[cell[ok]] = True
        return out

    def _cells_of(self, p: np.ndarray) -> np.ndarray:
        """(n, 2) int64 global cell indices (ix, iy) of world points, nearest cell centre."""
        res = self.resolution
        return np.stack(
            [np.round((p[:, 0] - self.origin[0]) / res), np.round((p[:, 1] - self.origin[1]) / res)], axis=1
        ).astype(np.int64)

    def contains(self, x: float, y: float) -> bool:
        """Whether a world position lies inside the scenario's bounding box (the cells a plan may use)."""
        fx = (x - self.origin[0]) / self.resolution
        fy = (y - self.origin[1]) / self.resolution
        return 0 <= fx <= self.cells[0] - 1 and 0 <= fy <= self.cells[1] - 1

    def extent(self) -> tuple[float, float, float, float]:
        r, (nx, ny) = self.resolution, self.cells
        return (
            self.origin[0] - r / 2,
            self.origin[0] + (nx - 0.5) * r,
            self.origin[1] - r / 2,
            self.origin[1] + (ny - 0.5) * r,
        )

    def dense(self) -> FeatureMap:
        """The whole scenario as one map (cached); an InputError over MAX_MAP_CELLS. Safe beside planners in other
        threads that let it go (:meth:`forget_dense`): the map is returned from a local name."""
        d = self._dense
        if d is None:
            nx, ny = self.cells
            if nx * ny > MAX_MAP_CELLS:
                raise InputError(
                    f"the feature map would have {nx} x {ny} cells ({nx * ny * C * 4 / 2**30:.1f} GiB) at "
                    f"{self.resolution} m, more than the {MAX_MAP_CELLS / 1e6:.0f} M cells allowed; use a coarser "
                    f"map_resolution_m or a smaller scenario"
                )
            d = self._dense = self.region(0, 0, nx, ny)
        return d

    def region(self, i0: int, j0: int, nx: int, ny: int) -> FeatureMap:
        """Cells [i0, i0 + nx) x [j0, j0 + ny) of the global grid (any integers: cells beyond the bounding box are
        rasterized alike) as a FeatureMap whose cell (0, 0) is global cell (i0, j0)."""
        res, (gx0, gy0), P = self.resolution, self.origin, self.pad
        data = np.empty((ny, nx, C), dtype=np.float32)
        data[:] = OFF_ROAD
        # the padded grid: region cells at [P, P + n)
        pi0, pj0, pnx, pny = i0 - P, j0 - P, nx + 2 * P, ny + 2 * P
        ij = self._s_ij
        inside = (ij[:, 0] >= pi0) & (ij[:, 0] < pi0 + pnx) & (ij[:, 1] >= pj0) & (ij[:, 1] < pj0 + pny)
        if inside.any():
            idx = np.flatnonzero(inside)
            # A cell holding several samples belongs to the last written: a lane's end samples are written last, so
            # that beyond its ends the distance is measured from them and the drivable area ends with the lane.
            idx = idx[np.argsort(self._s["end"][idx], kind="stable")]
            owner = np.full((pny, pnx), -1, dtype=np.int64)
            owner[ij[idx, 1] - pj0, ij[idx, 0] - pi0] = idx
            _, (ny_idx, nx_idx) = ndimage.distance_transform_edt(owner < 0, return_indices=True)
            nearest = owner[ny_idx, nx_idx]
            s = self._s
            gx = gx0 + np.arange(pi0, pi0 + pnx) * res
            gy = gy0 + np.arange(pj0, pj0 + pny) * res
            dx = gx[None, :] - s["p"][nearest, 0]
            dy = gy[:, None] - s["p"][nearest, 1]
            tx, ty = s["t"][nearest, 0], s["t"][nearest, 1]
            along = dx * tx + dy * ty
            signed = tx * dy - ty * dx  # left of the lane's direction +
            lat = np.abs(signed)
            # Beyond a lane's end the distance is euclidean, so the drivable area ends with the lane.
            dist = np.where(s["end"][nearest] & (np.abs(along) > res), np.hypot(dx, dy), lat)
            half = s["w"][nearest] / 2
            offset = np.clip(signed / half, -1.0, 1.0)
            drivable = dist <= half + 1e-6
            # A cell is owned by the nearest sample's cell, which on the seam between two lanes can be the other
            # lane's: the cells along the seam are drivable where they lie within any lane.
            rim = ~drivable & ndimage.binary_dilation(drivable, np.ones((3, 3), bool))
            if rim.any():
                rj, ri = np.nonzero(rim)
                inside = self._in_a_lane(gx[ri], gy[rj])
                drivable[rj[inside], ri[inside]] = True
            # Curb: distance to the edge of the drivable area and to every explicit road edge.
            d_edge = ndimage.distance_transform_edt(drivable) * res
            edge_mask = np.zeros((pny, pnx), dtype=bool)
            for e in self._edges:
                e = e[(e[:, 0] >= pi0) & (e[:, 0] < pi0 + pnx) & (e[:, 1] >= pj0) & (e[:, 1] < pj0 + pny)]
                edge_mask[e[:, 1] - pj0, e[:, 0] - pi0] = True
            if edge_mask.any():
                d_edge = np.minimum(d_edge, ndimage.distance_transform_edt(~edge_mask) * res)
            far = np.hypot(ny_idx - np.arange(pny)[:, None], nx_idx - np.arange(pnx)[None, :]) > P
            crop = (slice(P, P + ny), slice(P, P + nx))
            near = ~far[crop]
            curb = np.clip(1.0 - d_edge / self.feat.curb_range_m, 0.0, 1.0)
            channels = {
                CH_LANE_CENTER: np.clip(dist / half, 0.0, 1.0),
                CH_LANE_COST: np.where(drivable, s["cost"][nearest], 1.0),
                CH_COS: tx,
                CH_SIN: ty,
                CH_TARGET_SPEED: s["v"][nearest],
                CH_CURB: np.where(drivable, curb, 1.0),
                CH_DRIVABLE: drivable.astype(np.float32),
                CH_SPEED_LIMIT: s["lim"][nearest],
                CH_LANE_OFFSET: offset,
                CH_CURVE: s["k"][nearest],
            }
            for ch, v in channels.items():
                data[..., ch] = np.where(near, v[crop], data[..., ch])
        for ca in self.scenario.conflict_areas:
            m = _polygon_mask(ca.polygon, gx0, gy0, res, i0, j0, nx, ny)
            data[..., CH_CONFLICT] = np.maximum(data[..., CH_CONFLICT], m)
        for ob in self.scenario.obstacles:
            m = _polygon_mask(ob.polygon, gx0, gy0, res, i0, j0, nx, ny)
            data[..., CH_DRIVABLE] = np.where(m > 0, -1.0, data[..., CH_DRIVABLE])
        # The device stores the map in half precision (24-byte texels); round here so that the NumPy
        # twin and every device read exactly the same values.
        data = data.astype(np.float16).astype(np.float32)
        return FeatureMap(np.ascontiguousarray(data), (gx0 + i0 * res, gy0 + j0 * res), res)

    kept = False
    """a map kept rasterized by its owner (irl.record.InputCache): :meth:`forget_dense` leaves it"""

    def forget_dense(self) -> None:
        """Let the whole-scenario map go (:meth:`dense` rasterizes it again when asked), unless it is kept."""
        if not self.kept:
            self._dense = None

    def tile(self, ti: int, tj: int) -> np.ndarray | None:
        """Tile (ti, tj): global cells [ti, ti + 1) x [tj, tj + 1) times TILE, as float16 (TILE, TILE, C), or None
        where every cell is OFF_ROAD; rasterized once and kept while among the ``max_tiles`` used last."""
        key = (ti, tj)
        if key in self._tiles:
            self._tiles.move_to_end(key)
            return self._tiles[key]
        data = self.region(ti * TILE, tj * TILE, TILE, TILE).data.astype(np.float16)
        t = None if np.array_equal(data, np.broadcast_to(OFF_ROAD.astype(np.float16), data.shape)) else data
        self._tiles[key] = t
        while len(self._tiles) > self.max_tiles:
            self._tiles.popitem(last=False)
        return t

    def window(self, ti: int, tj: int, n: int, out: np.ndarray | None = None) -> FeatureMap:
        """n x n tiles from tile (ti, tj) as one map (float16 data; into ``out`` when given): the same cells as
        ``region(ti * TILE, tj * TILE, n * TILE, n * TILE)``, from tiles kept between calls."""
        side = n * TILE
        data = np.empty((side, side, C), dtype=np.float16) if out is None else out
        off = OFF_ROAD.astype(np.float16)
        for b in range(n):
            for a in range(n):
                t = self.tile(ti + a, tj + b)
                data[b * TILE : (b + 1) * TILE, a * TILE : (a + 1) * TILE] = off if t is None else t
        r = self.resolution
        return FeatureMap(data, (self.origin[0] + ti * TILE * r, self.origin[1] + tj * TILE * r), r)

    def area(self, x0: float, y0: float, x1: float, y1: float) -> FeatureMap:
        """The cells covering the world box [x0, x1] x [y0, y1] (clipped to the bounding box; at least 2 x 2)."""
        (nx, ny), r = self.cells, self.resolution
        i0 = int(np.clip(np.floor((x0 - self.origin[0]) / r), 0, nx - 2))
        j0 = int(np.clip(np.floor((y0 - self.origin[1]) / r), 0, ny - 2))
        i1 = int(np.clip(np.ceil((x1 - self.origin[0]) / r), i0 + 1, nx - 1))
        j1 = int(np.clip(np.ceil((y1 - self.origin[1]) / r), j0 + 1, ny - 1))
        d = self._dense  # once: another thread may let it go (forget_dense)
        if d is not None:
            return FeatureMap(d.data[j0 : j1 + 1, i0 : i1 + 1], (d.origin[0] + i0 * r, d.origin[1] + j0 * r), r)
        return self.region(i0, j0, i1 - i0 + 1, j1 - j0 + 1)

    def overview(self, max_cells: int = 1_500_000) -> FeatureMap:
        """The whole scenario in at most about ``max_cells`` cells, for figures: the map itself when it is that
        small, else the scenario rasterized at a coarser resolution."""
        nx, ny = self.cells
        step = int(np.ceil(np.sqrt(nx * ny / max_cells)))
        if step <= 1:
            return self.dense()
        return RoadMap(self.scenario, self.feat, self.resolution * step).dense()

    def sample(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:func:`bilinear` at world positions, from the whole map when it is small, else from a region around
        the points."""
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        nx, ny = self.cells
        if self._dense is not None or nx * ny <= SMALL_MAP_CELLS:
            return bilinear(self.dense(), x, y)
        res = self.resolution
        i = np.clip(np.floor((x - self.origin[0]) / res), 0, nx - 2).astype(np.int64)
        j = np.clip(np.floor((y - self.origin[1]) / res), 0, ny - 2).astype(np.int64)
        i0, j0 = int(i.min()), int(j.min())
        sub = self.region(i0, j0, int(i.max()) - i0 + 2, int(j.max()) - j0 + 2)
        return bilinear(sub, x, y)


def _densify(p: np.ndarray, step: float) -> np.ndarray:
    out = [p[:1]]
    for a, b in zip(p[:-1], p[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        u = np.linspace(0, 1, n + 1)[1:, None]
        out.append(a + (b - a) * u)
    return np.concatenate(out)


def _polygon_mask(
    poly: np.ndarray, gx0: float, gy0: float, res: float, i0: int, j0: int, nx: int, ny: int
) -> np.ndarray:
    """(ny, nx) 1 inside the polygon, 0 outside, for global cells [i0, i0 + nx) x [j0, j0 + ny)."""
    m = np.zeros((ny, nx), dtype=np.float32)
    a0 = max(i0, int(np.floor((poly[:, 0].min() - gx0) / res)))
    a1 = min(i0 + nx - 1, int(np.ceil((poly[:, 0].max() - gx0) / res)))
    b0 = max(j0, int(np.floor((poly[:, 1].min() - gy0) / res)))
    b1 = min(j0 + ny - 1, int(np.ceil((poly[:, 1].max() - gy0) / res)))
    if a1 < a0 or b1 < b0:
        return m
    gx, gy = np.meshgrid(gx0 + np.arange(a0, a1 + 1) * res, gy0 + np.arange(b0, b1 + 1) * res)
    inside = MplPath(poly).contains_points(np.stack([gx.ravel(), gy.ravel()], axis=1))
    m[b0 - j0 : b1 - j0 + 1, a0 - i0 : a1 - i0 + 1] = inside.reshape(gx.shape)
    return m
