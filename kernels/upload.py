"""The per-cycle input upload, unpacked on the device (part of the CUDA graph), and small utilities."""

import warp as wp

from .layout import (
    DYN_ACTIVE,
    N_DYN,
    UP_DYN,
    UP_ODOMETRY,
    UP_START,
    UP_WEIGHTS,
    CycleInputs,
    K,
    Nodes,
    PlanParams,
    vecK,
)


@wp.kernel(enable_backward=False)
def load_inputs(
    packed: wp.array(dtype=float), n_odo: int, n_veh: int, per: int, p: PlanParams, nodes: Nodes, inp: CycleInputs
):
    """Unpack the host upload of every cycle b of the batch (p.upload floats each, layout: drive_irl.layout, UP_*
    and up_vehicles) into the cycle's start node (layer 0, slot 0; none for an inactive slot), weights, per-cycle
    scalars, odometry and vehicles. Launch dim: B per, per = max(K, n_odo n_veh)."""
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
        inp.veh_speed[b * n_veh * n_odo + i] = packed[speeds + i]


@wp.kernel(enable_backward=False)
def zero_int(a: wp.array(dtype=int)):
    a[wp.tid()] = 0
