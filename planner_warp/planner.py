"""The Warp planner: buffers allocated once, one planning cycle (or a batch of B independent cycles) as a fixed
sequence of launches (captured once as a CUDA graph on CUDA and replayed), results as :class:`PolicySet`."""

from __future__ import annotations

import inspect
import math
from collections import deque
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import warp as wp

from drive_irl import layout as L
from drive_irl.config import WEIGHT_MAX, Config
from drive_irl.errors import InputError, ResourceError
from drive_irl.kernels import expansion, pruning, reach, sampling, upload
from drive_irl.kernels.layout import Candidates, CycleInputs, Nodes, PlanParams, texel, vecK
from drive_irl.layout import STATE_KEYS, K
from drive_irl.world.maps import TILE, FeatureMap, RoadMap
from drive_irl.world.odometry import Odometry
from drive_irl.world.scenario import StopLine
from drive_irl.world.traffic import TrafficInputs
from drive_irl.world.vehicle import integrate_transition

from .warp_init import warp_device


@dataclass
class PolicySet:
    """Every policy (leaf of the last layer) a cycle considered. n = number of policies."""

    features: np.ndarray
    """(n, K) float32 discounted feature integrals"""
    value: np.ndarray
    """(n,) float32 V = -theta . f"""
    distance: np.ndarray
    """(n,) float32 projection distance to the odometry [m s] (zeros without odometry)"""
    selected: int
    """index of the best-valued policy, -1 when the fallback was used"""
    fallback: bool
    paths: np.ndarray
    """(n, H+1) int32 slot of each path node in its layer"""
    nodes: dict[str, np.ndarray]
    """per state key (x, y, yaw, v, a, delta, a1, d1): (H+1, N) node values; x, y in world coordinates (float64)"""
    counts: np.ndarray
    """(H+1,) states kept per layer"""
    valid_candidates: np.ndarray
    """(H,) unlabelled successors per expansion step"""
    candidates: np.ndarray
    """(H,) successors per expansion step"""
    fallback_states: np.ndarray | None = None
    """(H+1, 6) braking fallback path when ``fallback``"""
    selected_actions: np.ndarray | None = None
    """(H, 2) float32 the selected policy's actions (a1, delta1) where the set was read without trajectories but
    with its selected policy (``read_policy_sets(selected=True)``)"""

    @property
    def n(self) -> int:
        return len(self.value)

    def trajectory(self, i: int) -> np.ndarray:
        """(H+1, 6) node states (x, y, yaw, v, a, delta) of policy i."""
        slots = self.paths[i]
        return np.stack([[self.nodes[k][t, s] for k in STATE_KEYS] for t, s in enumerate(slots)])

    def xy(self) -> np.ndarray:
        """(n, H+1, 2) node positions of every policy."""
        t = np.arange(self.paths.shape[1])[None, :]
        return np.stack([self.nodes["x"][t, self.paths], self.nodes["y"][t, self.paths]], axis=-1)

    def first_action(self, i: int) -> tuple[float, float]:
        s = self.paths[i, 1]
        return float(self.nodes["a1"][1, s]), float(self.nodes["d1"][1, s])

    def actions(self, i: int) -> list[tuple[float, float]]:
        if not self.nodes:
            if self.selected_actions is None or i != self.selected:
                raise ValueError(f"policy {i}'s actions were not read (a policy set without trajectories)")
            return [(float(a), float(d)) for a, d in self.selected_actions]
        return [
            (float(self.nodes["a1"][t, s]), float(self.nodes["d1"][t, s])) for t, s in enumerate(self.paths[i]) if t > 0
        ]


def local_origin(fmap: FeatureMap) -> np.ndarray:
    """(2,) float64 [m] the world position of the planner's local frame: the centre of the map's cell (0, 0).

    Scenarios keep float64 world coordinates; the kernels compute in float32 relative to this origin, so a map
    anywhere on Earth (UTM-sized coordinates) is resolved as finely as one at (0, 0), and a shifted scenario
    plans the same policies."""
    return np.asarray(fmap.origin, dtype=np.float64)


def stop_line_table(stop_lines: tuple[StopLine, ...] | list[StopLine], origin=(0.0, 0.0)) -> np.ndarray:
    """(S, 8) float32 rows (columns: drive_irl.layout.STOP_COLUMNS) in the local frame at ``origin`` [m], one
    per red window; at least one row (an inactive one when there are no stop lines)."""
    rows = []
    for s in stop_lines:
        mid = s.points.mean(axis=0) - np.asarray(origin, dtype=np.float64)
        half = 0.5 * float(np.linalg.norm(s.points[1] - s.points[0]))
        for a, b in s.red or ((-1e9, 1e9),):
            rows.append(_stop_row(mid[0], mid[1], math.cos(s.approach_yaw), math.sin(s.approach_yaw), half, a, b))
    if not rows:
        rows.append(_stop_row(0.0, 0.0, 1.0, 0.0, 0.0, 1.0, -1.0))  # red from 1 s to -1 s: never
    return np.asarray(rows, dtype=np.float32)


def inferred_stop_table(rows: np.ndarray, origin=(0.0, 0.0)) -> np.ndarray:
    """(n, 8) float32 table rows (drive_irl.layout.STOP_COLUMNS) in the local frame at ``origin`` of inferred stop
    lines given as (n, 7) world rows x, y, cos, sin, half length, red start, red end
    (:meth:`drive_irl.world.signals.SignalEvidence.lines`)."""
    o = np.asarray(origin, dtype=np.float64)
    return np.asarray([_stop_row(r[0] - o[0], r[1] - o[1], *r[2:7]) for r in rows], dtype=np.float32).reshape(
        -1, len(L.STOP_COLUMNS)
    )


def _stop_row(x, y, c, s, half, red_start, red_end) -> list[float]:
    row = [0.0] * len(L.STOP_COLUMNS)
    row[L.S_X], row[L.S_Y], row[L.S_COS], row[L.S_SIN], row[L.S_HALF] = x, y, c, s, half
    row[L.S_RED_START], row[L.S_RED_END] = red_start, red_end
    return row


def plan_params(cfg: Config, fmap: FeatureMap) -> PlanParams:
    pc, vc, fc = cfg.planner, cfg.vehicle, cfg.features
    p = PlanParams()
    p.big_t = pc.transition_s
    p.inv_big_t = 1.0 / pc.transition_s
    p.n_sub = pc.substeps
    p.dt = pc.transition_s / pc.substeps
    p.horizon = pc.horizon_steps
    p.budget = pc.budget
    p.n_lon = pc.actions_lon
    p.n_lat = pc.actions_lat
    p.n_actions = pc.actions
    p.wheelbase = vc.wheelbase_m
    p.a_min = -vc.decel_max_mps2
    p.a_max = vc.accel_max_mps2
    # S'(u) peaks at 1.5: |a1 - a0| <= j_max T / 1.5 keeps the jerk within its limit (same for the rate).
    p.dj = vc.jerk_max_mps3 * pc.transition_s / 1.5
    p.dd = vc.steering_rate_max_radps * pc.transition_s / 1.5
    p.delta_max = vc.wheel_angle_max_rad
    p.a_lat_max = vc.lat_accel_max_mps2
    p.a_fric = vc.friction_accel_mps2
    p.v_max = vc.speed_max_mps
    p.v_creep = fc.creep_mps
    p.inv_v_scale = 1.0 / fc.v_scale_mps
    p.inv_a_scale = 1.0 / fc.a_scale_mps2
    p.inv_j_scale = 1.0 / fc.j_scale_mps3
    p.inv_alat_scale = 1.0 / fc.a_lat_scale_mps2
    p.inv_jlat_scale = 1.0 / fc.j_lat_scale_mps3
    p.inv_v_creep = 1.0 / fc.creep_mps
    p.r_max = fc.speed_ratio_max
    p.inv_r_max = 1.0 / fc.speed_ratio_max
    p.inv_wheelbase = 1.0 / vc.wheelbase_m
    p.log_gamma = math.log(pc.discount)
    p.log_alpha = math.log(pc.projection_discount)
    p.w_yaw = pc.projection_yaw_weight_m
    p.stop_decel = fc.stop_decel_mps2
    p.stop_margin = fc.stop_margin_m
    p.j_max = vc.jerk_max_mps3
    p.map_ox = 0.0  # the local frame's origin is the centre of map cell (0, 0): local_origin(fmap)
    p.map_oy = 0.0
    p.map_inv_res = 1.0 / fmap.resolution
    p.inv_cx = 1.0 / pc.cell_x_m
    p.inv_cy = 1.0 / pc.cell_y_m
    p.inv_cyaw = 1.0 / math.radians(pc.cell_yaw_deg)
    p.inv_cv = 1.0 / pc.cell_v_mps
    p.inv_div_xy = 0.0 if pc.diversity_cell_m == 0 else 1.0 / pc.diversity_cell_m
    p.inv_div_v = 0.0 if pc.diversity_cell_m == 0 else 1.0 / pc.diversity_cell_v_mps
    p.diversity_pool = pc.diversity_pool
    p.seed = pc.seed
    p.n_veh = vehicle_room(cfg)
    p.ego_half_length = 0.5 * vc.length_m
    p.ego_half_width = 0.5 * vc.width_m
    p.veh_margin = cfg.traffic.margin_m
    p.corridor = cfg.traffic.corridor_m
    p.inv_headway = 1.0 / fc.headway_s
    p.ttc = fc.ttc_s
    p.ignore_followers = int(cfg.traffic.ignore_followers)
    p.batch = 1
    p.upload = L.upload_size(pc.horizon_steps * pc.substeps, vehicle_room(cfg))
    return p


MAX_BATCH = 1024
"""The most cycles one launch sequence plans (the sort keys hold the cycle's index in 10 bits)."""

COMPACT_MIN_CUDA = 1 << 20
"""On CUDA, the fewest candidates of a step (all cycles of a batch together) for which it sorts only its winners:
the three launches that gather them cost more than the shorter sort saves at 262,144 (the paper's scale, one
cycle: 1.74 against 1.63 ms a cycle) and far less at 4,194,304 (65,536 x 64: 5.01 against 5.59 ms; H100,
docs/benchmarks.md). On the CPU every step with more candidates than the pool does."""

EXPAND_BLOCK = 128
"""Threads a block of the expansion (CUDA; Warp's default is 256): at 128 registers a thread both give the same
occupancy, yet 128 took 9 to 10 % less time on an H100 (docs/benchmarks.md), the policy sets the same."""


@dataclass
class CycleRequest:
    """One cycle to plan (:meth:`Planner.plan_many`): the start state (world coordinates), the weights, the
    scenario time of the start, the cycle index, the odometry to measure against, the other vehicles and the
    site (the index of the planner's map it plans on)."""

    start: dict
    weights: np.ndarray
    t0: float = 0.0
    cycle: int = 0
    odometry: Odometry | None = None
    traffic: TrafficInputs | None = None
    site: int = 0
    stops: np.ndarray | None = None
    """(n, 7) float64 inferred stop lines of this cycle in world coordinates (x, y, cos, sin, half length, red
    start, red end), besides its site's own; at most the planner's ``extra_stops``"""


@dataclass
class Site:
    """A map a planner plans on, with its stop lines: the whole map on the device (``dense``, rasterized when a
    cycle first needs it) or, for a road larger than a window, windows cut from ``road``."""

    area: FeatureMap | RoadMap
    """what a start must lie on"""
    stop_lines: tuple
    road: RoadMap | None
    """the road windows are cut from (None: the whole map is one window)"""
    shape: tuple[int, int]
    """(ny, nx) cells of the site on the device (the whole map, or one window)"""
    dense: FeatureMap | None = None


def make_site(cfg: Config, fmap: FeatureMap | RoadMap, stop_lines=()) -> Site:
    """The site of a map: a road whose box has more cells than a window is planned on windows of it."""
    if isinstance(fmap, RoadMap):
        n = window_tiles(cfg, fmap.resolution)
        if fmap.cells[0] * fmap.cells[1] > (n * TILE) ** 2:
            return Site(fmap, tuple(stop_lines), fmap, (n * TILE, n * TILE))
        return Site(fmap, tuple(stop_lines), None, (fmap.cells[1], fmap.cells[0]))
    return Site(fmap, tuple(stop_lines), None, fmap.data.shape[:2], fmap)


def vehicle_room(cfg: Config) -> int:
    """Vehicles per sub-step the vehicle arrays hold ([traffic] max_vehicles, at least 1)."""
    return max(cfg.traffic.max_vehicles, 1)


def host_memory_available() -> int | None:
    """[bytes] 80 % of the memory the OS reports available (Linux /proc/meminfo), the CPU backend's limit; None
    where it cannot be read."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(0.8 * int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        return None
    return None


def step_sizes(n: int, a: int, h: int) -> list[int]:
    """Candidates per cycle of each expansion step: A for each state its layer can hold, at most min(N, A^t) (one
    start state, A successors each), so the first steps' launches and sorts cover no more than can be filled."""
    out, parents = [], 1
    for _ in range(h):
        out.append(parents * a)
        parents = min(parents * a, n)
    return out


def bit_length(n: int) -> int:
    """Bits that hold every integer 0 .. n (at least 1): the radix-sort key width."""
    return max(1, int(n).bit_length())


def table_slots(m: int) -> int:
    """Slots of the cell hash table for m candidates: the power of two >= 2 m (load factor <= 1/2)."""
    return 1 << bit_length(2 * max(m, 1) - 1)


def reach_m(cfg: Config) -> float:
    """[m] farthest a policy can end from its start: the top speed over the horizon."""
    return cfg.vehicle.speed_max_mps * cfg.planner.horizon_s


def window_tiles(cfg: Config, resolution: float) -> int:
    """Tiles on a side of a map window the planner keeps on the device for a road larger than it: the reach
    each way and half a reach of slack (so a drive moves to the next window about every reach driven), odd, at
    least 3."""
    n = math.ceil(3.0 * reach_m(cfg) / (TILE * resolution)) + 1
    return max(3, n | 1)


def reach_cells(cfg: Config, resolution: float) -> int:
    """Cells around a start that a cycle from it may read: the reach, and two cells for the bilinear lookup."""
    return int(math.ceil(reach_m(cfg) / resolution)) + 2


def window_step(cfg: Config, resolution: float) -> int:
    """Tiles between neighbouring windows of the lattice a road's windows lie on: the most for which every start
    lies, with all it can reach, inside the window of its lattice cell (:meth:`Planner.window_of`)."""
    n = window_tiles(cfg, resolution)
    return max(1, (n * TILE - 2 * reach_cells(cfg, resolution)) // TILE)


MAX_WINDOWS = 8
"""Map windows a planner keeps on the device at most when none are asked for: a batch plans in as many."""


def device_texels(data: np.ndarray, shape: tuple[int, int] | None = None) -> np.ndarray:
    """(ny, nx, C) map channels -> (ny', nx', TEXEL_WORDS) uint64 device texels (kernels.layout.texel: the
    channels in float16, zeros after them), the map in the corner of a (ny', nx') = ``shape`` array (default:
    its own size)."""
    ny, nx = data.shape[:2]
    texels = np.zeros((*(shape or (ny, nx)), 4 * L.TEXEL_WORDS), np.float16)
    texels[:ny, :nx, : L.C] = data
    return texels.view(np.uint64)


def estimate_bytes(cfg: Config, fmap_cells: int, batch: int = 1) -> int:
    """Device memory the planner allocates [bytes] for ``batch`` cycles per launch sequence and ``fmap_cells``
    map cells (all its windows together; checked before anything is allocated)."""
    pc = cfg.planner
    n_nodes = (pc.horizon_steps + 1) * pc.budget
    m = pc.budget * pc.actions
    node_bytes = n_nodes * (4 * 10 + 8 + 4 * K)  # 10 scalars (Nodes), the action (vec2), the features
    cand_bytes = m * (4 * 11 + 8 + 4 * K)  # 11 scalars (Candidates), the action (vec2), the features
    sort_bytes = 2 * m * (8 + 4 * 5) + m * 4 + 2 * m * 8  # 64-bit value keys, five int32 key / order arrays,
    # the winners' flags and their prefix sums
    pool = min(m, pc.diversity_pool * pc.budget)
    table_bytes = table_slots(m) * 12 + table_slots(pool) * 4
    path_bytes = pc.budget * (pc.horizon_steps + 1) * 4
    n_odo = pc.horizon_steps * pc.substeps
    # device arrays (sizes; poses, speeds and near records a sub-step; segments a step) and the packed upload
    traffic_bytes = vehicle_room(cfg) * (2 * 16 + (36 + 20) * n_odo + 32 * pc.horizon_steps)
    per_cycle = node_bytes + cand_bytes + sort_bytes + table_bytes + path_bytes + traffic_bytes
    return int(batch * per_cycle + fmap_cells * 8 * L.TEXEL_WORDS)


_memory_share = [1.0]


@contextmanager
def memory_share(share: float):
    """Within the block, :func:`auto_batch` sizes a batch for ``share`` (0 to 1] of the half of free device
    memory it takes: the planners of N processes that start together on one GPU (a local recording fleet)
    then fit beside each other, each measuring the memory free before the others have taken theirs."""
    if not 0.0 < share <= 1.0:
        raise ValueError(f"memory share must be in (0, 1], got {share}")
    was = _memory_share[0]
    _memory_share[0] = float(share)
    try:
        yield
    finally:
        _memory_share[0] = was


def auto_batch(cfg: Config, fmap_cells: int, device: wp.context.Device) -> int:
    """Cycles per launch sequence when none is asked for: 1 on the CPU (one core works through the cycles one
    after the other either way); on CUDA the largest power of two up to 256 whose buffers take at most half of
    the free device memory (times the :func:`memory_share` in force)."""
    if not device.is_cuda:
        return 1
    room = 0.5 * _memory_share[0] * device.free_memory
    b = 1
    while b < 256 and estimate_bytes(cfg, fmap_cells, 2 * b) <= room:
        b *= 2
    return b


def odometry_samples(odometry: Odometry, t0: float, cfg: Config, origin=(0.0, 0.0)) -> np.ndarray:
    """(H * n_sub, 3) float32 odometry (x, y, yaw) at every sub-step time of a cycle starting at t0, in the
    local frame at ``origin`` [m] (subtracted in float64)."""
    pc = cfg.planner
    dt = pc.transition_s / pc.substeps
    times = t0 + dt * np.arange(1, pc.horizon_steps * pc.substeps + 1)
    times = np.minimum(times, odometry.t[-1])
    s = odometry.at(times, ("x", "y", "yaw"))
    o = np.asarray(origin, dtype=np.float64)
    return np.stack([s["x"] - o[0], s["y"] - o[1], s["yaw"]], axis=1).astype(np.float32)


def pack_traffic(traffic: TrafficInputs, room: int, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vehicle part of the packed upload (flat float32 sizes, poses, speeds) with room for ``room`` vehicles
    per sub-step, in the local frame at ``origin`` (the inputs are world coordinates)."""
    n = min(traffic.n, room)
    n_odo = traffic.poses.shape[0]
    sizes = np.zeros((room, 4), np.float32)
    poses = np.zeros((n_odo, room, 4), np.float32)
    speeds = np.full((n_odo, room), -1.0, np.float32)
    sizes[:n] = traffic.sizes[:n]
    poses[:, :n] = traffic.poses[:, :n]
    poses[:, :n, 0] = traffic.poses[:, :n, 0] - origin[0]
    poses[:, :n, 1] = traffic.poses[:, :n, 1] - origin[1]
    speeds[:, :n] = traffic.speeds[:, :n]
    return sizes.reshape(-1), poses.reshape(-1), speeds.reshape(-1)


def to_local(start: dict, origin: np.ndarray) -> list[float]:
    """A start state (world) as the planner's STATE_KEYS values in the local frame."""
    loc = {**start, "x": float(start["x"]) - origin[0], "y": float(start["y"]) - origin[1]}
    return [float(loc[k]) for k in STATE_KEYS]


def nodes_to_world(nodes: dict[str, np.ndarray], origin: np.ndarray) -> None:
    """Node positions of a policy set from the local frame back to world coordinates (float64), in place."""
    nodes["x"] = nodes["x"].astype(np.float64) + origin[0]
    nodes["y"] = nodes["y"].astype(np.float64) + origin[1]


class Planner:
    """A planner for one configuration on one device, planning on one map with its stop lines or on several.

    Every buffer is allocated in ``__init__`` for the configured budget and actions and ``batch`` cycles
    (None: :func:`auto_batch`); :meth:`plan` and :meth:`plan_many` allocate nothing on the device and on CUDA
    replay one CUDA graph of the whole cycle, which plans up to ``batch`` independent cycles at once (any starts,
    times, weights, odometry and vehicles), each with exactly the policies it would get alone.

    A map that fits the memory of one window is on the device whole. On a larger road (a :class:`RoadMap`) the
    device holds square windows of it, each on a fixed lattice: a cycle plans in the window of its start's
    lattice cell, in that window's local frame, so its policies depend on its start alone, never on the cycles
    planned before it or beside it. ``fmap`` may also be a list of (map, stop lines) pairs, the planner's sites:
    each cycle names the site it plans on (:attr:`CycleRequest.site`). The device holds ``windows`` maps at once
    (None: as many as the batch, at most :data:`MAX_WINDOWS`, as memory allows; 1 for one map that fits), the
    least recently used giving way to the next one needed, and the cycles of one batch may lie in as many
    windows, of one site or several."""

    def __init__(
        self,
        cfg: Config,
        fmap: FeatureMap | RoadMap | list,
        stop_lines=(),
        device: str = "cpu",
        use_graph: bool | None = None,
        memory_limit_bytes: int | None = None,
        batch: int | None = 1,
        windows: int | None = None,
        extra_stops: int = 0,
    ):
        self.device = warp_device(device)
        self.cfg = cfg
        pc = cfg.planner
        self.H, self.N, self.A = pc.horizon_steps, pc.budget, pc.actions
        self.M = self.N * self.A
        self.steps = step_sizes(self.N, self.A, self.H)
        """candidates per cycle of each expansion step (:func:`step_sizes`)"""
        pairs = list(fmap) if isinstance(fmap, list | tuple) else [(fmap, stop_lines)]
        if not pairs:
            raise ValueError("a planner needs at least one map")
        self.sites = [make_site(cfg, m, sl) for m, sl in pairs]
        """the maps the planner plans on (:class:`Site`)"""
        res = {float(st.area.resolution) for st in self.sites}
        if len(res) > 1:
            raise InputError(f"the maps of one planner must share one resolution, got {sorted(res)} m")
        resolution = res.pop()
        self.window_n = window_tiles(cfg, resolution)
        """tiles on a side of a road's window"""
        self.window_step = window_step(cfg, resolution)
        """tiles between neighbouring windows of a road's lattice"""
        ny = max(st.shape[0] for st in self.sites)
        nx = max(st.shape[1] for st in self.sites)
        cells = ny * nx
        if batch is None:
            batch = auto_batch(cfg, cells, self.device)
        if not 1 <= int(batch) <= MAX_BATCH:
            raise InputError(f"batch must be 1 to {MAX_BATCH} cycles, got {batch}", key="--batch")
        self.B = B = int(batch)
        """cycles planned per launch sequence"""
        limit = memory_limit_bytes
        if limit is None:
            limit = int(self.device.free_memory * 0.9) if self.device.is_cuda else host_memory_available()
        whole = len(self.sites) == 1 and self.sites[0].road is None  # one map, always on the device
        if whole:
            W = 1
        elif windows is not None:
            if not 1 <= int(windows) <= B:
                raise InputError(f"windows must be 1 to the batch ({B}), got {windows}", key="windows")
            W = int(windows)
        else:  # as many as the batch, as memory allows
            W = min(B, MAX_WINDOWS)
            while W > 1 and limit is not None and estimate_bytes(cfg, W * cells, B) > limit:
                W -= 1
        self.W = W
        """maps (windows) on the device at once"""
        need = estimate_bytes(cfg, W * cells, B)
        if limit is not None and need > limit:
            raise ResourceError(
                f"this configuration needs about {need / 2**20:.0f} MiB of device memory on "
                f"{self.device}, {limit / 2**20:.0f} MiB are available; lower budget or actions"
            )
        for st in self.sites:
            if st.road is not None:
                st.road.max_tiles = max(st.road.max_tiles, (W + 1) * self.window_n**2)
        first = self.sites[0]
        if whole and first.dense is None:
            first.dense = first.area.dense()
        proto = first.dense if whole else FeatureMap(np.zeros((1, 1, L.C), np.float16), first.area.origin, resolution)
        self.window_maps: list[FeatureMap] = [proto] * W
        """the host copy of each window's map"""
        self.window_key: list[tuple[int, tuple[int, int] | None] | None] = [(0, None) if whole else None] * W
        """what each window on the device holds: (site, first tile of a road's window, or None: the whole map);
        None: nothing yet"""
        self.window_origin = np.tile(local_origin(proto), (W, 1))
        """(W, 2) float64 [m] world position of each window's local frame (its cell (0, 0))"""
        self._window_used = [-1] * W  # launch sequence that last used each window (the least recent is reused)
        self._launches = 0
        self.slot_window = [0] * B
        """window each slot of the batch last uploaded plans in"""
        self._road_buffers: dict[int, np.ndarray] = {}  # window -> host buffer road windows are cut into
        self.extra_stops = int(extra_stops)
        """room for a cycle's own (inferred) stop lines besides its site's (:attr:`CycleRequest.stops`)"""
        self.stop_rows = max(len(stop_line_table(st.stop_lines)) for st in self.sites) + self.extra_stops
        self.window_stops: list[np.ndarray] = [stop_line_table(())] * W
        """each window's stop-line table in its frame (its site's lines)"""
        self._never_red = stop_line_table(())[0]
        """a stop-line row that is never red (fills a table beyond its lines)"""
        self.stops_host = np.tile(self._never_red, (B, self.stop_rows, 1))
        """(B, S, 8) float32 each slot's stop lines: its window's, then its own"""
        self.params = plan_params(cfg, proto)
        self.params.batch = B
        dev = self.device
        n_nodes = B * (self.H + 1) * self.N
        m_all = B * self.M
        z = lambda n, dt=float: wp.zeros(n, dtype=dt, device=dev)  # noqa: E731
        self.nodes = Nodes()
        """the kept states of every layer (kernels.layout.Nodes)"""
        self.cand = Candidates()
        """the successors of one expansion step (kernels.layout.Candidates)"""
        for k in STATE_KEYS:
            setattr(self.nodes, k, z(n_nodes))
            setattr(self.cand, k, z(m_all))
        for arrays, n, extra in ((self.nodes, n_nodes, ("count",)), (self.cand, m_all, ("label", "slot"))):
            arrays.parent = z(n, int)
            arrays.action = z(n, wp.vec2)
            arrays.feat = z(n, vecK)
            arrays.dist = z(n)
            arrays.value = z(n)
            if arrays is self.nodes:
                arrays.reach = z(n, wp.uint32)
            for k in extra:
                setattr(arrays, k, z(B * (self.H + 1) if k == "count" else n, int))
        # sort buffers: radix_sort_pairs needs twice the sorted length
        self.keys_u = wp.zeros(2 * m_all, dtype=wp.uint64, device=dev)
        self.keys_i = z(2 * m_all, int)
        self.order2 = z(2 * m_all, int)
        self.n_win = z(B, int)
        self.pos = z(2 * m_all, int)
        self.win_order = z(2 * m_all, int)
        # a step's winners in one compact list (pruning.compact_winners): flags, their prefix sums, each cycle's
        # first place and count, and per step whether they overflowed the list
        self.flags = z(m_all, wp.int64)
        self.prefix = z(m_all, wp.int64)
        self.win_start = z(B, int)
        self.win_count = z(B, int)
        self.overflow = z(self.H, int)
        self.scan_storage = {}
        """the scan's temporary memory, where this Warp takes it (else each scan allocates its own)"""
        if dev.is_cuda and "temp_storage" in inspect.signature(wp.utils.array_scan).parameters:
            n_bytes = wp.utils.array_scan_temp_storage_size(m_all, wp.int64, dev)
            self.scan_storage["temp_storage"] = wp.empty(max(int(n_bytes), 1), dtype=wp.uint8, device=dev)
        # cell hash table (insert_cells): per cycle a power of two >= 2 M slots, empty between steps
        n_slots = table_slots(self.M)
        self.table_keys = wp.full(B * n_slots, -1, dtype=int, device=dev)
        self.table_best = wp.zeros(B * n_slots, dtype=wp.uint64, device=dev)
        self.pool = pc.diversity_pool * self.N
        # diversity-cell hash table (diversity_slots), per cycle, empty between steps; rr_keys by rank
        self.n_div = table_slots(min(self.M, self.pool))
        self.div_table = wp.full(B * self.n_div, -1, dtype=int, device=dev)
        self.rr_keys = z(2 * m_all, int)
        self.n_valid = z(B * self.H, int)
        self.paths = wp.zeros((B * self.N, self.H + 1), dtype=int, device=dev)
        self.sel = z(B, int)
        self.sel_actions = z(B * self.H, wp.vec2)
        """each cycle's selected policy and its actions, for :meth:`read_policy_sets` with ``selected``"""
        self.n_odo = self.H * pc.substeps
        self.inp = CycleInputs()
        """map, stop lines, odometry, weights and per-cycle scalars (kernels.layout.CycleInputs)"""
        self.inp.fmap = wp.zeros((W, ny, nx), dtype=texel, device=dev)
        self.inp.stops = wp.zeros((B, self.stop_rows, len(L.STOP_COLUMNS)), dtype=float, device=dev)
        self.inp.dims = wp.zeros(W, dtype=wp.vec2i, device=dev)
        if whole:
            self._load_window(0, (0, None))
        self.inp.odo = z(B * self.n_odo, wp.vec3)
        self.inp.weights = z(B * K)
        self.inp.dyn = z(B * L.N_DYN)
        self.n_veh = vehicle_room(cfg)
        self.inp.veh_size = z(B * self.n_veh, wp.vec4)
        self.inp.veh_pose = z(B * self.n_odo * self.n_veh, wp.vec4)
        self.inp.veh_speed = z(B * self.n_odo * self.n_veh)
        self.inp.veh_near = z(B * self.n_odo * self.n_veh, wp.vec4)
        self.inp.veh_seg = z(B * self.H * self.n_veh, wp.vec4)
        self.inp.veh_seg_head = z(B * self.H * self.n_veh, wp.vec4)
        # One upload per launch sequence, a block per cycle (layout: drive_irl.layout UP_*), unpacked on the device
        # inside the graph.
        self.upload = self.params.upload
        self.packed_host = np.zeros(B * self.upload, dtype=np.float32)
        self.packed = wp.zeros(len(self.packed_host), dtype=float, device=dev)
        self.use_graph = dev.is_cuda if use_graph is None else (use_graph and dev.is_cuda)
        conditional = getattr(wp, "is_conditional_graph_supported", lambda: False)
        self.compact_min = 0 if not dev.is_cuda else (COMPACT_MIN_CUDA if conditional() else None)
        """the fewest candidates (all B cycles') a step sorts its winners alone at (pruning.compact_winners); None:
        never (CUDA graphs without conditional nodes)"""
        self.graph = None
        self._stages: list[_Stage] = []
        self._staged: deque[_Stage] = deque()
        """on CUDA, the launch sequences whose policy sets are on their way to the host (:meth:`launch_many`),
        oldest first"""

    # ------------------------------------------------------------------------------------------------ cycle
    def step_candidates(self, t: int) -> int:
        """Candidates per cycle of expansion step t: A for each state layer t can hold (kernels.pruning.step_size)."""
        return self.steps[t]

    def launch_expand(self, t: int, insert: bool = False) -> None:
        """Sample and integrate every (state, action) of layer t into the candidate buffers; ``insert``: each
        candidate also enters the best-per-cell table (the first pruning stage, fused in a cycle)."""
        wp.launch(
            expansion.expand,
            dim=self.B * self.step_candidates(t),
            device=self.device,
            block_dim=EXPAND_BLOCK,
            inputs=[self.nodes, t, int(t == self.H - 1), self.inp, self.params, int(insert)],
            outputs=[self.cand, self.table_keys, self.table_best],
        )

    def launch_sample(self, t: int) -> None:
        """Action sampling alone (fused into launch_expand in a cycle; for benchmarks and tests)."""
        wp.launch(
            sampling.sample_actions,
            dim=self.B * self.step_candidates(t),
            device=self.device,
            inputs=[self.nodes, t, self.inp, self.params],
            outputs=[self.cand],
        )

    def launch_prune(self, t: int) -> None:
        """Candidates of step t -> layer t + 1: drop labelled, best per cell, N best with round-robin diversity
        (after a :meth:`launch_expand` without ``insert``)."""
        for _name, op in self.step_ops(t, fused=False)[1:]:
            op()

    def step_ops(self, t: int, fused: bool = True) -> list[tuple[str, Callable[[], None]]]:
        """The launches of horizon step t in order, named (``drive-irl bench`` times each): the expansion, then
        pruning. ``fused``: the expansion also fills the best-per-cell table (as in a cycle); otherwise a
        launch of its own does, after it."""
        dev, p, m_t, c, B = self.device, self.params, self.step_candidates(t), self.cand, self.B
        pool = min(m_t, self.pool)
        last = self.n_div - 1
        rank_bits = bit_length(pool)
        batch_bits = (B - 1).bit_length()  # the cycle's index above every sort key

        def launch(kernel, dim, inputs, outputs):
            return lambda: wp.launch(kernel, dim=dim, device=dev, inputs=inputs, outputs=outputs)

        # Best per cell through a hash table, then one stable sort by value: win_order = winners in value order.
        # Where a step has more candidates than the pool, only the winners are sorted (a few percent of the
        # candidates): their prefix sums place them in one compact list of B pool places, and only if they do not
        # fit (overflow, read on the device: a conditional node in a graph) are all candidates sorted instead.
        # Diversity over the best `pool` winners: round-robin over coarse cells, each in value order. Both later
        # sorts run over short keys (hash-table slots, then ranks), so CUB needs two radix passes instead of four.
        # Every sort orders all B cycles at once: the cycle's index sits above the key's bits.
        if fused:
            first = [("expand_and_insert", lambda: self.launch_expand(t, insert=True))]
        else:
            cells = [self.table_keys, self.table_best]
            first = [
                ("expand", lambda: self.launch_expand(t)),
                ("insert_cells", launch(pruning.insert_cells, B * m_t, [c, p, t], cells)),
            ]
        value_bits = 32 + batch_bits
        all_keys = launch(pruning.winner_keys, B * m_t, [c, self.table_best, t, p], [self.keys_u, self.win_order])

        def sort_all():
            all_keys()
            wp.utils.radix_sort_pairs(self.keys_u, self.win_order, B * m_t, 0, value_bits)

        compact = int(m_t > pool and self.compact_min is not None and B * m_t >= self.compact_min)
        if compact:
            room = B * pool
            counts = [self.win_start, self.win_count, self.n_valid, self.overflow]
            to_sort = [
                ("winner_flags", launch(pruning.winner_flags, B * m_t, [c, self.table_best, t, p], [self.flags])),
                ("winner_scan", lambda: wp.utils.array_scan(self.flags, self.prefix, False, **self.scan_storage)),
                (
                    "compact_winners",
                    launch(
                        pruning.compact_winners,
                        B * m_t,
                        [c, self.flags, self.prefix, t, p, room],
                        [self.keys_u, self.win_order, *counts],
                    ),
                ),
                (
                    "sort_by_value",
                    lambda: wp.capture_if(
                        self.overflow[t : t + 1],
                        on_true=sort_all,
                        on_false=lambda: wp.utils.radix_sort_pairs(self.keys_u, self.win_order, room, 0, value_bits),
                    ),
                ),
            ]
        else:
            to_sort = [("winner_keys", all_keys), ("sort_by_value", sort_all)]
        where = [compact, self.overflow, self.win_start]
        # The best-per-cell table is emptied again by diversity_slots (from the compact list of winners where it
        # was sorted, else by a strided pass over the candidates).
        return [
            *first,
            *to_sort,
            (
                "diversity_slots",
                launch(
                    pruning.diversity_slots,
                    B * pool,
                    [self.keys_u, self.win_order, c, p, t, pool, *where, self.win_count],
                    [self.div_table, self.keys_i, self.pos, self.table_keys, self.table_best, self.n_win, self.n_valid],
                ),
            ),
            (
                "sort_by_cell",
                lambda: wp.utils.radix_sort_pairs(self.keys_i, self.pos, B * pool, 0, bit_length(B * self.n_div - 1)),
            ),
            (
                "round_robin_ranks",
                launch(
                    pruning.round_robin_ranks,
                    B * pool,
                    [self.keys_i, self.pos, self.win_order, self.div_table, last, t, p, pool] + [rank_bits, *where],
                    [self.rr_keys, self.order2],
                ),
            ),
            (
                "sort_by_rank",
                lambda: wp.utils.radix_sort_pairs(self.rr_keys, self.order2, B * pool, 0, rank_bits + batch_bits),
            ),
            (
                "gather_survivors",
                launch(
                    pruning.gather_survivors,
                    B * self.N,
                    [self.order2, self.n_win, t, p, pool, c, self.inp],
                    [self.nodes],
                ),
            ),
        ]

    def launch_backtrack(self) -> None:
        wp.launch(
            pruning.backtrack,
            dim=self.B * self.N,
            device=self.device,
            inputs=[self.nodes, self.params],
            outputs=[self.paths],
        )

    def launch_cycle(self, mark: Callable[[str], None] | None = None) -> None:
        """Every launch of one cycle, in order; ``mark(name)`` (the graph profile of ``drive-irl bench``) is
        called after each, named as in :meth:`step_ops`."""
        per = max(K, self.n_odo * self.n_veh)
        wp.launch(
            upload.load_inputs,
            dim=self.B * per,
            device=self.device,
            inputs=[self.packed, self.n_odo, self.n_veh, per, self.params],
            outputs=[self.nodes, self.inp],
        )
        if self.n_veh > 0:
            wp.launch(reach.start_reach, dim=self.B, device=self.device, inputs=[self.nodes, self.inp, self.params])
        if mark:
            mark("load_inputs")
        for t in range(self.H):
            for name, op in self.step_ops(t):
                op()
                if mark:
                    mark(name)
        self.launch_backtrack()
        if mark:
            mark("backtrack")

    def grow_sort_storage(self) -> None:
        """The radix sort's temporary memory, grown to the largest sort before a capture: a conditional node's
        branch (sort_by_value) may not allocate."""
        wp.utils.radix_sort_pairs(self.keys_u, self.win_order, self.B * self.M)

    def run_cycle(self) -> None:
        """Launch (or replay) one cycle on the inputs already on the device; no host synchronization."""
        if self.use_graph:
            if self.graph is None:
                self.grow_sort_storage()
                with wp.ScopedCapture(device=self.device, force_module_load=True) as cap:
                    self.launch_cycle()
                self.graph = cap.graph
            wp.capture_launch(self.graph)
        else:
            self.launch_cycle()

    def set_inputs(
        self,
        start: dict,
        weights: np.ndarray,
        t0: float = 0.0,
        cycle: int = 0,
        odometry: Odometry | None = None,
        traffic: TrafficInputs | None = None,
        stops: np.ndarray | None = None,
    ) -> None:
        """Upload one cycle (slot 0; the batch's other slots inactive)."""
        self.set_batch([CycleRequest(start, weights, t0, cycle, odometry, traffic, 0, stops)])

    def set_batch(self, requests: list[CycleRequest]) -> None:
        """Upload up to B cycles, one per slot (the rest inactive), into at most W map windows
        (:meth:`windows_for`); the windows they need and the device does not hold yet are cut from the road."""
        if not 1 <= len(requests) <= self.B:
            raise ValueError(f"a batch holds 1 to {self.B} cycles, got {len(requests)}")
        for r in requests:
            self._check(r)
        self.drop_staged()  # launch sequences left unread are given up: results are read from here on
        slots, loads = self.windows_for(requests)
        if len(slots) < len(requests):
            raise ValueError(f"the cycles of a batch must lie in at most {self.W} map windows (windows_for)")
        self._upload(requests, slots, loads)

    def _upload(self, requests: list[CycleRequest], slots: list[int], loads: dict[int, tuple]) -> None:
        """The checked cycles of a batch into their windows (:meth:`windows_for`), the windows loaded first."""
        for w, at in loads.items():
            self._load_window(w, at)
        self._launches += 1
        for w in set(slots):
            self._window_used[w] = self._launches
        self.slot_window = slots + [0] * (self.B - len(slots))
        for b, r in enumerate(requests):
            self._fill(b, r, slots[b])
        for b in range(len(requests), self.B):  # unused slots: no start node (the rest of their block is unread)
            self.packed_host[b * self.upload + L.UP_DYN + L.DYN_ACTIVE] = 0.0
        self.packed.assign(self.packed_host)
        self.inp.stops.assign(self.stops_host)

    def _check(self, r: CycleRequest) -> None:
        w = np.asarray(r.weights, dtype=np.float32).reshape(-1)
        if w.shape != (K,) or not np.all(np.isfinite(w)) or np.any(np.abs(w) > WEIGHT_MAX):
            raise InputError(f"weights must be {K} finite numbers of magnitude <= {WEIGHT_MAX:g}")
        start = r.start
        for k in STATE_KEYS:
            val = float(start[k])
            if not math.isfinite(val):
                raise InputError(f"start state {k} is not finite")
        if not 0 <= r.site < len(self.sites):
            raise ValueError(f"site {r.site} of a planner of {len(self.sites)} map(s)")
        area = self.sites[r.site].area
        if not area.contains(float(start["x"]), float(start["y"])):
            x0, x1, y0, y1 = area.extent()
            raise InputError(
                f"start position ({start['x']:.1f}, {start['y']:.1f}) is off the map "
                f"[{x0:.1f}, {x1:.1f}] x [{y0:.1f}, {y1:.1f}]"
            )

    def _fill(self, b: int, r: CycleRequest, window: int) -> None:
        """Slot b's block of the packed upload, in the local frame of its map window (layer 0 holds the start
        state in slot 0; everything else is overwritten by the cycle)."""
        origin = self.window_origin[window]
        h = self.packed_host[b * self.upload : (b + 1) * self.upload]
        h[L.UP_START : L.UP_START + L.N_STATE] = to_local(r.start, origin)
        h[L.UP_WEIGHTS : L.UP_WEIGHTS + K] = np.asarray(r.weights, dtype=np.float32).reshape(-1)
        dyn = [0.0] * L.N_DYN
        dyn[L.DYN_T0], dyn[L.DYN_CYCLE] = r.t0, float(r.cycle)
        dyn[L.DYN_HAS_ODOMETRY] = float(r.odometry is not None)
        n_veh = 0 if r.traffic is None else min(r.traffic.n, self.cfg.traffic.max_vehicles)
        dyn[L.DYN_N_VEHICLES] = float(n_veh)
        dyn[L.DYN_ACTIVE] = 1.0
        dyn[L.DYN_MAP] = float(window)
        h[L.UP_DYN : L.UP_DYN + L.N_DYN] = dyn
        if r.odometry is not None:
            h[L.UP_ODOMETRY : L.UP_ODOMETRY + 3 * self.n_odo] = odometry_samples(
                r.odometry, r.t0, self.cfg, origin
            ).reshape(-1)
        table = self.stops_host[b]
        own = self.window_stops[window]
        table[:] = self._never_red  # rows beyond the cycle's own
        table[: len(own)] = own
        if r.stops is not None and len(r.stops):
            if len(r.stops) > self.extra_stops:
                raise ValueError(f"{len(r.stops)} stop lines of a cycle, room for {self.extra_stops}")
            table[len(own) : len(own) + len(r.stops)] = inferred_stop_table(r.stops, origin)
        if n_veh:
            sizes, poses, speeds = pack_traffic(r.traffic, self.n_veh, origin)
            o_size, o_pose, o_speed = L.up_vehicles(self.n_odo, self.n_veh)
            h[o_size:o_pose], h[o_pose:o_speed], h[o_speed:] = sizes, poses, speeds

    @property
    def origin(self) -> np.ndarray:
        """(2,) float64 [m] world position of the local frame slot 0 last planned in (its window's cell (0, 0))"""
        return self.window_origin[self.slot_window[0]]

    @property
    def fmap(self) -> FeatureMap:
        """The map slot 0 last planned on (with a road: its window)."""
        return self.window_maps[self.slot_window[0]]

    @property
    def road(self) -> RoadMap | None:
        """The road of site 0 when it is planned on windows (None: its whole map is on the device)."""
        return self.sites[0].road

    @property
    def window_at(self) -> tuple[int, int] | None:
        """First tile of the road window slot 0 last planned in (None: a whole map)."""
        key = self.window_key[self.slot_window[0]]
        return None if key is None else key[1]

    def window_of(self, x: float, y: float, site: int = 0) -> tuple[int, tuple[int, int] | None]:
        """The map a cycle from (x, y) on ``site`` plans on: (site, None) for a map that is on the device whole;
        on a road, (site, first tile of the window of the lattice cell (``window_step`` tiles a side) that holds
        the start less its reach), a window that holds everything the cycle can reach (:func:`reach_cells` each
        way)."""
        if not 0 <= site < len(self.sites):
            raise ValueError(f"site {site} of a planner of {len(self.sites)} map(s)")
        road = self.sites[site].road
        if road is None:
            return (site, None)
        step = self.window_step
        reach = reach_cells(self.cfg, road.resolution)
        ci = int(math.floor((x - road.origin[0]) / road.resolution))
        cj = int(math.floor((y - road.origin[1]) / road.resolution))
        return (site, ((ci - reach) // (step * TILE) * step, (cj - reach) // (step * TILE) * step))

    def windows_for(self, requests: list[CycleRequest]) -> tuple[list[int], dict[int, tuple]]:
        """The window (0 .. W - 1) of each of the longest run of ``requests`` from the first whose maps the
        device can hold at once, and the maps to load for them: {window: :meth:`window_of` key}, each taking
        the place of the one used least recently that this batch does not need."""
        held = list(self.window_key)
        pinned: dict[tuple, int] = {}
        loads: dict[int, tuple] = {}
        slots: list[int] = []
        for r in requests:
            key = self.window_of(float(r.start["x"]), float(r.start["y"]), r.site)
            if key not in pinned:
                if len(pinned) == self.W:
                    break
                if key in held:
                    w = held.index(key)
                else:
                    free = [w for w in range(self.W) if w not in pinned.values()]
                    w = min(free, key=lambda k: self._window_used[k])
                    held[w] = loads[w] = key
                pinned[key] = w
            slots.append(pinned[key])
        return slots, loads

    def _load_window(self, w: int, key: tuple) -> None:
        """Put the map of ``key`` (:meth:`window_of`) into window w on the device, with its size and the stop
        lines in its frame. A whole map that leaves the device is let go on the host too (rasterized again
        when it is needed again)."""
        old = self.window_key[w]
        if old is not None and old[1] is None and old != key and len(self.sites) > 1:
            gone = self.sites[old[0]]
            if isinstance(gone.area, RoadMap):  # (a FeatureMap site keeps its map: it is the map)
                gone.dense = None
                gone.area.forget_dense()
        site = self.sites[key[0]]
        if key[1] is None:
            if site.dense is None:
                site.dense = site.area.dense()
            m = site.dense
        else:
            n = self.window_n
            buf = self._road_buffers.get(w)
            if buf is None:
                buf = self._road_buffers[w] = np.empty((n * TILE, n * TILE, L.C), np.float16)
            m = site.road.window(key[1][0], key[1][1], n, buf)
        self.window_maps[w] = m
        self.window_key[w] = key
        self.window_origin[w] = local_origin(m)
        ny, nx = m.data.shape[:2]
        dev_map = self.inp.fmap[w]
        # a smaller map goes in the corner of a larger window: only its own cells are read
        dev_map.assign(device_texels(m.data, tuple(dev_map.shape)))
        self.window_stops[w] = stop_line_table(site.stop_lines, self.window_origin[w])
        self.inp.dims[w : w + 1].assign(np.array([[nx, ny]], dtype=np.int32))

    def plan(
        self,
        start: dict,
        weights: np.ndarray,
        t0: float = 0.0,
        cycle: int = 0,
        odometry: Odometry | None = None,
        trajectories: bool = True,
        traffic: TrafficInputs | None = None,
        stops: np.ndarray | None = None,
    ) -> PolicySet:
        """Plan from ``start`` (x, y, yaw, v, a, delta) at scenario time t0 with weights theta (K,), among the
        other vehicles ``traffic`` (world coordinates), with the inferred stop lines ``stops`` (CycleRequest).
        ``trajectories=False`` copies back only what learning needs (features, values, distances)."""
        self.set_inputs(start, weights, t0, cycle, odometry, traffic, stops)
        self.run_cycle()
        return self.read_policy_set(start, trajectories)

    def plan_many(
        self, requests: list[CycleRequest], trajectories: bool = True, selected: bool = False
    ) -> list[PolicySet]:
        """Plan independent cycles, up to B per launch sequence (:meth:`launch_many`); each policy set is the one
        :meth:`plan` gives for its cycle alone (``trajectories``, ``selected``: :meth:`read_policy_sets`)."""
        out: list[PolicySet] = []
        i = 0
        while i < len(requests):
            j = self.launch_many(requests[i:])
            out += self.read_policy_sets([r.start for r in requests[i : i + j]], trajectories, selected)
            i += j
        return out

    def launch_many(self, requests: list[CycleRequest]) -> int:
        """Upload and launch the first cycles of ``requests`` that one launch sequence plans: at most B, and with
        a road as many as lie in W map windows (:meth:`windows_for`). Returns how many; on CUDA the launch is
        asynchronous, so the host can prepare the next cycles before :meth:`read_policy_sets` waits for these."""
        if not requests:
            raise ValueError("nothing to launch")
        slots, loads = self.windows_for(requests[: self.B])
        for r in requests[: len(slots)]:
            self._check(r)
        self._upload(requests[: len(slots)], slots, loads)
        self.run_cycle()
        if self.device.is_cuda:
            self._stage(len(slots))
        return len(slots)

    def _stage(self, n: int) -> None:
        """Queue the copies of the launched sequence's leaf layers (n cycles) and layer counts into page-locked
        host memory behind it on the stream: the host does not wait, and the next sequence can be launched before
        these are read (at most STAGES sequences unread)."""
        if len(self._staged) == STAGES:
            raise RuntimeError(f"{STAGES} launch sequences unread: read_policy_sets before launching another")
        busy = {id(st) for st in self._staged}
        free = [st for st in self._stages if id(st) not in busy]
        if free:
            st = free[0]
        else:
            st = self._new_stage()
            self._stages.append(st)
        rows = n * self.N
        leaves = self._gather_leaves(rows)
        for dst, src in zip((st.feat, st.value, st.dist), leaves, strict=True):
            wp.copy(dst, src, count=rows)
        wp.copy(st.count, self.nodes.count, count=n * (self.H + 1))
        wp.copy(st.n_valid, self.n_valid, count=n * self.H)
        self.device.stream.record_event(st.event)
        st.n = n
        self._staged.append(st)

    def _gather_leaves(self, rows: int) -> tuple[wp.array, wp.array, wp.array]:
        """The first ``rows`` leaf-layer rows (n cycles' N policies each) side by side in the candidate buffers'
        features, values and distances (free until the next launch): three copies a batch, not three a cycle."""
        leaves = (self.cand.feat, self.cand.value, self.cand.dist)
        wp.launch(pruning.leaf_rows, dim=rows, device=self.device, inputs=[self.nodes, self.params], outputs=leaves)
        return leaves

    def _new_stage(self) -> _Stage:
        """Page-locked host memory for one launch sequence's policy sets; a clear error where the host cannot lock
        that much."""
        try:
            return _Stage(self.B, self.N, self.H, self.device)
        except RuntimeError:
            n_bytes = self.B * self.N * (K + 2) * 4
            raise ResourceError(
                f"cannot lock {n_bytes / 2**20:.0f} MiB of host memory for the policy sets of a batch of {self.B} "
                "cycles; lower --batch"
            ) from None

    def drop_staged(self) -> None:
        """Give up the launch sequences not read yet (a caller that stops early); waits for their copies."""
        if self._staged:
            wp.synchronize_device(self.device)
            self._staged.clear()

    def read_policy_set(self, start: dict, trajectories: bool = True) -> PolicySet:
        """The policy set of slot 0 after :meth:`run_cycle`."""
        return self.read_policy_sets([start], trajectories)[0]

    def read_policy_sets(
        self, starts: list[dict], trajectories: bool = True, selected: bool = False
    ) -> list[PolicySet]:
        """The policy sets of slots 0 .. len(starts) - 1 after :meth:`run_cycle` (before the next upload).
        ``trajectories=False`` copies back only what learning needs (features, values, distances); with
        ``selected`` also the selected policy's actions (PolicySet.selected_actions: what executing it needs),
        one copy a batch, read before the next launch."""
        # Copies, never views: on the CPU backend .numpy() aliases device memory, which the next cycle
        # overwrites, and policy sets outlive their cycle (replay buffers, figures).
        cpu = not self.device.is_cuda
        H, N = self.H, self.N

        def host(a):  # CUDA's .numpy() already copies to the host
            return a.numpy().copy() if cpu else a.numpy()

        rows = len(starts) * N
        st = self._staged.popleft() if self._staged else None
        if st is not None:  # copied behind the launch (launch_many): wait for those copies alone
            if st.n != len(starts):
                raise ValueError(f"the oldest unread launch sequence planned {st.n} cycles, {len(starts)} asked for")
            if (trajectories or selected) and self._staged:
                raise ValueError("trajectories are read before the next launch sequence (it overwrites them)")
            wp.synchronize_event(st.event)
            # copies out of the page-locked stage, which the launch after next overwrites
            counts_all = st.count.numpy().reshape(self.B, H + 1).copy()
            valid_all = st.n_valid.numpy().reshape(self.B, H).copy()
            feat_all, value_all, dist_all = (a.numpy()[:rows].copy() for a in (st.feat, st.value, st.dist))
        else:
            counts_all = host(self.nodes.count).reshape(self.B, H + 1)
            valid_all = host(self.n_valid).reshape(self.B, H)
            feat_all, value_all, dist_all = (host(a[:rows]) for a in self._gather_leaves(rows))
        out = []
        for b, start in enumerate(starts):
            counts = counts_all[b]
            n = int(counts[H])
            base = b * (H + 1) * N
            feats, value, dist = (a[b * N : b * N + n] for a in (feat_all, value_all, dist_all))
            if trajectories:
                hi = base + (H + 1) * N
                nodes = {k: host(getattr(self.nodes, k)[base:hi]).reshape(H + 1, N) for k in STATE_KEYS}
                act = host(self.nodes.action[base:hi]).reshape(H + 1, N, 2)
                nodes["a1"], nodes["d1"] = act[..., 0], act[..., 1]
                nodes_to_world(nodes, self.window_origin[self.slot_window[b]])
                for k in STATE_KEYS:
                    nodes[k][0, 0] = float(start[k])
                paths = host(self.paths[b * N : b * N + n]) if n else np.zeros((0, H + 1), dtype=np.int32)
            else:
                nodes, paths = {}, np.zeros((n, 0), dtype=np.int32)
            cand = np.array([self.A] + [self.A * int(c) for c in counts[1:H]])
            ps = PolicySet(feats, value, dist, -1, n == 0, paths, nodes, counts.copy(), valid_all[b].copy(), cand)
            if n == 0:
                ps.fallback_states = braking_fallback(start, self.cfg)
            else:
                # Ties by index (the value-sorted order is stable): the first best.
                ps.selected = int(np.argmax(value))
            out.append(ps)
        if selected and not trajectories:
            sel = np.array([ps.selected for ps in out] + [-1] * (self.B - len(out)), dtype=np.int32)
            self.sel.assign(sel)
            rows = len(out) * H
            wp.launch(
                pruning.selected_actions,
                dim=rows,
                device=self.device,
                inputs=[self.nodes, self.paths, self.sel, self.params],
                outputs=[self.sel_actions],
            )
            acts = self.sel_actions[:rows].numpy().reshape(len(out), H, 2)
            for b, ps in enumerate(out):
                ps.selected_actions = acts[b].copy()
        return out


STAGES = 2
"""launch sequences whose policy sets can be on their way to the host at once (CUDA)"""


class _Stage:
    """Page-locked host memory one launch sequence's leaf layers and layer counts are copied into."""

    def __init__(self, B: int, N: int, H: int, device):
        pin = lambda n, dt=float: wp.empty(n, dtype=dt, device="cpu", pinned=True)  # noqa: E731
        self.feat, self.value, self.dist = pin(B * N, vecK), pin(B * N), pin(B * N)
        self.count, self.n_valid = pin(B * (H + 1), int), pin(B * H, int)
        self.event = wp.Event(device)
        self.n = 0


def braking_fallback(start: dict, cfg: Config) -> np.ndarray:
    """(H+1, 6) node states of the fallback: brake as hard as the jerk limit allows, wheel angle to 0."""
    pc, vc = cfg.planner, cfg.vehicle
    dj = vc.jerk_max_mps3 * pc.transition_s / 1.5
    dd = vc.steering_rate_max_radps * pc.transition_s / 1.5
    s = {k: float(start[k]) for k in STATE_KEYS}
    out = [[s[k] for k in STATE_KEYS]]
    for _ in range(pc.horizon_steps):
        a1 = max(-vc.decel_max_mps2, s["a"] - dj)
        d1 = float(np.clip(0.0, s["delta"] - dd, s["delta"] + dd))
        tr = integrate_transition(s, a1, d1, pc.transition_s, pc.substeps, vc.wheelbase_m)
        s = {k: float(tr[k][-1]) for k in STATE_KEYS}
        out.append([s[k] for k in STATE_KEYS])
    return np.asarray(out)
