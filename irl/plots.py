"""The paper's Fig. 3 (training curves) and Fig. 4 (evaluation of reward functions)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drive_irl.config import Weights  # noqa: E402
from drive_irl.layout import FEATURE_NAMES  # noqa: E402
from drive_irl.world.plots import save  # noqa: E402


def training_figure(history: list[dict], path: str | Path, title: str = "") -> None:
    """EVD and ED over epochs, train and validation (Fig. 3), and beside ED the distance of the optimal policy."""
    ep = [h["epoch"] for h in history]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, label in (
        (axes[0], "evd", "expected value difference (EVD)"),
        (axes[1], "ed", "distance to the human [m]"),
    ):
        what = ", expected (ED)" if key == "ed" else ""
        ax.plot(ep, [h[f"train_{key}"] for h in history], label=f"train{what}", color="tab:blue")
        if any(np.isfinite(h[f"val_{key}"]) for h in history):
            ax.plot(ep, [h[f"val_{key}"] for h in history], label=f"validation{what}", color="tab:orange", ls="--")
        if key == "evd" and any(np.isfinite(h.get("train_evd_abs", np.nan)) for h in history):
            ax.plot(ep, [h["train_evd_abs"] for h in history], label="train, mean |EVD|", color="tab:gray", ls=":")
            ax.axhline(0.0, color="black", lw=0.6)
        for part, color in (("train", "tab:blue"), ("val", "tab:orange")):  # the optimal policy's distance
            od = [h.get(f"{part}_od", np.nan) for h in history]
            if key == "ed" and any(np.isfinite(od)):
                name = "train" if part == "train" else "validation"
                ax.plot(ep, od, label=f"{name}, optimal policy", color=color, ls=":")
        ax.set_xlabel("epoch")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[1].set_ylim(bottom=0.0)
    fig.suptitle(title or "IRL training")
    fig.tight_layout()
    save(fig, path)


MAX_SERIES = 5
"""at most this many series share a panel; more go to further panels (small multiples)"""

CAPTIONS = {
    "training": "Training curves. Left: expected value difference (EVD) of the human's drive against the policy set's "
    "expected drive under the current weights; 0 means the learned reward values the human's drive as it values its "
    "own policies. Right: ED, the expected distance [m] of the policy set to the human under the current weights, "
    "and the optimal policy's distance; lower is better.",
    "weights": "Each reward function's weights on the scale of their features: weight x the feature's mean over the "
    "evaluated policy sets, as a share of the reward's whole mean cost (the shares of one reward sum to 1).",
    "distance_cdf": "Distribution over the test cycles of the optimal policy's distance to the human [m] "
    "(time-averaged over the horizon), as empirical cumulative distributions: a curve further left is closer to "
    "the human; the dot marks the median.",
    "distance_over_cycles": "The optimal policy's distance to the human [m] over the test cycles, in order: the "
    "running median over 15 cycles, the band between its 25 % and 75 % quantiles; lower is better.",
    "value_vs_distance": "Per test cycle, the expected distance to the human [m] under each reward against the "
    "expected value of its policy set under the expert (hand-set) reward; large dots: the means.",
    "weights_over_drive": "How a situational model's weights move over one drive: each weight divided by the linear "
    "weight it modulates (1: unchanged), at most five per panel.",
    "situational": "A situational model's training: the optimal policy's distance to the human [m] on the recorded "
    "sets of training and validation cars, and the mean log-likelihood per demonstration; epoch 0 is the linear "
    "reward it starts from.",
}


def caption(path: str | Path) -> str:
    """The caption of a figure file this module writes (by its name)."""
    stem = Path(path).stem
    for key in sorted(CAPTIONS, key=len, reverse=True):
        if stem == key or stem.endswith(key) or stem.startswith(key):
            return CAPTIONS[key]
    return stem.replace("_", " ")


def _chunks(names: list[str]) -> list[list[str]]:
    return [names[i : i + MAX_SERIES] for i in range(0, len(names), MAX_SERIES)] or [[]]


def _panels(n: int, width: float, height: float):
    fig, axes = plt.subplots(n, 1, figsize=(width, height * n), sharex=True, squeeze=False)
    return fig, list(axes[:, 0])


def _legend_outside(ax) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


def _finish(fig, path: Path, files: list[Path]) -> None:
    fig.tight_layout()
    files.append(path)
    save(fig, path)


def cost_shares(theta: np.ndarray, feature_mean: np.ndarray | None) -> np.ndarray:
    """Each feature's share of a reward's mean cost: |theta_k| E[f_k] / sum_j |theta_j| E[f_j], E over the
    evaluated policy sets (without them, the share of the weights' sum)."""
    scale = np.ones_like(theta) if feature_mean is None else np.abs(np.asarray(feature_mean, dtype=np.float64))
    c = np.abs(theta) * scale
    return c / max(c.sum(), 1e-300)


def running_quantiles(d: np.ndarray, window: int = 15) -> np.ndarray:
    """The 25 %, 50 % and 75 % quantiles of ``d`` over a centred window of ``window`` values (shorter at the
    ends), shape (3, len(d)): every value within the range of the data, so distances stay >= 0."""
    d = np.asarray(d, dtype=np.float64)
    h = window // 2
    out = np.empty((3, len(d)))
    for i in range(len(d)):
        out[:, i] = np.quantile(d[max(0, i - h) : i + h + 1], (0.25, 0.5, 0.75))
    return out


def evaluation_figures(results: dict, weights: dict[str, Weights], out_dir: Path, prefix: str = "") -> list[Path]:
    """Fig. 4: weights per reward function, the distributions of the optimal policy's distance (empirical CDFs),
    that distance over the cycles (running median and quartiles), expected value (expert reward) against
    expected distance; at most MAX_SERIES series a panel. Returns the files written."""
    out_dir = Path(out_dir)
    files = []
    names = [n for n in results if len(results[n]["optimal_distance"])]
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    if len(results) > len(palette):  # several random seeds: enough distinct colours
        palette = [plt.get_cmap("tab20")(i % 20) for i in range(len(results))]
    colors = dict(zip(results, palette, strict=False))
    # weights on the scale of their features: weight x the feature's mean over the evaluated policy sets, as a share
    # of the reward's whole mean cost (a large weight on a feature that is almost always zero stays small)
    groups = _chunks(list(weights))
    fig, axes = _panels(len(groups), 11, 2.6)
    for ax, group in zip(axes, groups, strict=True):
        wdt = 0.8 / max(len(group), 1)
        for i, n in enumerate(group):
            w = weights[n]
            share = cost_shares(np.asarray(w.theta, dtype=np.float64), results.get(n, {}).get("feature_mean"))
            ax.bar(np.arange(len(share)) + i * wdt, share, wdt, label=n, color=colors.get(n))
        ax.set_ylabel("share of mean cost")
        ax.set_ylim(0.0, None)
        ax.grid(alpha=0.3, axis="y")
        _legend_outside(ax)
    axes[-1].set_xticks(np.arange(len(FEATURE_NAMES)) + 0.4 - 0.4 / MAX_SERIES)
    axes[-1].set_xticklabels(FEATURE_NAMES, rotation=35, ha="right", fontsize=8)
    axes[-1].set_xlabel("feature")
    _finish(fig, out_dir / f"{prefix}weights.png", files)
    if not names:
        return files
    # distributions as empirical CDFs (no fitted curve: the data as they are)
    allv = np.concatenate([results[n]["optimal_distance"] for n in names])
    top = float(np.percentile(allv, 99)) * 1.05 + 1e-6
    groups = _chunks(names)
    fig, axes = _panels(len(groups), 8, 2.8)
    for ax, group in zip(axes, groups, strict=True):
        for n in group:
            d = np.sort(np.asarray(results[n]["optimal_distance"], dtype=np.float64))
            q = np.arange(1, len(d) + 1) / len(d)
            ax.step(np.concatenate([[0.0], d]), np.concatenate([[0.0], q]), where="post", color=colors[n], label=n)
            ax.plot([np.median(d)], [0.5], "o", color=colors[n], ms=5)
        ax.set_ylabel("share of test cycles\nwith distance <= x")
        ax.set_ylim(0.0, 1.02)
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    axes[-1].set_xlim(0.0, top)
    axes[-1].set_xlabel("distance of the optimal policy to the human [m]")
    _finish(fig, out_dir / f"{prefix}distance_cdf.png", files)
    # distance over cycles: running median and interquartile band (15 cycles)
    fig, axes = _panels(len(groups), 9, 2.6)
    for ax, group in zip(axes, groups, strict=True):
        for n in group:
            d = results[n]["optimal_distance"]
            lo, mid, hi = running_quantiles(d)
            x = np.arange(len(d))
            ax.plot(x, mid, color=colors[n], label=n)
            ax.fill_between(x, lo, hi, color=colors[n], alpha=0.2, lw=0)
        ax.set_ylabel("distance [m]")
        ax.set_ylim(0.0, None)
        ax.grid(alpha=0.3)
        _legend_outside(ax)
    axes[-1].set_xlabel("test cycle (in the order driven)")
    _finish(fig, out_dir / f"{prefix}distance_over_cycles.png", files)
    # expected value under the expert reward vs expected distance
    rewards = [n for n in names if n in weights]  # the reward functions (baselines have no expected value)
    if rewards and all(len(results[n]["expected_expert_value"]) for n in rewards):
        groups = _chunks(rewards)
        fig, axes = plt.subplots(
            1, len(groups), figsize=(6.5 * len(groups), 4.2), sharex=True, sharey=True, squeeze=False
        )
        for ax, group in zip(axes[0], groups, strict=True):
            for n in group:
                r = results[n]
                ax.scatter(r["expected_distance"], r["expected_expert_value"], s=4, alpha=0.25, color=colors[n])
                ax.scatter(
                    [r["expected_distance"].mean()], [r["expected_expert_value"].mean()], s=90, color=colors[n],
                    edgecolor="black", label=n,
                )  # fmt: skip
            ax.set_xlim(0.0, None)
            ax.set_xlabel("expected distance to the human [m]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=3)
        axes[0, 0].set_ylabel("expected value under the expert reward\n(-cost, higher: preferred by it)")
        _finish(fig, out_dir / f"{prefix}value_vs_distance.png", files)
    return files


def situational_figure(history: list[dict], path: str | Path, title: str = "situational model") -> None:
    """A situational model's training: the optimal policy's distance on the recorded sets (training and
    validation cars) and the mean log-likelihood per demonstration, over epochs."""
    ep = [h["epoch"] for h in history]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, key, label in ((axes[0], "od", "optimal policy to the human [m]"), (axes[1], "ll", "log-likelihood")):
        ax.plot(ep, [h[f"train_{key}"] for h in history], label="training cars", color="tab:blue")
        if any(np.isfinite(h[f"val_{key}"]) for h in history):
            ax.plot(ep, [h[f"val_{key}"] for h in history], label="validation cars", color="tab:orange", ls="--")
        ax.set_xlabel("epoch (0: the linear weights it modulates)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_ylim(bottom=0.0)
    fig.suptitle(title)
    fig.tight_layout()
    save(fig, path)


def situational_figures(jobs, cfg, weights: dict, out_dir: Path, stride: int = 1, max_cycles=None) -> list[Path]:
    """For every situational model among ``weights``: how its weights move over the first demonstration of the
    first job (weights_over_drive_NAME.png, :func:`weights_over_drive_figure`). Returns the files written."""
    from drive_irl.irl.record import playback_plan
    from drive_irl.rewards.situational import is_situational
    from drive_irl.world.context import ContextBuilder

    models = {n: w for n, w in weights.items() if is_situational(w)}
    if not models or not jobs:
        return []
    plan, _ = playback_plan(jobs[:1], cfg, stride, max_cycles)
    if not plan:
        return []
    sc, demo, times = plan[0]
    ctx = ContextBuilder(sc, cfg).contexts(demo.odometry, times, demo.id)
    files = []
    for n, m in models.items():
        out = m.outputs
        base = np.asarray(m.base.theta, dtype=np.float64)[out]
        th = m.thetas(ctx).astype(np.float64)[:, out]
        ratio = np.where(base > 0, th / np.where(base > 0, base, 1.0), np.nan)
        spread = np.log(np.maximum(np.nan_to_num(ratio, nan=1.0), 1e-12)).std(axis=0)
        moving = np.argsort(-np.where(base > 0, spread, -1.0), kind="stable")[: min(10, int((base > 0).sum()))]
        path = Path(out_dir) / f"weights_over_drive_{n}.png"
        weights_over_drive_figure(
            np.asarray(times), ratio[:, moving], [FEATURE_NAMES[out[j]] for j in moving], path,
            f"{n}: its ten most moving weights over {demo.id} of {sc.id}",
        )  # fmt: skip
        files.append(path)
    return files


def weights_over_drive_figure(t: np.ndarray, thetas: np.ndarray, names: list[str], path: str | Path, title: str):
    """How a situational model's weights move over one drive: each weight over its linear base value (1: no
    modulation), log scale, at most five per panel."""
    n = len(names)
    panels = max(1, -(-n // 5))
    fig, axes = plt.subplots(panels, 1, figsize=(9, 2.4 * panels), sharex=True, squeeze=False)
    for p in range(panels):
        ax = axes[p, 0]
        for j in range(p * 5, min(n, p * 5 + 5)):
            ax.plot(t, thetas[:, j], label=names[j])
        ax.axhline(1.0, color="black", lw=0.6)
        ax.set_yscale("log")
        ax.set_ylabel("weight / linear weight")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    save(fig, path)
