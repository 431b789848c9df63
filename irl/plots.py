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
    for ax, key, label in ((axes[0], "evd", "expected value difference"), (axes[1], "ed", "distance to the human [m]")):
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
        ax.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save(fig, path)


def _finish(fig, ax, path: Path, files: list[Path]) -> None:
    ax.legend(fontsize=8)
    fig.tight_layout()
    files.append(path)
    save(fig, path)


def cost_shares(theta: np.ndarray, feature_mean: np.ndarray | None) -> np.ndarray:
    """Each feature's share of a reward's mean cost: |theta_k| E[f_k] / sum_j |theta_j| E[f_j], E over the
    evaluated policy sets (without them, the share of the weights' sum)."""
    scale = np.ones_like(theta) if feature_mean is None else np.abs(np.asarray(feature_mean, dtype=np.float64))
    c = np.abs(theta) * scale
    return c / max(c.sum(), 1e-300)


def evaluation_figures(results: dict, weights: dict[str, Weights], out_dir: Path, prefix: str = "") -> list[Path]:
    """Fig. 4: weights per reward function, histograms with fitted Gaussians, distance over cycles (+/- 1 std),
    expected value (expert reward) against expected distance. Returns the files written."""
    out_dir = Path(out_dir)
    files = []
    names = list(results)
    palette = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    if len(names) > len(palette):  # several random seeds: enough distinct colours
        palette = [plt.get_cmap("tab20")(i % 20) for i in range(len(names))]
    colors = dict(zip(names, palette, strict=False))
    # weights on the scale of their features: weight x the feature's mean over the evaluated policy sets, as a share
    # of the reward's whole mean cost (a large weight on a feature that is almost always zero stays small)
    fig, ax = plt.subplots(figsize=(11, 3.6))
    wdt = 0.8 / max(len(weights), 1)
    for i, (n, w) in enumerate(weights.items()):
        share = cost_shares(np.asarray(w.theta, dtype=np.float64), results.get(n, {}).get("feature_mean"))
        ax.bar(np.arange(len(share)) + i * wdt, share, wdt, label=n, color=colors.get(n))
    ax.set_xticks(np.arange(len(FEATURE_NAMES)) + 0.4 - wdt / 2)
    ax.set_xticklabels(FEATURE_NAMES, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("share of the mean cost\n(weight x mean feature)")
    _finish(fig, ax, out_dir / f"{prefix}weights.png", files)
    # histograms with fitted Gaussians
    fig, ax = plt.subplots(figsize=(6.5, 4))
    allv = np.concatenate(
        [results[n]["optimal_distance"] for n in names if len(results[n]["optimal_distance"])] or [np.zeros(1)]
    )
    bins = np.linspace(0, np.percentile(allv, 99) + 1e-6, 40)
    xs = np.linspace(bins[0], bins[-1], 200)
    for n in names:
        d = results[n]["optimal_distance"]
        if not len(d):
            continue
        ax.hist(d, bins=bins, density=True, alpha=0.35, color=colors[n], label=n)
        mu, sd = d.mean(), max(d.std(), 1e-6)
        ax.plot(xs, np.exp(-0.5 * ((xs - mu) / sd) ** 2) / (sd * np.sqrt(2 * np.pi)), color=colors[n])
    ax.set_xlabel("distance of the optimal policy to the odometry [m]")
    ax.set_ylabel("density")
    _finish(fig, ax, out_dir / f"{prefix}histograms.png", files)
    # distance over cycles with a one-standard-deviation band (rolling over 15 cycles)
    fig, ax = plt.subplots(figsize=(9, 3.6))
    for n in names:
        d = results[n]["optimal_distance"]
        if len(d) < 2:
            continue
        k = min(15, len(d))
        ker = np.ones(k) / k
        mu = np.convolve(d, ker, mode="same")
        sd = np.sqrt(np.maximum(np.convolve(d * d, ker, mode="same") - mu * mu, 0))
        x = np.arange(len(d))
        ax.plot(x, mu, color=colors[n], label=n)
        ax.fill_between(x, mu - sd, mu + sd, color=colors[n], alpha=0.2)
    ax.set_xlabel("cycle")
    ax.set_ylabel("optimal-policy distance [m]")
    _finish(fig, ax, out_dir / f"{prefix}distance_over_cycles.png", files)
    # expected value under the expert reward vs expected distance
    names = [n for n in names if n in weights]  # the reward functions (baselines have no expected value)
    if all(len(results[n]["expected_expert_value"]) for n in names):
        fig, ax = plt.subplots(figsize=(6, 4.5))
        for n in names:
            r = results[n]
            ax.scatter(r["expected_distance"], r["expected_expert_value"], s=4, alpha=0.25, color=colors[n])
            ax.scatter(
                [r["expected_distance"].mean()],
                [r["expected_expert_value"].mean()],
                s=90,
                color=colors[n],
                edgecolor="black",
                label=n,
            )
        ax.set_xlabel("expected distance [m]")
        ax.set_ylabel("expected value under the expert reward")
        _finish(fig, ax, out_dir / f"{prefix}value_vs_distance.png", files)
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
