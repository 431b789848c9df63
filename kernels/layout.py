"""Warp views of drive_irl.layout: compile-time constants, the feature and map vector types, and the structs of
array sets the planner's kernels take (house style: a kernel signature reads like its docstring).

Every index here comes from drive_irl.layout; nothing is numbered twice."""

import warp as wp

from drive_irl import layout as L

K = wp.constant(L.K)
N_CHANNELS = wp.constant(L.C)
vecK = wp.types.vector(length=L.K, dtype=wp.float32)
"""the feature vector f (K float32)"""
vecC = wp.types.vector(length=L.C, dtype=wp.float32)
"""all channels of the feature map at one point (C float32)"""
vecCh = wp.types.vector(length=4 * L.TEXEL_WORDS, dtype=wp.float16)
"""one texel of the feature map: C float16 channels, then zeros (TEXEL_WORDS 8-byte words)"""
texel = wp.types.vector(length=L.TEXEL_WORDS, dtype=wp.uint64)
"""one texel as the device stores it: vecCh's bits in 8-byte words (read in TEXEL_WORDS wide loads; a vector of
float16 alone is read one 2-byte channel at a time)"""

F_VELOCITY_DEVIATION = wp.constant(L.F_VELOCITY_DEVIATION)
F_ACCELERATION_LON = wp.constant(L.F_ACCELERATION_LON)
F_JERK_LON = wp.constant(L.F_JERK_LON)
F_ACCELERATION_LAT = wp.constant(L.F_ACCELERATION_LAT)
F_JERK_LAT = wp.constant(L.F_JERK_LAT)
F_END_DIRECTION = wp.constant(L.F_END_DIRECTION)
F_CREEPING = wp.constant(L.F_CREEPING)
F_LANE_CENTER = wp.constant(L.F_LANE_CENTER)
F_CURB = wp.constant(L.F_CURB)
F_LANE_COST = wp.constant(L.F_LANE_COST)
F_DIRECTION = wp.constant(L.F_DIRECTION)
F_CONFLICT = wp.constant(L.F_CONFLICT)
F_SPEED_RATIO = wp.constant(L.F_SPEED_RATIO)
F_SPEED_SHORTFALL = wp.constant(L.F_SPEED_SHORTFALL)
F_OFFSET_SQ = wp.constant(L.F_OFFSET_SQ)
F_OFFSET_LEFT = wp.constant(L.F_OFFSET_LEFT)
F_OFFSET_RIGHT = wp.constant(L.F_OFFSET_RIGHT)
F_CURVE_INSIDE = wp.constant(L.F_CURVE_INSIDE)
F_CURVE_OUTSIDE = wp.constant(L.F_CURVE_OUTSIDE)
F_HEADWAY_AHEAD = wp.constant(L.F_HEADWAY_AHEAD)
F_CLOSING_AHEAD = wp.constant(L.F_CLOSING_AHEAD)
F_HEADWAY_BEHIND = wp.constant(L.F_HEADWAY_BEHIND)

CH_LANE_CENTER = wp.constant(L.CH_LANE_CENTER)
CH_CURB = wp.constant(L.CH_CURB)
CH_LANE_COST = wp.constant(L.CH_LANE_COST)
CH_COS = wp.constant(L.CH_COS)
CH_SIN = wp.constant(L.CH_SIN)
CH_CONFLICT = wp.constant(L.CH_CONFLICT)
CH_TARGET_SPEED = wp.constant(L.CH_TARGET_SPEED)
CH_DRIVABLE = wp.constant(L.CH_DRIVABLE)
CH_SPEED_LIMIT = wp.constant(L.CH_SPEED_LIMIT)
CH_LANE_OFFSET = wp.constant(L.CH_LANE_OFFSET)
CH_CURVE = wp.constant(L.CH_CURVE)

LABEL_OFF_ROAD = wp.constant(L.LABEL_OFF_ROAD)
LABEL_DYNAMICS = wp.constant(L.LABEL_DYNAMICS)
LABEL_COLLISION = wp.constant(L.LABEL_COLLISION)
LABEL_RED_LIGHT = wp.constant(L.LABEL_RED_LIGHT)
LABEL_EMPTY = wp.constant(L.LABEL_EMPTY)
LABEL_VEHICLE = wp.constant(L.LABEL_VEHICLE)

V_HALF_LENGTH = wp.constant(L.V_HALF_LENGTH)
V_HALF_WIDTH = wp.constant(L.V_HALF_WIDTH)
V_OTHER_LANE = wp.constant(L.V_OTHER_LANE)

S_X = wp.constant(L.S_X)
S_Y = wp.constant(L.S_Y)
S_COS = wp.constant(L.S_COS)
S_SIN = wp.constant(L.S_SIN)
S_HALF = wp.constant(L.S_HALF)
S_RED_START = wp.constant(L.S_RED_START)
S_RED_END = wp.constant(L.S_RED_END)

DYN_T0 = wp.constant(L.DYN_T0)
DYN_CYCLE = wp.constant(L.DYN_CYCLE)
DYN_HAS_ODOMETRY = wp.constant(L.DYN_HAS_ODOMETRY)
DYN_N_VEHICLES = wp.constant(L.DYN_N_VEHICLES)
DYN_ACTIVE = wp.constant(L.DYN_ACTIVE)
DYN_MAP = wp.constant(L.DYN_MAP)
N_DYN = wp.constant(L.N_DYN)
UP_START = wp.constant(L.UP_START)
UP_WEIGHTS = wp.constant(L.UP_WEIGHTS)
UP_DYN = wp.constant(L.UP_DYN)
UP_ODOMETRY = wp.constant(L.UP_ODOMETRY)

INVALID_KEY = wp.constant(2147483647)  # largest int32: "no cell"
EMPTY_CELL = wp.constant(-1)  # a free hash-table slot
BIG = wp.constant(3.0e38)  # larger than every |value|


@wp.struct
class PlanParams:
    """Scalars of one planner configuration (units as in drive_irl.config)."""

    big_t: float  # [s] transition length T
    inv_big_t: float  # 1 / T (the sub-step loop multiplies by reciprocals: IEEE division is slow on CUDA)
    n_sub: int  # sub-steps per transition
    dt: float  # [s] T / n_sub
    horizon: int  # H transitions per policy
    budget: int  # N states kept per layer
    n_lon: int  # longitudinal strata
    n_lat: int  # lateral strata
    n_actions: int  # n_lon * n_lat
    wheelbase: float  # [m]
    a_min: float  # [m/s^2] (negative)
    a_max: float  # [m/s^2]
    dj: float  # [m/s^2] largest |a1 - a0| per transition (jerk limit)
    dd: float  # [rad] largest |delta1 - delta0| per transition (steering-rate limit)
    delta_max: float  # [rad]
    a_lat_max: float  # [m/s^2]
    a_fric: float  # [m/s^2]
    v_max: float  # [m/s]
    v_creep: float  # [m/s]
    inv_v_scale: float  # [s/m]
    inv_a_scale: float  # [s^2/m]
    inv_j_scale: float  # [s^3/m]
    inv_alat_scale: float  # [s^2/m]
    inv_jlat_scale: float  # [s^3/m]
    inv_v_creep: float  # [s/m]
    r_max: float  # speed_shortfall: share of the speed limit below which it rises
    inv_r_max: float  # 1 / r_max
    inv_wheelbase: float  # [1/m]
    log_gamma: float  # ln(discount) per second
    log_alpha: float  # ln(projection discount) per second
    w_yaw: float  # [m / rad^2]
    stop_decel: float  # [m/s^2]
    stop_margin: float  # [m]
    j_max: float  # [m/s^3] largest longitudinal jerk (the sampler's S-curve peaks at it)
    map_ox: float  # [m] centre of map cell (0, 0)
    map_oy: float  # [m]
    map_inv_res: float  # [1/m] 1 / map resolution
    inv_cx: float  # [1/m] 1 / pruning cell sizes
    inv_cy: float  # [1/m]
    inv_cyaw: float  # [1/rad]
    inv_cv: float  # [s/m]
    inv_div_xy: float  # [1/m] 1 / diversity cell size (0: one group, plain N best by value)
    inv_div_v: float  # [s/m] 1 / diversity cell size in speed
    diversity_pool: int  # the round-robin picks from the best diversity_pool x budget distinct cells
    seed: int  # seed of the counter-based action jitter
    n_veh: int  # room for vehicles per sub-step in the vehicle arrays ([traffic] max_vehicles, at least 1)
    ego_half_length: float  # [m]
    ego_half_width: float  # [m]
    veh_margin: float  # [m] both boxes grow by this for the collision check
    corridor: float  # [m] lateral gap between the bodies below which a vehicle is in the ego's corridor
    inv_headway: float  # [1/s] 1 / headway_s
    ttc: float  # [s] ttc_s
    ignore_followers: int  # 1: a follower does not label a collision ([traffic] ignore_followers)
    batch: int  # B independent cycles planned by one launch sequence (every array below holds B blocks)
    upload: int  # floats of one cycle's packed upload (drive_irl.layout.upload_size)


@wp.struct
class Nodes:
    """The states kept by pruning: (H + 1) x N entries per cycle of the batch, cycle b's layer t in slots
    [(b (H + 1) + t) N, (b (H + 1) + t + 1) N); layer 0 holds the start state in slot 0. Leaves (layer H) are the
    policies; parents link each node to the slot of its predecessor in the layer before (within its cycle).
    Sizes below are for one cycle."""

    x: wp.array(dtype=float)  # ((H+1) N,) [m]
    y: wp.array(dtype=float)  # ((H+1) N,) [m]
    yaw: wp.array(dtype=float)  # ((H+1) N,) [rad]
    v: wp.array(dtype=float)  # ((H+1) N,) [m/s]
    a: wp.array(dtype=float)  # ((H+1) N,) [m/s^2] acceleration at the node
    delta: wp.array(dtype=float)  # ((H+1) N,) [rad] wheel angle at the node
    parent: wp.array(dtype=int)  # ((H+1) N,) slot of the parent in the previous layer
    action: wp.array(dtype=wp.vec2)  # ((H+1) N,) (a1 [m/s^2], delta1 [rad]) of the transition into the node
    feat: wp.array(dtype=vecK)  # ((H+1) N,) discounted feature integrals f
    dist: wp.array(dtype=float)  # ((H+1) N,) [m s] projection distance to the odometry
    value: wp.array(dtype=float)  # ((H+1) N,) V = -theta . f
    reach: wp.array(dtype=wp.uint32)  # ((H+1) N,) vehicles below 32 its next transition may reach (kernels/reach.py)
    count: wp.array(dtype=int)  # (H+1,) states kept per layer (cycle b: [b (H + 1), (b + 1) (H + 1)))


@wp.struct
class Candidates:
    """The successors of one expansion step, one per (parent, action): M = N x A entries per cycle (A in the
    first step), parent-major (the actions of one parent are neighbouring threads), cycle b's in
    [b M_t, (b + 1) M_t) for the step's M_t. Sizes below are for one cycle."""

    x: wp.array(dtype=float)  # (M,) [m]
    y: wp.array(dtype=float)  # (M,) [m]
    yaw: wp.array(dtype=float)  # (M,) [rad]
    v: wp.array(dtype=float)  # (M,) [m/s]
    a: wp.array(dtype=float)  # (M,) [m/s^2]
    delta: wp.array(dtype=float)  # (M,) [rad]
    parent: wp.array(dtype=int)  # (M,) slot of the parent in its layer
    action: wp.array(dtype=wp.vec2)  # (M,) (a1 [m/s^2], delta1 [rad])
    feat: wp.array(dtype=vecK)  # (M,) feature integrals up to this successor
    dist: wp.array(dtype=float)  # (M,) [m s] projection distance
    value: wp.array(dtype=float)  # (M,) V = -theta . f
    label: wp.array(dtype=int)  # (M,) label bits (0: valid)
    slot: wp.array(dtype=int)  # (M,) slot of the candidate's cell in the cell hash table


@wp.struct
class CycleInputs:
    """What a cycle reads besides the nodes: the map windows (a cycle plans in the one its DYN_MAP names, in that
    window's local frame) and the per-cycle upload (one block per cycle, sizes below for one)."""

    fmap: wp.array3d(dtype=texel)  # (W, ny, nx) interleaved feature maps (float16 channels), one per window
    stops: wp.array3d(dtype=float)  # (B, S, 8) each cycle's stop-line table, in its window's frame (STOP_COLUMNS)
    dims: wp.array(dtype=wp.vec2i)  # (W,) cells (nx, ny) of each window's map (from its corner; the rest unread)
    odo: wp.array(dtype=wp.vec3)  # (H n_sub,) odometry (x [m], y [m], yaw [rad]) at every sub-step time
    weights: wp.array(dtype=float)  # (K,) theta
    dyn: wp.array(dtype=float)  # (N_DYN,) t0 [s], cycle index, has odometry, vehicles, active, map window
    veh_size: wp.array(dtype=wp.vec4)  # (n_veh,) sizes (columns: drive_irl.layout.VEHICLE_COLUMNS)
    veh_pose: wp.array(dtype=wp.vec4)  # (H n_sub n_veh,) x [m], y [m], cos, sin at every sub-step, sub-step-major
    veh_speed: wp.array(dtype=float)  # (H n_sub n_veh,) [m/s], < 0: not in the scene
    # (H n_sub n_veh,) x [m], y [m] and the lateral reach [m] in the ego's frame beyond which a vehicle neither
    # overlaps the ego nor is in its corridor (-1: not in the scene): the first read of a vehicle a sub-step
    veh_near: wp.array(dtype=wp.vec4)
    # (H n_veh,) per horizon step and vehicle, over its sub-steps in the scene: the first and last position
    # (x, y, x, y [m]); and the largest distance [m] of a position from the segment between them (-1: not in the
    # scene in that step), the largest distance of its heading (a unit vector) from the first one, and that
    # first heading (cos, sin): to leave a vehicle out of a whole transition (kernels/reach.py)
    veh_seg: wp.array(dtype=wp.vec4)
    veh_seg_head: wp.array(dtype=wp.vec4)
