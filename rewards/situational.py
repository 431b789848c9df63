"""Reward models behind one interface (method.md section 9): linear weights (drive_irl.config.Weights, one vector
for every cycle) and situational models (Rosbach et al., ICRA 2020, "Driving Style Encoder"), which give every
planning cycle c its own non-negative weights theta_c = max(theta_0 e^h + delta (e^h - 1), 0), h = h(x_c) a small
network of the cycle's context x_c (drive_irl.layout.CONTEXTS, world/context.py) whose last layer starts at zero,
so that a model begins exactly where linear IRL ended (theta_c = theta_0 for every cycle, bit for bit).

Within a cycle the reward stays linear: the planner prunes and selects with theta_c. This module holds what
planning needs (the model, its file, the weights of a drive's cycles); irl/situational.py trains models by the
path-integral likelihood. The network is two layers in NumPy (tanh hidden units, its output bounded by a tanh).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drive_irl.config import Config, ConfigError, Weights, read_toml, weights_from_tables
from drive_irl.errors import InputError
from drive_irl.layout import CONTEXT_NAMES, FEATURE_INDEX, X
from drive_irl.world.context import HISTORY_S

FORMAT = "drive-irl-situational-model"
VERSION = 1
HIDDEN = 32
"""hidden units of the network"""
BOUND = 3.0
"""|h| <= BOUND: a cycle's weight lies within about theta_0 e^-BOUND .. theta_0 e^BOUND"""
FLOOR = 0.1
"""delta, the offset that lets a weight of 0 in theta_0 grow, as a fraction of the median non-zero base weight
(normalized space; :func:`modulate`)"""
REACH = 1.0
"""[standard deviations] how fast the modulation fades beyond the box of the training contexts: a context a
distance d (in standard deviations, summed in squares over the entries) outside it is modulated by
exp(-d^2 / (2 REACH^2)) of the network's h, so a model never extrapolates far from what it learned (another
road, another city): there it falls back to theta_0"""
PARAM_MAX = 1.0e3
"""largest |parameter|, mean and standard deviation a model file may hold"""


@dataclass(frozen=True)
class SituationalModel:
    """theta_c = max(theta_0 e^h + delta (e^h - 1), 0) over the base reward's feature set (every other weight 0)."""

    base: Weights
    """theta_0: the linear reward the model modulates (with its normalization scales)"""
    mean: np.ndarray
    """(X,) float64 context means of the training cars (raw units)"""
    std: np.ndarray
    """(X,) float64 context standard deviations of the training cars (> 0)"""
    w1: np.ndarray
    """(HIDDEN, X) float64 first layer, on standardised contexts"""
    b1: np.ndarray
    """(HIDDEN,) float64"""
    w2: np.ndarray
    """(S, HIDDEN) float64 output layer, one row per feature of the base's set (zero: no modulation)"""
    b2: np.ndarray
    """(S,) float64"""
    bound: float = BOUND
    floor: float = FLOOR
    """the floor offset delta as a fraction of the median non-zero base weight (normalized space)"""
    name: str = ""
    lo: np.ndarray | None = None
    """(X,) float64 the training contexts' smallest value of each entry (raw units; None: no bound)"""
    hi: np.ndarray | None = None
    """(X,) float64 their largest"""
    reach: float = REACH

    # --- what a single weight vector's readers see: the base reward ---
    @property
    def theta(self) -> tuple[float, ...]:
        return self.base.theta

    @property
    def scales(self) -> tuple[float, ...] | None:
        return self.base.scales

    @property
    def feature_set(self) -> str:
        return self.base.feature_set

    @property
    def names(self) -> tuple[str, ...]:
        return self.base.names

    def as_array(self) -> np.ndarray:
        """theta_0 (K,) float32: the weights of a cycle whose modulation is zero."""
        return self.base.as_array()

    @property
    def outputs(self) -> np.ndarray:
        """(S,) indices into FEATURE_NAMES of the features the network modulates"""
        return np.array([FEATURE_INDEX[n] for n in self.base.names], dtype=np.int64)

    def _raw(self, contexts: np.ndarray) -> np.ndarray:
        return np.asarray(contexts, dtype=np.float64).reshape(-1, X)

    def standardise(self, contexts: np.ndarray) -> np.ndarray:
        """(n, X) the network's input: raw contexts held within the training box [lo, hi], standardised."""
        c = self._raw(contexts)
        if self.lo is not None:
            c = np.clip(c, self.lo, self.hi)
        return (c - self.mean) / self.std

    def guard(self, contexts: np.ndarray) -> np.ndarray:
        """(n,) the share of the network's h a context gets: 1 inside the training box, exp(-d^2 / (2 reach^2))
        at d standard deviations outside it (REACH)."""
        c = self._raw(contexts)
        if self.lo is None:
            return np.ones(len(c))
        out = np.maximum(np.maximum(self.lo - c, c - self.hi), 0.0) / self.std
        return np.exp(-0.5 * (out * out).sum(axis=1) / self.reach**2)

    def inputs(self, contexts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(:meth:`standardise`, :meth:`guard`) of raw contexts: what :func:`forward` takes."""
        return self.standardise(contexts), self.guard(contexts)

    def modulation(self, contexts: np.ndarray) -> np.ndarray:
        """(n, S) h(x): the log-factor of each modulated weight, in [-bound, bound] (times :meth:`guard`)."""
        return forward(self.params(), self.standardise(contexts), self.shapes(), self.bound, self.guard(contexts))[0]

    def offsets(self) -> np.ndarray:
        """(S,) raw delta of each modulated weight (:func:`modulate`): ``floor`` times the median non-zero
        normalized base weight, over the feature's normalization scale."""
        sc = np.asarray(self.base.scales, dtype=np.float64)[self.outputs]
        base_n = np.asarray(self.base.theta, dtype=np.float64)[self.outputs] * sc
        pos = base_n[base_n > 0]
        return self.floor * (float(np.median(pos)) if len(pos) else 1.0) / sc

    def thetas(self, contexts: np.ndarray) -> np.ndarray:
        """(n, K) float32 raw weights of cycles with these (n, X) raw contexts; rows equal theta_0 exactly where the
        modulation is zero."""
        h = self.modulation(contexts)
        th = np.tile(self.base.as_array(), (len(h), 1))
        out = self.outputs
        th[:, out] = modulate(th[:, out].astype(np.float64), self.offsets(), h).astype(np.float32)
        return th

    def shapes(self) -> tuple[tuple[int, ...], ...]:
        return (self.w1.shape, self.b1.shape, self.w2.shape, self.b2.shape)

    def params(self) -> np.ndarray:
        """The network's parameters as one flat float64 vector (w1, b1, w2, b2)."""
        return np.concatenate([self.w1.ravel(), self.b1, self.w2.ravel(), self.b2])

    def with_params(self, flat: np.ndarray) -> SituationalModel:
        w1, b1, w2, b2 = unflatten(flat, self.shapes())
        return dataclasses.replace(self, w1=w1, b1=b1, w2=w2, b2=b2)

    def to_toml(self) -> str:
        """The model file (docs/formats.md): the base reward as a weights file has it, then the model."""
        fmt = lambda v: repr(float(v))  # noqa: E731
        row = lambda a: "[" + ", ".join(fmt(v) for v in a) + "]"  # noqa: E731
        lines = [f"# {self.name}"] if self.name else []
        lines += [
            "[model]",
            f'format = "{FORMAT}"',
            f"version = {VERSION}",
            f"hidden = {self.w1.shape[0]}",
            f"bound = {fmt(self.bound)}",
            f"floor = {fmt(self.floor)}",
            f"reach = {fmt(self.reach)}",
            "",
            self.base.to_toml().rstrip(),
            "",
            "[contexts]  # name = [mean, standard deviation, smallest, largest] over the training cars, raw units",
        ]
        lo = self.lo if self.lo is not None else np.full(X, -PARAM_MAX)
        hi = self.hi if self.hi is not None else np.full(X, PARAM_MAX)
        rows = zip(CONTEXT_NAMES, self.mean, self.std, lo, hi, strict=True)
        lines += [f"{n} = [{fmt(m)}, {fmt(s)}, {fmt(a)}, {fmt(b)}]" for n, m, s, a, b in rows]
        lines += ["", "[network]  # h = bound tanh((w2 tanh(w1 x + b1) + b2) / bound), x standardised"]
        lines.append("w1 = [\n" + ",\n".join("  " + row(r) for r in self.w1) + ",\n]")
        lines.append(f"b1 = {row(self.b1)}")
        lines.append("w2 = [\n" + ",\n".join("  " + row(r) for r in self.w2) + ",\n]")
        lines.append(f"b2 = {row(self.b2)}")
        return "\n".join(lines) + "\n"


def new_model(
    base: Weights, contexts: np.ndarray, seed: int = 0, hidden: int = HIDDEN, name: str = "", floor: float = FLOOR
):
    """A model with zero modulation over ``base``: standardisation from the (n, X) training contexts, the first
    layer drawn from the seed (scaled 1 / sqrt(X)), the last layer zero."""
    c = np.asarray(contexts, dtype=np.float64).reshape(-1, X)
    mean = c.mean(axis=0) if len(c) else np.zeros(X)
    std = c.std(axis=0) if len(c) else np.ones(X)
    std = np.where(std > 1e-6, std, 1.0)
    lo, hi = (c.min(axis=0), c.max(axis=0)) if len(c) else (None, None)
    rng = np.random.default_rng([seed, 4242])
    s = len(base.names)
    return SituationalModel(
        base,
        mean,
        std,
        rng.normal(0.0, 1.0 / math.sqrt(X), (hidden, X)),
        np.zeros(hidden),
        np.zeros((s, hidden)),
        np.zeros(s),
        BOUND,
        floor,
        name,
        lo,
        hi,
    )


def unflatten(flat: np.ndarray, shapes) -> list[np.ndarray]:
    out, i = [], 0
    for sh in shapes:
        n = int(np.prod(sh))
        out.append(np.asarray(flat[i : i + n], dtype=np.float64).reshape(sh))
        i += n
    return out


def forward(flat: np.ndarray, xs: np.ndarray, shapes, bound: float, guard: np.ndarray | None = None):
    """h (n, S) of standardised contexts ``xs`` (n, X), each row times its ``guard`` (n,) share
    (SituationalModel.guard; None: 1), and what :func:`backward` needs."""
    w1, b1, w2, b2 = unflatten(flat, shapes)
    a = np.tanh(xs @ w1.T + b1)
    z = a @ w2.T + b2
    t = np.tanh(z / bound)
    g = np.ones((len(xs), 1)) if guard is None else np.asarray(guard, dtype=np.float64).reshape(-1, 1)
    return bound * t * g, (xs, a, t, w2, g)


def backward(cache, dh: np.ndarray) -> np.ndarray:
    """The flat gradient of a scalar with respect to the parameters, given its gradient ``dh`` (n, S) w.r.t. h."""
    xs, a, t, w2, g = cache
    dz = dh * g * (1.0 - t * t)
    dw2, db2 = dz.T @ a, dz.sum(axis=0)
    du = (dz @ w2) * (1.0 - a * a)
    dw1, db1 = du.T @ xs, du.sum(axis=0)
    return np.concatenate([dw1.ravel(), db1, dw2.ravel(), db2])


def modulate(theta0: np.ndarray, delta: np.ndarray, h: np.ndarray) -> np.ndarray:
    """theta_c = max(theta_0 e^h + delta (e^h - 1), 0): theta_0 itself where h = 0 (bit for bit: e^0 = 1), scaled
    by e^h where theta_0 >> delta, and able to grow from 0 (up to delta (e^bound - 1)) where theta_0 is 0."""
    e = np.exp(h)
    return np.maximum(theta0 * e + delta * (e - 1.0), 0.0)


def load_reward(path: str | Path) -> Weights | SituationalModel:
    """A reward file: linear weights (``[weights]``) or a situational model (``[model]``, docs/formats.md)."""
    data = read_toml(path)
    if "model" not in data:
        from drive_irl.config import load_weights

        return load_weights(path)
    return model_from_tables(data, path)


def _array(v, path, key: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"expected an array of numbers of shape {shape}", path, key) from None
    if a.shape != shape:
        raise ConfigError(f"has shape {a.shape}, expected {shape}", path, key)
    if not np.all(np.isfinite(a)) or np.any(np.abs(a) > PARAM_MAX):
        raise ConfigError(f"values must be finite and within +-{PARAM_MAX:g}", path, key)
    return a


def model_from_tables(data: dict, path: str | Path) -> SituationalModel:
    """A SituationalModel from a parsed model file; any problem is one ConfigError naming the file and the key."""
    unknown = sorted(set(data) - {"model", "weights", "normalization", "contexts", "network"})
    if unknown:
        raise ConfigError(
            f"unknown section(s) {', '.join(unknown)}; allowed: model, weights, normalization, contexts, network", path
        )
    m = data["model"]
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise ConfigError(f'[model] format must be "{FORMAT}"', path, "[model] format")
    if m.get("version") != VERSION:
        raise ConfigError(
            f"version {m.get('version')!r} is not supported; this tool reads version {VERSION}", path, "[model] version"
        )
    extra = sorted(set(m) - {"format", "version", "hidden", "bound", "floor", "reach"})
    if extra:
        raise ConfigError(
            f"unknown key(s) {', '.join(extra)}; allowed: format, version, hidden, bound, floor, reach", path, "[model]"
        )
    hidden, bound = m.get("hidden"), m.get("bound", BOUND)
    floor, reach = m.get("floor", FLOOR), m.get("reach", REACH)
    if isinstance(floor, bool) or not isinstance(floor, int | float) or not 0.0 <= float(floor) <= 10.0:
        raise ConfigError(f"expected a number in [0, 10], got {floor!r}", path, "[model] floor")
    if isinstance(reach, bool) or not isinstance(reach, int | float) or not 0.0 < float(reach) <= 100.0:
        raise ConfigError(f"expected a number in (0, 100], got {reach!r}", path, "[model] reach")
    if isinstance(hidden, bool) or not isinstance(hidden, int) or not 1 <= hidden <= 256:
        raise ConfigError(f"expected an integer 1 to 256, got {hidden!r}", path, "[model] hidden")
    if isinstance(bound, bool) or not isinstance(bound, int | float) or not 0.0 < float(bound) <= 10.0:
        raise ConfigError(f"expected a number in (0, 10], got {bound!r}", path, "[model] bound")
    base = weights_from_tables(data, path)
    if base.scales is None:
        raise ConfigError("a model's base reward needs its [normalization] scales", path, "[normalization]")
    ctx = data.get("contexts")
    if not isinstance(ctx, dict):
        raise ConfigError(
            "missing table [contexts] (name = [mean, standard deviation, smallest, largest])", path, "[contexts]"
        )
    if tuple(ctx) != CONTEXT_NAMES:
        missing = [n for n in CONTEXT_NAMES if n not in ctx]
        other = [n for n in ctx if n not in CONTEXT_NAMES]
        what = f"unknown {', '.join(other)}" if other else f"missing {', '.join(missing)}" if missing else "order"
        raise ConfigError(f"the contexts must be {', '.join(CONTEXT_NAMES)} in this order ({what})", path, "[contexts]")
    stats = np.stack([_array(ctx[n], path, f"[contexts] {n}", (4,)) for n in CONTEXT_NAMES])
    for bad, what in ((stats[:, 1] <= 0, "the standard deviation must be > 0"),
                      (stats[:, 2] > stats[:, 3], "the smallest value must not exceed the largest")):  # fmt: skip
        if np.any(bad):
            raise ConfigError(what, path, f"[contexts] {CONTEXT_NAMES[int(np.flatnonzero(bad)[0])]}")
    net = data.get("network")
    if not isinstance(net, dict):
        raise ConfigError("missing table [network]", path, "[network]")
    extra = sorted(set(net) - {"w1", "b1", "w2", "b2"})
    if extra:
        raise ConfigError(f"unknown key(s) {', '.join(extra)}; allowed: w1, b1, w2, b2", path, "[network]")
    s = len(base.names)
    shapes = {"w1": (hidden, X), "b1": (hidden,), "w2": (s, hidden), "b2": (s,)}
    arr = {k: _array(net.get(k), path, f"[network] {k}", sh) for k, sh in shapes.items()}
    return SituationalModel(
        base, stats[:, 0], stats[:, 1], arr["w1"], arr["b1"], arr["w2"], arr["b2"], float(bound), float(floor),
        Path(path).stem, stats[:, 2], stats[:, 3], float(reach),
    )  # fmt: skip


def write_model(model: SituationalModel, path: str | Path) -> None:
    """The model file, atomically (temporary name, then rename)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    try:
        tmp.write_text(model.to_toml())
        tmp.replace(p)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write: {e.strerror}", p) from None


def is_situational(w) -> bool:
    return isinstance(w, SituationalModel)


def drive_thetas(w, builders, sc, drive, times, own_id: str | None) -> np.ndarray:
    """(n, K) float32 weights of the cycles starting at ``times`` along a drive on scenario ``sc``: theta_0 for
    linear weights, each cycle's own for a situational model (its contexts from ``builders(sc)``, a
    world.context.ContextBuilder; :func:`context_builders`)."""
    if not is_situational(w):
        return np.tile(w.as_array(), (len(np.atleast_1d(times)), 1))
    return w.thetas(builders(sc).contexts(drive, times, own_id))


def closed_loop_weights(w, builder, own_id: str | None):
    """What planner_warp.mpc.drive_closed_loop takes as ``weights``: theta_0 (K,) for linear weights; for a
    situational model a function giving each cycle the weights of its context, from the states the loop drove so
    far and the other vehicles as they drove (``builder``: a world.context.ContextBuilder of the scenario)."""
    if not is_situational(w):
        return w.as_array()

    def of(t: float, rows: list, vehicles) -> np.ndarray:
        # the rows of the last HISTORY_S (what a context reads), not the whole drive so far: each cycle costs
        # the same however long the drive has been
        r = np.asarray(rows[bisect.bisect_left(rows, t - HISTORY_S, key=lambda row: row[0]) :] or rows[-1:])
        keep = np.concatenate([[True], np.diff(r[:, 0]) > 1e-9])  # strictly increasing times
        r = r[keep]
        drive = {"t": r[:, 0], "x": r[:, 1], "y": r[:, 2], "yaw": r[:, 3], "v": r[:, 4], "a": r[:, 5]}
        return w.thetas(builder.contexts(drive, [min(t, float(r[-1, 0]))], own_id, vehicles))[0]

    return of


def context_builders(cfg: Config):
    """A cache of world.context.ContextBuilder by scenario (one per scenario object)."""
    from drive_irl.world.context import ContextBuilder  # (its map is rasterized on first use)

    cache: dict[int, ContextBuilder] = {}

    def get(sc):
        b = cache.get(id(sc))
        if b is None:
            b = cache[id(sc)] = ContextBuilder(sc, cfg)
        return b

    return get
