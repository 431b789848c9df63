"""Typed, frozen configuration loaded from TOML and validated on load (house style, practice 3).

Each field carries its unit, allowed range and a one-line description in its metadata; the same metadata
generates ``docs/configuration.md`` (see :func:`configuration_reference`), so the docs cannot drift.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError
from .layout import FEATURE_NAMES, FEATURE_SETS, K
from .numbers import check_size, finite_ints


def _f(default: Any, unit: str, lo: float | None, hi: float | None, doc: str, **kw: Any) -> Any:
    return field(default=default, metadata={"unit": unit, "min": lo, "max": hi, "doc": doc, **kw})


@dataclass(frozen=True)
class PlannerConfig:
    """The planning cycle (method.md sections 1, 2, 4, 5)."""

    horizon_steps: int = _f(8, "", 1, 32, "transitions per policy (H)")
    transition_s: float = _f(0.5, "s", 0.05, 5.0, "duration of one transition (T)")
    substeps: int = _f(10, "", 1, 100, "integration sub-steps per transition")
    actions_lon: int = _f(8, "", 1, 64, "longitudinal strata per state (end accelerations)")
    actions_lat: int = _f(8, "", 1, 64, "lateral strata per state (end wheel angles)")
    budget: int = _f(4096, "states", 1, 1_048_576, "states kept per horizon step after pruning (N)")
    cell_x_m: float = _f(0.5, "m", 0.01, 100.0, "pruning cell size in x")
    cell_y_m: float = _f(0.5, "m", 0.01, 100.0, "pruning cell size in y")
    cell_yaw_deg: float = _f(5.0, "deg", 0.1, 360.0, "pruning cell size in yaw")
    cell_v_mps: float = _f(0.5, "m/s", 0.01, 50.0, "pruning cell size in speed")
    diversity_cell_m: float = _f(
        2.0, "m", 0.0, 1000.0, "round-robin pruning over cells of this size in x and y (0: plain N best by value)"
    )
    diversity_cell_v_mps: float = _f(2.0, "m/s", 0.01, 100.0, "diversity cell size in speed")
    diversity_pool: int = _f(8, "x budget", 1, 1024, "the round-robin picks from the best pool x budget cells")
    discount: float = _f(0.9, "1/s", 0.01, 1.0, "feature discount gamma per second (gamma^t)")
    projection_discount: float = _f(1.0, "1/s", 0.01, 1.0, "projection-distance discount alpha per second")
    projection_yaw_weight_m: float = _f(2.0, "m/rad^2", 0.0, 100.0, "weight of the squared yaw error in d")
    demo_tolerance: float = _f(0.05, "", 0.0, 10.0, "policies within (1 + tol) x best distance join the demo set")
    demo_max: int = _f(8, "policies", 1, 4096, "at most this many demonstration policies per cycle")
    demo_threshold_m: float = _f(1.0, "m", 0.0, 100.0, "time-averaged distance over which a cycle has no demo")
    period_s: float = _f(0.2, "s", 0.01, 5.0, "MPC period: time a selected policy is executed")
    seed: int = _f(0, "", 0, 2**31 - 1, "seed of the action jitter (counter based)")

    @property
    def actions(self) -> int:
        """Actions per state (n_lon x n_lat)."""
        return self.actions_lon * self.actions_lat

    @property
    def horizon_s(self) -> float:
        return self.horizon_steps * self.transition_s


@dataclass(frozen=True)
class VehicleConfig:
    """Kinematic single-track vehicle and its limits."""

    wheelbase_m: float = _f(2.8, "m", 0.5, 10.0, "wheelbase L")
    width_m: float = _f(1.9, "m", 0.5, 5.0, "body width (plots)")
    length_m: float = _f(4.8, "m", 1.0, 20.0, "body length (plots)")
    accel_max_mps2: float = _f(3.0, "m/s^2", 0.1, 20.0, "largest longitudinal acceleration")
    decel_max_mps2: float = _f(6.0, "m/s^2", 0.1, 20.0, "largest deceleration (positive number)")
    jerk_max_mps3: float = _f(8.0, "m/s^3", 0.1, 100.0, "largest longitudinal jerk")
    wheel_angle_max_rad: float = _f(0.6, "rad", 0.01, 1.5, "largest wheel angle")
    steering_rate_max_radps: float = _f(0.6, "rad/s", 0.01, 10.0, "largest wheel-angle rate")
    lat_accel_max_mps2: float = _f(4.0, "m/s^2", 0.1, 20.0, "largest lateral acceleration")
    friction_accel_mps2: float = _f(8.0, "m/s^2", 0.1, 30.0, "friction circle: combined acceleration limit")
    speed_max_mps: float = _f(40.0, "m/s", 1.0, 100.0, "largest speed")


@dataclass(frozen=True)
class FeatureConfig:
    """Scales of the feature integrands and map shapes (method.md section 3)."""

    v_scale_mps: float = _f(5.0, "m/s", 0.01, 100.0, "velocity_deviation and conflict scale")
    a_scale_mps2: float = _f(2.0, "m/s^2", 0.01, 100.0, "acceleration_lon scale")
    j_scale_mps3: float = _f(2.0, "m/s^3", 0.01, 100.0, "jerk_lon scale")
    a_lat_scale_mps2: float = _f(2.0, "m/s^2", 0.01, 100.0, "acceleration_lat scale")
    j_lat_scale_mps3: float = _f(2.0, "m/s^3", 0.01, 100.0, "jerk_lat scale")
    creep_mps: float = _f(1.5, "m/s", 0.01, 20.0, "speeds in (0, creep) are penalized by the creeping feature")
    curb_range_m: float = _f(1.5, "m", 0.05, 20.0, "curb map falls from 1 at the edge to 0 at this distance")
    curve_lat_accel_mps2: float = _f(2.0, "m/s^2", 0.1, 20.0, "target speed map: v <= sqrt(a / curvature)")
    curve_decel_mps2: float = _f(
        1.0,
        "m/s^2",
        0.0,
        20.0,
        "target speed map: lowered before a curve so that this "
        "deceleration reaches the curve's speed (0: no anticipation)",
    )
    curve_accel_mps2: float = _f(
        1.0, "m/s^2", 0.0, 20.0, "target speed map: after a curve it rises with this acceleration (0: at once)"
    )
    stop_decel_mps2: float = _f(2.0, "m/s^2", 0.1, 20.0, "target speed before a red stop line: sqrt(2 b d)")
    stop_margin_m: float = _f(1.0, "m", 0.0, 20.0, "stop this far before a red stop line")
    map_resolution_m: float = _f(0.25, "m", 0.02, 5.0, "feature map cell size")
    map_margin_m: float = _f(6.0, "m", 0.0, 100.0, "map extends this far beyond the road")
    speed_ratio_max: float = _f(
        1.5, "", 1.0, 3.0, "speed_shortfall rises linearly below this share of the speed limit (style set)"
    )
    curve_radius_m: float = _f(
        100.0, "m", 1.0, 10_000.0, "curve map: curvature x this radius, clipped to [-1, 1] (style set)"
    )
    headway_s: float = _f(1.0, "s", 0.05, 20.0, "headway_ahead and headway_behind: exp(-THW / headway_s) (traffic set)")
    ttc_s: float = _f(4.0, "s", 0.1, 60.0, "closing_ahead: min(ttc_s / time to collision, 1) (traffic set)")
    set: str = field(
        default="traffic",
        metadata={
            "unit": "",
            "min": None,
            "max": None,
            "choices": tuple(FEATURE_SETS),
            "doc": "the features a reward uses and training learns (docs/features.md): traffic (all: the paper's "
            "12, a preferred speed and line, the gaps to other vehicles), style (without the gaps) or base (the "
            "paper's 12: configs/paper_features.toml)",
        },
    )


@dataclass(frozen=True)
class TrafficConfig:
    """The other vehicles: which are uploaded, how they move over the horizon, when the ego collides with one."""

    prediction: str = field(
        default="log",
        metadata={
            "unit": "",
            "min": None,
            "max": None,
            "choices": ("log", "constant_velocity"),
            "doc": "log: each vehicle follows its recorded track (log replay), at constant velocity beyond its end; "
            "constant_velocity: from its pose at the cycle start",
        },
    )
    agents: str = field(
        default="log",
        metadata={
            "unit": "",
            "min": None,
            "max": None,
            "choices": ("log", "idm"),
            "doc": "how the other vehicles move in closed-loop drives (plan, evaluate --closed-loop): log: on their "
            "recorded tracks (constant velocity beyond the end), whatever the ego does; idm: each replays its track, "
            "held back by the intelligent driver model behind the ego, or behind a vehicle held back more than "
            "itself, on its path (world/agents.py)",
        },
    )
    agent_time_gap_s: float = _f(1.0, "s", 0.1, 5.0, "agents = idm: the time gap an agent keeps behind the ego")
    agent_min_gap_m: float = _f(2.0, "m", 0.0, 20.0, "agents = idm: the gap an agent keeps at standstill")
    agent_accel_mps2: float = _f(1.5, "m/s^2", 0.1, 10.0, "agents = idm: an agent's acceleration back to its replay")
    agent_decel_mps2: float = _f(2.0, "m/s^2", 0.1, 10.0, "agents = idm: an agent's comfortable deceleration")
    max_vehicles: int = _f(32, "", 0, 256, "the vehicles nearest the ego within the horizon's reach, at most")
    margin_m: float = _f(
        0.1, "m", 0.0, 5.0, "both boxes grow by this for the collision check (NGSIM drivers keep little more)"
    )
    corridor_m: float = _f(
        0.5, "m", 0.0, 5.0, "a vehicle is in the ego's corridor when the bodies' lateral gap is below this"
    )
    ignore_followers: bool = _f(
        True,
        "",
        None,
        None,
        "a follower (behind the ego, in its corridor at the cycle start) does not label a collision: replayed, it "
        "cannot react to the ego braking (record, evaluate); drive-irl plan always labels it",
    )
    infer_stop_lines: bool = _f(
        True,
        "",
        None,
        None,
        "in playback (record, evaluate), a line is red ahead of where another recorded car stopped with nothing "
        "ahead of it in its lane, while it waited (world/signals.py; never from the cycle's own car)",
    )
    max_stop_lines: int = _f(8, "", 0, 64, "inferred stop lines uploaded a cycle, at most (the nearest)")
    stop_speed_mps: float = _f(0.5, "m/s", 0.0, 5.0, "a recorded car slower than this is stopped")
    stop_min_s: float = _f(1.0, "s", 0.1, 60.0, "a stop that infers a line lasts at least this")
    stop_clear_ahead_m: float = _f(
        15.0, "m", 1.0, 200.0, "a stopped car heads its queue when no car going its way is this close ahead"
    )
    stop_lookback_s: float = _f(
        8.0,
        "s",
        0.0,
        60.0,
        "an inferred line turns red this long before the car stopped (or when the last car "
        "crossed it in its lane, if later)",
    )
    stop_span_m: float = _f(
        6.0, "m", 1.6, 30.0, "an inferred line reaches this far to each side, unless another car crossed it nearer"
    )


@dataclass(frozen=True)
class DriverStyle:
    """A synthetic human driver (path tracking, not the planner): see planner_warp/driver.py."""

    name: str = field(default="calm", metadata={"unit": "", "min": None, "max": None, "doc": "style name"})
    model: str = field(
        default="pursuit",
        metadata={
            "unit": "",
            "min": None,
            "max": None,
            "choices": ("pursuit", "preview"),
            "doc": "pursuit: pure pursuit and speed tracking (world/driver.py); preview: Stanley steering and the "
            "Intelligent Driver Model towards a previewed speed profile (world/driver_preview.py)",
        },
    )
    curve_cut_m: float = _f(
        0.0, "m", -1.5, 1.5, "preview model: line shifted this far towards a curve's inside at curvature 1/50 m"
    )
    lateral_offset_m: float = _f(0.2, "m", -1.5, 1.5, "personal offset from the lane center (left +)")
    lookahead_base_m: float = _f(4.0, "m", 0.5, 50.0, "pure-pursuit look-ahead at standstill")
    lookahead_gain_s: float = _f(0.8, "s", 0.0, 5.0, "look-ahead grows by this times the speed")
    speed_factor: float = _f(0.9, "", 0.3, 1.5, "desired speed as a share of the speed limit")
    accel_comfort_mps2: float = _f(1.2, "m/s^2", 0.1, 10.0, "comfortable acceleration")
    decel_comfort_mps2: float = _f(1.8, "m/s^2", 0.1, 10.0, "comfortable deceleration")
    lat_accel_pref_mps2: float = _f(1.8, "m/s^2", 0.1, 10.0, "preferred lateral acceleration in curves")
    crosswalk_speed_mps: float = _f(4.0, "m/s", 0.0, 30.0, "speed when passing a crosswalk (yielding)")
    speed_gain_1ps: float = _f(0.8, "1/s", 0.05, 10.0, "speed-tracking gain")
    noise_speed_mps: float = _f(0.4, "m/s", 0.0, 5.0, "std of the smooth random speed variation")
    noise_offset_m: float = _f(0.15, "m", 0.0, 2.0, "std of the smooth random lateral variation")
    noise_tau_s: float = _f(4.0, "s", 0.1, 60.0, "correlation time of the random variation")
    time_gap_s: float = _f(1.5, "s", 0.3, 5.0, "in traffic: the IDM's time gap to the vehicle ahead")
    min_gap_m: float = _f(2.5, "m", 0.5, 20.0, "in traffic: the IDM's standstill gap")
    overtake_gain_mps: float = _f(
        2.0, "m/s", 0.0, 20.0, "in traffic: change lanes when the target lane is faster by about this much"
    )


@dataclass(frozen=True)
class TrainConfig:
    """Path-integral MaxEnt IRL with experience replay (method.md section 6) and its stopping rule; the one set of
    defaults of ``drive-irl train``, the demo and the experiments (``[train]`` of a TOML file)."""

    epochs: int = _f(60, "", 1, 100_000, "largest number of epochs (passes over the training cycles)")
    batch_size: int = _f(8, "cycles", 1, 100_000, "cycles per mini-batch (experience replay)")
    learning_rate: float = _f(0.05, "", 1e-6, 10.0, "Adam step size in the normalized weight space")
    seed: int = _f(0, "", 0, 2**31 - 1, "seed of the validation split and the mini-batch order")
    val_fraction: float = _f(
        0.2, "", 0.0, 0.9, "about this share of the cycles held out for validation, as whole cars (none with 1 car)"
    )
    nonnegative: bool = _f(True, "", None, None, "project the weights onto >= 0 after every step (weights are costs)")
    l2: float = _f(
        0.01,
        "1/demonstration",
        0.0,
        100.0,
        "strength of the L2 prior on the normalized weights (the log-likelihood per demonstration less "
        "l2 / 2 |theta|^2): a weight the data do not fix goes to 0",
    )
    l2_search: bool = _f(
        True,
        "",
        None,
        None,
        "choose the prior's strength among 0, l2 / 10, l2 and 10 l2 by the lowest validation ED (needs validation "
        "cycles and no re-recording)",
    )
    patience: int = _f(
        10,
        "epochs",
        0,
        100_000,
        "stop once the training log-likelihood has not risen by min_ll_gain for this many epochs (0: run every epoch)",
    )
    min_ll_gain: float = _f(
        1e-3, "1/demonstration", 0.0, 10.0, "the rise of the log-likelihood per demonstration that counts as progress"
    )
    grad_tol: float = _f(
        1e-3, "", 0.0, 100.0, "stop once the epoch's mean gradient norm (normalized space) is below this"
    )
    rerecord_every: int = _f(
        15,
        "epochs",
        0,
        100_000,
        "every K epochs play the training demonstrations again under the weights learned so far and add their "
        "policy sets to the training cycles (the paper's future work; needs the scenarios; 0: never)",
    )


def load_train_config(path: str | Path | None = None, **overrides: Any) -> TrainConfig:
    """``[train]`` of a TOML file (missing keys take their defaults), then ``overrides`` (None: not given)."""
    data: dict[str, Any] = {}
    if path is not None:
        raw = read_toml(path)
        unknown = sorted(set(raw) - {"train"})
        if unknown or "train" not in raw:
            raise ConfigError("expected exactly one table [train]", path)
        data = dict(raw["train"]) if isinstance(raw["train"], dict) else raw["train"]
    if isinstance(data, dict):
        data.update({k: v for k, v in overrides.items() if v is not None})
    return _build(TrainConfig, data, path or "<options>", "train")


@dataclass(frozen=True)
class Config:
    """Everything a planner needs: ``[planner]``, ``[vehicle]``, ``[features]`` and ``[traffic]`` of one TOML file."""

    planner: PlannerConfig = field(default_factory=PlannerConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)

    def replace(self, **planner_overrides: Any) -> Config:
        """A copy with some planner fields changed (validated)."""
        p = _build(PlannerConfig, {**dataclasses.asdict(self.planner), **planner_overrides}, "<override>", "planner")
        return Config(p, self.vehicle, self.features, self.traffic)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {
            "planner": dataclasses.asdict(self.planner),
            "vehicle": dataclasses.asdict(self.vehicle),
            "features": dataclasses.asdict(self.features),
            "traffic": dataclasses.asdict(self.traffic),
        }


SECTIONS: dict[str, type] = {
    "planner": PlannerConfig,
    "vehicle": VehicleConfig,
    "features": FeatureConfig,
    "traffic": TrafficConfig,
}


def _check_value(cls: type, f: dataclasses.Field, value: Any, path: object, section: str) -> Any:
    key = f"[{section}] {f.name}"
    want = f.type if isinstance(f.type, type) else {"int": int, "float": float, "str": str, "bool": bool}[str(f.type)]
    if want is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"expected true or false, got {type(value).__name__} {value!r}", path, key)
        return value
    if want is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"expected a number, got {type(value).__name__} {value!r}", path, key)
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"must be finite, got {value}", path, key)
    elif want is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"expected an integer, got {type(value).__name__} {value!r}", path, key)
    elif want is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {type(value).__name__} {value!r}", path, key)
        choices = f.metadata.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{value!r} is not one of {', '.join(choices)}", path, key)
        return value
    lo, hi = f.metadata.get("min"), f.metadata.get("max")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(
            f"{value} is out of range; allowed [{lo}, {hi}] {f.metadata.get('unit', '')}".rstrip(), path, key
        )
    return value


def _build(cls: type, data: dict[str, Any], path: object, section: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"[{section}] must be a table", path)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(fields)}", path, f"[{section}]")
    kwargs = {name: _check_value(cls, fields[name], v, path, section) for name, v in data.items()}
    return cls(**kwargs)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file, turning every failure into a :class:`ConfigError` naming the file."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        check_size(p, "configuration")
    try:
        with p.open("rb") as fh:
            return finite_ints(tomllib.load(fh))
    except FileNotFoundError:
        raise ConfigError("file not found", p) from None
    except ValueError as e:  # Python's limit on the digits of an integer
        raise ConfigError(f"malformed TOML: {e}".split(";")[0], p) from None
    except IsADirectoryError:
        raise ConfigError("is a directory, expected a TOML file", p) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"malformed TOML: {e}", p) from None
    except UnicodeDecodeError:
        raise ConfigError("not a text (UTF-8) TOML file", p) from None
    except OSError as e:
        raise ConfigError(f"cannot read: {e.strerror}", p) from None


def load_config(path: str | Path | None = None) -> Config:
    """Load ``[planner]``, ``[vehicle]``, ``[features]`` from TOML; missing keys take their defaults."""
    if path is None:
        return Config()
    data = read_toml(path)
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConfigError(f"unknown section(s) {', '.join(unknown)}; allowed: {', '.join(SECTIONS)}", path)
    parts = {name: _build(cls, data.get(name, {}), path, name) for name, cls in SECTIONS.items()}
    cfg = Config(**parts)
    validate_limits(cfg, path)
    return cfg


def validate_limits(cfg: Config, path: object = None) -> None:
    """Cross-field checks: limits that make every action infeasible are refused up front."""
    v = cfg.vehicle
    if v.accel_max_mps2 > v.friction_accel_mps2 or v.decel_max_mps2 > v.friction_accel_mps2 * 1.5:
        raise ConfigError(
            "impossible limits: accel_max_mps2 must not exceed friction_accel_mps2 and decel_max_mps2 must not "
            "exceed 1.5 x friction_accel_mps2",
            path,
            "[vehicle]",
        )
    if v.lat_accel_max_mps2 > v.friction_accel_mps2:
        raise ConfigError("impossible limits: lat_accel_max_mps2 exceeds friction_accel_mps2", path, "[vehicle]")


def load_driver_style(path: str | Path) -> DriverStyle:
    data = read_toml(path)
    unknown = sorted(set(data) - {"driver"})
    if unknown or "driver" not in data:
        raise ConfigError("expected exactly one table [driver]", path)
    return _build(DriverStyle, data["driver"], path, "driver")


def set_mask(feature_set: str) -> np.ndarray:
    """(K,) bool: the features of a named set (drive_irl.layout.FEATURE_SETS)."""
    return np.isin(np.asarray(FEATURE_NAMES), FEATURE_SETS[feature_set])


def smallest_set(theta: np.ndarray) -> str:
    """The smallest feature set outside which every weight of a (K,) array is 0."""
    nz = np.asarray(theta).reshape(K) != 0
    return next(n for n in FEATURE_SETS if not np.any(nz & ~set_mask(n)))


@dataclass(frozen=True)
class Weights:
    """Reward weights by feature name; R = -theta . f.  ``scales`` (optional) are the per-feature
    normalization scales IRL measured over its buffers: ``theta = theta_normalized / scales``. ``feature_set``
    names the features the reward uses (drive_irl.layout.FEATURE_SETS); every other weight is 0."""

    theta: tuple[float, ...]
    """(K,) float, one weight per feature of FEATURE_NAMES, >= 0, 0 outside the set."""
    scales: tuple[float, ...] | None = None
    name: str = ""
    feature_set: str = "base"

    def as_array(self) -> np.ndarray:
        return np.asarray(self.theta, dtype=np.float32)

    @property
    def names(self) -> tuple[str, ...]:
        return FEATURE_SETS[self.feature_set]

    def to_toml(self) -> str:
        idx = [FEATURE_NAMES.index(n) for n in self.names]
        lines = []
        if self.name:
            lines.append(f"# {self.name}")
        lines.append(f"[weights]  # feature set: {self.feature_set}")
        lines += [f"{FEATURE_NAMES[i]} = {float(self.theta[i])!r}" for i in idx]
        if self.scales is not None:
            lines.append("")
            lines.append("[normalization]  # feature scales measured over the training buffers")
            lines += [f"{FEATURE_NAMES[i]} = {float(self.scales[i])!r}" for i in idx]
        return "\n".join(lines) + "\n"

    def restricted_to(self, feature_set: str) -> Weights:
        """The same reward over another feature set: added features weigh 0, dropped ones are set to 0 (the
        expert reward of a run over a smaller set)."""
        keep = set_mask(feature_set)
        return dataclasses.replace(self, theta=tuple(np.where(keep, self.theta, 0.0).tolist()), feature_set=feature_set)

    def in_set(self, feature_set: str) -> Weights:
        """The same reward in another feature set: added features weigh 0; a set that drops a non-zero weight
        is refused (ValueError)."""
        keep = set_mask(feature_set)
        if np.any(np.asarray(self.theta)[~keep] != 0):
            raise ValueError(f"the weights use features outside the {feature_set} set")
        return dataclasses.replace(self, feature_set=feature_set)

    @staticmethod
    def from_array(
        theta: np.ndarray, scales: np.ndarray | None = None, name: str = "", feature_set: str | None = None
    ) -> Weights:
        """Weights from a (K,) array; ``feature_set`` None: the smallest set holding every non-zero weight."""
        feature_set = feature_set or smallest_set(theta)
        mask = set_mask(feature_set)
        t = np.asarray(theta, dtype=np.float64).reshape(K) * mask
        s = None if scales is None else tuple(np.where(mask, np.asarray(scales, np.float64).reshape(K), 1.0).tolist())
        return Weights(tuple(float(x) for x in t), s, name, feature_set)


WEIGHT_MAX = 1.0e6
"""largest |weight| and normalization scale accepted: V = -theta . f must stay far inside float32 on the device
(feature integrals are O(1) to O(100) per policy)"""


def _weights_table(
    table: Any, path: object, section: str, feature_set: str | None = None
) -> tuple[tuple[float, ...], str]:
    """One number per feature of one feature set (the set whose names the table lists, or ``feature_set``)."""
    if not isinstance(table, dict):
        raise ConfigError(f"[{section}] must be a table of feature = number", path)
    unknown = sorted(set(table) - set(FEATURE_NAMES))
    if unknown:
        raise ConfigError(
            f"unknown feature(s) {', '.join(unknown)}; known: {', '.join(FEATURE_NAMES)}", path, f"[{section}]"
        )
    if feature_set is None:  # the smallest set that holds every name given
        feature_set = next((n for n, names in FEATURE_SETS.items() if set(table) <= set(names)), list(FEATURE_SETS)[-1])
    missing = [n for n in FEATURE_SETS[feature_set] if n not in table]
    if missing:
        sets = "; ".join(f"{n} ({len(v)} features)" for n, v in FEATURE_SETS.items())
        raise ConfigError(
            f"missing weight(s) for {', '.join(missing)}; every feature of the {feature_set} set needs one "
            f"(sets: {sets})",
            path,
            f"[{section}]",
        )
    out = [0.0] * K
    for n in FEATURE_SETS[feature_set]:
        v = table[n]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
            raise ConfigError(f"expected a finite number, got {v!r}", path, f"[{section}] {n}")
        if float(v) < 0:
            raise ConfigError(f"weights are costs and must be >= 0, got {v}", path, f"[{section}] {n}")
        if abs(float(v)) > WEIGHT_MAX:
            raise ConfigError(f"{v} is out of range; allowed magnitude <= {WEIGHT_MAX:g}", path, f"[{section}] {n}")
        out[FEATURE_NAMES.index(n)] = float(v)
    return tuple(out), feature_set


def load_weights(path: str | Path) -> Weights:
    """Read ``[weights]`` (and the optional ``[normalization]``) from a TOML file; the names it lists choose
    its feature set."""
    data = read_toml(path)
    if "model" in data:
        raise ConfigError(
            "is a situational reward model ([model]); this reader takes linear weights only "
            "(drive_irl.rewards.situational.load_reward reads both)",
            path,
        )
    unknown = sorted(set(data) - {"weights", "normalization"})
    if unknown:
        raise ConfigError(f"unknown section(s) {', '.join(unknown)}; allowed: weights, normalization", path)
    return weights_from_tables(data, path)


def weights_from_tables(data: dict, path: str | Path) -> Weights:
    """The :class:`Weights` of a parsed TOML file's ``[weights]`` and optional ``[normalization]`` tables (of a
    weights file or a model file's base reward)."""
    if "weights" not in data:
        raise ConfigError("missing table [weights]", path)
    theta, feature_set = _weights_table(data["weights"], path, "weights")
    scales = None
    if "normalization" in data:
        scales, _ = _weights_table(data["normalization"], path, "normalization", feature_set)
        if min(scales[i] for i in np.flatnonzero(set_mask(feature_set))) <= 0:
            raise ConfigError("normalization scales must be > 0", path, "[normalization]")
        scales = tuple(x if x > 0 else 1.0 for x in scales)
    return Weights(theta, scales, Path(path).stem, feature_set)


def random_weights(seed: int, feature_set: str = "base", low: float = 0.0, high: float = 1.0) -> Weights:
    """Seeded random weights over a feature set (the paper's random initialization / random reward function):
    the set's weights in registry order are the first draws of the seed, so a larger set extends a smaller one's."""
    rng = np.random.default_rng(seed)
    mask = set_mask(feature_set)
    theta = np.zeros(K)
    theta[mask] = rng.uniform(low, high, int(mask.sum()))
    return Weights.from_array(theta, name=f"random(seed={seed})", feature_set=feature_set)


def configs_dir() -> Path:
    """The shipped configurations (package data of ``drive_irl.configs``; the repository's ``configs/``)."""
    return Path(str(importlib.resources.files("drive_irl.configs")))


def configuration_reference() -> str:
    """Markdown listing every key with unit, default and allowed range (written to docs/configuration.md)."""
    out = [
        "# Configuration reference",
        "",
        "Generated from the dataclasses in `drive_irl/config.py` (`python -m drive_irl.config > "
        "docs/configuration.md`); a test checks that this page is current.",
        "",
        "A planner configuration is one TOML file with the tables `[planner]`, `[vehicle]`, `[features]` and "
        "`[traffic]` "
        "(`configs/planner.toml` holds the defaults). Keys left out take their defaults; an unknown key, a wrong "
        "type or a value out of range is an error naming the file, the key and what is allowed.",
        "",
    ]
    tables = [
        ("planner", PlannerConfig),
        ("vehicle", VehicleConfig),
        ("features", FeatureConfig),
        ("traffic", TrafficConfig),
        ("train", TrainConfig),
        ("driver", DriverStyle),
    ]
    for name, cls in tables:
        out.append(f"## `[{name}]`")
        out.append("")
        if name == "train":
            out.append(
                "Training (`drive-irl train --train-config FILE`, the demo and the experiments); the "
                "command's options override single keys."
            )
            out.append("")
        if name == "driver":
            out.append("Driver styles (`configs/drivers/*.toml`) of the synthetic human driver.")
            out.append("")
        out.append("| key | unit | default | allowed | meaning |")
        out.append("|---|---|---|---|---|")
        for f in dataclasses.fields(cls):
            m = f.metadata
            lo, hi = m.get("min"), m.get("max")
            allowed = "any" if lo is None and hi is None else f"[{lo}, {hi}]"
            if isinstance(f.default, bool):
                allowed = "true, false"
            if m.get("choices"):
                allowed = ", ".join(m["choices"])
            out.append(f"| `{f.name}` | {m.get('unit') or '-'} | {f.default!r} | {allowed} | {m.get('doc', '')} |")
        out.append("")
    out += [
        "## Weights (`[weights]`, e.g. `configs/weights/expert.toml`)",
        "",
        "One non-negative finite number per feature of one feature set (the names listed choose it): "
        + "; ".join(f"`{n}`: " + ", ".join(f"`{x}`" for x in v) for n, v in FEATURE_SETS.items())
        + ". The reward is R = -theta . f; features outside its set weigh 0. Files written by `drive-irl train` add "
        "a `[normalization]` table with the per-feature scales measured over the training buffers (the weights in "
        "`[weights]` are already divided by them, so any tool may use them directly).",
        "",
    ]
    return "\n".join(out)


def table_toml(section: str, obj: Any, comments: bool = False) -> list[str]:
    """The lines of a ``[section]`` table holding every field of a config dataclass (readable by its loader)."""
    out = [f"[{section}]"]
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        line = f"{f.name} = {('true' if v else 'false') if isinstance(v, bool) else repr(v)}"
        out.append(line + (f"  # [{f.metadata['unit'] or '-'}] {f.metadata['doc']}" if comments else ""))
    return out


def default_planner_toml() -> str:
    """configs/planner.toml: every key of [planner], [vehicle], [features], [traffic] at its default, with unit
    and meaning."""
    cfg = Config()
    out = ["# drive-irl planner defaults (every key: docs/configuration.md)"]
    for sec, obj in (
        ("planner", cfg.planner),
        ("vehicle", cfg.vehicle),
        ("features", cfg.features),
        ("traffic", cfg.traffic),
    ):
        out += ["", *table_toml(sec, obj, comments=True)]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    import sys

    print(default_planner_toml() if "--planner-toml" in sys.argv else configuration_reference(), end="")
