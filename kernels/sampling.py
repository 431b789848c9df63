"""Action sampling (method.md section 2): a stratified grid over the feasible (a1, delta1) box of each state with
counter-based jitter inside each stratum. Twin: planner_warp/reference/sampling.py."""

import warp as wp

from .layout import DYN_CYCLE, N_DYN, Candidates, CycleInputs, Nodes, PlanParams
from .pruning import step_size
from .rng import GOLDEN, pcg_hash, unit_float
from .vehicle import action_box

STEADY_TIE = wp.constant(1.0e-3)


@wp.func
def stratum_value(lo: float, hi: float, i: int, n: int, u: float) -> float:
    """Value of stratum i of n uniform strata over [lo, hi] with jitter u in [0, 1)."""
    return lo + (float(i) + u) / float(n) * (hi - lo)


@wp.func
def steady_stratum(lo: float, hi: float, s: float, n: int) -> int:
    """The stratum of n uniform strata over [lo, hi] that holds s (lo <= s <= hi; 0 for an empty range). A value
    on a border between strata (the usual case: a range centred on the held value, an even n) goes to the upper
    one, by a margin of STEADY_TIE strata, so that rounding differences between devices do not move it."""
    if hi <= lo:
        return 0
    return wp.clamp(int(wp.floor((s - lo) / (hi - lo) * float(n) + STEADY_TIE)), 0, n - 1)


@wp.func
def sample_action(
    v0: float, a0: float, d0: float, parent: int, action: int, layer: int, cycle: int, p: PlanParams
) -> wp.vec2:
    """End acceleration a1 [m/s^2] and wheel angle delta1 [rad] of action `action` of a state (v0, a0, d0):
    stratum (action / n_lat, action % n_lat) of the feasible box (vehicle.action_box), with counter-based jitter
    (seed, cycle, layer, parent, action) inside the stratum. The stratum that holds the steady action (the
    acceleration as close to 0 as the jerk reach allows, the wheel held) draws exactly that action, so every
    state can keep its course and speed."""
    h = pcg_hash(
        wp.uint32(p.seed)
        ^ pcg_hash(wp.uint32(cycle) ^ pcg_hash(wp.uint32(layer) ^ pcg_hash(wp.uint32(parent * p.n_actions + action))))
    )
    u_lon = unit_float(pcg_hash(h))
    u_lat = unit_float(pcg_hash(h ^ GOLDEN))
    i_lon = action / p.n_lat
    i_lat = action - i_lon * p.n_lat
    box = action_box(v0, a0, d0, p)  # (a1 low, a1 high, delta1 low, delta1 high)
    a1 = stratum_value(box[0], box[1], i_lon, p.n_lon, u_lon)
    d1 = stratum_value(box[2], box[3], i_lat, p.n_lat, u_lat)
    a_s = wp.clamp(0.0, box[0], box[1])
    d_s = wp.clamp(d0, box[2], box[3])
    if i_lon == steady_stratum(box[0], box[1], a_s, p.n_lon) and i_lat == steady_stratum(box[2], box[3], d_s, p.n_lat):
        a1 = a_s
        d1 = d_s
    return wp.vec2(a1, d1)


@wp.kernel(enable_backward=False)
def sample_actions(nodes: Nodes, layer: int, inp: CycleInputs, p: PlanParams, cand: Candidates):
    """cand.action of every (parent, action) of layer `layer` of every cycle of the batch on its own (the
    expansion kernel fuses the sampling; this one serves tests and benchmarks)."""
    tid = wp.tid()
    m_t = step_size(layer, p)
    b = tid / m_t
    loc = tid - b * m_t
    parent = loc / p.n_actions
    nb = b * (p.horizon + 1)
    if parent >= nodes.count[nb + layer]:
        return
    src = (nb + layer) * p.budget + parent
    cand.action[tid] = sample_action(
        nodes.v[src],
        nodes.a[src],
        nodes.delta[src],
        parent,
        loc - parent * p.n_actions,
        layer,
        int(inp.dyn[b * N_DYN + DYN_CYCLE]),
        p,
    )
