"""Training: path-integral MaxEnt IRL with experience replay over replay buffers (method.md section 6)."""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drive_irl.config import WEIGHT_MAX, TrainConfig, Weights, load_train_config, set_mask, table_toml
from drive_irl.errors import InputError
from drive_irl.layout import FEATURE_NAMES, K

from .buffer import Buffer
from .maxent import Adam, Batch, cycle_stats, fisher_diagonal, gradient, padded_blocks, sub_batch

HISTORY_COLUMNS = (
    "epoch",
    "train_evd",
    "train_ed",
    "train_ll",
    "val_evd",
    "val_ed",
    "val_ll",
    "grad_norm",
    "train_cycles",
    "val_cycles",
    "train_evd_abs",
    "val_evd_abs",
    "evd_abs_change",
    "stale_epochs",
    "train_od",
    "val_od",
)
"""train_evd / val_evd: the mean over cycles of the signed EVD (method.md section 7, the paper's Eq. EVD); at the
likelihood optimum its mean weighted by the demonstrations per cycle is zero (the gradient's condition, also with
the non-negativity projection). *_evd_abs: the mean of its per-cycle magnitude, which need not go to zero.
evd_abs_change: train_evd_abs minus the previous epoch's; stale_epochs: epochs since the training log-likelihood last
rose by TrainConfig.min_ll_gain (the patience counter of the stopping rule). train_od / val_od: the mean distance
to the human of each cycle's optimal policy among its recorded set under the epoch's weights (what `evaluate`
scores after planning anew; ED is its expectation under the MaxEnt distribution, which training lowers even where
the optimal policy moves away)."""


@dataclass
class CycleSet:
    """Cycles with a demonstration, contiguous: features (P, K), distance (P,) [m, time-averaged]."""

    features: np.ndarray
    distance: np.ndarray
    starts: np.ndarray  # (C,)
    counts: np.ndarray  # (C,)
    demo_rows: np.ndarray  # (D,) absolute rows
    demo_cycle: np.ndarray  # (D,)
    padded: np.ndarray | None = None  # (C, K, n) the features padded to one shape (maxent.Batch.padded)
    padded_distance: np.ndarray | None = None  # (C, n)

    @property
    def n(self) -> int:
        return len(self.starts)

    def all(self) -> Batch:
        return Batch(
            self.features,
            self.distance,
            self.starts,
            self.demo_rows,
            self.demo_cycle,
            self.padded,
            self.padded_distance,
        )

    def batch(self, c0: int, c1: int) -> Batch:
        """Cycles c0 .. c1-1 as a Batch (views, no copies of the features)."""
        return sub_batch(self.all(), c0, c1)


def collect_cycles(buffers: list[Buffer]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, str]]:
    """(features, time-averaged distance, demo indices, car) of every cycle with a valid demonstration."""
    out = []
    for b in buffers:
        h = b.horizon_s
        out += [
            (f, d / h, di, car) for (f, d, di), car in zip(b.valid_cycles(), b.cycle_cars(), strict=True) if len(di)
        ]
    return out


def split_by_car(cycles: list, val_fraction: float, seed: int, tag: int = 0) -> tuple[list[int], list[int]]:
    """Indices of training and validation cycles: whole cars (demonstrations) go to validation, never single
    cycles (a car's cycles 0.2 s apart share most of their horizon), about ``val_fraction`` of the cycles; no
    validation with fewer than 2 cars."""
    cars = sorted({c[3] for c in cycles})
    if len(cars) < 2 or val_fraction <= 0:
        return list(range(len(cycles))), []
    order = np.random.default_rng([seed, 7919, tag]).permutation(len(cars))
    size = {}
    for c in cycles:
        size[c[3]] = size.get(c[3], 0) + 1
    val, n = set(), 0
    for i in order[:-1]:  # at least one car stays for training
        if n >= val_fraction * len(cycles):
            break
        val.add(cars[i])
        n += size[cars[i]]
    return [i for i, c in enumerate(cycles) if c[3] not in val], [i for i, c in enumerate(cycles) if c[3] in val]


def has_validation(buffers: list[Buffer], validation: list[Buffer] | None, cfg: TrainConfig) -> bool:
    """Whether training holds validation cycles to choose on (as :func:`train_once` finds them)."""
    if validation:
        return bool(collect_cycles(validation))
    return bool(split_by_car(collect_cycles(buffers), cfg.val_fraction, cfg.seed)[1])


def padded_width(cycles: list, padding_max: float) -> int:
    """The padded block's width n (the largest cycle), or 0 where the cycles are too unlike in size for one
    block (it would take more than ``padding_max`` times the memory of their policies)."""
    counts = [len(c[1]) for c in cycles]
    if not counts:
        return 0
    n = max(counts)
    return 0 if len(counts) * n > padding_max * sum(counts) else n


def make_cycle_set(cycles: list, scales: np.ndarray) -> CycleSet:
    if not cycles:
        return CycleSet(
            np.zeros((0, K)),
            np.zeros(0),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
        )
    counts = np.array([len(c[1]) for c in cycles], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    feats = np.empty((int(counts.sum()), K), np.float32)
    for c, r in zip(cycles, starts, strict=True):  # f / scales in float64, rounded to float32, cycle by cycle
        np.divide(c[0], scales, out=feats[r : r + len(c[0])], casting="same_kind")
    dist = np.concatenate([c[1] for c in cycles]).astype(np.float64)
    demo_rows = np.concatenate([starts[i] + c[2] for i, c in enumerate(cycles)]).astype(np.int64)
    demo_cycle = np.concatenate([np.full(len(c[2]), i) for i, c in enumerate(cycles)]).astype(np.int64)
    n = padded_width(cycles, PADDING_MAX)
    if not n:  # cycles too unlike: segments instead
        return CycleSet(feats, dist, starts, counts, demo_rows, demo_cycle)
    return CycleSet(feats, dist, starts, counts, demo_rows, demo_cycle, *padded_blocks(feats, dist, starts))


class HostCycles:
    """A training's cycle set in NumPy (:class:`CycleSet`) with the operations training runs on it; the twin of
    irl.device.DeviceCycles (the same methods on a GPU)."""

    def __init__(self, cycles: list, scales: np.ndarray):
        self.cs = make_cycle_set(cycles, scales)
        self.n = self.cs.n

    def stats(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        return cycle_stats(theta, self.cs.all())

    def fisher_diagonal(self, theta: np.ndarray) -> np.ndarray:
        return fisher_diagonal(theta, self.cs.all())

    def epoch(self, theta, opt: Adam, pairs, l2: float, mask: np.ndarray, nonnegative: bool):
        """Adam ascent steps over the mini-batches ``pairs`` (cycles c0 .. c1 - 1 each, in order): the new weights
        and the sum of each step's gradient x its cycles."""
        gsum = np.zeros(K)
        for c0, c1 in pairs:
            g = gradient(theta, self.cs.batch(c0, c1))[0]
            g = (g - l2 * theta) * mask  # ascent on the log-likelihood less l2 / 2 |theta|^2
            gsum += g * (c1 - c0)
            theta = opt.step(theta, g, nonnegative)
        return theta, gsum

    def epochs(self, thetas: np.ndarray, opts: list, pairs, l2s, mask: np.ndarray, nonnegative: bool):
        """:meth:`epoch` for each of S weight vectors in turn ((S, K) ``thetas``, an Adam and a prior strength
        each; irl.device.DeviceCycles.epochs runs them side by side): ((S, K) weights, (S, K) gradient sums)."""
        out = [self.epoch(th, o, pairs, l2, mask, nonnegative) for th, o, l2 in zip(thetas, opts, l2s, strict=True)]
        return np.stack([th for th, _ in out]), np.stack([g for _, g in out])


def cycle_set(cycles: list, scales: np.ndarray, device: str, base=None):
    """The cycles as training runs on them: on a GPU (:func:`on_device`) where ``device`` is one, else in
    NumPy (:class:`HostCycles`). ``base``: the set of the list's first cycles (a re-recording's cycles join
    it)."""
    if device.startswith("cuda") and cycles:
        return on_device(cycles, scales, device, base)
    return HostCycles(cycles, scales)


PADDING_MAX = 2.0
"""a cycle set is padded to its largest cycle (maxent.Batch.padded) unless that takes more than this many times
the memory of its policies"""


def feature_scales(cycles: list) -> np.ndarray:
    """Per-feature normalization: the mean magnitude over all policies of the buffers (1 where a feature is 0)."""
    tot = np.zeros(K)
    n = 0
    for f, *_ in cycles:
        tot += np.abs(f).sum(axis=0)
        n += len(f)
    s = tot / max(n, 1)
    return np.where(s > 1e-9, s, 1.0)


@dataclass
class TrainResult:
    weights: Weights
    history: list[dict] = field(default_factory=list)
    interrupted: bool = False
    evd_reduction: float = float("nan")
    """1 - |mean signed EVD| at the end / at epoch 0"""
    ed_reduction: float = float("nan")
    evd_abs_reduction: float = float("nan")
    """1 - mean |EVD| at the end / at epoch 0"""
    rerecords: int = 0
    chosen_epoch: int = 0
    """the epoch whose weights ``weights`` are: the lowest validation ED (the last epoch without validation)"""
    stop_reason: str = ""
    """why training ended: the stopping rule that fired, the epoch limit, or an interruption"""
    l2: float = 0.0
    """the strength of the L2 prior the weights were learned under"""
    prior_search: list[tuple[float, float]] = field(default_factory=list)
    """(strength, validation ED of its chosen epoch) of every strength tried (empty: none searched)"""
    fisher: dict[str, float] = field(default_factory=dict)
    """per learned feature: the Fisher information per demonstration at the chosen weights (normalized space)"""
    unidentified: list[str] = field(default_factory=list)
    """learned features the training data hardly fix (Fisher information < UNIDENTIFIED of the median)"""


def chosen_line(res) -> str:
    """Which epoch's weights a training kept, and why."""
    if not res.history or not res.history[-1]["val_cycles"]:
        return "weights of the last epoch (no car held out for validation)"
    return f"weights of epoch {res.chosen_epoch} (lowest validation ED)"


@dataclass
class TrainingSets:
    """The cycles of a training's buffers, normalized and split into training and validation cycles, as every
    run of a prior search uses them (built once, read only)."""

    scales: np.ndarray
    train_cycles: list
    val_cars: set
    tr: HostCycles
    """the training cycles (on a GPU: irl.device.DeviceCycles)"""
    va: HostCycles
    device: str

    @staticmethod
    def of(buffers, validation, cfg: TrainConfig, device: str = "cpu", scales: np.ndarray | None = None):
        cycles = collect_cycles(buffers)
        if not cycles:
            raise InputError(
                "the buffers hold no cycle with a valid demonstration (every human drive was out of the "
                "planner's reach, or the buffers are empty); nothing to learn from"
            )
        scales = feature_scales(cycles) if scales is None else scales
        held_out = collect_cycles(validation) if validation else None
        if held_out is not None:
            shared = {c[3] for c in held_out} & {c[3] for c in cycles}
            if shared:
                raise InputError(
                    f"{len(shared)} car(s) are in both the training and the validation buffers, e.g. {min(shared)}"
                )
        if held_out is None:
            held_out = [cycles[i] for i in split_by_car(cycles, cfg.val_fraction, cfg.seed)[1]]
        val_cars = {c[3] for c in held_out}
        train_cycles = [c for c in cycles if c[3] not in val_cars]
        tr, va = cycle_set(train_cycles, scales, device), cycle_set(held_out, scales, device)
        return TrainingSets(scales, train_cycles, val_cars, tr, va, device)


def on_device(cycles: list, scales: np.ndarray, device: str, base=None):
    """The cycles uploaded to a GPU (irl.device.DeviceCycles); ``base``, a DeviceCycles of the list's first
    cycles, is copied there and only the rest uploaded."""
    from .device import DeviceCycles

    return DeviceCycles(cycles, scales, device, base if isinstance(base, DeviceCycles) else None)


def _metrics(theta_n: np.ndarray, cs: HostCycles) -> tuple[float, float, float, float, float]:
    """Mean signed EVD, mean ED, log-likelihood per demonstration, mean |EVD|, mean distance of the optimal
    policy (``cs``: a HostCycles or a DeviceCycles)."""
    if cs.n == 0:
        return float("nan"), float("nan"), float("nan"), float("nan"), float("nan")
    st = cs.stats(theta_n)
    return (
        float(st["evd"].mean()),
        float(st["ed"].mean()),
        float(st["ll"].sum() / max(st["m"].sum(), 1)),
        float(st["evd_abs"].mean()),
        float(st["od"].mean()),
    )


def _reduction(first: float, last: float) -> float:
    return 1.0 - last / first if first > 0 else float("nan")


def write_history(path: Path, rows: list[dict], columns: tuple[str, ...] = HISTORY_COLUMNS) -> None:
    """history.csv (these columns, floats to 6 significant digits), atomically."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in columns})
    tmp.replace(path)


def read_history(path: Path) -> list[dict]:
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for r in rows:
        # files of older versions lack the *_evd_abs columns: nan
        out.append(
            {
                k: (int(float(r[k])) if k in ("epoch", "train_cycles", "val_cycles") else float(r.get(k) or "nan"))
                for k in HISTORY_COLUMNS
            }
        )  # older files: new columns nan
    return out


def save_checkpoint(
    out_dir: Path,
    epoch: int,
    theta: np.ndarray,
    opt: Adam,
    scales: np.ndarray,
    best: tuple[int, np.ndarray],
    l2: float = 0.0,
    rerecorded: list[np.ndarray] | None = None,
) -> None:
    """``rerecorded``: the learned weights (not normalized) each re-recording so far was played under."""
    tmp = out_dir / "checkpoint.tmp.npz"
    zeros = np.zeros_like(theta)
    np.savez(
        tmp,
        epoch=epoch,
        theta=theta,
        best_epoch=best[0],
        best_theta=best[1],
        m=opt.m if opt.m is not None else zeros,
        v=opt.v if opt.v is not None else zeros,
        t=opt.t,
        scales=scales,
        l2=l2,
        rerecorded=np.asarray(rerecorded or [], dtype=np.float64).reshape(-1, K),
    )
    tmp.replace(out_dir / "checkpoint.npz")


def load_checkpoint(out_dir: Path) -> dict:
    try:
        with np.load(out_dir / "checkpoint.npz") as z:
            ck = {k: z[k] for k in ("epoch", "theta", "m", "v", "t", "scales")}
            ck["best_epoch"] = z["best_epoch"] if "best_epoch" in z else ck["epoch"]
            ck["best_theta"] = z["best_theta"] if "best_theta" in z else ck["theta"]
            ck["l2"] = float(z["l2"]) if "l2" in z else 0.0
            ck["rerecorded"] = z["rerecorded"] if "rerecorded" in z else np.zeros((0, K))
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"unreadable checkpoint: {e}", out_dir / "checkpoint.npz") from None
    if ck["theta"].shape != (K,) or not np.all(np.isfinite(ck["theta"])):
        raise InputError("checkpoint holds no valid weights", out_dir / "checkpoint.npz")
    if not (out_dir / "history.csv").is_file():
        raise InputError("history.csv is missing beside the checkpoint", out_dir)
    return ck


def write_weights(path: Path, w: Weights) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(w.to_toml())
    tmp.replace(path)


RESUME_MAY_CHANGE = ("epochs", "patience", "min_ll_gain", "grad_tol")
"""[train] keys a resumed training may change (when to stop); every other key must be the first run's"""


def write_train_config(path: Path, cfg: TrainConfig) -> None:
    """train.toml beside the weights: the [train] table this training ran with (loadable by --train-config)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(table_toml("train", cfg)) + "\n")
    tmp.replace(path)


def check_resume_config(out_dir: Path, cfg: TrainConfig) -> None:
    """A resumed training must keep the first run's settings (else it would not equal an uninterrupted one)."""
    path = out_dir / "train.toml"
    if not path.is_file():
        return  # written by an older version
    first = load_train_config(path)
    for k, v in dataclasses.asdict(first).items():
        if k not in RESUME_MAY_CHANGE and getattr(cfg, k) != v:
            raise InputError(f"cannot resume: [train] {k} was {v!r}, now {getattr(cfg, k)!r}", path)


def stale_epochs(history: list[dict], min_gain: float) -> int:
    """Epochs since the training log-likelihood last rose by more than ``min_gain`` above its best so far; the
    count starts again where the training cycles changed (a re-recording added policy sets: another
    likelihood)."""
    best, stale = -math.inf, 0
    for i, r in enumerate(history):
        grew = i > 0 and r["train_cycles"] != history[i - 1]["train_cycles"]
        if grew or r["train_ll"] > best + min_gain:
            best, stale = r["train_ll"], 0
        else:
            stale += 1
    return stale


def last_rerecord_epoch(cfg: TrainConfig) -> int:
    """The epoch before which the last re-recording of the schedule runs (0: none)."""
    every = cfg.rerecord_every
    return 0 if every <= 0 or cfg.epochs <= every else 1 + ((cfg.epochs - 1) // every) * every


def stop_reason(history: list[dict], cfg: TrainConfig) -> str:
    """The stopping rule after the last epoch of ``history`` ('' to go on): the epoch's mean gradient norm below
    grad_tol, or no rise of the log-likelihood by min_ll_gain for ``patience`` epochs (cf. imitation's
    ``grad_l2_eps`` and ``linf_eps`` in mce_irl); with re-recording (cfg.rerecord_every), neither before the
    schedule's last re-recording."""
    h = history[-1]
    if h["epoch"] == 0:
        return ""
    if h["epoch"] < last_rerecord_epoch(cfg):
        return ""
    if h["grad_norm"] < cfg.grad_tol:
        return f"converged: gradient norm {h['grad_norm']:.3g} < grad_tol {cfg.grad_tol:g}"
    if cfg.patience and h["stale_epochs"] >= cfg.patience:
        return (
            f"converged: log-likelihood rose by less than {cfg.min_ll_gain:g} per demonstration in "
            f"{cfg.patience} epochs"
        )
    if h["epoch"] >= cfg.epochs:
        return f"epoch limit ({cfg.epochs})"
    return ""


UNIDENTIFIED = 0.01
"""a learned feature whose Fisher information is below this share of the median feature's is reported as not
identified by the data (its weight rests on the prior)"""


def check_finite(theta_n: np.ndarray, scales: np.ndarray, epoch: int, gnorm: float, out_dir: Path | None) -> None:
    """A one-line error where training diverged (weights not finite or beyond WEIGHT_MAX) at ``epoch``."""
    learned = theta_n / scales
    if not (
        np.all(np.isfinite(learned)) and np.all(np.abs(learned) <= WEIGHT_MAX) and (epoch == 0 or np.isfinite(gnorm))
    ):
        where = f"; {out_dir} keeps epoch {epoch - 1}" if out_dir is not None else ""
        raise InputError(
            f"training diverged at epoch {epoch} (weights beyond {WEIGHT_MAX:g} or not finite){where}; "
            "lower the learning rate"
        )


def append_history(history: list[dict], theta_n: np.ndarray, tr, va, epoch: int, gnorm: float, cfg: TrainConfig):
    """The row of history.csv for ``epoch`` (the metrics of the training and validation cycles under theta_n),
    appended to ``history``."""
    t_evd, t_ed, t_ll, t_abs, t_od = _metrics(theta_n, tr)
    v_evd, v_ed, v_ll, v_abs, v_od = _metrics(theta_n, va)
    history.append(
        {
            "epoch": epoch,
            "train_evd": t_evd,
            "train_ed": t_ed,
            "train_ll": t_ll,
            "val_evd": v_evd,
            "val_ed": v_ed,
            "val_ll": v_ll,
            "grad_norm": gnorm,
            "train_cycles": tr.n,
            "val_cycles": va.n,
            "train_evd_abs": t_abs,
            "val_evd_abs": v_abs,
            "evd_abs_change": float("nan"),
            "stale_epochs": 0.0,
            "train_od": t_od,
            "val_od": v_od,
        }
    )
    if len(history) > 1:
        history[-1]["evd_abs_change"] = t_abs - history[-2]["train_evd_abs"]
    history[-1]["stale_epochs"] = float(stale_epochs(history, cfg.min_ll_gain))


def epoch_pairs(n: int, cfg: TrainConfig, epoch: int) -> list[tuple[int, int]]:
    """The mini-batches (cycles c0 .. c1 - 1) of ``epoch`` over n training cycles, in the order they are taken:
    from the epoch's own RNG (seeded by cfg.seed and the epoch), whatever ran before."""
    bs = cfg.batch_size
    rng = np.random.default_rng([cfg.seed, epoch])
    nb = max(1, math.ceil(n / bs))
    off = int(rng.integers(0, bs)) if n > bs else 0
    bounds = sorted({0, n, *[min(n, off + k * bs) for k in range(nb + 1)]})
    pairs = list(zip(bounds[:-1], bounds[1:], strict=True))
    return [pairs[j] for j in rng.permutation(len(pairs))]


def search_side_by_side(
    init: Weights, cfg: TrainConfig, strengths: tuple[float, ...], sets: TrainingSets, name: str, progress=None
) -> tuple[list[tuple[float, float]], TrainResult | None]:
    """The prior search's runs, each as :func:`train_once` would train it on ``sets`` without re-recording or
    files, all in one loop over epochs: every epoch's mini-batches are the same for all, so one
    ``epochs`` call of the training cycles steps every strength still training (on a GPU side by side, in one
    set of launches). Returns ((strength, validation ED of its chosen epoch) each, None) or, where it was
    interrupted, (the strengths' pairs so far, the first strength's TrainResult so far)."""
    cfg = dataclasses.replace(cfg, l2_search=False, rerecord_every=0)
    runs = [dataclasses.replace(cfg, l2=l2) for l2 in strengths]
    scales, tr, va = sets.scales, sets.tr, sets.va
    mask = set_mask(init.feature_set).astype(np.float64)
    theta0 = np.asarray(init.theta, dtype=np.float64) * scales * mask
    thetas = [theta0.copy() for _ in runs]
    opts = [Adam(cfg.learning_rate) for _ in runs]
    histories: list[list[dict]] = [[] for _ in runs]
    best = [0 for _ in runs]
    best_theta = [theta0.copy() for _ in runs]
    going = list(range(len(runs)))

    def log(i: int, epoch: int, gnorm: float) -> None:
        check_finite(thetas[i], scales, epoch, gnorm, None)
        append_history(histories[i], thetas[i], tr, va, epoch, gnorm, runs[i])
        h = histories[i]
        if va.n == 0 or epoch == 0 or h[-1]["val_ed"] < h[best[i]]["val_ed"]:
            best[i], best_theta[i] = epoch, thetas[i].copy()

    for i in going:
        log(i, 0, float("nan"))
    first = None
    try:
        for epoch in range(1, cfg.epochs + 1):
            if not going:
                break
            pairs = epoch_pairs(tr.n, cfg, epoch)
            th, gs = tr.epochs(
                np.stack([thetas[i] for i in going]),
                [opts[i] for i in going],
                pairs,
                [runs[i].l2 for i in going],
                mask,
                cfg.nonnegative,
            )
            for j, i in enumerate(going):
                thetas[i] = th[j]
                log(i, epoch, float(np.linalg.norm(gs[j] / max(tr.n, 1))))
            if progress:
                progress(epoch, cfg.epochs)
            going = [i for i in going if not stop_reason(histories[i], runs[i])]
    except KeyboardInterrupt:
        w = Weights.from_array(best_theta[0] / scales, scales, name, init.feature_set)
        first = TrainResult(w, histories[0], True, chosen_epoch=best[0], stop_reason="interrupted", l2=strengths[0])
    return [(l2, histories[i][best[i]]["val_ed"]) for i, l2 in enumerate(strengths)], first


def prior_strengths(cfg: TrainConfig) -> tuple[float, ...]:
    """The L2 strengths a training tries: cfg.l2 alone, or 0, l2 / 10, l2, 10 l2 with l2_search."""
    if not cfg.l2_search or cfg.l2 == 0:
        return (cfg.l2,)
    return (0.0, cfg.l2 / 10, cfg.l2, cfg.l2 * 10)


def train(
    buffers: list[Buffer],
    init: Weights,
    cfg: TrainConfig | None = None,
    out_dir: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    rerecord: Callable[[Weights], list[Buffer]] | None = None,
    name: str = "irl",
    resume: bool = False,
    validation: list[Buffer] | None = None,
    device: str = "cpu",
) -> TrainResult:
    """Learn reward weights from buffers (:func:`train_once`) with an L2 prior whose strength is chosen among
    :func:`prior_strengths` by the lowest validation ED of each run's chosen epoch. The configured strength
    trains first, into ``out_dir``; the others train in memory, and where one of them wins it is trained again
    into ``out_dir`` (the same seed gives the same weights). With ``rerecord`` the strengths are compared on the
    buffers as given (in memory, without re-recording) and the winner alone trains with re-recording, into
    ``out_dir``. An interruption keeps the last complete files; prior.csv lists every strength tried. Resuming
    continues the strength out_dir's checkpoint was written under. Without validation cycles nothing is
    searched: the configured strength stays."""
    cfg = cfg or TrainConfig()
    if not cfg.rerecord_every:
        rerecord = None
    strengths = prior_strengths(cfg)
    strengths = (cfg.l2, *[x for x in strengths if x != cfg.l2])
    if resume and out_dir is not None and (out_dir / "checkpoint.npz").is_file():
        was = load_checkpoint(out_dir)["l2"]
        if was != cfg.l2 or rerecord is not None:  # the search had finished and its winner was training: finish
            strengths = (was,)
    n = len(strengths)
    search_first = rerecord is not None and n > 1 and has_validation(buffers, validation, cfg)
    """compare the strengths without re-recording, then train the winner with it"""
    runs = n + 1 if search_first else n

    sets = None if resume else TrainingSets.of(buffers, validation, cfg, device)
    """every run's cycles (a resumed run builds its own, with its checkpoint's scales)"""

    def run(i: int, l2: float, where: Path | None, rerec=rerecord) -> TrainResult:
        def prog(e: int, total: int) -> None:
            if progress:
                progress(min(i, runs - 1) * total + e, runs * total)

        one = dataclasses.replace(cfg, l2=l2, l2_search=False)
        again = resume and i == 0
        return train_once(
            buffers, init, one, where, prog, rerec, name, again, validation, cfg, device, None if again else sets
        )

    if search_first and not resume:  # the strengths side by side, then the winner with re-recording
        tried, stopped = search_side_by_side(
            init, cfg, strengths, sets, name, progress and (lambda e, total: progress(n * e, runs * total))
        )
        if stopped is not None:
            return stopped
        if math.isnan(tried[0][1]):
            return run(n, strengths[0], out_dir)
        best = min(tried, key=lambda t: t[1])[0]
        res = run(n, best, out_dir)
        res.prior_search = tried
        write_prior(out_dir, tried, best)
        return res
    res = run(0, strengths[0], out_dir, rerecord)
    tried = [(strengths[0], res.history[res.chosen_epoch]["val_ed"])]
    if res.interrupted or n == 1 or math.isnan(tried[0][1]):  # no validation cycles: nothing to choose on
        return res
    for i, l2 in enumerate(strengths[1:], 1):
        r = run(i, l2, None, rerecord)
        if r.interrupted:
            res.interrupted, res.stop_reason = True, "interrupted"
            return res
        tried.append((l2, r.history[r.chosen_epoch]["val_ed"]))
    best = min(tried, key=lambda t: t[1])[0]
    if best != strengths[0]:
        res = run(n, best, out_dir)
    res.prior_search = tried
    write_prior(out_dir, tried, best)
    return res


def write_prior(out_dir: Path | None, tried: list[tuple[float, float]], best: float) -> None:
    """prior.csv: every strength tried, its validation ED, the chosen one."""
    if out_dir is not None:
        with (out_dir / "prior.csv").open("w") as fh:
            fh.write("l2,val_ed,chosen\n")
            fh.writelines(f"{a:g},{b:.6g},{int(a == best)}\n" for a, b in tried)


def train_once(
    buffers: list[Buffer],
    init: Weights,
    cfg: TrainConfig | None = None,
    out_dir: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    rerecord: Callable[[Weights], list[Buffer]] | None = None,
    name: str = "irl",
    resume: bool = False,
    validation: list[Buffer] | None = None,
    table: TrainConfig | None = None,
    device: str = "cpu",
    sets: TrainingSets | None = None,
) -> TrainResult:  # table: the [train] table asked for (train.toml), where it differs from cfg
    """Learn reward weights from buffers under ``cfg`` (its l2 fixed); writes weights.toml, history.csv and the
    optimizer state (checkpoint.npz) after every epoch, and stops by ``cfg``'s rule (:func:`stop_reason`).
    ``resume`` continues from out_dir's checkpoint: the same buffers and seed give the same weights as an
    uninterrupted run (every epoch draws its mini-batches from its own seeded RNG; the stopping rule reads only
    the history).
    ``rerecord`` re-plays the training demonstrations under given weights: every cfg.rerecord_every epochs
    under the weights chosen so far, its policy sets joining the training cycles (the sets of every reward
    learning passed through, so the learned reward is fitted on policies it plans itself as well as on those
    of the rewards before it); a resumed run re-records under the stored weights first.
    ``validation``: buffers of other cars (a dataset's validation split) to choose the epoch on, instead of
    holding out cfg.val_fraction of the training cars.
    ``device``: on CUDA the cycle sets are uploaded and whole epochs run there (irl/device.py: the same
    figures up to float32 rounding, the same every run; a re-recording uploads only its own cycles); on the CPU
    they run in NumPy. ``sets``: the
    buffers' cycle sets under ``cfg``'s split (:class:`TrainingSets`), where the caller has them."""
    cfg = cfg or TrainConfig()
    if rerecord is None and cfg.rerecord_every:
        cfg = dataclasses.replace(cfg, rerecord_every=0)  # nothing to re-record with: train on the buffers given
    epochs = cfg.epochs
    ckpt = None
    if resume:
        if out_dir is None or not (out_dir / "checkpoint.npz").is_file():
            raise InputError("nothing to resume: no checkpoint.npz in the output directory", out_dir, "--resume")
        ckpt = load_checkpoint(out_dir)
        check_resume_config(out_dir, table or cfg)
        sets = None  # built with the checkpoint's scales
    if sets is None:
        sets = TrainingSets.of(buffers, validation, cfg, device, None if ckpt is None else ckpt["scales"])
    scales, val_cars, tr, va = sets.scales, sets.val_cars, sets.tr, sets.va
    train_cycles = list(sets.train_cycles)  # this run's own: re-recordings join it
    rerecorded: list[np.ndarray] = []
    """the weights each re-recording was played under: its policy sets join the training cycles (the validation
    cars' cycles stay those first recorded, so validation ED compares every epoch on one set)"""

    def add_rerecording(w: np.ndarray) -> None:
        nonlocal tr
        added = collect_cycles(rerecord(Weights.from_array(w, scales, name, init.feature_set)))
        train_cycles.extend(c for c in added if c[3] not in val_cars)
        tr = cycle_set(train_cycles, scales, sets.device, tr)  # on a GPU the cycles so far are copied there
        rerecorded.append(np.asarray(w, dtype=np.float64))
        res.rerecords = len(rerecorded)

    fs = init.feature_set
    mask = set_mask(fs).astype(np.float64)
    """learning moves only the weights of the initial reward's feature set"""
    theta = np.asarray(init.theta, dtype=np.float64) * scales * mask  # the same reward, normalized space
    opt = Adam(cfg.learning_rate)
    res = TrainResult(Weights.from_array(theta / scales, scales, name, fs), l2=cfg.l2)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        write_train_config(out_dir / "train.toml", table or cfg)  # the [train] table asked for
    first = 1
    best = (0, theta.copy())
    """(epoch, normalized weights) chosen on validation so far"""
    if ckpt is not None:
        theta = ckpt["theta"]
        opt.m, opt.v, opt.t = ckpt["m"], ckpt["v"], int(ckpt["t"])
        res.history = read_history(out_dir / "history.csv")[: int(ckpt["epoch"]) + 1]
        first = int(ckpt["epoch"]) + 1
        best = (int(ckpt["best_epoch"]), np.asarray(ckpt["best_theta"], dtype=np.float64))
        if len(ckpt["rerecorded"]) and rerecord is None:
            raise InputError(
                "cannot resume: this training re-recorded its buffers; give the scenarios again", out_dir, "--resume"
            )
        for w in ckpt["rerecorded"]:  # recording is deterministic: the same policy sets as before the stop
            add_rerecording(w)

    def log(epoch: int, gnorm: float) -> None:
        nonlocal best
        check_finite(theta, scales, epoch, gnorm, out_dir)
        append_history(res.history, theta, tr, va, epoch, gnorm, cfg)
        v_ed = res.history[-1]["val_ed"]
        if va.n == 0 or epoch == 0 or v_ed < res.history[best[0]]["val_ed"]:
            best = (epoch, theta.copy())
        res.chosen_epoch = best[0]
        res.weights = Weights.from_array(best[1] / scales, scales, name, fs)
        if out_dir is not None:  # every file replaced atomically: old or new, whole
            write_weights(out_dir / "weights.toml", res.weights)
            write_history(out_dir / "history.csv", res.history)
            save_checkpoint(out_dir, epoch, theta, opt, scales, best, cfg.l2, rerecorded)

    if ckpt is None:
        log(0, float("nan"))
    try:
        for epoch in range(first, epochs + 1):
            if ckpt is not None and stop_reason(res.history, cfg):
                break  # a resumed run whose rule had already fired
            every = cfg.rerecord_every
            if rerecord is not None and every > 0 and epoch > 1 and (epoch - 1) % every == 0:
                add_rerecording(res.weights.as_array())
            theta, gsum = tr.epoch(theta, opt, epoch_pairs(tr.n, cfg, epoch), cfg.l2, mask, cfg.nonnegative)
            log(epoch, float(np.linalg.norm(gsum / max(tr.n, 1))))
            if progress:
                progress(epoch, epochs)
            res.stop_reason = stop_reason(res.history, cfg)
            if res.stop_reason:
                break
    except KeyboardInterrupt:
        res.interrupted = True
        res.stop_reason = "interrupted"
    if not res.stop_reason:
        res.stop_reason = stop_reason(res.history, cfg) or f"epoch limit ({epochs})"
    if tr.n:
        fi = tr.fisher_diagonal(best[1])
        names = res.weights.names
        res.fisher = {n: float(fi[FEATURE_NAMES.index(n)]) for n in names}
        med = float(np.median(list(res.fisher.values())))
        res.unidentified = [n for n in names if res.fisher[n] < UNIDENTIFIED * med]
    h0, h1 = res.history[0], res.history[-1]
    res.evd_reduction = _reduction(abs(h0["train_evd"]), abs(h1["train_evd"]))
    res.evd_abs_reduction = _reduction(h0["train_evd_abs"], h1["train_evd_abs"])
    res.ed_reduction = _reduction(h0["train_ed"], h1["train_ed"])
    return res
