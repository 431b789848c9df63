"""Training situational rewards (method.md section 9) by the path-integral MaxEnt likelihood of section 6, each
cycle with its own weights theta_c = g(x_c) (drive_irl.rewards.situational): by the chain rule
grad_phi L = sum_c J_c^T (m_c E_{p_c}[f] - sum_{pi in D_c} f_pi), J_c = d theta_c / d phi, here through
:func:`drive_irl.rewards.situational.modulate` and the network's two layers (checked against finite differences
in the tests). Validation by held-out cars chooses the epoch; the model of epoch 0 is the linear reward itself."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drive_irl.config import Weights
from drive_irl.errors import InputError
from drive_irl.layout import X
from drive_irl.rewards.situational import (
    FLOOR,
    HIDDEN,
    SituationalModel,
    backward,
    forward,
    modulate,
    new_model,
)

from .maxent import Adam, Batch, cycle_stats


def normalized_thetas(model: SituationalModel, flat: np.ndarray, inputs: tuple, scales: np.ndarray):
    """(n, K) weights in the normalized feature space (theta_c * scales), d theta / d h (n, S) and the forward
    cache; ``inputs``: SituationalModel.inputs of the cycles' contexts."""
    xs, guard = inputs
    h, cache = forward(flat, xs, model.shapes(), model.bound, guard)
    th = np.tile(np.asarray(model.base.theta, dtype=np.float64) * scales, (len(xs), 1))
    out = model.outputs
    delta = model.offsets() * scales[out]
    th0 = th[:, out].copy()
    th[:, out] = modulate(th0, delta, h)
    dth = np.where(th[:, out] > 0, (th0 + delta) * np.exp(h), 0.0)
    return th, dth, cache


def likelihood_gradient(model: SituationalModel, flat: np.ndarray, inputs: tuple, b: Batch, scales: np.ndarray):
    """(mean log-likelihood per demonstration, its flat gradient w.r.t. the parameters, per-cycle stats) of the
    cycles of ``b`` (features normalized by ``scales``) with ``inputs`` SituationalModel.inputs of their
    contexts."""
    th, dth, cache = normalized_thetas(model, flat, inputs, scales)
    st = cycle_stats(th, b)
    d_starts = np.searchsorted(b.demo_cycle, np.arange(b.n_cycles))
    f_demo = np.add.reduceat(b.features[b.demo_rows].astype(np.float64), d_starts, axis=0)
    g = st["m"][:, None] * st["e_f"] - f_demo  # d ll_c / d theta_c (section 6, per cycle)
    n_demo = max(float(st["m"].sum()), 1.0)
    out = model.outputs
    dh = g[:, out] * dth / n_demo  # chain rule through :func:`modulate`
    return float(st["ll"].sum() / n_demo), backward(cache, dh), st


@dataclass(frozen=True)
class SituationalConfig:
    """How a situational model is trained (the defaults; ``drive-irl train --situational``)."""

    epochs: int = 60
    lr: float = 1e-2
    batch_cycles: int = 32
    l2: float = 1e-3
    """weight decay on both layers' weights (ascent on ll - l2 / 2 |W|^2)"""
    patience: int = 12
    """epochs without a lower validation optimal-policy distance before training stops"""
    min_gain: float = 0.01
    """the share by which the kept epoch's validation distance must lie below the linear reward's (epoch 0);
    otherwise the model stays the linear reward (a validation set of few cars or one drive moves by chance)"""
    hidden: int = HIDDEN
    floor: float = FLOOR
    """how far a weight of 0 in the base may grow (SituationalModel.floor)"""
    seed: int = 0


@dataclass
class SituationalResult:
    model: SituationalModel
    history: list[dict] = field(default_factory=list)
    chosen_epoch: int = 0
    stop_reason: str = ""


SITUATIONAL_COLUMNS = ("epoch", "train_ll", "train_od", "val_ll", "val_od", "grad_norm", "mean_abs_h")


def train_situational(
    base: Weights,
    train: tuple[Batch, np.ndarray],
    val: tuple[Batch, np.ndarray] | None,
    cfg: SituationalConfig = SituationalConfig(),
    progress: Callable[[dict], None] | None = None,
    name: str = "",
) -> SituationalResult:
    """Adam ascent on the mean per-demonstration log-likelihood over the training cycles (each a Batch of
    features normalized by ``base.scales`` and its (C, X) raw contexts), from zero modulation. After every epoch
    the validation cars' mean optimal-policy distance on their recorded sets is measured; the model of the epoch
    where it was lowest is kept (epoch 0: the base reward itself) if it lies ``min_gain`` below epoch 0's, and
    training stops after ``patience`` epochs without a new lowest one. Without validation cycles the last epoch is
    kept."""
    if base.scales is None:
        raise InputError("the base reward has no normalization scales (weights learned by drive-irl train)")
    scales = np.asarray(base.scales, dtype=np.float64)
    tb, tctx = train
    model = new_model(base, tctx, cfg.seed, cfg.hidden, name, cfg.floor)
    xs_t = model.inputs(tctx)
    xs_v = model.inputs(val[1]) if val is not None and val[0].n_cycles else None
    flat = model.params()
    opt = Adam(cfg.lr)
    rng = np.random.default_rng([cfg.seed, 31337])
    n = tb.n_cycles
    bounds = [(c0, min(c0 + cfg.batch_cycles, n)) for c0 in range(0, n, cfg.batch_cycles)]
    n_w1 = int(np.prod(model.w1.shape)) + len(model.b1)
    decay = np.zeros_like(flat)
    decay[: int(np.prod(model.w1.shape))] = 1.0
    decay[n_w1 : n_w1 + int(np.prod(model.w2.shape))] = 1.0

    def measure(epoch: int, gnorm: float) -> dict:
        ll_t, _, st_t = likelihood_gradient(model, flat, xs_t, tb, scales)
        row = {"epoch": epoch, "train_ll": ll_t, "train_od": float(st_t["od"].mean()), "grad_norm": gnorm}
        row["mean_abs_h"] = float(np.abs(forward(flat, *xs_t[:1], model.shapes(), model.bound, xs_t[1])[0]).mean())
        if xs_v is not None:
            ll_v, _, st_v = likelihood_gradient(model, flat, xs_v, val[0], scales)
            row.update(val_ll=ll_v, val_od=float(st_v["od"].mean()))
        else:
            row.update(val_ll=float("nan"), val_od=float("nan"))
        return row

    history = [measure(0, 0.0)]
    if progress:
        progress(history[-1])
    best, best_flat, best_epoch, stale = history[0]["val_od"], flat.copy(), 0, 0
    reason = f"epoch limit ({cfg.epochs})"
    from .maxent import sub_batch

    for epoch in range(1, cfg.epochs + 1):
        gsq = 0.0
        for i in rng.permutation(len(bounds)):
            c0, c1 = bounds[i]
            _, g, _ = likelihood_gradient(model, flat, (xs_t[0][c0:c1], xs_t[1][c0:c1]), sub_batch(tb, c0, c1), scales)
            g = g - cfg.l2 * decay * flat
            gsq += float(g @ g)
            flat = opt.step(flat, g, nonneg=False)
        history.append(measure(epoch, math.sqrt(gsq / max(len(bounds), 1))))
        if progress:
            progress(history[-1])
        if xs_v is None:
            best_flat, best_epoch = flat.copy(), epoch
            continue
        if history[-1]["val_od"] < best - 1e-9:
            best, best_flat, best_epoch, stale = history[-1]["val_od"], flat.copy(), epoch, 0
        else:
            stale += 1
            if stale >= cfg.patience:
                reason = f"no lower validation optimal-policy distance for {cfg.patience} epochs"
                break
    if xs_v is not None and best_epoch and best > history[0]["val_od"] * (1.0 - cfg.min_gain):
        best_flat, best_epoch = model.params(), 0  # no epoch beat the linear reward by the margin: keep it
        reason += f"; no epoch {100 * cfg.min_gain:g} % below the linear reward on validation"
    return SituationalResult(model.with_params(best_flat), history, best_epoch, reason)


def context_cycles(buffers) -> tuple[list, np.ndarray]:
    """The cycles of irl.train.collect_cycles (those with a valid demonstration) and their (n, X) contexts; a
    buffer recorded without contexts is an InputError naming it."""
    from .train import collect_cycles

    cycles, ctx = [], []
    for b in buffers:
        valid = [len(di) > 0 for _, _, di in b.valid_cycles()]
        c = b.valid_contexts()[np.asarray(valid, dtype=bool)] if valid else np.zeros((0, X), np.float32)
        if np.isnan(c).any():
            raise InputError(
                "holds cycles recorded without contexts (a buffer of schema version 4); a situational model needs "
                "them: record the buffer again",
                b.path,
            )
        cycles += collect_cycles([b])
        ctx.append(c)
    return cycles, (np.concatenate(ctx) if ctx else np.zeros((0, X), np.float32))


def _batch(cycles: list, ctx: np.ndarray, scales: np.ndarray, order: np.ndarray) -> tuple[Batch, np.ndarray]:
    from .train import make_cycle_set

    return make_cycle_set([cycles[i] for i in order], scales).all(), ctx[order]


def fit_situational(
    buffers,
    base: Weights,
    validation=None,
    cfg: SituationalConfig = SituationalConfig(),
    val_fraction: float = 0.2,
    progress: Callable[[dict], None] | None = None,
    name: str = "",
) -> SituationalResult:
    """A situational model over ``base`` (linear weights with normalization scales, as drive-irl train writes
    them) from replay buffers with contexts: validation on the ``validation`` buffers' cars, or on whole cars
    held out of the training buffers (irl.train.split_by_car, ``val_fraction``; where the buffers hold one car,
    its last ``val_fraction`` of cycles); the training cycles in an order drawn from the seed (mini-batches mix
    cars)."""
    from .train import split_by_car

    cycles, ctx = context_cycles(buffers)
    if not cycles:
        raise InputError("the buffers hold no cycle with a valid demonstration; nothing to learn from")
    if validation:
        v_cycles, v_ctx = context_cycles(validation)
        shared = {c[3] for c in v_cycles} & {c[3] for c in cycles}
        if shared:
            raise InputError(f"{len(shared)} car(s) are in both the training and the validation buffers")
        tr = list(range(len(cycles)))
    else:
        tr, va = split_by_car(cycles, val_fraction, cfg.seed)
        if not va and val_fraction > 0 and len(cycles) >= 5:  # one car: its last stretch of driving
            cut = int(round(len(cycles) * (1.0 - val_fraction)))
            tr, va = list(range(cut)), list(range(cut, len(cycles)))
        v_cycles, v_ctx = [cycles[i] for i in va], ctx[va]
    if base.scales is None:
        raise InputError("the base reward has no normalization scales (weights learned by drive-irl train)")
    scales = np.asarray(base.scales, dtype=np.float64)
    order = np.asarray(tr)[np.random.default_rng([cfg.seed, 2718]).permutation(len(tr))]
    train_set = _batch(cycles, ctx, scales, order)
    val_set = _batch(v_cycles, v_ctx, scales, np.arange(len(v_cycles))) if v_cycles else None
    return train_situational(base, train_set, val_set, cfg, progress, name)


def write_history(path: Path, rows: list[dict]) -> None:
    """history.csv of a situational training (SITUATIONAL_COLUMNS), atomically."""
    from .train import write_history as write_rows

    write_rows(path, rows, SITUATIONAL_COLUMNS)
