"""``drive-irl bench``: kernel and pipeline timings over a sweep of sizes, written as JSON.

Timings: warm-up first, then repeats; median and spread (IQR). On CUDA every timed block ends with a device
synchronize; the full cycle is timed eagerly and as a CUDA-graph replay. Speed belongs here, never in tests."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import importlib.resources
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import warp as wp

from drive_irl.config import (
    Config,
    PlannerConfig,
    TrainConfig,
    Weights,
    configs_dir,
    load_driver_style,
    load_weights,
)
from drive_irl.errors import InputError, ResourceError
from drive_irl.layout import K
from drive_irl.planner_warp.planner import CycleRequest, Planner
from drive_irl.planner_warp.reference import plan_reference
from drive_irl.planner_warp.warp_init import init_warp, warp_device
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize

from . import memory

# H100 figures of this kernel shape (../shared/gpu/README.md): interleaved float4 map lookups, and the
# arithmetic alone without lookups.
ROOFLINE_LOOKUP_GSUBSTEPS = 86.0
ROOFLINE_ARITHMETIC_GSUBSTEPS = 285.0


def parse_sizes(text: str) -> list[tuple[int, int]]:
    """'4096x64,65536x64' -> [(4096, 64), (65536, 64)]; actions must split into 8 x (actions / 8) or 4 x 4."""
    out = []
    for item in text.split(","):
        try:
            n, a = (int(v) for v in item.lower().split("x"))
        except ValueError:
            raise InputError(f"size {item!r} is not STATESxACTIONS (for example 4096x64)", key="--sizes") from None
        if not (1 <= n <= 1_048_576) or a < 1 or a > 4096:
            raise InputError(f"size {item!r} out of range (states 1..1048576, actions 1..4096)", key="--sizes")
        out.append((n, a))
    return out


def split_actions(a: int) -> tuple[int, int]:
    lon = 8 if a % 8 == 0 else (4 if a % 4 == 0 else 1)
    return lon, a // lon


def _timeit(fn: Callable[[], None], device, repeats: int, warmup: int = 2) -> dict:
    for _ in range(warmup):
        fn()
    wp.synchronize_device(device)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        ts.append((time.perf_counter() - t0) * 1e3)
    q = np.percentile(ts, [25, 50, 75])
    return {"median_ms": float(q[1]), "iqr_ms": float(q[2] - q[0]), "min_ms": float(min(ts)), "repeats": repeats}


def profile_ops(ops: list[tuple[str, Callable[[], None]]], device, repeats: int) -> dict:
    """Each op of a sequence timed on its own (synchronized before and after), the sequence always run whole
    and in order so that every op sees the state it expects: {name: median and spread [ms]}."""
    ts: dict[str, list[float]] = {name: [] for name, _ in ops}
    for rep in range(repeats + 1):  # the first pass warms up
        for name, op in ops:
            wp.synchronize_device(device)
            t0 = time.perf_counter()
            op()
            wp.synchronize_device(device)
            if rep:
                ts[name].append((time.perf_counter() - t0) * 1e3)
    out = {}
    for name, v in ts.items():
        q = np.percentile(v, [25, 50, 75])
        out[name] = {"median_ms": float(q[1]), "iqr_ms": float(q[2] - q[0])}
    return out


def graph_nodes(graph) -> int | None:
    """Nodes of a captured CUDA graph (kernels, memset and copy nodes; CUB's sorts add several each), read with
    the driver's cuGraphGetNodes; None where the driver or the handle cannot be had."""
    import ctypes

    handle = getattr(graph, "graph", None)
    if handle is None:
        return None
    try:
        lib = ctypes.CDLL("libcuda.so.1")
    except OSError:
        return None
    n = ctypes.c_size_t(0)
    rc = lib.cuGraphGetNodes(ctypes.c_void_p(getattr(handle, "value", handle)), None, ctypes.byref(n))
    return int(n.value) if rc == 0 else None


def graph_profile(pl: Planner, device, repeats: int) -> dict:
    """The cycle as one CUDA graph with a timing event after every launch (events recorded as graph nodes):
    each operation's time within the replay, summed over the horizon steps (CUB's sorts with all their nodes),
    and the replay's total, which the events lengthen a little against the graph without them
    (``cycle_graph``): {"ops_ms": {name: median [ms] a cycle}, "step_ms": [median of each step], "total_ms"}."""
    marks: list[tuple[str, wp.Event]] = []

    def mark(name: str) -> None:
        marks.append((name, wp.record_event(wp.Event(device, enable_timing=True))))

    pl.grow_sort_storage()
    with wp.ScopedCapture(device=device, force_module_load=True) as cap:
        mark("start")
        pl.launch_cycle(mark)
    per_op: dict[str, list[float]] = {}
    steps: list[list[float]] = []
    totals = []
    per_step = [len(pl.step_ops(t)) for t in range(pl.H)]
    ends = np.cumsum(per_step)
    for rep in range(repeats + 2):  # two warm-ups
        wp.capture_launch(cap.graph)
        wp.synchronize_device(device)
        if rep < 2:
            continue
        times: dict[str, float] = {}
        gaps = [wp.get_event_elapsed_time(marks[i - 1][1], marks[i][1]) for i in range(1, len(marks))]
        for (name, _), ms in zip(marks[1:], gaps, strict=True):
            times[name] = times.get(name, 0.0) + ms
        for name, ms in times.items():
            per_op.setdefault(name, []).append(ms)
        body = gaps[1:-1]  # between load_inputs and backtrack: the steps' launches
        steps.append([sum(body[e - n : e]) for n, e in zip(per_step, ends, strict=True)])
        totals.append(sum(gaps))
    return {
        "ops_ms": {name: float(np.median(v)) for name, v in per_op.items()},
        "step_ms": [float(x) for x in np.median(np.array(steps), axis=0)],
        "total_ms": float(np.median(totals)),
        "repeats": repeats,
    }


@wp.kernel(enable_backward=False)
def _noop(a: wp.array(dtype=int)):
    i = wp.tid()
    if i < 0:
        a[0] = i


def graph_floor(device, nodes: int, candidates: int, pool: int, repeats: int) -> dict:
    """What a graph costs before any work: `nodes` launches of a kernel that does nothing, one thread each or
    `candidates` threads each, in a chain; and CUB's radix sort (Warp's radix_sort_pairs) alone in a graph at a
    step's sizes: `candidates` pairs of 64-bit keys over 32 bits (sort_by_value), `pool` pairs of int keys over
    16 bits (sort_by_cell, sort_by_rank). Medians [ms] of a replay, and per node or per sort."""
    out = {}
    dummy = wp.zeros(1, dtype=int, device=device)
    for label, dim in (("one_thread", 1), ("candidates", candidates)):
        with wp.ScopedCapture(device=device) as cap:
            for _ in range(nodes):
                wp.launch(_noop, dim=dim, inputs=[dummy], device=device)
        t = _timeit(lambda g=cap.graph: wp.capture_launch(g), device, repeats)["median_ms"]
        out[f"noop_{label}"] = {"nodes": nodes, "threads": dim, "graph_ms": t, "us_per_node": 1e3 * t / nodes}
    rng = np.random.default_rng(0)
    for label, n, dtype, bits in (("value", candidates, wp.uint64, 32), ("short", pool, int, 16)):
        host = rng.integers(0, 1 << bits, size=2 * n).astype(np.uint64 if dtype is wp.uint64 else np.int32)
        keys = wp.array(host, dtype=dtype, device=device)
        vals = wp.zeros(2 * n, dtype=int, device=device)
        wp.utils.radix_sort_pairs(keys, vals, n, 0, bits)
        with wp.ScopedCapture(device=device) as cap:
            for _ in range(8):
                wp.utils.radix_sort_pairs(keys, vals, n, 0, bits)
        t = _timeit(lambda g=cap.graph: wp.capture_launch(g), device, repeats)["median_ms"]
        out[f"sort_{label}"] = {"pairs": n, "bits": bits, "graph_nodes": graph_nodes(cap.graph), "ms_per_sort": t / 8}
    return out


def _start(sc):
    s = sc.demonstrations[0].odometry.at(10.0)
    return {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}


def _rate(g: float) -> str:
    """A rate given in G/s, with the prefix that shows its digits (G on a GPU, M on the CPU)."""
    return f"{g:.2f} G" if g >= 0.1 else f"{1e3 * g:.1f} M"


def bench(
    device: str = "cpu",
    sizes: list[tuple[int, int]] | None = None,
    quick: bool = False,
    log: Callable[[str], None] = print,
    fleet: tuple[int, ...] = (),
) -> dict:
    """``fleet``: also record one set of demonstrations on a local Ray cluster of each of these sizes
    (``bench_fleet``; minutes, so asked for by ``--fleet N``)."""
    dev = warp_device(device)
    if sizes is None:
        if dev.is_cuda:
            sizes = [(1024, 16), (4096, 16), (4096, 64), (4096, 128), (16384, 64), (65536, 64)]
            if quick:
                sizes = [(4096, 64), (65536, 64)]
        else:
            sizes = [(256, 16), (1024, 64)] if quick else [(256, 16), (1024, 16), (1024, 64), (4096, 64)]
    repeats = 5 if quick else (50 if dev.is_cuda else 10)
    sc = make("curvy", 5, length_m=600.0)
    fmap = rasterize(sc)
    theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    od = sc.demonstrations[0].odometry
    start = _start(sc)
    out: dict = {
        "device": str(dev),
        "device_name": dev.name,
        "warp_version": wp.config.version,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "quick": quick,
        "map_cells": int(fmap.data.shape[0] * fmap.data.shape[1]),
        "sizes": [],
        "roofline_reference": {
            "lookup_bound_gsubsteps": ROOFLINE_LOOKUP_GSUBSTEPS,
            "arithmetic_bound_gsubsteps": ROOFLINE_ARITHMETIC_GSUBSTEPS,
            "source": "H100, ../shared/gpu/README.md",
        },
    }
    for n, a in sizes:
        out["sizes"].append(_bench_size(n, a, dev, fmap, sc, theta, od, start, repeats, log))
    out["traffic"] = bench_traffic(dev, quick, log)
    if dev.is_cuda or not quick:
        out["batched_cycle"] = bench_batched(dev, fmap, sc, theta, od, start, repeats, log)
    out["record"] = bench_record(sc, dev, quick, log)
    out["train"] = bench_train(quick, log, dev)
    out["situational"] = bench_situational(dev, quick, log)
    if fleet:
        out["fleet"] = bench_fleet(str(dev), fleet, quick, log)
    return out


def bench_fleet(device: str, workers: tuple[int, ...], quick: bool, log) -> dict:
    """``record --workers W`` for each W on one set of jobs (6 curvy roads, 2 drivers each, in groups of one
    scenario): wall time including Ray's start, cycles per second, the speed-up over the first W, and whether
    every merged buffer equals the first one."""
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.fleet import record_fleet

    styles = tuple(load_driver_style(configs_dir() / "drivers" / f"{n}.toml") for n in ("calm", "sporty"))
    jobs = [(make("curvy", seed, styles=styles, length_m=300.0), None) for seed in range(1, 7)]
    n, a = (256, 16) if quick else (512, 32)
    lon, lat = split_actions(a)
    cfg = Config(PlannerConfig(budget=n, actions_lon=lon, actions_lat=lat))
    cycles = 10 if quick else 80
    w = load_weights(configs_dir() / "weights" / "expert.toml")
    out: dict = {"states": n, "actions": a, "max_cycles_per_demo": cycles, "runs": []}
    first = None
    with tempfile.TemporaryDirectory() as d:
        for k in workers:
            p = Path(d) / f"w{k}.h5"
            t0 = time.perf_counter()
            st = record_fleet(jobs, cfg, w, p, workers=k, device=device, max_cycles=cycles)
            dt = time.perf_counter() - t0
            b = read_buffer(p)
            same = True
            if first is None:
                first = b
            else:
                same = all(
                    np.array_equal(getattr(first, f), getattr(b, f))
                    for f in ("features", "distance", "value", "offset", "demo_index", "start_state", "t", "source")
                )
            out["runs"].append({"workers": k, "cycles": st.cycles, "wall_s": dt, "cycles_per_s": st.cycles / dt,
                                "identical_to_first": bool(same)})  # fmt: skip
            log(f"fleet of {k}: {st.cycles} cycles in {dt:.1f} s ({st.cycles / dt:.1f}/s)")
    base = out["runs"][0]["wall_s"]
    for r in out["runs"]:
        r["speedup"] = base / r["wall_s"]
    return out


def planned_once(cfg: Config, fmap, sc, theta, od, start, dev) -> tuple[Planner, np.ndarray, int]:
    """A planner after one eager cycle from ``start`` at t = 10 s: the planner, its states kept per layer and the
    first layer that holds the whole budget (the last where none does), where single steps are timed."""
    pl = Planner(cfg, fmap, sc.stop_lines, str(dev))
    pl.set_inputs(start, theta, 10.0, 0, od)
    pl.use_graph = False
    pl.run_cycle()
    wp.synchronize_device(dev)
    counts = pl.nodes.count.numpy()
    full = [t for t in range(cfg.planner.horizon_steps) if counts[t] == cfg.planner.budget]
    return pl, counts, full[0] if full else cfg.planner.horizon_steps - 1


def _bench_size(n: int, a: int, dev, fmap, sc, theta, od, start, repeats: int, log) -> dict:
    lon, lat = split_actions(a)
    cfg = Config(PlannerConfig(budget=n, actions_lon=lon, actions_lat=lat))
    # time single steps on the first full layer (the tree fills the budget after a few steps)
    pl, counts, mid = planned_once(cfg, fmap, sc, theta, od, start, dev)
    n_par = int(counts[mid])
    substeps_step = n_par * a * cfg.planner.substeps
    r = {
        "states": n,
        "actions": a,
        "horizon": cfg.planner.horizon_steps,
        "substeps": cfg.planner.substeps,
        "kept_per_layer": counts.tolist(),
        # the candidates each step launches and sorts: A for each state its layer can hold
        "candidates_per_step": [pl.step_candidates(t) for t in range(cfg.planner.horizon_steps)],
    }
    r["sample_actions"] = _timeit(lambda: pl.launch_sample(mid), dev, repeats)
    r["expand"] = _timeit(lambda: pl.launch_expand(mid), dev, repeats)
    r["expand"]["gsubsteps_per_s"] = substeps_step / (r["expand"]["median_ms"] * 1e-3) / 1e9
    r["prune"] = _timeit(lambda: pl.launch_prune(mid), dev, repeats)
    # per operation of one horizon step (eager: on CUDA each includes a launch's overhead)
    r["step_ops"] = profile_ops(pl.step_ops(mid), dev, repeats)
    r["backtrack"] = _timeit(pl.launch_backtrack, dev, repeats)
    # restore a consistent state after timing single steps, then the full cycle
    pl.set_inputs(start, theta, 10.0, 0, od)
    r["cycle_eager"] = _timeit(pl.run_cycle, dev, repeats)
    total_sub = sum(int(c) * a for c in counts[: cfg.planner.horizon_steps]) * cfg.planner.substeps
    r["cycle_eager"]["gsubsteps_per_s"] = total_sub / (r["cycle_eager"]["median_ms"] * 1e-3) / 1e9
    if dev.is_cuda:
        pl.use_graph = True
        r["cycle_graph"] = _timeit(pl.run_cycle, dev, repeats)
        r["cycle_graph"]["gsubsteps_per_s"] = total_sub / (r["cycle_graph"]["median_ms"] * 1e-3) / 1e9
        nodes = graph_nodes(pl.graph)
        r["cycle_graph"]["graph_nodes"] = nodes
        if nodes is not None:  # upload, zeroing and backtrack are three of them
            r["cycle_graph"]["graph_nodes_per_step"] = (nodes - 3) / cfg.planner.horizon_steps
        r["cycle_graph"]["launches_per_step"] = len(pl.step_ops(mid))
        r["graph_profile"] = graph_profile(pl, dev, repeats)
        r["graph_floor"] = graph_floor(dev, nodes or 300, pl.step_candidates(mid), pl.pool, repeats)
        r["expand"]["share_of_lookup_bound"] = r["expand"]["gsubsteps_per_s"] / ROOFLINE_LOOKUP_GSUBSTEPS
        r["expand"]["share_of_arithmetic_bound"] = r["expand"]["gsubsteps_per_s"] / ROOFLINE_ARITHMETIC_GSUBSTEPS
    # the estimate checked before allocating, against what a fresh process really takes for this size
    r["memory"] = memory.measure(n, a, str(dev))
    r["full_cycle_ms"] = r.get("cycle_graph", r["cycle_eager"])["median_ms"]
    # NumPy reference of the same cycle (small sizes only: it is slow)
    if n * a <= (65536 if dev.is_cuda else 65536):
        ref = _timeit(
            lambda cfg=cfg: plan_reference(cfg, fmap, sc.stop_lines, start, theta, 10.0, 0, od),
            "cpu",
            max(2, repeats // 5),
            warmup=1,
        )
        r["numpy_reference"] = ref
        r["speedup_vs_numpy"] = ref["median_ms"] / r["full_cycle_ms"]
    log(
        f"{n:>6} x {a:<4} cycle {r['full_cycle_ms']:.3f} ms, expand {r['expand']['median_ms']:.3f} ms "
        f"({_rate(r['expand']['gsubsteps_per_s'])} sub-steps/s), prune {r['prune']['median_ms']:.3f} ms"
        + (f", {r['speedup_vs_numpy']:.1f}x NumPy" if "speedup_vs_numpy" in r else "")
        + f", memory {r['memory']['measured_mib']:.0f} MiB (estimate {r['memory']['estimate_mib']:.0f})"
    )
    return r


def bench_batched(dev, fmap, sc, theta, od, start, repeats: int, log) -> dict:
    """The full cycle of one launch sequence planning B cycles (the same cycle in every slot; on CUDA a graph
    replay) at paper scale on CUDA (B = 1, 8, 64, 256), 256 x 16 on the CPU (B = 1, 4): milliseconds per
    launch sequence and per cycle."""
    n, a = (4096, 64) if dev.is_cuda else (256, 16)
    lon, lat = split_actions(a)
    cfg = Config(PlannerConfig(budget=n, actions_lon=lon, actions_lat=lat))
    res: dict = {"states": n, "actions": a, "batches": {}}
    for b in (1, 8, 64, 256) if dev.is_cuda else (1, 4):
        try:
            pl = Planner(cfg, fmap, sc.stop_lines, str(dev), batch=b)
        except ResourceError:
            break  # more than the device's memory
        pl.set_batch([CycleRequest(start, theta, 10.0, 0, od)] * b)
        t = _timeit(pl.run_cycle, dev, max(3, repeats // 5))
        t["per_cycle_ms"] = t["median_ms"] / b
        res["batches"][str(b)] = t
        log(
            f"batched {n} x {a}: B = {b}, {t['median_ms']:.3f} ms a launch sequence, {t['per_cycle_ms']:.3f} ms a cycle"
        )
        del pl
    return res


def dense_traffic(sc, start: dict, t0: float, n: int):
    """``sc`` with n vehicles in dense traffic around ``start``: a car 30 m ahead in the ego's lane, the others
    every 10 m in the two lanes to its left, from 150 m behind to 150 m ahead, each lane at its own speed."""
    from dataclasses import replace

    from drive_irl.world.odometry import Odometry
    from drive_irl.world.scenario import Vehicle

    c, s_ = float(np.cos(start["yaw"])), float(np.sin(start["yaw"]))
    t = np.arange(0.0, t0 + 30.0, 0.5)
    spots = [(30.0, 0.0, 0.8)] + [(a, lane * 3.5, 0.7 + 0.15 * lane) for a in range(-150, 151, 10) for lane in (1, 2)]
    vehicles = []
    for i, (ahead, lat, share) in enumerate(spots[:n]):
        v = share * start["v"]
        along = ahead + v * (t - t0)
        cols = {"t": t, "x": start["x"] + c * along - s_ * lat, "y": start["y"] + s_ * along + c * lat}
        cols.update({"yaw": np.full(len(t), start["yaw"]), "v": np.full(len(t), v)})
        vehicles.append(Vehicle(f"v{i}", 4.6, 1.85, Odometry.from_columns(cols, f"v{i}")))
    return replace(sc, vehicles=tuple(vehicles))


def bench_traffic(dev, quick: bool, log) -> dict:
    """The cost of other vehicles: the full cycle with 32 vehicles in dense traffic against the same cycle
    without vehicles, on one planner (paper scale on CUDA, 512 x 32 on the CPU), the same with B cycles a
    launch sequence as playback plans them (``batched``, milliseconds a cycle; not in the CPU's quick run),
    and the host's time for a playback cycle's vehicle inputs (traffic_inputs and the start's overlap check,
    log replay)."""
    from drive_irl.world.traffic import VehicleIndex, overlapping_at, traffic_inputs

    n, a = (4096, 64) if dev.is_cuda else ((256, 16) if quick else (512, 32))
    lon, lat = split_actions(a)
    cfg = Config(PlannerConfig(budget=n, actions_lon=lon, actions_lat=lat))
    sc = make("highway", 5, length_m=800.0)
    start = _start(sc)
    sc = dense_traffic(sc, start, 10.0, cfg.traffic.max_vehicles)
    od = sc.demonstrations[0].odometry
    theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    traffic = traffic_inputs(sc.vehicles, start, 10.0, cfg)
    pl = Planner(cfg, rasterize(sc), (), str(dev))
    repeats = 5 if quick else (50 if dev.is_cuda else 10)
    res: dict = {"states": n, "actions": a, "vehicles": traffic.n}
    for name, tr in (("without", None), ("with", traffic)):
        pl.set_inputs(start, theta, 10.0, 0, od, tr)
        pl.graph = None  # capture anew: graph or not, the same launches
        res[f"cycle_{name}_vehicles"] = _timeit(pl.run_cycle, dev, repeats)
        res[f"valid_{name}_vehicles"] = pl.read_policy_set(start, trajectories=False).valid_candidates.tolist()
    res["ratio"] = res["cycle_with_vehicles"]["median_ms"] / res["cycle_without_vehicles"]["median_ms"]
    # as playback plans: B cycles a launch sequence (64 on CUDA, 4 on the CPU), where fixed costs are shared and
    # the vehicles' share of a cycle shows whole
    b = 64 if dev.is_cuda else 4
    pb = None
    if dev.is_cuda or not quick:
        try:
            pb = Planner(cfg, rasterize(sc), (), str(dev), batch=b)
        except ResourceError:
            pb = None
    if pb is not None:
        batched = {"batch": b}
        for name, tr in (("without", None), ("with", traffic)):
            pb.set_batch([CycleRequest(start, theta, 10.0, 0, od, tr)] * b)
            pb.graph = None
            t = _timeit(pb.run_cycle, dev, max(3, repeats // 5))
            batched[f"{name}_vehicles_ms_per_cycle"] = t["median_ms"] / b
        batched["ratio"] = batched["with_vehicles_ms_per_cycle"] / batched["without_vehicles_ms_per_cycle"]
        res["batched"] = batched
        del pb
    # the host's share: a playback cycle's vehicle upload and start check, over 20 cycle starts 0.2 s apart
    index = VehicleIndex(sc.vehicles, cfg.planner.horizon_s)
    starts = [(10.0 + 0.2 * k, {**start, "x": start["x"] + 0.2 * k * start["v"]}) for k in range(20)]

    def host() -> None:
        for t, s in starts:
            traffic_inputs(sc.vehicles, s, t, cfg, index=index)
            overlapping_at(sc.vehicles, s, t, cfg, index=index)

    h = _timeit(host, "cpu", repeats)
    res["host_inputs_ms_per_cycle"] = h["median_ms"] / len(starts)
    log(
        f"traffic: {n} x {a} cycle with {traffic.n} vehicles {res['cycle_with_vehicles']['median_ms']:.3f} ms, "
        f"without {res['cycle_without_vehicles']['median_ms']:.3f} ms ({res['ratio']:.2f}x); the host's vehicle "
        f"inputs {res['host_inputs_ms_per_cycle']:.3f} ms a cycle"
        + (
            f"; B = {res['batched']['batch']}: {res['batched']['with_vehicles_ms_per_cycle']:.3f} against "
            f"{res['batched']['without_vehicles_ms_per_cycle']:.3f} ms a cycle ({res['batched']['ratio']:.2f}x)"
            if "batched" in res
            else ""
        )
    )
    return res


def record_case(dev, quick: bool = False) -> tuple[Config, np.ndarray]:
    """The recording case's planner (paper scale, 4,096 x 64, on CUDA; 512 x 32 on the CPU, 256 x 16 quick) and
    weights (the expert's)."""
    n, a = (4096, 64) if dev.is_cuda else ((256, 16) if quick else (512, 32))
    lon, lat = split_actions(a)
    theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    return Config(PlannerConfig(budget=n, actions_lon=lon, actions_lat=lat)), theta


def bench_record(sc, dev, quick: bool, log) -> dict:
    """Steady-state playback cycles per second (plan from the odometry with projection, demonstration set,
    HDF5 append including the final flush), at paper scale on CUDA, smaller on the CPU (:func:`record_case`);
    one cycle per launch sequence (the top-level figures) and, under ``batched``, B cycles per launch sequence
    (on CUDA B from the device's free memory, on the CPU 4) with the buffer checked equal to the one-at-a-time
    buffer."""
    cfg, theta = record_case(dev, quick)
    n, a = cfg.planner.budget, cfg.planner.actions
    cycles = 2048 if dev.is_cuda else (20 if quick else 30)  # on CUDA 8 launch sequences of 256: steady state
    res: dict = {"states": n, "actions": a, "cycles": cycles}
    res["includes"] = "planning from the odometry, demonstration set, HDF5 append and final flush"
    one = _record_run(sc, cfg, theta, dev, cycles, 1, keep=4)
    res.update({k: one[k] for k in ("seconds", "cycles_per_s", "file_bytes_per_cycle")})
    log(f"record {n} x {a}: {res['cycles_per_s']:.1f} cycles/s including the HDF5 write")
    if not dev.is_cuda:
        many = _record_run(sc, cfg, theta, dev, cycles, 1, threads=None)
        res["threads"] = {
            "planners": many["planners"],
            "cycles_per_s": many["cycles_per_s"],
            "speedup": many["cycles_per_s"] / one["cycles_per_s"],
            "same_buffer": bool(many["digest"] == one["digest"]),
        }
        log(
            f"record {n} x {a} with {many['planners']} CPU planners in threads: {many['cycles_per_s']:.1f} cycles/s "
            f"({res['threads']['speedup']:.2f}x; same buffer: {res['threads']['same_buffer']})"
        )
    res["write"] = bench_buffer_write(one["kept"])
    log(
        f"buffer write of {res['write']['policies']} policies a cycle (the writer thread): "
        f"{res['write']['ms_per_cycle']:.2f} ms a cycle, at most {res['write']['cycles_per_s']:.0f} cycles/s"
    )
    if dev.is_cuda or not quick:
        many = _record_run(sc, cfg, theta, dev, cycles, None if dev.is_cuda else 4)
        many["same_buffer"] = bool(many.pop("digest") == one["digest"])
        res["batched"] = {k: v for k, v in many.items() if k not in ("digest", "kept")}
        res["batched"]["speedup"] = many["cycles_per_s"] / one["cycles_per_s"]
        log(
            f"record {n} x {a}, {many['batch']} cycles per launch sequence: {many['cycles_per_s']:.1f} cycles/s "
            f"({res['batched']['speedup']:.2f}x; same buffer: {many['same_buffer']})"
        )
        res["scenarios"] = bench_record_scenarios(cfg, dev, None if dev.is_cuda else 4, log)
    return res


def bench_record_scenarios(cfg: Config, dev, batch: int | None, log, n_scenarios: int = 6) -> dict:
    """``record`` of many short scenarios (as the NGSIM files are), with the same batch size two ways: one call
    for all of them (one planner whose sites are the scenarios: a batch runs on from one scenario into the next)
    and one call per scenario (a planner each: every scenario's last batch is partly empty); seconds include
    the planners' set-up; ``same_buffer``: the recorded arrays of both ways are equal."""
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.record import record

    scenarios = [make("curvy", 20 + i, length_m=200.0) for i in range(n_scenarios)]
    max_cycles = 40 if dev.is_cuda else 6
    w = load_weights(configs_dir() / "weights" / "expert.toml")
    with tempfile.TemporaryDirectory() as d:
        record([(scenarios[0], None)], cfg, w, f"{d}/warm.h5", str(dev), max_cycles=2, batch=batch)  # compilation
        t0 = time.perf_counter()
        jobs = [(sc, None) for sc in scenarios]
        st = record(jobs, cfg, w, f"{d}/all.h5", str(dev), max_cycles=max_cycles, batch=batch)
        together = time.perf_counter() - t0
        t0 = time.perf_counter()
        for i, sc in enumerate(scenarios):
            record([(sc, None)], cfg, w, f"{d}/one_{i}.h5", str(dev), max_cycles=max_cycles, batch=batch)
        apart = time.perf_counter() - t0
        a = read_buffer(f"{d}/all.h5")
        parts = [read_buffer(f"{d}/one_{i}.h5") for i in range(n_scenarios)]
        same = all(
            np.array_equal(getattr(a, k), np.concatenate([getattr(b, k) for b in parts]))
            for k in ("features", "distance", "value", "count", "selected")
        )
    out = {
        "scenarios": n_scenarios,
        "cycles": st.cycles,
        "batch": batch if batch else "from the free memory",
        "together_cycles_per_s": st.cycles / together,
        "apart_cycles_per_s": st.cycles / apart,
        "speedup": apart / together,
        "same_buffer": bool(same),
    }
    log(
        f"record of {n_scenarios} scenarios ({st.cycles} cycles): one planner {out['together_cycles_per_s']:.1f} "
        f"cycles/s, one per scenario {out['apart_cycles_per_s']:.1f} ({out['speedup']:.2f}x; same buffer: {same})"
    )
    return out


def bench_buffer_write(records: list, policies: int = 4096, cycles: int | None = None, groups: int = 4) -> dict:
    """What the buffer's writer thread costs per cycle: groups of ``cycles`` cycles (default GROUP_MAX, the group
    ``record`` hands over wherever it plans more than GROUP_MAX cycles in a flush period) written as its writer
    writes them (``BufferWriter._write``: chunks, padding, checksums, commit), each cycle's policy set the given
    records' tiled to ``policies`` rows (the paper's budget whatever the planner benched); the median over the
    groups after the first."""
    from drive_irl.irl.buffer import GROUP_MAX, POLICY_SETS, BufferWriter, policy_chunk

    cycles = cycles or GROUP_MAX

    recs = []
    for i in range(cycles):
        r = records[i % len(records)]
        tiled = {k: np.resize(getattr(r, k), (policies, *getattr(r, k).shape[1:])) for k in POLICY_SETS}
        recs.append(dataclasses.replace(r, **tiled))
    times = []
    with tempfile.TemporaryDirectory() as d:
        attrs = {"recording_weights": "[]", "config": "{}"}
        with BufferWriter(Path(d) / "w.h5", attrs, chunk_policies=policy_chunk(policies)) as buf:
            buf.source_index("bench", "bench")
            for _ in range(groups + 1):
                t0 = time.perf_counter()
                buf._write(recs)
                times.append((time.perf_counter() - t0) / cycles)
    ms = 1e3 * float(np.median(times[1:]))
    return {"policies": policies, "cycles_per_group": cycles, "ms_per_cycle": ms, "cycles_per_s": 1e3 / ms}


def _record_run(
    sc, cfg: Config, theta, dev, cycles: int, batch: int | None, keep: int = 0, threads: int | None = 1
) -> dict:
    """One timed playback recording of ``cycles`` cycles of the scenario's first demonstration (its cycle times
    over and over) after a warm-up batch; ``digest``: SHA-256 of the recorded features, distances and
    demonstration sets; ``kept``: the first ``keep`` cycle records; ``threads``: CPU planners (None: one a
    core, as `record` plans)."""
    from drive_irl.irl.buffer import BufferWriter, policy_chunk
    from drive_irl.irl.record import Playback, cycle_record, cycle_times

    demo = sc.demonstrations[0]
    times = cycle_times(demo, cfg)
    pb = Playback(sc, cfg, str(dev), batch, threads=threads)
    items = [(demo, float(times[c % len(times)]), c) for c in range(cycles)]
    for _ in pb.cycles(items[: pb.planner.B * (1 + len(pb.helpers))], theta):  # warm-up: compilation, graph capture
        pass
    recs: list = []
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "b.h5"
        t0 = time.perf_counter()
        attrs = {"recording_weights": "[]", "config": "{}"}
        with BufferWriter(p, attrs, chunk_policies=policy_chunk(cfg.planner.budget)) as buf:
            src = buf.source_index(sc.id, demo.id)
            for (_, t, _), r in zip(items, pb.cycles(items, theta), strict=True):
                rec = cycle_record(r, t, src, cfg)
                buf.append(rec)
                recs.append(rec)
        dt = time.perf_counter() - t0
        size = p.stat().st_size
    h = hashlib.sha256()  # after the clock: hashing is no part of recording
    for rec in recs:
        for arr in (rec.features, rec.distance, rec.demo_index):
            h.update(np.ascontiguousarray(arr).tobytes())
    kept = recs[:keep]
    return {
        "batch": pb.planner.B,
        "planners": 1 + len(pb.helpers),
        "seconds": dt,
        "cycles_per_s": cycles / dt,
        "file_bytes_per_cycle": size / cycles,
        "digest": h.hexdigest(),
        "kept": kept,
    }


def bench_situational(dev, quick: bool, log) -> dict:
    """What a situational reward adds to planning: on the packaged NGSIM sample (US-101, 22 recorded cars) at the
    recording case's size, the host's time for each cycle's context and the model's weights, and playback cycles
    per second with them (computed a demonstration at a time as the playback asks, as record and evaluate do)
    against the same cycles under one weight vector; and the model's training throughput (cycle-gradients per
    second through the network, NumPy, at up to 4,096 policies per cycle)."""
    from drive_irl.irl.maxent import Batch, padded_blocks
    from drive_irl.irl.record import Playback, cycle_times
    from drive_irl.irl.situational import likelihood_gradient
    from drive_irl.rewards.situational import new_model
    from drive_irl.world.context import ContextBuilder
    from drive_irl.world.scenario import read_scenario

    cfg, theta = record_case(dev, quick)
    sc = read_scenario(Path(str(importlib.resources.files("drive_irl.world"))) / "data" / "USA_US101-4_1_T-1.json")
    demos = [d for d in sc.demonstrations if len(cycle_times(d, cfg))]
    times = {d.id: cycle_times(d, cfg) for d in demos}
    n_cyc = sum(len(t) for t in times.values())
    rng = np.random.default_rng(0)
    base = load_weights(configs_dir() / "weights" / "expert.toml")
    base = Weights.from_array(np.asarray(base.theta), np.ones(K), feature_set=base.feature_set)
    builder = ContextBuilder(sc, cfg)
    ctx = np.concatenate([builder.contexts(d.odometry, times[d.id], d.id) for d in demos])  # warm: the map
    model = new_model(base, ctx, seed=1)
    model = model.with_params(model.params() + rng.normal(0.0, 0.3, model.params().shape))
    t0 = time.perf_counter()
    for d in demos:
        builder.contexts(d.odometry, times[d.id], d.id)
    t1 = time.perf_counter()
    model.thetas(ctx)
    t2 = time.perf_counter()
    res: dict = {"scenario": sc.id, "cycles": n_cyc, "states": cfg.planner.budget, "actions": cfg.planner.actions}
    res["context_ms_per_cycle"] = (t1 - t0) * 1e3 / n_cyc
    res["model_ms_per_cycle"] = (t2 - t1) * 1e3 / n_cyc
    pb = Playback(sc, cfg, str(dev))

    def linear():
        return [(d, float(t), c, theta) for d in demos for c, t in enumerate(times[d.id])]

    def situational():
        for d in demos:
            th = model.thetas(builder.contexts(d.odometry, times[d.id], d.id))
            yield from ((d, float(t), c, th[c]) for c, t in enumerate(times[d.id]))

    for _ in pb.cycles(linear()):  # warm-up: compilation, graph capture
        pass
    rates = {}
    for name, items in (("linear", linear), ("situational", situational), ("linear_again", linear)):
        t0 = time.perf_counter()
        for _ in pb.cycles(items(), selected=True):
            pass
        rates[name] = n_cyc / (time.perf_counter() - t0)
    res["playback_cycles_per_s"] = rates
    lin = 0.5 * (rates["linear"] + rates["linear_again"])
    res["added_fraction"] = lin / rates["situational"] - 1.0
    log(
        f"situational: context {res['context_ms_per_cycle']:.3f} ms and weights {res['model_ms_per_cycle']:.4f} ms "
        f"a cycle on the host; playback {rates['situational']:.0f} against {lin:.0f} cycles/s under one weight "
        f"vector ({100 * res['added_fraction']:+.1f} %)"
    )
    n_pol, c = 4096, (32 if quick else 128)
    counts = rng.integers(n_pol // 2, n_pol + 1, c)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    f = rng.gamma(2.0, 1.0, (int(counts.sum()), K)).astype(np.float32)
    dist = rng.uniform(0, 3, int(counts.sum()))
    b = Batch(f, dist, starts, starts + rng.integers(0, counts), np.arange(c))
    b.padded, b.padded_distance = padded_blocks(f, dist, starts)
    xs = model.inputs(model.mean + model.std * rng.normal(0, 1, (c, len(model.mean))))
    flat = model.params()
    t = _timeit(lambda: likelihood_gradient(model, flat, xs, b, np.ones(K)), "cpu", 3 if quick else 5, warmup=1)
    res["train"] = {"policies_per_cycle": [n_pol // 2, n_pol], "cycles": c, "gradient": t}
    res["train"]["cycle_gradients_per_s"] = c / (t["median_ms"] * 1e-3)
    log(f"situational training: {res['train']['cycle_gradients_per_s']:.0f} cycle-gradients/s through the network")
    return res


def bench_train(quick: bool, log, dev=None) -> dict:
    """Cycle-gradients per second of the IRL gradient at up to 4,096 policies per cycle (NumPy, CPU): every
    cycle at the budget, and cycles of 2,048 to 4,096 policies (where traffic and road edges leave fewer valid
    policies, as on urban NGSIM drives), both over the padded blocks training uses. On a GPU (``dev``) also
    the training's epoch there (irl.device: mini-batches of the default size, Adam on the device) and the
    upload of the set, against the NumPy epoch over the same mini-batches."""
    init_warp()
    from drive_irl.irl.maxent import gradient
    from drive_irl.irl.train import make_cycle_set

    rng = np.random.default_rng(0)
    n_pol, n_cyc = 4096, (64 if quick else 256)
    batch_size = 16
    theta = rng.uniform(0, 1, K)
    res: dict = {"policies_per_cycle": n_pol, "cycles_per_epoch": n_cyc, "batch_size": batch_size}
    for case, low in (("full", n_pol), ("unequal", n_pol // 2)):
        counts = rng.integers(low, n_pol + 1, n_cyc)
        cycles = [
            (rng.gamma(2.0, 1.0, (n, K)).astype(np.float32), rng.uniform(0, 3, n), rng.integers(0, n, 1), str(c))
            for c, n in enumerate(counts)
        ]
        cs = make_cycle_set(cycles, np.ones(K))  # as a training run builds it
        batches = [cs.batch(c, min(c + batch_size, n_cyc)) for c in range(0, n_cyc, batch_size)]

        def epoch(batches=batches):
            for b in batches:
                gradient(theta, b)

        t = _timeit(epoch, "cpu", 3 if quick else 5, warmup=1)
        key = "" if case == "full" else "unequal_"
        res[f"{key}epoch"] = t
        res[f"{key}cycle_gradients_per_s"] = n_cyc / (t["median_ms"] * 1e-3)
    res["unequal_policies_per_cycle"] = [n_pol // 2, n_pol]
    log(
        f"train: {res['cycle_gradients_per_s']:.0f} cycle-gradients/s at {n_pol} policies per cycle, "
        f"{res['unequal_cycle_gradients_per_s']:.0f} at {n_pol // 2} to {n_pol}"
    )
    if dev is not None and dev.is_cuda:
        res["device"] = _bench_device_epoch(cycles, dev, quick, log)
    return res


def _bench_device_epoch(cycles: list, dev, quick: bool, log) -> dict:
    """The training's epoch on ``dev`` (mini-batches of TrainConfig's size) against NumPy's over the same
    cycles, four weight vectors side by side (a prior search) against one, and the set's upload."""
    from drive_irl.irl.device import DeviceCycles
    from drive_irl.irl.maxent import Adam
    from drive_irl.irl.train import HostCycles

    scales, bs = np.ones(K), TrainConfig().batch_size
    pairs = [(c, min(c + bs, len(cycles))) for c in range(0, len(cycles), bs)]
    theta, mask = np.full(K, 0.5), np.ones(K)
    up = _timeit(lambda: DeviceCycles(cycles, scales, str(dev)), dev, 3, warmup=1)
    dc, hc = DeviceCycles(cycles, scales, str(dev)), HostCycles(cycles, scales)
    gpu = _timeit(lambda: dc.epoch(theta, Adam(0.05), pairs, 0.01, mask, True), dev, 3 if quick else 10)
    host = _timeit(lambda: hc.epoch(theta, Adam(0.05), pairs, 0.01, mask, True), "cpu", 2, warmup=1)
    four = np.stack([theta] * 4)  # the prior search's four strengths side by side
    side = _timeit(
        lambda: dc.epochs(four, [Adam(0.05) for _ in range(4)], pairs, [0.0, 0.001, 0.01, 0.1], mask, True),
        dev,
        3 if quick else 10,
    )
    dc.epoch(theta, Adam(0.05), pairs, 0.01, mask, True)  # the step's launches as one vector records them
    lanes, means, step = dc._steps  # one step's launches, each timed on its own (synchronized)
    ops = [("lane_sums", lanes.launch), ("cycle_means", means.launch), ("ascent_step", step.launch)]
    res = {
        "step_profile": profile_ops(ops, dev, 50),
        "batch_size": bs,
        "cycles": len(cycles),
        "upload": up,
        "epoch": gpu,
        "numpy_epoch": host,
        "steps_per_s": len(pairs) / (gpu["median_ms"] * 1e-3),
        "speedup_over_numpy": host["median_ms"] / gpu["median_ms"],
        "four_side_by_side": side,
        "four_side_by_side_vs_one": side["median_ms"] / gpu["median_ms"],
    }
    log(
        f"train on {dev.name}: {res['steps_per_s']:.0f} Adam steps/s of {bs} cycles, "
        f"{res['speedup_over_numpy']:.1f}x the NumPy epoch; upload of {len(cycles)} cycles "
        f"{up['median_ms']:.0f} ms; four weight vectors side by side {res['four_side_by_side_vs_one']:.2f}x one; "
        "a step's launches " + ", ".join(f"{k} {v['median_ms'] * 1e3:.0f} us" for k, v in res["step_profile"].items())
    )
    return res
