"""The per-cycle input upload, unpacked on the device (part of the CUDA graph), and small utilities."""

import warp as wp

from .layout import (
    DYN_ACTIVE,
    N_DYN,
    UP_DYN,
    UP_ODOMETRY,
    UP_START,
    UP_WEIGHTS,
    V_HALF_LENGTH,
    V_HALF_WIDTH,
    CycleInputs,
    K,
    Nodes,
    PlanParams,
    vecK,
)


@wp.func
def lateral_reach(half_length: float, half_width: float, p: PlanParams) -> float:
    """The lateral offset [m] in the ego's frame beyond which a vehicle of this size neither overlaps the ego
    (expansion.boxes_overlap, both boxes grown by the margin m: beyond ehw + m + the vehicle's half diagonal the
    ego's lateral axis separates them at any relative heading) nor is in its corridor (ehw + hw + corridor);
    rounding: a relative 1e-5 and 1 mm more."""
    m = p.veh_margin
    hl = half_length + m
    hw = half_width + m
    sat = (p.ego_half_width + m + wp.sqrt(hl * hl + hw * hw)) * 1.00001 + 0.001
    return wp.max(sat, p.ego_half_width + half_width + p.corridor)


@wp.kernel(enable_backward=False)
def load_inputs(
    packed: wp.array(dtype=float), n_odo: int, n_veh: int, per: int, p: PlanParams, nodes: Nodes, inp: CycleInputs
):
    """Unpack the host upload of every cycle b of the batch (p.upload floats each, layout: drive_irl.layout, UP_*
    and up_vehicles) into the cycle's start node (layer 0, slot 0; none for an inactive slot), weights, per-cycle
    scalars, odometry and vehicles (with the records of veh_near and veh_seg). Launch dim: B per,
    per = max(K, n_odo n_veh)."""
    tid = wp.tid()
    b = tid / per
    i = tid - b * per
    u = b * p.upload
    if i == 0:
        nb = b * (p.horizon + 1)
        s0 = nb * p.budget
        nodes.x[s0] = packed[u + UP_START + 0]
        nodes.y[s0] = packed[u + UP_START + 1]
        nodes.yaw[s0] = packed[u + UP_START + 2]
        nodes.v[s0] = wp.max(packed[u + UP_START + 3], 0.0)
        nodes.a[s0] = packed[u + UP_START + 4]
        nodes.delta[s0] = packed[u + UP_START + 5]
        nodes.feat[s0] = vecK()
        nodes.dist[s0] = 0.0
        nodes.count[nb] = 0
        if packed[u + UP_DYN + DYN_ACTIVE] > 0.5:
            nodes.count[nb] = 1
        for k in range(N_DYN):
            inp.dyn[b * N_DYN + k] = packed[u + UP_DYN + k]
    if i < K:
        inp.weights[b * K + i] = packed[u + UP_WEIGHTS + i]
    if i < n_odo:
        o = u + UP_ODOMETRY + 3 * i
        inp.odo[b * n_odo + i] = wp.vec3(packed[o], packed[o + 1], packed[o + 2])
    sizes = u + UP_ODOMETRY + 3 * n_odo
    poses = sizes + 4 * n_veh
    speeds = poses + 4 * n_veh * n_odo
    if i < n_veh:
        o = sizes + 4 * i
        inp.veh_size[b * n_veh + i] = wp.vec4(packed[o], packed[o + 1], packed[o + 2], packed[o + 3])
    if i < n_veh * n_odo:
        o = poses + 4 * i
        inp.veh_pose[b * n_veh * n_odo + i] = wp.vec4(packed[o], packed[o + 1], packed[o + 2], packed[o + 3])
        vi = packed[speeds + i]
        inp.veh_speed[b * n_veh * n_odo + i] = vi
        cut = float(-1.0)
        if vi >= 0.0:
            sv = sizes + 4 * (i - (i / n_veh) * n_veh)  # vehicle i % n_veh
            cut = lateral_reach(packed[sv + V_HALF_LENGTH], packed[sv + V_HALF_WIDTH], p)
        inp.veh_near[b * n_veh * n_odo + i] = wp.vec4(packed[o], packed[o + 1], cut, 0.0)
    if i < n_veh * p.horizon:  # step i / n_veh of vehicle i % n_veh: its segment
        layer = i / n_veh
        j = i - layer * n_veh
        first = int(-1)
        last = int(-1)
        for k in range(p.n_sub):
            r = (layer * p.n_sub + k) * n_veh + j
            if packed[speeds + r] >= 0.0:
                if first < 0:
                    first = r
                last = r
        seg = wp.vec4(0.0, 0.0, 0.0, 0.0)
        head = wp.vec4(-1.0, 0.0, 1.0, 0.0)
        if first >= 0:
            ax = packed[poses + 4 * first]
            ay = packed[poses + 4 * first + 1]
            gx = packed[poses + 4 * first + 2]
            gy = packed[poses + 4 * first + 3]
            bx = packed[poses + 4 * last]
            by = packed[poses + 4 * last + 1]
            seg = wp.vec4(ax, ay, bx, by)
            ux = bx - ax
            uy = by - ay
            uu = ux * ux + uy * uy
            e = float(0.0)
            hr = float(0.0)
            for k in range(p.n_sub):
                r = (layer * p.n_sub + k) * n_veh + j
                if packed[speeds + r] >= 0.0:
                    qx = packed[poses + 4 * r] - ax
                    qy = packed[poses + 4 * r + 1] - ay
                    t = float(0.0)
                    if uu > 1.0e-12:
                        t = wp.clamp((qx * ux + qy * uy) / uu, 0.0, 1.0)
                    dx = qx - t * ux
                    dy = qy - t * uy
                    e = wp.max(e, wp.sqrt(dx * dx + dy * dy))
                    hx = packed[poses + 4 * r + 2] - gx
                    hy = packed[poses + 4 * r + 3] - gy
                    hr = wp.max(hr, wp.sqrt(hx * hx + hy * hy))
            head = wp.vec4(e, hr, gx, gy)
        inp.veh_seg[b * n_veh * p.horizon + i] = seg
        inp.veh_seg_head[b * n_veh * p.horizon + i] = head
