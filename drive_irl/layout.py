"""The one source of truth for the feature vector (method.md section 3) and the label bits.

Kernels, the HDF5 schema, the TOML weights and the plots all use these names and indices.
"""

from __future__ import annotations

FEATURE_NAMES: tuple[str, ...] = (
    "velocity_deviation",  # ((v - v_target) / v_scale)^2
    "acceleration_lon",  # (a / a_scale)^2
    "jerk_lon",  # (j / j_scale)^2
    "acceleration_lat",  # (v^2 kappa / a_lat_scale)^2
    "jerk_lat",  # (d/dt(v^2 kappa) / j_lat_scale)^2
    "end_direction",  # 1 - cos(yaw - lane_yaw), once, at the end of the policy
    "creeping",  # 1 - v / v_creep for 0 < v < v_creep, 0 at standstill
    "lane_center",  # lane-center distance map
    "curb",  # curb proximity map
    "lane_cost",  # lane cost potential map
    "direction",  # 1 - cos(yaw - lane_yaw) at every sub-step
    "conflict",  # conflict-area map times v / v_scale
)
K: int = len(FEATURE_NAMES)
assert K == 12

FEATURE_INDEX: dict[str, int] = {name: i for i, name in enumerate(FEATURE_NAMES)}

F_VELOCITY_DEVIATION = 0
F_ACCELERATION_LON = 1
F_JERK_LON = 2
F_ACCELERATION_LAT = 3
F_JERK_LAT = 4
F_END_DIRECTION = 5
F_CREEPING = 6
F_LANE_CENTER = 7
F_CURB = 8
F_LANE_COST = 9
F_DIRECTION = 10
F_CONFLICT = 11

# Channels of the interleaved feature map (one bilinear lookup reads all of them).
MAP_CHANNELS: tuple[str, ...] = (
    "lane_center",  # 0 on a centerline, 1 at half a lane width and beyond
    "curb",  # 1 at a road edge, falling to 0 at curb_range_m
    "lane_cost",  # 0 in the preferred lane, higher in others, 1 against traffic
    "direction_cos",  # cos(lane_yaw)
    "direction_sin",  # sin(lane_yaw)
    "conflict",  # 1 inside a conflict area (crosswalk), else 0
    "target_speed",  # [m/s] speed limit lowered by curvature
    "drivable",  # 1 drivable, 0 off road, -1 static obstacle
)
C: int = len(MAP_CHANNELS)
assert C == 8
CH_LANE_CENTER, CH_CURB, CH_LANE_COST, CH_COS, CH_SIN, CH_CONFLICT, CH_TARGET_SPEED, CH_DRIVABLE = range(8)

# Label bits of a transition; a labelled transition is pruned and never selected.
LABEL_OFF_ROAD = 1
LABEL_DYNAMICS = 2
LABEL_COLLISION = 4
LABEL_RED_LIGHT = 8
LABEL_NAMES: dict[int, str] = {
    LABEL_OFF_ROAD: "off_road",
    LABEL_DYNAMICS: "dynamics",
    LABEL_COLLISION: "collision",
    LABEL_RED_LIGHT: "red_light",
}
