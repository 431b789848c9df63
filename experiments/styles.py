"""``drive-irl experiment styles``: are two driving styles told apart? Pairs of synthetic drivers of the second
driver model (world/driver_preview.py, not the demo's) that differ in one trait only, on a road shape unlike the
demo's; each style's reward is learned from its own drives, and each style's held-out drives are replayed under
both learned rewards. A style is told apart when its own weights drive its held-out drives closer to it than the
other style's weights do, by more than two paired standard errors (over 5 s blocks of cycles, so that the
correlated cycles of one drive do not count as independent)."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from drive_irl.config import Config, DriverStyle, TrainConfig, configs_dir, load_config, random_weights
from drive_irl.errors import InputError
from drive_irl.irl.buffer import read_buffer
from drive_irl.irl.evaluate import BASELINES, evaluate
from drive_irl.irl.record import InputCache, record, rerecorder
from drive_irl.irl.train import train
from drive_irl.viz.report import write_report
from drive_irl.world.generators import make

NEUTRAL = DriverStyle(
    name="neutral",
    model="preview",
    lateral_offset_m=0.0,
    speed_factor=0.9,
    accel_comfort_mps2=1.2,
    decel_comfort_mps2=1.8,
    lat_accel_pref_mps2=2.0,
    noise_speed_mps=0.4,
    noise_offset_m=0.12,
)
PAIRS: dict[str, tuple[DriverStyle, DriverStyle]] = {
    "curve_speed": (
        replace(NEUTRAL, name="curves_gentle", lat_accel_pref_mps2=1.3),
        replace(NEUTRAL, name="curves_brisk", lat_accel_pref_mps2=2.6),
    ),
    "cruise_speed": (
        replace(NEUTRAL, name="cruise_slow", speed_factor=0.75),
        replace(NEUTRAL, name="cruise_fast", speed_factor=1.0),
    ),
}
"""two styles per trait, alike in everything else"""
ROADS: dict[str, dict] = {
    "curve_speed": {"kappa_max": 1.0 / 40.0, "speed_limit_mps": 20.0},
    "cruise_speed": {"kappa_max": 1.0 / 250.0, "speed_limit_mps": 20.0},
}
"""per pair, the road its trait shows on (curvy generator, not the demo's 1/25 m and 16 m/s): curve speed on a
winding road (curves up to 1/40 m); cruise speed on a gently curving one (up to 1/250 m, where the curves allow
about 22 m/s at 2 m/s^2, so a driver's speed is their cruise speed, not their curve speed)"""
BLOCK_S = 5.0
"""[s] cycles are averaged over blocks of this length before the paired standard error is taken"""


@dataclass(frozen=True)
class StyleSettings:
    train_seeds: tuple[int, ...] = (301, 302, 303)
    test_seeds: tuple[int, ...] = (311, 312)
    length_m: float = 600.0
    stride: int = 2
    max_cycles: int | None = None
    init_seed: int = 7
    train: TrainConfig = TrainConfig(epochs=40)

    @staticmethod
    def quick() -> StyleSettings:
        return StyleSettings((301, 302), (311,), 300.0, 3, 40, 7, TrainConfig(epochs=15))


def paired_blocks(own: np.ndarray, other: np.ndarray, group: np.ndarray, cycles_per_block: int) -> dict:
    """Mean of other - own and its standard error over blocks of consecutive cycles of each group (a drive)."""
    diffs = []
    for g in np.unique(group):
        d = (other - own)[group == g]
        for k in range(0, len(d), cycles_per_block):
            diffs.append(float(d[k : k + cycles_per_block].mean()))
    diffs = np.asarray(diffs)
    se = float(diffs.std(ddof=1) / np.sqrt(len(diffs))) if len(diffs) > 1 else float("nan")
    mean = float(diffs.mean()) if len(diffs) else float("nan")
    return {"blocks": len(diffs), "mean": mean, "se": se, "told_apart": bool(len(diffs) > 1 and mean > 2 * se)}


def check_pairs(pairs: tuple[str, ...]) -> None:
    """One-line error for a pair name that is not in PAIRS."""
    unknown = [p for p in pairs if p not in PAIRS]
    if unknown:
        raise InputError(f"unknown style pair {unknown[0]!r}; choose from {', '.join(PAIRS)}", key="--pair")


def run_styles(
    out: Path,
    device: str = "cpu",
    cfg: Config | None = None,
    settings: StyleSettings | None = None,
    log: Callable[[str], None] = print,
    pairs: tuple[str, ...] = (),
) -> dict:
    """Learn each style's reward, replay every style's held-out drives under both rewards of its pair (``pairs``:
    these of PAIRS only, default all); writes out/summary.json (and each style's buffer, training and per-cycle
    figures under out/STYLE)."""
    st = settings or StyleSettings()
    cfg = cfg or load_config(configs_dir() / ("planner.toml" if device.startswith("cuda") else "demo.toml"))
    out.mkdir(parents=True, exist_ok=True)
    fs = cfg.features.set
    init = replace(random_weights(st.init_seed, fs), name=f"random_{st.init_seed}")
    check_pairs(pairs)
    summary: dict = {"feature_set": fs, "settings": asdict(st), "device": device, "pairs": {}}
    cpb = max(1, int(round(BLOCK_S / (cfg.planner.period_s * st.stride))))
    for pair, styles in PAIRS.items():
        if pairs and pair not in pairs:
            continue
        road = dict(ROADS[pair], length_m=st.length_m)
        learned = {}
        for style in styles:
            d = out / style.name
            d.mkdir(exist_ok=True)
            jobs = [(make("curvy", s, styles=(style,), **road), None) for s in st.train_seeds]
            inputs = InputCache()  # the training cycles' inputs, for the recording and the re-recordings
            stats = record(
                jobs,
                cfg,
                init,
                str(d / "buffer.h5"),
                device,
                stride=st.stride,
                max_cycles=st.max_cycles,
                overwrite=True,
                inputs=inputs,
            )
            rerec = rerecorder(jobs, cfg, d / "buffer_rerecorded.h5", device, st.stride, st.max_cycles, inputs)
            buf = read_buffer(d / "buffer.h5")
            res = train(
                [buf], init, st.train, out_dir=d / "irl", rerecord=rerec, name=f"irl_{style.name}", device=device
            )
            if res.interrupted:
                raise KeyboardInterrupt
            learned[style.name] = replace(res.weights, name=style.name)
            log(f"{style.name}: {stats.cycles} training cycles, L2 prior {res.l2:g}")
        entry: dict = {"styles": [asdict(s) for s in styles], "road": road}
        for style, other in (styles, styles[::-1]):
            jobs = [(make("curvy", s, styles=(style,), **road), None) for s in st.test_seeds]
            r = evaluate(jobs, cfg, learned, None, device, st.stride, st.max_cycles)
            own, oth = r[style.name]["optimal_distance"], r[other.name]["optimal_distance"]
            w = r[style.name]
            group = np.asarray([f"{a}/{b}" for a, b in zip(w["scenario"], w["demonstration"], strict=True)])
            p = paired_blocks(own, oth, group, cpb)
            entry[style.name] = {
                "own_weights_m": float(own.mean()),
                "other_weights_m": float(oth.mean()),
                "cycles": int(len(own)),
                "paired": p,
                **{f"{b}_m": float(r[b]["optimal_distance"].mean()) for b in BASELINES},
            }
            log(
                f"{pair}: {style.name}'s drives: own weights {own.mean():.3f} m, {other.name}'s {oth.mean():.3f} m "
                f"(+{p['mean']:.3f} +- {p['se']:.3f} m over {p['blocks']} blocks; "
                f"{'told apart' if p['told_apart'] else 'not told apart'})"
            )
        entry["told_apart"] = all(entry[s.name]["paired"]["told_apart"] for s in styles)
        summary["pairs"][pair] = entry
        (out / "summary.json").write_text(json.dumps(summary, indent=1))
        write_report(out, styles_markdown(summary))
    return summary


def styles_markdown(summary: dict) -> str:
    """report.md of the styles experiment: per pair and style, its drives' distance under its own and the other
    style's learned weights, the paired difference and whether the pair is told apart."""
    lines = ["# drive-irl experiment styles", ""]
    for pair, e in summary["pairs"].items():
        lines += [
            f"## {pair}: {'told apart' if e['told_apart'] else 'not told apart'}",
            "",
            "| drives of | cycles | own weights [m] | other's weights [m] | other - own [m] | told apart |",
            "|---|---|---|---|---|---|",
        ]
        for s in e["styles"]:
            r = e[s["name"]]
            p = r["paired"]
            lines.append(
                f"| {s['name']} | {r['cycles']} | {r['own_weights_m']:.3f} | {r['other_weights_m']:.3f} | "
                f"{p['mean']:+.3f} +- {p['se']:.3f} | {'yes' if p['told_apart'] else 'no'} |"
            )
        lines.append("")
    return "\n".join(lines)
