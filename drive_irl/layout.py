"""Every array layout of drive-irl, named once (house style, practice 2).

The feature vector (method.md section 3), the channels of the interleaved feature map, the label bits of a
transition, the columns of the stop-line table, the state keys of a node and the packed per-cycle upload are
defined here and nowhere else. The kernels (``drive_irl.kernels.layout`` turns these into ``wp.constant``s and
vector types), the NumPy reference, the HDF5 buffers, the TOML weights and the plots all import them.

Adding a feature is one line in ``FEATURES`` plus its integrand in ``kernels/expansion.py`` and its NumPy twin in
``planner_warp/reference/expansion.py``; a test builds the planner with one more feature to prove it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Feature:
    """One reward feature: its name (part of the file formats), where it is integrated and what it measures."""

    name: str
    once: bool
    """True: counted once, at the end of the policy; False: integrated over every sub-step (discounted)."""
    scale: str
    """the ``[features]`` config key its integrand is normalized by ('' for a map value in [0, 1])"""
    doc: str


FEATURES: tuple[Feature, ...] = (
    Feature("velocity_deviation", False, "v_scale_mps", "((v - v_target) / v_scale)^2"),
    Feature("acceleration_lon", False, "a_scale_mps2", "(a / a_scale)^2"),
    Feature("jerk_lon", False, "j_scale_mps3", "(j / j_scale)^2"),
    Feature("acceleration_lat", False, "a_lat_scale_mps2", "(v^2 kappa / a_lat_scale)^2"),
    Feature("jerk_lat", False, "j_lat_scale_mps3", "(d/dt(v^2 kappa) / j_lat_scale)^2"),
    Feature("end_direction", True, "", "1 - cos(yaw - lane_yaw), once, at the end of the policy"),
    Feature("creeping", False, "creep_mps", "1 - v / v_creep for 0 < v < v_creep, 0 at standstill"),
    Feature("lane_center", False, "", "lane-center distance map"),
    Feature("curb", False, "", "curb proximity map"),
    Feature("lane_cost", False, "", "lane cost potential map"),
    Feature("direction", False, "", "1 - cos(yaw - lane_yaw) at every sub-step"),
    Feature("conflict", False, "v_scale_mps", "conflict-area map times v / v_scale"),
    # the style set: a preferred speed and a preferred line (docs/features.md)
    Feature(
        "speed_ratio",
        False,
        "",
        "(v / v_limit)^2, v_limit: the speed-limit map, lowered before a red line, at least creep_mps",
    ),
    Feature(
        "speed_shortfall",
        False,
        "speed_ratio_max",
        "max(r_max - v / v_limit, 0) / r_max: with speed_ratio, prefers v = w / (2 r_max w_ratio) x v_limit",
    ),
    Feature("offset_sq", False, "", "lane_center^2: the quadratic part of a preferred line"),
    Feature("offset_left", False, "", "(1 + s) / 2, s: the lane-offset map (left +): weighed, moves the line right"),
    Feature("offset_right", False, "", "(1 - s) / 2: weighed, moves the line left"),
    Feature(
        "curve_inside",
        False,
        "curve_radius_m",
        "(abs(c) + s c) / 2, c: the curve map: weighed, keeps wide of the inside",
    ),
    Feature(
        "curve_outside", False, "curve_radius_m", "(abs(c) - s c) / 2: weighed, cuts the curve (both 0 on a straight)"
    ),
    # the traffic set: the vehicles around the ego (docs/features.md)
    Feature(
        "headway_ahead",
        False,
        "headway_s",
        "exp(-THW / headway_s), THW = gap / v to the nearest vehicle ahead in the ego's corridor (0: none)",
    ),
    Feature(
        "closing_ahead",
        False,
        "ttc_s",
        "min(ttc_s (v - v_ahead) / gap, 1) while closing in on it: ttc_s over the time to collision",
    ),
    Feature(
        "headway_behind",
        False,
        "headway_s",
        "exp(-THW / headway_s) of the nearest vehicle behind in the corridor that was in another lane at the "
        "cycle start (a cut-in), THW = gap / its speed",
    ),
)  # end of FEATURES

FEATURE_NAMES: tuple[str, ...] = tuple(f.name for f in FEATURES)
K: int = len(FEATURES)
"""number of features (the paper's base set: 12)"""
FEATURE_INDEX: dict[str, int] = {name: i for i, name in enumerate(FEATURE_NAMES)}
FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "base": FEATURE_NAMES[:12],
    "style": FEATURE_NAMES[:19],
    "traffic": FEATURE_NAMES[:22],
}
"""Named feature sets a reward may use: the paper's 12; the 12 plus a preferred speed and line; those plus the
gaps to other vehicles. The planner integrates every feature; a reward's weights are zero outside its set, and
learning moves only its set."""

F_VELOCITY_DEVIATION = FEATURE_INDEX["velocity_deviation"]
F_ACCELERATION_LON = FEATURE_INDEX["acceleration_lon"]
F_JERK_LON = FEATURE_INDEX["jerk_lon"]
F_ACCELERATION_LAT = FEATURE_INDEX["acceleration_lat"]
F_JERK_LAT = FEATURE_INDEX["jerk_lat"]
F_END_DIRECTION = FEATURE_INDEX["end_direction"]
F_CREEPING = FEATURE_INDEX["creeping"]
F_LANE_CENTER = FEATURE_INDEX["lane_center"]
F_CURB = FEATURE_INDEX["curb"]
F_LANE_COST = FEATURE_INDEX["lane_cost"]
F_DIRECTION = FEATURE_INDEX["direction"]
F_CONFLICT = FEATURE_INDEX["conflict"]
F_SPEED_RATIO = FEATURE_INDEX["speed_ratio"]
F_SPEED_SHORTFALL = FEATURE_INDEX["speed_shortfall"]
F_OFFSET_SQ = FEATURE_INDEX["offset_sq"]
F_OFFSET_LEFT = FEATURE_INDEX["offset_left"]
F_OFFSET_RIGHT = FEATURE_INDEX["offset_right"]
F_CURVE_INSIDE = FEATURE_INDEX["curve_inside"]
F_CURVE_OUTSIDE = FEATURE_INDEX["curve_outside"]
F_HEADWAY_AHEAD = FEATURE_INDEX["headway_ahead"]
F_CLOSING_AHEAD = FEATURE_INDEX["closing_ahead"]
F_HEADWAY_BEHIND = FEATURE_INDEX["headway_behind"]


def feature_table() -> str:
    """The Markdown table of every feature (docs/features.md holds it; a test checks that it is current)."""
    rows = ["| # | name | sets | integrated | scale key | integrand |", "|---|---|---|---|---|---|"]
    for i, f in enumerate(FEATURES):
        sets = ", ".join(n for n, names in FEATURE_SETS.items() if f.name in names)
        where = "once, at the end" if f.once else "every sub-step"
        rows.append(f"| {i} | `{f.name}` | {sets} | {where} | {f.scale or '-'} | {f.doc} |")
    return "\n".join(rows) + "\n"


@dataclass(frozen=True)
class Context:
    """One entry of a cycle's context: what the car knows at the cycle's start (its own state and past, the road
    ahead, the signals and the cars around it; nothing of the human's future), the input of a situational reward
    model (rewards/situational.py). Stored raw, in ``unit``, in replay buffers (``cycles/context``); ``scale`` is its
    typical magnitude (the plots' unit; the models standardise by statistics of their training cars)."""

    name: str
    unit: str
    scale: float
    doc: str


CONTEXT_REACH_M = 100.0
"""[m] how far ahead a stop line or a car ahead counts; beyond it (or where there is none) the entry reads this"""
CONTEXT_BESIDE_M = 30.0
"""[m] how far along a car beside counts; beyond it (or where there is none) ``beside_gap`` reads this"""
CONTEXT_AHEAD_M = 50.0
"""[m] the stretch of road ahead ``target_ahead`` and ``curve_ahead`` look at, along the lanes' direction"""

CONTEXTS: tuple[Context, ...] = (
    Context("speed", "m/s", 10.0, "own speed v at the cycle's start"),
    Context("acceleration", "m/s^2", 2.0, "own longitudinal acceleration at the cycle's start"),
    Context("speed_trend", "m/s", 3.0, "v now minus v 2 s before (since the drive began, where shorter)"),
    Context("acceleration_trend", "m/s^2", 1.0, "a now minus a 1 s before: easing off - or pressing on +"),
    Context("lateral_speed", "m/s", 0.5, "v sin(yaw - lane direction): drifting or changing lanes, left +"),
    Context("speed_limit", "m/s", 10.0, "the speed-limit map at the car's position"),
    Context("target_ahead", "m/s", 10.0, "the lowest target speed (limit lowered in curves) over 50 m of road ahead"),
    Context("curve_ahead", "1", 1.0, "the largest |curve map| (curvature x curve_radius_m) over 50 m of road ahead"),
    Context("lane_offset", "1", 1.0, "the lane-offset map at the car (half lane widths from the centreline, left +)"),
    Context("stop_distance", "m", 50.0, "distance ahead to the nearest stop line red now (recorded or inferred)"),
    Context("lead_gap", "m", 50.0, "bumper gap to the nearest car ahead in the car's corridor"),
    Context("lead_closing", "m/s", 5.0, "own speed minus the car ahead's (0 where there is none)"),
    Context("lead_trend", "m/s", 3.0, "the car ahead's speed now minus 1 s before: pulling away + or braking -"),
    Context("beside_gap", "m", 30.0, "smallest bumper gap along to a car in a lane beside (2 to 6 m across)"),
)  # end of CONTEXTS

CONTEXT_NAMES: tuple[str, ...] = tuple(c.name for c in CONTEXTS)
X: int = len(CONTEXTS)
"""number of context entries"""
CONTEXT_INDEX: dict[str, int] = {name: i for i, name in enumerate(CONTEXT_NAMES)}


def context_table() -> str:
    """The Markdown table of every context entry (docs/features.md holds it; a test checks that it is current)."""
    rows = ["| # | name | unit | scale | what the car knows at the cycle's start |", "|---|---|---|---|---|"]
    for i, c in enumerate(CONTEXTS):
        rows.append(f"| {i} | `{c.name}` | {c.unit} | {c.scale:g} | {c.doc} |")
    return "\n".join(rows) + "\n"


# Channels of the interleaved feature map: one bilinear lookup reads all of them (float16 texels; on the device
# padded to TEXEL_WORDS 8-byte words, so that a texel is read in a few wide loads).
MAP_CHANNELS: tuple[str, ...] = (
    "lane_center",  # 0 on a centerline, 1 at half a lane width and beyond
    "curb",  # 1 at a road edge, falling to 0 at curb_range_m
    "lane_cost",  # 0 in the preferred lane, higher in others, 1 against traffic
    "direction_cos",  # cos(lane_yaw)
    "direction_sin",  # sin(lane_yaw)
    "conflict",  # 1 inside a conflict area (crosswalk), else 0
    "target_speed",  # [m/s] speed limit lowered by curvature
    "drivable",  # 1 drivable, 0 off road, -1 static obstacle
    "speed_limit",  # [m/s] the nearest lane's speed limit (not lowered in curves)
    "lane_offset",  # signed offset from the nearest lane's centreline in half lane widths, left +, in [-1, 1]
    "curve",  # the nearest lane's signed curvature (left +) times curve_radius_m, in [-1, 1]
)
C: int = len(MAP_CHANNELS)
TEXEL_WORDS: int = -(-C // 4)
"""8-byte words of one device texel: C float16 channels, padded with zeros to 4 TEXEL_WORDS"""
(
    CH_LANE_CENTER,
    CH_CURB,
    CH_LANE_COST,
    CH_COS,
    CH_SIN,
    CH_CONFLICT,
    CH_TARGET_SPEED,
    CH_DRIVABLE,
    CH_SPEED_LIMIT,
    CH_LANE_OFFSET,
    CH_CURVE,
) = range(C)

# Label bits of a transition; a labelled transition is pruned and never selected.
LABEL_OFF_ROAD = 1  # outside the drivable area or across a curb
LABEL_DYNAMICS = 2  # a vehicle limit broken
LABEL_COLLISION = 4  # a static obstacle
LABEL_RED_LIGHT = 8  # crosses a red stop line, or can no longer stop before one
LABEL_EMPTY = 16  # no parent behind this thread (fewer states than the budget); never a real transition
LABEL_VEHICLE = 32  # overlaps another vehicle (boxes grown by the traffic margin)
LABEL_NAMES: dict[int, str] = {
    LABEL_OFF_ROAD: "off_road",
    LABEL_DYNAMICS: "dynamics",
    LABEL_COLLISION: "collision",
    LABEL_RED_LIGHT: "red_light",
    LABEL_VEHICLE: "vehicle",
}

# The stop-line table: one float32 row per red window of a stop line.
STOP_COLUMNS: tuple[str, ...] = (
    "x",  # [m] middle of the line
    "y",  # [m]
    "cos",  # cos(approach yaw): unit vector of the direction of travel towards the line
    "sin",  # sin(approach yaw)
    "half_length",  # [m] half the line's length
    "red_start",  # [s] scenario time the window starts
    "red_end",  # [s] scenario time the window ends
    "pad",  # 0 (rows of 8 floats)
)
S_X, S_Y, S_COS, S_SIN, S_HALF, S_RED_START, S_RED_END, S_PAD = range(len(STOP_COLUMNS))

# A node's state; also the start state of a cycle, in this order.
STATE_KEYS: tuple[str, ...] = ("x", "y", "yaw", "v", "a", "delta")
"""[m], [m], [rad], [m/s], [m/s^2], [rad]"""
N_STATE: int = len(STATE_KEYS)

# The predicted other vehicles of a cycle: per vehicle its size, per (sub-step time, vehicle) its pose.
VEHICLE_COLUMNS: tuple[str, ...] = (
    "half_length",  # [m]
    "half_width",  # [m]
    "other_lane",  # 1: outside the ego's corridor at the cycle start (a vehicle behind counts as a cut-in)
    "pad",  # 0
)
V_HALF_LENGTH, V_HALF_WIDTH, V_OTHER_LANE, V_PAD = range(len(VEHICLE_COLUMNS))
POSE_COLUMNS: tuple[str, ...] = ("x", "y", "cos", "sin")
"""[m], [m] (local frame), cos and sin of the heading; beside them the speed [m/s], < 0 where the vehicle is not
in the scene at that time"""

# Per-cycle scalars (the `dyn` array, one row per cycle of a batch): scenario time of the cycle start [s], cycle
# index, has odometry (0 / 1), number of other vehicles uploaded, active (0: an unused slot of the batch), the map
# window the cycle plans in (its index among the planner's windows; its local frame is that window's).
DYN_T0, DYN_CYCLE, DYN_HAS_ODOMETRY, DYN_N_VEHICLES, DYN_ACTIVE, DYN_MAP = range(6)
N_DYN = 6

# The packed host upload of one cycle (one copy per batch, the cycles one after the other, unpacked on the device
# inside the CUDA graph):
# [start state (N_STATE), weights (K), dyn (N_DYN), odometry (n_odo x 3: x, y, yaw at every sub-step time),
#  vehicle sizes (n_veh x 4), vehicle poses (n_odo x n_veh x 4, sub-step-major), speeds (n_odo x n_veh)].
UP_START = 0
UP_WEIGHTS = UP_START + N_STATE
UP_DYN = UP_WEIGHTS + K
UP_ODOMETRY = UP_DYN + N_DYN


def upload_size(n_odometry: int, n_vehicles: int = 0) -> int:
    """Floats in the packed upload of a cycle with ``n_odometry`` odometry samples and room for ``n_vehicles``."""
    return UP_ODOMETRY + 3 * n_odometry + 4 * n_vehicles + 5 * n_vehicles * n_odometry


def up_vehicles(n_odometry: int, n_vehicles: int) -> tuple[int, int, int]:
    """Offsets of the vehicle sizes, poses and speeds in the packed upload."""
    sizes = UP_ODOMETRY + 3 * n_odometry
    poses = sizes + 4 * n_vehicles
    return sizes, poses, poses + 4 * n_vehicles * n_odometry
