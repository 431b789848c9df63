"""What ``drive-irl render`` draws, kept per planning cycle by ``plan`` and ``evaluate``: ``frames.h5`` in the run
folder (docs/formats.md). One frame per cycle: the start state, a sample of the policy set with its values, the
selected policy (or the braking fallback), the human odometry over the horizon and its projection (the closest
policy), and the cycle's metrics. The other vehicles come from the scenario, copied beside it as
``scenario.json``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from drive_irl.errors import InputError
from drive_irl.layout import K
from drive_irl.space import require_space

from .planner import STATE_KEYS, PolicySet

FRAMES_VERSION = 1
MAX_POLICIES = 128
"""policies kept per frame: the 32 best-valued, then evenly spaced over the rest by value (the colour scale's range)"""
BEST_KEPT = 32


def policy_sample(ps: PolicySet) -> np.ndarray:
    """Indices of the policies a frame keeps, best value first."""
    order = np.argsort(-ps.value, kind="stable")
    if len(order) <= MAX_POLICIES:
        return order
    rest = order[BEST_KEPT:]
    pick = np.linspace(0, len(rest) - 1, MAX_POLICIES - BEST_KEPT).round().astype(int)
    return np.concatenate([order[:BEST_KEPT], rest[pick]])


class FrameLog:
    """Appends one frame per cycle to ``frames.h5``; each frame is flushed when written (an interrupted drive
    keeps the frames it finished). ``kind``: "plan" (closed loop) or "evaluate" (playback)."""

    def __init__(self, path: str | Path, kind: str, horizon_steps: int, attrs: dict | None = None):
        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.n = 0
        self.H = horizon_steps
        self.f = h5py.File(self.tmp, "w")
        self.f.attrs.update({"version": FRAMES_VERSION, "kind": kind, **(attrs or {})})
        P, H1 = MAX_POLICIES, horizon_steps + 1
        shapes = {
            "t": ((), np.float64),
            "start": ((len(STATE_KEYS),), np.float64),
            "policies_xy": ((P, H1, 2), np.float32),
            "policies_value": ((P,), np.float32),
            "selected_xy": ((H1, 2), np.float32),
            "human_xy": ((H1, 2), np.float32),
            "projection_xy": ((H1, 2), np.float32),
            "n_policies": ((), np.int32),
            "fallback": ((), np.int8),
            "distance": ((), np.float32),
            "theta": ((K,), np.float32),
        }
        for k, (shape, dt) in shapes.items():
            self.f.create_dataset(
                k, (0, *shape), dt, maxshape=(None, *shape), chunks=(16, *shape), compression="gzip", shuffle=True
            )
        sdt = h5py.string_dtype()
        for k in ("scenario", "demonstration", "weights"):
            self.f.create_dataset(k, (0,), sdt, maxshape=(None,), chunks=(64,))

    def add(
        self,
        t: float,
        start: dict,
        ps: PolicySet,
        human_xy: np.ndarray | None = None,
        demonstration: str = "",
        weights: str = "",
        horizon_s: float = 1.0,
        scenario: str = "",
        kept_xy: np.ndarray | None = None,
        theta: np.ndarray | None = None,
    ) -> None:
        """One cycle's frame; ``ps`` must hold trajectories; ``human_xy`` (H+1, 2): the odometry at the node
        times; ``kept_xy`` (H+1, 2, NaN past its end): the previous plan a cycle without a valid policy drove
        on (drawn instead of the braking fallback; ``fallback`` 2); ``theta`` (K,): the weights the cycle planned
        with (a situational reward's own; NaN where not given)."""
        H1 = self.H + 1
        nan = np.full((H1, 2), np.nan, np.float32)
        xy_all = ps.xy() if ps.n else np.zeros((0, H1, 2))
        keep = policy_sample(ps) if ps.n else np.zeros(0, dtype=int)
        pxy = np.full((MAX_POLICIES, H1, 2), np.nan, np.float32)
        pv = np.full(MAX_POLICIES, np.nan, np.float32)
        pxy[: len(keep)] = xy_all[keep]
        pv[: len(keep)] = ps.value[keep]
        if ps.n:
            sel = xy_all[ps.selected]
        elif kept_xy is not None:
            sel = kept_xy
        else:
            sel = ps.fallback_states[:, :2]
        proj, dist = nan, np.nan
        if ps.n and human_xy is not None and np.any(ps.distance > 0):
            best = int(np.argmin(ps.distance))
            proj, dist = xy_all[best], float(ps.distance[ps.selected]) / horizon_s
        row = {
            "t": t,
            "start": [start[k] for k in STATE_KEYS],
            "policies_xy": pxy,
            "policies_value": pv,
            "selected_xy": sel,
            "human_xy": nan if human_xy is None else human_xy,
            "projection_xy": proj,
            "n_policies": ps.n,
            "fallback": 2 if ps.fallback and kept_xy is not None else int(ps.fallback),
            "distance": dist,
            "theta": np.full(K, np.nan, np.float32) if theta is None else np.asarray(theta, np.float32),
            "scenario": scenario,
            "demonstration": demonstration,
            "weights": weights,
        }
        if self.n % 16 == 0:  # a fresh chunk of every set: room for 16 frames first
            need = 16 * (MAX_POLICIES * (H1 * 2 + 1) * 4 + 4096)
            require_space(self.path, need, f"the {self.n} frames written before are kept in it")
        for k, v in row.items():
            ds = self.f[k]
            ds.resize(self.n + 1, axis=0)
            ds[self.n] = v
        self.n += 1
        self.f.flush()

    def close(self) -> None:
        """Closes the file and moves it into place (also after an interruption: the frames written stay)."""
        self.f.attrs["frames"] = self.n
        self.f.close()
        self.tmp.replace(self.path)


@dataclass
class Frames:
    kind: str
    t: np.ndarray
    start: np.ndarray
    policies_xy: np.ndarray
    policies_value: np.ndarray
    selected_xy: np.ndarray
    human_xy: np.ndarray
    projection_xy: np.ndarray
    n_policies: np.ndarray
    fallback: np.ndarray
    distance: np.ndarray
    theta: np.ndarray
    """(n, K) float32 the weights each cycle planned with (NaN: not recorded)"""
    scenario: np.ndarray
    demonstration: np.ndarray
    weights: np.ndarray
    attrs: dict

    @property
    def n(self) -> int:
        return len(self.t)

    def select(self, mask: np.ndarray) -> Frames:
        keep = {k: getattr(self, k)[mask] for k in self.__dataclass_fields__ if k not in ("kind", "attrs")}
        return Frames(self.kind, attrs=self.attrs, **keep)


def read_frames(path: str | Path) -> Frames:
    """frames.h5 as arrays; a missing, damaged or foreign file is a one-line error."""
    p = Path(path)
    if not p.is_file():
        raise InputError("not found (a run folder of drive-irl plan or evaluate holds frames.h5)", p)
    try:
        with h5py.File(p, "r") as f:
            if f.attrs.get("version") != FRAMES_VERSION:
                raise InputError(f"not a frames file of version {FRAMES_VERSION}", p)
            arrays = {k: f[k][...] for k in f}
            attrs = {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}
    except OSError as e:
        raise InputError(f"cannot read: {e}", p) from None
    for k in ("scenario", "demonstration", "weights"):
        arrays[k] = np.array([s.decode() if isinstance(s, bytes) else s for s in arrays[k]], dtype=object)
    if "theta" not in arrays:  # frames written before the weights were kept
        arrays["theta"] = np.full((len(arrays["t"]), K), np.nan, np.float32)
    return Frames(str(attrs["kind"]), attrs=attrs, **arrays)
