"""``drive-irl demo``: the paper's experiment end to end on the built-in default.

Per segment type (straight, curvy, and one real NGSIM segment shipped with the project): a training segment
and a separate test segment; buffers recorded under random and under expert weights; IRL(random) and
IRL(expert) trained; test drives for random, expert, IRL(random), IRL(expert); summary.json and report.md."""

from __future__ import annotations

import importlib.resources
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from drive_irl.config import (
    Config,
    DriverStyle,
    FeatureConfig,
    TrainConfig,
    Weights,
    configs_dir,
    load_config,
    load_driver_style,
    load_weights,
)
from drive_irl.config import random_weights as make_random
from drive_irl.errors import InputError
from drive_irl.irl.diagnose import describe_gaps, diagnose
from drive_irl.irl.evaluate import BASELINES, bootstrap_reduction, evaluate, summarize, write_per_cycle
from drive_irl.irl.plots import caption, evaluation_figures, situational_figures, training_figure
from drive_irl.irl.record import InputCache, record, rerecorder
from drive_irl.irl.situational import SituationalConfig
from drive_irl.irl.train import chosen_line, train
from drive_irl.rewards.situational import is_situational, load_reward
from drive_irl.viz.report import (
    GLOSSARY,
    along_across,
    contacts,
    evaluation_markdown,
    figure_markdown,
    md_escape,
    metres,
    reduction_rows,
    write_report,
)
from drive_irl.world.generators import make
from drive_irl.world.scenario import Scenario, read_scenario

REAL_SEGMENT = Path(str(importlib.resources.files("drive_irl.world"))) / "data" / "USA_US101-4_1_T-1.json"


SEGMENT_KINDS = ("straight", "curvy", "urban", "traffic", "real_us101")
"""the demo's segment types: synthetic roads (the urban street with a crosswalk and a stop line that turns red),
the synthetic highway in traffic, the shipped NGSIM segment"""


@dataclass
class DemoSettings:
    straight_m: float = 700.0
    curvy_m: float = 500.0
    urban_m: float = 500.0
    traffic_m: float = 900.0
    max_cycles: int | None = 150
    eval_cycles: int | None = 150
    stride: int = 1
    seed: int = 7
    """seed of the segments' roads and drivers"""
    random_seeds: tuple[int, ...] = (7, 8, 9, 10, 11)
    """seeds of the random rewards (the random baseline is their mean and range, IRL(random) trained from each)"""
    real: bool = True
    only: tuple[str, ...] = ()
    """the segment types to run (empty: all of SEGMENT_KINDS)"""
    train: TrainConfig = field(default_factory=TrainConfig)
    situational: bool = True
    """also train a situational model over IRL(expert) on each segment"""

    @staticmethod
    def quick() -> DemoSettings:
        return DemoSettings(
            straight_m=300.0,
            curvy_m=250.0,
            urban_m=300.0,
            traffic_m=400.0,
            max_cycles=30,
            eval_cycles=30,
            stride=2,
            random_seeds=(7, 8),
            train=replace(TrainConfig(), epochs=40, l2_search=False),
            situational=False,
        )


def demo_table(summary: dict) -> list[str]:
    """The demo's results across segments as a Markdown table: each reward's optimal-policy distance to the
    human on the test segment [m] (lower is better), the changes learning brought, the baselines."""
    rows = [
        "Mean distance [m] of the optimal policy to the human on each held-out test segment (lower is better):",
        "",
        "| segment | random (mean, range over seeds) | expert | IRL(random) | IRL(expert) | IRL(random) vs random "
        "| IRL(expert) vs expert | constant velocity / CTRV / closest policy |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def spread(st: dict | None) -> str:
        return "-" if st is None else f"{st['mean']:.3f} ({st['min']:.3f} to {st['max']:.3f})"

    for kind, seg in summary["segments"].items():
        rf, sp = seg["reward_functions"], seg["random_seeds"]
        m = {n: metres(rf.get(n, {}).get("mean_optimal_distance")) for n in ("expert", "irl_expert", *BASELINES)}
        red = seg["reductions"].get("irl_expert", {}).get("optimal_distance")
        rows.append(
            f"| {md_escape(kind)} | {spread(sp['random'])} | {m['expert']} | {spread(sp['irl_random'])} "
            f"| {m['irl_expert']} | {_spread(sp['reduction'], '%')} | {'-' if red is None else f'{-100 * red:+.0f} %'} "
            f"| {m['constant_velocity']} / {m['ctrv']} / {m['oracle']} |"
        )
    return rows


def random_inits(seeds, feature_set: str | None = None) -> dict[str, Weights]:
    """The random rewards of a run over a feature set (default: the configured default), one per seed:
    ``random_SEED``, as ``drive-irl weights random --seed SEED`` writes it."""
    fs = feature_set or FeatureConfig().set
    return {f"random_{s}": replace(make_random(s, fs), name=f"random_{s}") for s in seeds}


def pooled_reduction(results: dict, seeds) -> dict:
    """IRL(random) against random, both averaged over the seeds cycle by cycle: the reduction and its 95 % paired
    bootstrap interval over cars (irl.evaluate.bootstrap_reduction)."""
    a = np.mean([results[f"irl_random_{s}"]["optimal_distance"] for s in seeds], axis=0)
    b = np.mean([results[f"random_{s}"]["optimal_distance"] for s in seeds], axis=0)
    first = results[f"random_{seeds[0]}"]
    cars = np.char.add(np.char.add(first["scenario"].astype(str), "/"), first["demonstration"].astype(str))
    lo, hi = bootstrap_reduction(a, b, cars)
    return {"optimal_distance": float(1.0 - a.mean() / b.mean()), "optimal_distance_ci": [lo, hi]}


def random_spread(test: dict, seeds, results: dict | None = None) -> dict:
    """Mean and range over the random seeds of random's and IRL(random)'s distance and of the reduction; with the
    per-cycle ``results``, also the reduction of the seeds' mean with its interval over cars (``pooled``)."""
    rf, red = test["reward_functions"], test["reductions"]

    def stat(xs):
        xs = [x for x in xs if x is not None]
        return {"mean": float(np.mean(xs)), "min": float(np.min(xs)), "max": float(np.max(xs))} if xs else None

    return {
        "seeds": list(seeds),
        "random": stat([rf[f"random_{s}"]["mean_optimal_distance"] for s in seeds]),
        "irl_random": stat([rf[f"irl_random_{s}"]["mean_optimal_distance"] for s in seeds]),
        "reduction": stat([red[f"irl_random_{s}"]["optimal_distance"] for s in seeds if f"irl_random_{s}" in red]),
        **({"pooled": pooled_reduction(results, list(seeds))} if results is not None and len(rf) else {}),
    }


def _spread(st: dict | None, unit: str) -> str:
    if st is None:
        return "n/a"
    if unit == "%":
        return f"{-100 * st['mean']:+.0f} % ({-100 * st['max']:+.0f} to {-100 * st['min']:+.0f} %)"
    return f"{st['mean']:.3f} m ({st['min']:.3f} to {st['max']:.3f})"


def training_summary(res, stats) -> dict:
    """What summary.json keeps of one training (res: irl.train.TrainResult, stats: irl.record.RecordStats)."""
    return {
        "evd_reduction": res.evd_reduction,
        "ed_reduction": res.ed_reduction,
        "evd_abs_reduction": res.evd_abs_reduction,
        "optimal_distance_m": [res.history[0]["train_od"], res.history[-1]["train_od"]],
        "cycles": stats.cycles,
        "cycles_without_demo": stats.without_demo,
        "cycles_overlapping": stats.overlaps,
        "epochs": len(res.history) - 1,
        "chosen_epoch": res.chosen_epoch,
        "stop": res.stop_reason,
        "feature_set": res.weights.feature_set,
        "l2": res.l2,
        "prior_search": [{"l2": a, "val_ed": b} for a, b in res.prior_search],
        "unidentified": res.unidentified,
    }


def training_line(res, stats) -> str:
    return (
        f"{stats.cycles} cycles ({stats.without_demo} without a valid demonstration), mean |EVD| "
        f"{-100 * res.evd_abs_reduction:+.0f} %, ED {-100 * res.ed_reduction:+.0f} %, {len(res.history) - 1} epochs "
        f"({res.stop_reason}), {chosen_line(res)}, L2 prior {res.l2:g}"
        + (f"; not identified by the data: {', '.join(res.unidentified)}" if res.unidentified else "")
    )


def segments(st: DemoSettings, styles: tuple[DriverStyle, ...]) -> dict[str, tuple[Scenario, Scenario]]:
    """Training and test segments (different seeds: different roads and driver noise)."""
    seg = {
        "straight": (
            make("straight", st.seed, styles=styles, length_m=st.straight_m),
            make("straight", st.seed + 100, styles=styles, length_m=st.straight_m),
        ),
        "curvy": (
            make("curvy", st.seed, styles=styles, length_m=st.curvy_m),
            make("curvy", st.seed + 100, styles=styles, length_m=st.curvy_m),
        ),
        "urban": (
            make("urban", st.seed, styles=styles, length_m=st.urban_m),
            make("urban", st.seed + 100, styles=styles, length_m=st.urban_m),
        ),
        "traffic": (
            make("highway", st.seed, styles=styles, length_m=st.traffic_m),
            make("highway", st.seed + 100, styles=styles, length_m=st.traffic_m),
        ),
    }
    if st.real and REAL_SEGMENT.is_file() and (not st.only or "real_us101" in st.only):
        real = read_scenario(REAL_SEGMENT)
        demos = tuple(d for d in real.demonstrations if d.odometry.duration_s >= 6.0)
        # every other recorded car: the sample's ids run from free-flowing to congested traffic
        seg["real_us101"] = (replace(real, demonstrations=demos[0::2]), replace(real, demonstrations=demos[1::2]))
    return {k: v for k, v in seg.items() if not st.only or k in st.only}


def validation_segment(kind: str, train_sc: Scenario, st: DemoSettings, styles) -> Scenario | None:
    """The demo's validation road of a synthetic segment kind: the generator's, seed + 50, as long as the training
    segment (None for the real segment, whose training cars validate by car)."""
    gen = {"straight": "straight", "curvy": "curvy", "urban": "urban", "traffic": "highway"}.get(kind)
    if gen is None:
        return None
    length = {"straight": st.straight_m, "curvy": st.curvy_m, "urban": st.urban_m, "traffic": st.traffic_m}[kind]
    return make(gen, st.seed + 50, styles=styles, length_m=length)


def run_demo(
    out: Path,
    device: str = "cpu",
    cfg: Config | None = None,
    settings: DemoSettings | None = None,
    log: Callable[[str], None] = print,
    command: str = "drive-irl demo --full",
) -> dict:
    """The demo's experiment (``settings``, default: the paper-scale one) into ``out``; ``command`` is what the
    report names as its source."""
    out.mkdir(parents=True, exist_ok=True)
    st = settings or DemoSettings()
    if cfg is None:
        cfg = load_config(configs_dir() / ("planner.toml" if device.startswith("cuda") else "demo.toml"))
    expert = load_weights(configs_dir() / "weights" / "expert.toml")
    inits = {**random_inits(st.random_seeds, cfg.features.set), "expert": expert.restricted_to(cfg.features.set)}
    style = load_driver_style(configs_dir() / "drivers" / "calm.toml")
    t_start = time.perf_counter()
    summary: dict = {
        "segments": {},
        "training": {},
        "feature_ceiling": {},
        "settings": asdict(st),
        "device": device,
        "planner": cfg.to_dict()["planner"],
    }
    report = ["# drive-irl demo report", ""]
    for kind, (train_sc, test_sc) in segments(st, (style,)).items():
        log(f"[{kind}] recording buffers on {train_sc.id} ({len(train_sc.demonstrations)} demonstration(s))")
        kdir = out / kind
        kdir.mkdir(exist_ok=True)
        jobs = [(train_sc, None)]
        learned = {}
        bufs = []
        summary["training"][kind] = {}
        inputs = InputCache()  # the training cycles' inputs, for every initial reward and re-recording
        for init_name, init in inits.items():
            buf_path = kdir / f"buffer_{init_name}.h5"
            stats = record(
                jobs,
                cfg,
                init,
                str(buf_path),
                device,
                stride=st.stride,
                max_cycles=st.max_cycles,
                overwrite=True,
                inputs=inputs,
                into=bufs,  # kept in memory as written
            )
            buf = bufs[-1]

            tdir = kdir / f"irl_{init_name}"
            res = train(
                [buf],
                init,
                st.train,
                out_dir=tdir,
                rerecord=rerecorder(
                    jobs,
                    cfg,
                    buf_path.with_name(f"buffer_{init_name}_rerecorded.h5"),
                    device,
                    st.stride,
                    st.max_cycles,
                    inputs,
                ),
                name=f"irl_{init_name}",
                device=device,
            )
            if res.interrupted:  # Ctrl-C inside training: the experiment stops too, and writes no summary
                raise KeyboardInterrupt
            training_figure(res.history, tdir / "training.png", f"{kind}: IRL({init_name})")
            learned[f"irl_{init_name}"] = res.weights
            summary["training"][kind][f"irl_{init_name}"] = training_summary(res, stats)
            log(f"[{kind}] IRL({init_name}): {training_line(res, stats)}")
        # a situational model over IRL(expert): each cycle its own weights from its context, its epoch chosen on
        # another road and driver of the kind (the segment's one drive cannot validate a model of situations)
        if st.situational:
            val_sc = validation_segment(kind, train_sc, st, (style,))
            sit, n_rec = fit_situational_on(
                [train_sc], [val_sc] if val_sc else None, learned["irl_expert"], cfg, device, kdir / "sit_expert",
                SituationalConfig(),
                {"stride": st.stride, "max_cycles": st.max_cycles, "overwrite": True, "inputs": inputs},
            )  # fmt: skip
            learned["sit_expert"] = sit.model
            summary["training"][kind]["sit_expert"] = situational_summary(sit, n_rec)
            log(f"[{kind}] situational(expert): {situational_line(sit)}")
        weights = {**inits, **learned}
        # What a linear reward could reach at best on these policy sets (irl/diagnose.py)
        dg = diagnose(bufs, weights, iterations=300, seed=st.seed, feature_set=cfg.features.set)
        summary["feature_ceiling"][kind] = dg
        log(f"[{kind}] test drives on {test_sc.id}")
        results = evaluate([(test_sc, None)], cfg, weights, expert, device, stride=st.stride, max_cycles=st.eval_cycles)
        summary["segments"][kind] = summarize(results)
        summary["segments"][kind]["random_seeds"] = random_spread(summary["segments"][kind], st.random_seeds, results)
        figs = evaluation_figures(results, weights, kdir)
        figs += situational_figures([(test_sc, None)], cfg, weights, kdir, st.stride, st.eval_cycles)
        write_per_cycle(kdir / "per_cycle.csv", results)
        for n, w in weights.items():
            (kdir / reward_file(n, w)).write_text(w.to_toml())
        s = summary["segments"][kind]
        report += [
            f"## {kind}",
            "",
            f"Training segment {md_escape(train_sc.id)}, test segment {md_escape(test_sc.id)}.",
            "",
            "| reward function | cycles | mean optimal distance [m] | std [m] | mean expected distance [m] "
            "| along / across the human's heading [m] | closest policy of its set [m] "
            "| collisions / follower contacts |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for n, r in s["reward_functions"].items():
            report.append(
                f"| {md_escape(n)} | {r['cycles']} | {r['mean_optimal_distance']:.3f} | "
                f"{r['std_optimal_distance']:.3f} | {r['mean_expected_distance']:.3f} | {along_across(r)} | "
                f"{metres(r.get('mean_closest_distance'))} | {contacts(r)} |"
            )
        report.append("")
        for n, r in s["reductions"].items():
            report.append(
                f"- {n} vs {r['vs']}: optimal-policy distance {100 * r['optimal_distance']:.0f} % lower"
                if r["optimal_distance"] >= 0
                else f"- {n} vs {r['vs']}: optimal-policy distance {-100 * r['optimal_distance']:.0f} % higher"
            )
        c = dg["linear_ceiling"]
        report.append(
            f"- Training buffers, mean distance of a cycle's optimal policy to the human: best policy in the "
            f"sets {dg['best_policy_distance']:.3f} m; best linear reward found by direct search "
            f"{c['held_out_distance']:.3f} m (held-out cycles); "
            + ", ".join(f"{n} {d:.3f} m" for n, d in dg["optimal_distance"].items() if not n.startswith("recording"))
            + " (`drive-irl diagnose`)"
        )
        for n in dg["optimal_distance"]:
            gaps = describe_gaps(dg["features"], n) if n.startswith("irl_") else ""
            if gaps:
                report.append(f"- {n}'s optimal policy against the closest, the features that part most: {gaps}")
        for n, tr in summary["training"][kind].items():
            if n.startswith("sit_"):
                tv = tr["train_od_m"] + tr["val_od_m"]
                report.append(
                    f"- {n} training (a situational model over irl_{n[4:]}): epoch {tr['chosen_epoch']} of "
                    f"{tr['epochs']} kept ({tr['stop_reason']}); optimal policy on the recorded sets {tv[0]:.3f} -> "
                    f"{tv[1]:.3f} m (training cycles), {tv[2]:.3f} -> {tv[3]:.3f} m (held-out cycles)"
                )
                continue
            report.append(
                f"- {n} training: mean |EVD| {-100 * tr['evd_abs_reduction']:+.0f} % (signed EVD "
                f"{-100 * tr['evd_reduction']:+.0f} %), ED "
                f"{-100 * tr['ed_reduction']:+.0f} %, optimal policy {tr['optimal_distance_m'][0]:.3f} -> "
                f"{tr['optimal_distance_m'][1]:.3f} m ({tr['cycles']} cycles, {tr['cycles_without_demo']} "
                "without a valid demonstration)"
            )
        report.append("")
        sp = summary["segments"][kind]["random_seeds"]
        report.append(
            f"- Over the {len(sp['seeds'])} random rewards: random {_spread(sp['random'], 'm')}, IRL(random) "
            f"{_spread(sp['irl_random'], 'm')}, reduction {_spread(sp['reduction'], '%')}"
        )
        report.append("")
        for n in learned:
            report += [
                figure_markdown(
                    f"{kind}/{n}/training.png",
                    f"{kind}, {n}. {caption('situational' if n.startswith('sit_') else 'training')}",
                ),
                "",
            ]
        for f in figs:
            report += [figure_markdown(f"{kind}/{f.name}", f"{kind}: {caption(f)}"), ""]
        _write(out / "summary.json", json.dumps(summary, indent=2))
        write_report(out, "\n".join(report) + "\n")
    summary["elapsed_s"] = round(time.perf_counter() - t_start, 1)
    report[2:2] = [
        f"Device `{device}`, {summary['elapsed_s']} s, planner budget {cfg.planner.budget} x "
        f"{cfg.planner.actions} actions, command: {md_escape(command)}.",
        "",
        GLOSSARY,
        "",
        *demo_table(summary),
        "",
    ]
    _write(out / "summary.json", json.dumps(summary, indent=2))
    write_report(out, "\n".join(report) + "\n")
    return summary


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


# ------------------------------------------------------------------------------------------- more experiments
def run_transfer(
    train_sets: list[Scenario],
    test_sets: list[Scenario],
    out: Path,
    cfg: Config,
    inits: dict,
    device: str = "cpu",
    extra: dict | None = None,
    train_cfg: TrainConfig | None = None,
    stride: int = 1,
    max_cycles: int | None = None,
    log: Callable[[str], None] = print,
    validation_sets: list[Scenario] | None = None,
    situational: SituationalConfig | None = None,
) -> dict:
    """Record on the training scenarios under each initial reward, train IRL(init) per init (the epoch chosen on
    the validation scenarios' cars, or on held-out training cars without them), with ``situational`` a
    situational model over each IRL(init) (sit_INIT, :func:`fit_situational_on`), and test every reward function
    (the inits, their IRL versions, the models and ``extra``) on the held-out scenarios."""
    from drive_irl.config import load_weights as _lw

    out.mkdir(parents=True, exist_ok=True)
    expert = _lw(configs_dir() / "weights" / "expert.toml")
    learned, training = {}, {}
    inputs = InputCache()  # the training and validation cycles' inputs, for every initial reward and re-recording
    seconds = {"record": 0.0, "train": 0.0, "evaluate": 0.0}
    """wall time of each part (training includes its re-recordings)"""
    for name, w in inits.items():
        p = out / f"buffer_{name}.h5"
        t0 = time.perf_counter()
        kw = {"stride": stride, "max_cycles": max_cycles, "overwrite": True, "inputs": inputs}
        buffers, val = [], None  # as written, kept in memory (not read back)
        stats = record([(sc, None) for sc in train_sets], cfg, w, str(p), device, **kw, into=buffers)
        if validation_sets:
            vs, val = [(sc, None) for sc in validation_sets], []
            record(vs, cfg, w, str(out / f"validation_{name}.h5"), device, **kw, into=val)
        t1 = time.perf_counter()
        seconds["record"] += t1 - t0
        res = train(
            buffers,
            w,
            train_cfg,
            out_dir=out / f"irl_{name}",
            rerecord=rerecorder(
                [(sc, None) for sc in train_sets],
                cfg,
                out / f"buffer_{name}_rerecorded.h5",
                device,
                stride,
                max_cycles,
                inputs,
            ),
            name=f"irl_{name}",
            validation=val,
            device=device,
        )
        seconds["train"] += time.perf_counter() - t1
        if res.interrupted:
            raise KeyboardInterrupt
        training_figure(res.history, out / f"irl_{name}" / "training.png", f"IRL({name})")
        learned[f"irl_{name}"] = res.weights
        training[f"irl_{name}"] = training_summary(res, stats)
        log(f"IRL({name}): {training_line(res, stats)}")
        if situational is not None:
            t1 = time.perf_counter()
            sit, n_rec = fit_situational_on(
                train_sets, validation_sets, res.weights, cfg, device, out / f"sit_{name}", situational, kw, train_cfg
            )
            seconds["situational"] = seconds.get("situational", 0.0) + time.perf_counter() - t1
            learned[f"sit_{name}"] = sit.model
            training[f"sit_{name}"] = situational_summary(sit, n_rec)
            log(f"situational({name}): {situational_line(sit)}")
    weights = {**inits, **(extra or {}), **learned}
    t0 = time.perf_counter()
    results = evaluate(
        [(sc, None) for sc in test_sets], cfg, weights, expert, device, stride=stride, max_cycles=max_cycles
    )
    seconds["evaluate"] = time.perf_counter() - t0
    test = summarize(results)
    seeds = [int(n[7:]) for n in inits if n.startswith("random_") and n[7:].isdigit()]
    if seeds:
        test["random_seeds"] = random_spread(test, seeds, results)
    summary = {
        "test": test,
        "training": training,
        "train_scenarios": [sc.id for sc in train_sets],
        "validation_scenarios": [sc.id for sc in validation_sets or ()],
        "test_scenarios": [sc.id for sc in test_sets],
        "seconds": {k: round(v, 3) for k, v in seconds.items()},
    }
    figs = evaluation_figures(results, weights, out)
    figs += situational_figures([(sc, None) for sc in test_sets], cfg, weights, out, stride, max_cycles)
    write_per_cycle(out / "per_cycle.csv", results)
    for n, w in weights.items():
        (out / reward_file(n, w)).write_text(w.to_toml())
    _write(out / "summary.json", json.dumps(summary, indent=2))
    source = f"Trained on {', '.join(summary['train_scenarios'])}; tested on {', '.join(summary['test_scenarios'])}."
    write_report(out, evaluation_markdown(test, figs, f"drive-irl: test drives of {out.name}", source))
    return summary


def reward_file(name: str, w) -> str:
    """The file an experiment writes a reward to: model_NAME.toml for a situational model (``w`` one, or True),
    weights_NAME.toml for linear weights."""
    return f"model_{name}.toml" if w is True or is_situational(w) else f"weights_{name}.toml"


def fit_situational_on(train_sets, validation_sets, base, cfg, device, out: Path, scfg, kw: dict, train_cfg=None):
    """A situational model over the linear weights ``base``: the training (and validation) scenarios recorded
    under ``base`` into ``out`` (the policy sets its planner proposes, with each cycle's context), the model
    trained on them (validation: the validation scenarios' cars, else cars held out of training), its history and
    figure beside it. Returns (irl.situational.SituationalResult, cycles recorded)."""
    from drive_irl.irl.plots import situational_figure
    from drive_irl.irl.situational import fit_situational, write_history
    from drive_irl.rewards.situational import write_model

    out.mkdir(parents=True, exist_ok=True)
    bufs, val = [], None
    st = record([(sc, None) for sc in train_sets], cfg, base, str(out / "buffer.h5"), device, **kw, into=bufs)
    if validation_sets:
        val = []
        record([(sc, None) for sc in validation_sets], cfg, base, str(out / "validation.h5"), device, **kw, into=val)
    vf = (train_cfg or TrainConfig()).val_fraction
    res = fit_situational(bufs, base, val, scfg, vf, name=out.name)
    write_model(res.model, out / "model.toml")
    write_history(out / "history.csv", res.history)
    situational_figure(res.history, out / "training.png", f"situational model over {base.name or 'IRL'}")
    return res, st.cycles


def situational_summary(res, cycles: int) -> dict:
    """What summary.json keeps of a situational training (res: irl.situational.SituationalResult)."""
    h0, hc = res.history[0], res.history[res.chosen_epoch]
    return {
        "chosen_epoch": res.chosen_epoch,
        "epochs": len(res.history) - 1,
        "stop_reason": res.stop_reason,
        "cycles_recorded": int(cycles),
        "train_od_m": [h0["train_od"], hc["train_od"]],
        "val_od_m": [h0["val_od"], hc["val_od"]],
        "mean_abs_modulation": hc["mean_abs_h"],
    }


def situational_line(res) -> str:
    h0, hc = res.history[0], res.history[res.chosen_epoch]
    return (
        f"epoch {res.chosen_epoch} of {len(res.history) - 1} ({res.stop_reason}); optimal policy on the recorded sets: "
        f"training cars {h0['train_od']:.3f} -> {hc['train_od']:.3f} m, validation cars {h0['val_od']:.3f} -> "
        f"{hc['val_od']:.3f} m"
    )


def planted_scenarios(
    hidden, cfg: Config, device: str, seeds=(21, 121), length_m: float = 600.0, cycles: int = 200
) -> list[Scenario]:
    """Straight segments whose demonstration the planner itself drove closed-loop under ``hidden`` weights."""
    from drive_irl.planner_warp.mpc import drive_closed_loop
    from drive_irl.planner_warp.planner import Planner
    from drive_irl.world.maps import RoadMap
    from drive_irl.world.odometry import Odometry
    from drive_irl.world.scenario import Demonstration

    out = []
    for s in seeds:
        sc = make("straight", s, length_m=length_m)
        fmap = RoadMap(sc, cfg.features)
        pl = Planner(cfg, fmap, sc.stop_lines, device)
        res = drive_closed_loop(sc, fmap, cfg, hidden.as_array(), pl, cycles=cycles)
        if res.interrupted:  # Ctrl-C while the demonstrations are driven: the experiment stops, not the drive
            raise KeyboardInterrupt
        tr = res.trajectory()
        keep = np.concatenate([[True], np.diff(tr[:, 0]) > 1e-9])
        tr = tr[keep]
        cols = dict(zip(("t", "x", "y", "yaw", "v", "a", "delta"), tr.T, strict=True))
        demo = Demonstration("planted", Odometry.from_columns(cols, "planted"), "planner")
        out.append(replace(sc, demonstrations=(demo,), id=f"planted-{s}"))
    return out


def run_planted(
    out: Path,
    device: str = "cpu",
    cfg: Config | None = None,
    quick: bool = False,
    log: Callable[[str], None] = print,
    train_cfg: TrainConfig | None = None,
    random_seeds: tuple[int, ...] = (7, 8, 9, 10, 11),
) -> dict:
    """Planted weights: demonstrations driven by the planner under hidden weights; IRL(random), from each random
    seed, should recover a reward that drives like them (the seeds' mean within 2x of the hidden weights'
    distance and below 20 % of random's mean)."""
    cfg = cfg or load_config(configs_dir() / ("planner.toml" if device.startswith("cuda") else "demo.toml"))
    hidden = load_weights(configs_dir() / "weights" / "planted.toml")
    hidden = replace(hidden, name="hidden")
    n = 60 if quick else 200
    train_sc, test_sc = planted_scenarios(hidden, cfg, device, cycles=n + 25, length_m=400 if quick else 900)
    log(
        f"planted: demonstrations of {train_sc.demonstrations[0].odometry.duration_s:.0f} s driven under the "
        "hidden weights"
    )
    s = run_transfer(
        [train_sc],
        [test_sc],
        out,
        cfg,
        random_inits(random_seeds, hidden.feature_set),
        device,
        extra={"hidden": hidden},
        train_cfg=train_cfg,
        max_cycles=n,
        log=log,
    )
    d_h = s["test"]["reward_functions"]["hidden"]["mean_optimal_distance"]
    sp = s["test"]["random_seeds"]
    d_r, d_i = sp["random"]["mean"], sp["irl_random"]["mean"]
    s["checks"] = {
        "irl_over_hidden": d_i / d_h,
        "irl_over_random": d_i / d_r,
        "within_2x_of_hidden": d_i <= 2 * d_h,
        "below_20pct_of_random": d_i <= 0.2 * d_r,
    }
    _write(out / "summary.json", json.dumps(s, indent=2))
    checks = [f"- {k}: {v:.3f}" if isinstance(v, float) else f"- {k}: {v}" for k, v in s["checks"].items()]
    write_report(out, (out / "report.md").read_text() + "\n## Checks\n\n" + "\n".join(checks) + "\n")
    return s


def run_dataset(
    manifest,
    out: Path,
    device: str = "cpu",
    cfg: Config | None = None,
    locations: list[str] | None = None,
    max_cycles: int | None = None,
    log: Callable[[str], None] = print,
    train_cfg: TrainConfig | None = None,
    random_seeds: tuple[int, ...] = (7, 8, 9, 10, 11),
    situational: SituationalConfig | None = SituationalConfig(),
) -> dict:
    """Real drivers from a dataset manifest (experiments.dataset): per location, record on its train split, choose
    the epoch on its validation split (with ``situational``, a situational model over each learned linear reward
    too, its epoch chosen there as well), report on its test split; then every cross-location entry whose training
    location ran (its learned weights on another location's files). Writes out/LOCATION/... and out/summary.json."""
    from drive_irl.experiments.dataset import scenarios as dataset_scenarios

    cfg = cfg or load_config(configs_dir() / ("planner.toml" if device.startswith("cuda") else "demo.toml"))
    manifest.check_locations(locations)
    names = locations or list(manifest.locations)
    expert = load_weights(configs_dir() / "weights" / "expert.toml")
    work = out / "scenarios"

    def load(files: list[str]) -> list[Scenario]:
        scs = [read_scenario(p) for p in dataset_scenarios(manifest, files, work, cfg.planner.horizon_s)]
        return [sc for sc in scs if sc.demonstrations]

    t_start = time.perf_counter()
    summary: dict = {"manifest": str(manifest.path), "locations": {}, "cross": {}}
    learned: dict[str, dict] = {}
    for loc in names:
        splits = {k: load(v) for k, v in manifest.locations[loc].items()}
        if not splits["train"] or not splits["test"]:
            raise InputError(
                f"[locations.{loc}]: no train or test file has a car longer than the horizon", manifest.path
            )
        log(f"{loc}: " + ", ".join(f"{k} {len(v)} files" for k, v in splits.items()))
        s = run_transfer(
            splits["train"],
            splits["test"],
            out / loc,
            cfg,
            {**random_inits(random_seeds, cfg.features.set), "expert": expert.restricted_to(cfg.features.set)},
            device,
            train_cfg=train_cfg,
            max_cycles=max_cycles,
            log=lambda m, loc=loc: log(f"{loc}: {m}"),
            validation_sets=splits.get("validation"),
            situational=situational,
        )
        summary["locations"][loc] = s
        log(f"{loc}: " + ", ".join(f"{k} {v:.0f} s" for k, v in s["seconds"].items()))
        names = [n for n in s["test"]["reward_functions"] if n not in s["test"]["baselines"]]
        learned[loc] = {n: load_reward(out / loc / reward_file(n, n.startswith("sit_"))) for n in names}
    for name, c in manifest.cross.items():
        if c["train"] not in learned:
            continue
        test = load(c["test"])
        res = evaluate([(sc, None) for sc in test], cfg, learned[c["train"]], expert, device, max_cycles=max_cycles)
        (out / name).mkdir(parents=True, exist_ok=True)
        write_per_cycle(out / name / "per_cycle.csv", res)
        t = summarize(res)
        if all(f"random_{s}" in res for s in random_seeds):
            t["random_seeds"] = random_spread(t, random_seeds, res)
        summary["cross"][name] = {"train": c["train"], "test": t, "test_scenarios": [sc.id for sc in test]}
        log(f"{name}: weights of {c['train']} on {len(test)} files")
    summary["elapsed_s"] = round(time.perf_counter() - t_start, 1)
    _write(out / "summary.json", json.dumps(summary, indent=2))
    write_report(out, dataset_report(summary, out))
    return summary


def dataset_report(summary: dict, out: Path | None = None) -> str:
    """report.md of a dataset experiment: per location and cross entry, every reward function and baseline, and
    every reduction with its 95 % interval over the test cars; with ``out``, each location's distance figures."""
    lines = [f"# drive-irl experiment dataset: {md_escape(summary['manifest'])}", "", GLOSSARY, ""]
    entries = [(f"location {k}", v) for k, v in summary["locations"].items()]
    entries += [(f"cross {k} (weights of {v['train']})", v) for k, v in summary["cross"].items()]
    for title, e in entries:
        t = e["test"]
        lines += [f"## {md_escape(title)}", "", f"Test scenarios: {md_escape(', '.join(e['test_scenarios']))}.", ""]
        lines += [
            "| reward function or baseline | cycles | mean optimal distance [m] | along / across the human's heading "
            "[m] | collisions / follower contacts |",
            "|---|---|---|---|---|",
        ]
        for n, r in t["reward_functions"].items():
            lines.append(
                f"| {md_escape(n)} | {r['cycles']} | {r['mean_optimal_distance']:.3f} | {along_across(r)} "
                f"| {contacts(r)} |"
            )
        lines += ["", *reduction_rows(t["reductions"], "cars")]
        sp = t.get("random_seeds")
        if sp and sp.get("pooled"):
            p = sp["pooled"]
            lo, hi = p["optimal_distance_ci"]
            lines.append(
                f"| irl_random, {len(sp['seeds'])} seeds pooled | random | {-100 * p['optimal_distance']:+.0f} % | "
                f"{-100 * hi:+.0f} to {-100 * lo:+.0f} % | |"
            )
        lines.append("")
        loc = title.split(" ", 1)[1] if title.startswith("location ") else None
        for fig in ("distance_cdf.png", "distance_over_cycles.png"):
            if out is not None and loc is not None and (out / loc / fig).is_file():
                lines += [figure_markdown(f"{loc}/{fig}", f"{loc}: {caption(fig)}"), ""]
    return "\n".join(lines) + "\n"
