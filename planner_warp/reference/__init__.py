"""A readable NumPy reference of one planning cycle (house style, practice 6), one module per kernel stage:
sampling, expansion (integration, features, labels, projection distance), pruning (labels, best per cell, N best
with diversity); the cycle and backtracking here. The same algorithm as drive_irl.kernels in float32; tests check
the Warp planner against it on small configurations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from drive_irl.config import Config
from drive_irl.layout import STATE_KEYS, K
from drive_irl.world.maps import FeatureMap
from drive_irl.world.odometry import Odometry
from drive_irl.world.traffic import TrafficInputs

from ..planner import (
    PolicySet,
    braking_fallback,
    inferred_stop_table,
    local_origin,
    nodes_to_world,
    odometry_samples,
    pack_traffic,
    plan_params,
    stop_line_table,
    to_local,
)
from .expansion import expand_reference, stop_bound
from .pruning import prune_reference
from .sampling import sample_actions, stratum_value

__all__ = ["expand_reference", "plan_reference", "prune_reference", "sample_actions", "stop_bound", "stratum_value"]

f32 = np.float32


def plan_reference(
    cfg: Config,
    fmap: FeatureMap,
    stop_lines,
    start: dict,
    weights: np.ndarray,
    t0: float = 0.0,
    cycle: int = 0,
    odometry: Odometry | None = None,
    traffic: TrafficInputs | None = None,
    stops: np.ndarray | None = None,
) -> PolicySet:
    """One cycle of the planner in NumPy; returns the same PolicySet layout as Planner.plan (``stops``: the
    cycle's own stop lines, CycleRequest.stops)."""
    p = plan_params(cfg, fmap)
    H, N = cfg.planner.horizon_steps, cfg.planner.budget
    origin = local_origin(fmap)  # the same local frame as the Warp planner
    local_map = replace(fmap, origin=(0.0, 0.0))
    table = stop_line_table(stop_lines, origin)
    if stops is not None and len(stops):
        table = np.concatenate([table, inferred_stop_table(stops, origin)])
    odo = None if odometry is None else odometry_samples(odometry, t0, cfg, origin)
    veh = None
    if traffic is not None and traffic.n:
        n = min(traffic.n, cfg.traffic.max_vehicles)
        sizes, poses, speeds = pack_traffic(traffic, n, origin)
        veh = (sizes.reshape(n, 4), poses.reshape(-1, n, 4), speeds.reshape(-1, n))
    w = np.asarray(weights, dtype=f32)
    nodes = {k: np.zeros((H + 1, N), dtype=f32) for k in (*STATE_KEYS, "a1", "d1")}
    parent_slots = np.zeros((H + 1, N), dtype=np.int64)
    counts = np.zeros(H + 1, dtype=np.int64)
    for k, val in zip(STATE_KEYS, to_local(start, origin), strict=True):
        nodes[k][0, 0] = max(val, 0.0) if k == "v" else val
    counts[0] = 1
    layer = {k: nodes[k][0, :1].copy() for k in STATE_KEYS}
    layer["feat"] = np.zeros((1, K), dtype=f32)
    layer["dist"] = np.zeros(1, dtype=f32)
    n_valid, n_cand = [], []
    feats = value = dist = None
    for t in range(H):
        c = expand_reference(layer, t, t == H - 1, local_map, table, odo, w, t0, cycle, p, veh)
        n_cand.append(len(c["value"]))
        n_valid.append(int((c["label"] == 0).sum()))
        keep = prune_reference(c, N, p)
        n = len(keep)
        counts[t + 1] = n
        for k in (*STATE_KEYS, "a1", "d1"):
            nodes[k][t + 1, :n] = c[k][keep]
        parent_slots[t + 1, :n] = c["parent"][keep]
        layer = {k: c[k][keep] for k in (*STATE_KEYS, "feat", "dist")}
        feats, value, dist = c["feat"][keep], c["value"][keep], c["dist"][keep]
    n = int(counts[H])
    paths = np.zeros((n, H + 1), dtype=np.int32)
    for r in range(n):
        s = r
        for t in range(H, 0, -1):
            paths[r, t] = s
            s = parent_slots[t, s]
        paths[r, 0] = s
    nodes_to_world(nodes, origin)
    nodes["x"][0, 0], nodes["y"][0, 0] = float(start["x"]), float(start["y"])
    ps = PolicySet(
        feats if n else np.zeros((0, K), f32),
        value if n else np.zeros(0, f32),
        dist if n else np.zeros(0, f32),
        -1,
        n == 0,
        paths,
        nodes,
        counts,
        np.array(n_valid),
        np.array(n_cand),
    )
    if n == 0:
        ps.fallback_states = braking_fallback(start, cfg)
    else:
        ps.selected = int(np.argmax(value))
    return ps
