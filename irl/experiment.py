"""``drive-irl demo``: the paper's experiment end to end on the built-in default.

Per segment type (straight, curvy, and one real NGSIM segment shipped with the project): a training segment
and a separate test segment; buffers recorded under random and under expert weights; IRL(random) and
IRL(expert) trained; test drives for random, expert, IRL(random), IRL(expert); summary.json and report.md."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from planner_warp.config import Config, DriverStyle, configs_dir, load_config, load_driver_style, load_weights
from planner_warp.config import random_weights as make_random
from planner_warp.generators import make
from planner_warp.scenario import Scenario, read_scenario

from .buffer import read_buffer
from .evaluate import evaluate, summarize
from .plots import evaluation_figures, training_figure
from .record import record
from .train import train

REAL_SEGMENT = Path(__file__).resolve().parent.parent / "planner_warp" / "data" / "USA_US101-4_1_T-1.json"


@dataclass
class DemoSettings:
    straight_m: float = 700.0
    curvy_m: float = 500.0
    max_cycles: int | None = 150
    eval_cycles: int | None = 150
    stride: int = 1
    epochs: int = 60
    batch_size: int = 8
    lr: float = 0.05
    seed: int = 7
    real: bool = True
    rerecord_every: int = 0

    @staticmethod
    def quick() -> DemoSettings:
        return DemoSettings(straight_m=300.0, curvy_m=250.0, max_cycles=40, eval_cycles=40, stride=2, epochs=40,
                            real=True)


def segments(st: DemoSettings, styles: tuple[DriverStyle, ...]) -> dict[str, tuple[Scenario, Scenario]]:
    """Training and test segments (different seeds: different roads and driver noise)."""
    seg = {
        "straight": (make("straight", st.seed, styles=styles, length_m=st.straight_m),
                     make("straight", st.seed + 100, styles=styles, length_m=st.straight_m)),
        "curvy": (make("curvy", st.seed, styles=styles, length_m=st.curvy_m),
                  make("curvy", st.seed + 100, styles=styles, length_m=st.curvy_m)),
    }
    if st.real and REAL_SEGMENT.is_file():
        real = read_scenario(REAL_SEGMENT)
        demos = real.demonstrations
        half = len(demos) // 2
        seg["real_us101"] = (replace(real, demonstrations=demos[:half]), replace(real, demonstrations=demos[half:]))
    return seg


def run_demo(out: Path, quick: bool = False, device: str = "cpu", cfg: Config | None = None,
             settings: DemoSettings | None = None, log: Callable[[str], None] = print) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    st = settings or (DemoSettings.quick() if quick else DemoSettings())
    if cfg is None:
        cfg = load_config(configs_dir() / ("planner.toml" if device.startswith("cuda") else "demo.toml"))
    expert = load_weights(configs_dir() / "weights" / "expert.toml")
    rand = make_random(st.seed)
    rand = replace(rand, name="random")
    style = load_driver_style(configs_dir() / "drivers" / "calm.toml")
    t_start = time.perf_counter()
    summary: dict = {"segments": {}, "training": {}, "settings": st.__dict__, "device": device,
                     "planner": cfg.to_dict()["planner"]}
    report = ["# drive-irl demo report", ""]
    for kind, (train_sc, test_sc) in segments(st, (style,)).items():
        log(f"[{kind}] recording buffers on {train_sc.id} ({len(train_sc.demonstrations)} demonstration(s))")
        kdir = out / kind
        kdir.mkdir(exist_ok=True)
        jobs = [(train_sc, None)]
        learned = {}
        summary["training"][kind] = {}
        for init_name, init in (("random", rand), ("expert", expert)):
            buf_path = kdir / f"buffer_{init_name}.h5"
            stats = record(jobs, cfg, init, str(buf_path), device, stride=st.stride, max_cycles=st.max_cycles)
            buf = read_buffer(buf_path)

            def rerec(w, _p=buf_path.with_name(f"buffer_{init_name}_rerecorded.h5"), _jobs=jobs):
                record(_jobs, cfg, w, str(_p), device, stride=st.stride, max_cycles=st.max_cycles)
                return [read_buffer(_p)]

            tdir = kdir / f"irl_{init_name}"
            res = train([buf], init, st.epochs, st.batch_size, st.lr, st.seed, out_dir=tdir,
                        rerecord=rerec if st.rerecord_every else None, rerecord_every=st.rerecord_every,
                        name=f"irl_{init_name}")
            training_figure(res.history, tdir / "training.png", f"{kind}: IRL({init_name})")
            learned[f"irl_{init_name}"] = res.weights
            summary["training"][kind][f"irl_{init_name}"] = {
                "evd_reduction": res.evd_reduction, "ed_reduction": res.ed_reduction,
                "cycles": stats.cycles, "cycles_without_demo": stats.without_demo,
                "epochs": len(res.history) - 1}
            log(f"[{kind}] IRL({init_name}): {stats.cycles} cycles ({stats.without_demo} without a valid "
                f"demonstration), EVD -{100 * res.evd_reduction:.0f} %, ED -{100 * res.ed_reduction:.0f} %")
        weights = {"random": rand, "expert": expert, **learned}
        log(f"[{kind}] test drives on {test_sc.id}")
        results = evaluate([(test_sc, None)], cfg, weights, expert, device, stride=st.stride,
                           max_cycles=st.eval_cycles)
        summary["segments"][kind] = summarize(results)
        figs = evaluation_figures(results, weights, kdir)
        for n, w in weights.items():
            (kdir / f"weights_{n}.toml").write_text(w.to_toml())
        s = summary["segments"][kind]
        report += [f"## {kind}", "", f"Training segment `{train_sc.id}`, test segment `{test_sc.id}`.", "",
                   "| reward function | cycles | mean optimal distance [m] | std [m] | mean expected distance [m] |",
                   "|---|---|---|---|---|"]
        for n, r in s["reward_functions"].items():
            report.append(f"| {n} | {r['cycles']} | {r['mean_optimal_distance']:.3f} | "
                          f"{r['std_optimal_distance']:.3f} | {r['mean_expected_distance']:.3f} |")
        report.append("")
        for n, r in s["reductions"].items():
            report.append(f"- {n} vs {r['vs']}: optimal-policy distance {100 * r['optimal_distance']:+.0f} % "
                          f"lower" if r["optimal_distance"] >= 0 else
                          f"- {n} vs {r['vs']}: optimal-policy distance {-100 * r['optimal_distance']:.0f} % higher")
        for n, tr in summary["training"][kind].items():
            report.append(f"- {n} training: EVD reduced by {100 * tr['evd_reduction']:.0f} %, ED by "
                          f"{100 * tr['ed_reduction']:.0f} % ({tr['cycles']} cycles, {tr['cycles_without_demo']} "
                          "without a valid demonstration)")
        report.append("")
        for n in ("irl_random", "irl_expert"):
            report.append(f"![{kind} {n} training]({kind}/{n}/training.png)")
        for f in figs:
            report.append(f"![{kind} {f.stem}]({kind}/{f.name})")
        report.append("")
        _write(out / "summary.json", json.dumps(summary, indent=2))
        _write(out / "report.md", "\n".join(report) + "\n")
    summary["elapsed_s"] = round(time.perf_counter() - t_start, 1)
    report.insert(2, f"Device `{device}`, {summary['elapsed_s']} s, planner budget {cfg.planner.budget} x "
                     f"{cfg.planner.actions} actions, command `drive-irl demo{' --quick' if quick else ''}`.\n")
    _write(out / "summary.json", json.dumps(summary, indent=2))
    _write(out / "report.md", "\n".join(report) + "\n")
    return summary


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
