"""The per-cycle input upload, unpacked on the device (part of the CUDA graph), and small utilities."""

import warp as wp

from .layout import N_DYN, UP_DYN, UP_ODOMETRY, UP_START, UP_WEIGHTS, CycleInputs, K, Nodes, vecK


@wp.kernel(enable_backward=False)
def load_inputs(packed: wp.array(dtype=float), n_odo: int, n_veh: int, nodes: Nodes, inp: CycleInputs):
    """Unpack one host upload (layout: drive_irl.layout, UP_* and up_vehicles) into the start node (layer 0,
    slot 0), the weights, the per-cycle scalars, the odometry and the vehicles. Launch dim: max(K, n_odo n_veh)."""
    i = wp.tid()
    if i == 0:
        nodes.x[0] = packed[UP_START + 0]
        nodes.y[0] = packed[UP_START + 1]
        nodes.yaw[0] = packed[UP_START + 2]
        nodes.v[0] = wp.max(packed[UP_START + 3], 0.0)
        nodes.a[0] = packed[UP_START + 4]
        nodes.delta[0] = packed[UP_START + 5]
        nodes.feat[0] = vecK()
        nodes.dist[0] = 0.0
        nodes.count[0] = 1
        for k in range(N_DYN):
            inp.dyn[k] = packed[UP_DYN + k]
    if i < K:
        inp.weights[i] = packed[UP_WEIGHTS + i]
    if i < n_odo:
        o = UP_ODOMETRY + 3 * i
        inp.odo[i] = wp.vec3(packed[o], packed[o + 1], packed[o + 2])
    sizes = UP_ODOMETRY + 3 * n_odo
    poses = sizes + 4 * n_veh
    speeds = poses + 4 * n_veh * n_odo
    if i < n_veh:
        o = sizes + 4 * i
        inp.veh_size[i] = wp.vec4(packed[o], packed[o + 1], packed[o + 2], packed[o + 3])
    if i < n_veh * n_odo:
        o = poses + 4 * i
        inp.veh_pose[i] = wp.vec4(packed[o], packed[o + 1], packed[o + 2], packed[o + 3])
        inp.veh_speed[i] = packed[speeds + i]


@wp.kernel(enable_backward=False)
def zero_int(a: wp.array(dtype=int)):
    a[wp.tid()] = 0
