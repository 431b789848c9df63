"""Which of the first 32 vehicles a state's next transition can reach, whatever action it samples: one bound per
state (kept with the node, Nodes.reach), so that the expansion's threads of one state share it and each sub-step
of theirs looks at those vehicles only (expansion.traffic_terms). A bound, so nothing but the time depends on it:
the reference (planner_warp/reference/expansion.py) looks at every vehicle at every sub-step."""

import warp as wp

from .layout import DYN_N_VEHICLES, N_DYN, V_HALF_LENGTH, V_HALF_WIDTH, CycleInputs, Nodes, PlanParams
from .trig import sin_cos
from .vehicle import action_box


@wp.func
def reach_mask(
    x: float,
    y: float,
    yaw: float,
    s: float,
    dpsi: float,
    b: int,
    layer: int,
    n_veh: int,
    inp: CycleInputs,
    p: PlanParams,
) -> wp.uint32:
    """Bit i set for each vehicle i < 32 that may overlap the ego or enter its corridor in some sub-step of a
    transition of layer `layer` from (x, y, yaw) [m, m, rad] in which the ego drives at most s [m] and turns by
    at most dpsi [rad] (state_reach). In the ego's frame at the start: the vehicle stays within e of the segment
    of its step and its heading within hr of its first (CycleInputs.veh_seg, veh_seg_head). Its lateral offset is
    then at least the segment's distance from the ego's axis less s dpsi (the ego's own lateral motion) and
    dpsi (D + e + s) (the frame's rotation; D: the segment's farther end), and boxes_overlap's lateral axis
    separates the boxes beyond ehw + m + (hl + m) sin(rel) + hw + m, |sin(rel)| at most |sin| of the first
    headings' angle + dpsi + hr; beyond ehw + hw + corridor the vehicle is outside the corridor."""
    h = sin_cos(yaw)
    m = p.veh_margin
    ehw = p.ego_half_width
    mask = wp.uint32(0)
    row = (b * p.horizon + layer) * p.n_veh
    for i in range(wp.min(n_veh, 32)):
        g = inp.veh_seg_head[row + i]
        if g[0] >= 0.0:
            seg = inp.veh_seg[row + i]
            size = inp.veh_size[b * p.n_veh + i]
            hw = size[V_HALF_WIDTH]
            ax = seg[0] - x
            ay = seg[1] - y
            bx = seg[2] - x
            by = seg[3] - y
            la = -ax * h[0] + ay * h[1]
            lb = -bx * h[0] + by * h[1]
            lo = wp.min(la, lb) - g[0]
            hi = wp.max(la, lb) + g[0]
            dz = float(0.0)
            if lo > 0.0:
                dz = lo
            elif hi < 0.0:
                dz = -hi
            far = wp.max(wp.sqrt(ax * ax + ay * ay), wp.sqrt(bx * bx + by * by))
            sin_rel = wp.min(wp.abs(h[1] * g[3] - h[0] * g[2]) + dpsi + g[1], 1.0)
            sat = ehw + m + (size[V_HALF_LENGTH] + m) * sin_rel + hw + m
            cut = wp.max(sat, ehw + hw + p.corridor) * 1.00001 + 0.011  # 1 mm, 1 cm for this bound's rounding
            if dz - s * dpsi - dpsi * (far + g[0] + s) < cut:
                mask = mask | (wp.uint32(1) << wp.uint32(i))
    return mask


@wp.func
def state_reach(v0: float, a0: float, d0: float, p: PlanParams) -> wp.vec2:
    """(s, dpsi): how far [m] the ego drives at most in any transition of the state's feasible action box
    (vehicle.action_box) and by how much [rad] it turns at most. With end values a1 <= a_high and |tan delta1| <=
    t1 (the larger |tan| of the box's wheel-angle ends, |tan| being convex): s = (v0 + max(a0, a_high, 0) T) T
    and dpsi = s (|tan d0| + t1) / 2L (the smoothstep's mean 1/2), 1e-4 more for rounding."""
    box = action_box(v0, a0, d0, p)
    s = (v0 + wp.max(wp.max(a0, box[1]), 0.0) * p.big_t) * p.big_t
    t0 = sin_cos(d0)
    lo = sin_cos(box[2])
    hi = sin_cos(box[3])
    t1 = wp.max(wp.abs(lo[0] / lo[1]), wp.abs(hi[0] / hi[1]))
    return wp.vec2(s, s * (wp.abs(t0[0] / t0[1]) + t1) * 0.5 * p.inv_wheelbase * 1.0001)


@wp.func
def node_reach(
    x: float, y: float, yaw: float, v0: float, a0: float, d0: float, b: int, layer: int, inp: CycleInputs, p: PlanParams
) -> wp.uint32:
    """Nodes.reach of a state of layer `layer` of cycle b: reach_mask over its whole action box (0 without
    vehicles)."""
    n_veh = int(inp.dyn[b * N_DYN + DYN_N_VEHICLES])
    if n_veh == 0:
        return wp.uint32(0)
    r = state_reach(v0, a0, d0, p)
    return reach_mask(x, y, yaw, r[0], r[1], b, layer, n_veh, inp, p)


@wp.kernel(enable_backward=False)
def start_reach(nodes: Nodes, inp: CycleInputs, p: PlanParams):
    """Nodes.reach of every cycle's start state (launch dim B, after upload.load_inputs); pruning.gather_survivors
    writes those of the later layers."""
    b = wp.tid()
    s0 = b * (p.horizon + 1) * p.budget
    nodes.reach[s0] = node_reach(
        nodes.x[s0], nodes.y[s0], nodes.yaw[s0], nodes.v[s0], nodes.a[s0], nodes.delta[s0], b, 0, inp, p
    )
