"""Playback recording of replay buffers (paper: "Projection of Demonstration in State Space").

Every cycle starts from the human odometry (reset after each cycle); the planner expands with the given
weights and measures each policy's projection distance to the odometry inside the expansion; the
demonstration set is chosen (method.md section 5) and the cycle appended to the buffer."""

from __future__ import annotations

import json
import os
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from queue import SimpleQueue

import numpy as np

from drive_irl.config import Config, FeatureConfig, TrafficConfig, Weights
from drive_irl.errors import InputError, ResourceError
from drive_irl.planner_warp.planner import STAGES, STATE_KEYS, CycleRequest, Planner, PolicySet
from drive_irl.planner_warp.stop_lines import cycle_stop_lines
from drive_irl.world.maps import C, RoadMap
from drive_irl.world.scenario import Demonstration, Scenario, scenario_digest
from drive_irl.world.signals import SignalEvidence
from drive_irl.world.traffic import TrafficInputs, VehicleIndex, overlapping_at, traffic_inputs

from .buffer import BufferWriter, CycleRecord, policy_chunk


def cycle_times(demo: Demonstration, cfg: Config, stride: int = 1) -> np.ndarray:
    """Start times of the playback cycles: every period (x stride) while the whole horizon has odometry."""
    od = demo.odometry
    step = cfg.planner.period_s * stride
    last = od.t[-1] - cfg.planner.horizon_s
    if last < od.t[0]:
        return np.zeros(0)
    return od.t[0] + step * np.arange(int(np.floor((last - od.t[0]) / step + 1e-9)) + 1)


def demo_set(ps: PolicySet, cfg: Config) -> tuple[np.ndarray, float]:
    """Demonstration policies: within (1 + tol) of the best distance and under the threshold, at most demo_max,
    nearest first. Returns (indices, best time-averaged distance [m]); empty when the human is out of reach."""
    pc = cfg.planner
    if ps.n == 0:
        return np.zeros(0, dtype=np.int32), float("inf")
    d = ps.distance / pc.horizon_s
    best = float(d.min())
    if best > pc.demo_threshold_m:
        return np.zeros(0, dtype=np.int32), best
    ok = np.flatnonzero(d <= max(best * (1.0 + pc.demo_tolerance), best + 1e-6))
    ok = ok[np.argsort(d[ok], kind="stable")][: pc.demo_max]
    return ok.astype(np.int32), best


def start_from_odometry(demo: Demonstration, t: float) -> dict:
    s = demo.odometry.at(t)
    return {k: float(s[k][0]) for k in STATE_KEYS}


class InputCache:
    """What a cycle needs apart from its weights, kept for the cycles played again: under another reward
    (evaluate), another initial reward or a re-recording during training (the experiments). Per cycle its start
    from the odometry, the vehicles uploaded and those the recorded car overlaps; per scenario its feature map
    (rasterized once: 0.4 to 1.3 s for an NGSIM file on a 2-core CPU, 22 to 39 MiB). Least recently used first
    out beyond ``max_bytes`` (a cycle's vehicle poses take about 70 kB with 26 vehicles at the default horizon).
    An entry holds the objects it was made of (the demonstration and the scenario's vehicles, or the scenario),
    so it is found only by those very objects, and the configuration it was made under."""

    ENTRY_BYTES = 1024
    """what an entry costs beside its arrays (the start, the ids, the key)"""

    def __init__(self, max_bytes: int = 1 << 30):
        self.max_bytes = int(max_bytes)
        self.bytes = 0
        self.hits = self.misses = 0
        self._entries: OrderedDict[tuple, tuple] = OrderedDict()

    def _get(self, key: tuple, refs: tuple):
        e = self._entries.get(key)
        if e is None or len(e[0]) != len(refs) or any(a is not b for a, b in zip(e[0], refs, strict=True)):
            self.misses += 1
            return None
        self._entries.move_to_end(key)
        self.hits += 1
        return e[1]

    def _put(self, key: tuple, refs: tuple, value, size: int) -> None:
        old = self._entries.pop(key, None)
        if old is not None:
            self.bytes -= old[2]
        self._entries[key] = (refs, value, size)
        self.bytes += size
        while self.bytes > self.max_bytes and len(self._entries) > 1:
            _, (_, gone, n) = self._entries.popitem(last=False)
            self.bytes -= n
            if isinstance(gone, RoadMap):
                gone.kept = False
                gone.forget_dense()

    def get(self, key: tuple, demo: Demonstration, vehicles) -> tuple | None:
        """A cycle's (start, vehicles uploaded, overlaps, inferred stop lines), or None."""
        return self._get(key, (demo, vehicles))

    def put(self, key: tuple, demo: Demonstration, vehicles, value: tuple) -> None:
        traffic = value[1]
        size = (
            self.ENTRY_BYTES
            + (0 if traffic is None else traffic.poses.nbytes + traffic.speeds.nbytes + traffic.sizes.nbytes)
            + (0 if value[3] is None else value[3].nbytes)
        )
        self._put(key, (demo, vehicles), value, size)

    def signals(self, sc: Scenario, cfg: TrafficConfig) -> SignalEvidence:
        """The head stops of the scenario's recorded vehicles (world/signals.py), found once."""
        key = ("signals", id(sc), cfg)
        ev = self._get(key, (sc,))
        if ev is None:
            ev = SignalEvidence(sc.vehicles, cfg)
            self._put(key, (sc,), ev, self.ENTRY_BYTES * (1 + len(ev.stops)))
        return ev

    def road_map(self, sc: Scenario, feat: FeatureConfig) -> RoadMap:
        """The scenario's feature map, kept rasterized (RoadMap.kept) while it is in the cache."""
        key = ("map", id(sc), feat)
        m = self._get(key, (sc,))
        if m is None:
            m = RoadMap(sc, feat)
            m.kept = True
            nx, ny = m.cells
            self._put(key, (sc,), m, self.ENTRY_BYTES + nx * ny * C * 4)
        return m


@dataclass
class RecordStats:
    cycles: int = 0
    without_demo: int = 0
    fallbacks: int = 0
    skipped_resume: int = 0
    short_demos: int = 0  # demonstrations shorter than the horizon (no cycle fits)
    overlaps: int = 0  # cycles whose recorded car overlaps another vehicle at the start (without demonstration)


def playback_plan(jobs, cfg: Config, stride: int = 1, max_cycles: int | None = None):
    """(scenario, demonstration, cycle times) for every job. Demonstrations shorter than the planning horizon are
    skipped (and counted) when all of a scenario's are used, refused when asked for by id."""
    plan, short = [], 0
    for sc, ids in jobs:
        demos = list(sc.demonstrations) if not ids else [sc.demo(i) for i in ids]
        if not demos:
            raise InputError(f"scenario {sc.id!r} has no demonstrations to play back")
        for d in demos:
            times = cycle_times(d, cfg, stride)
            if max_cycles is not None:
                times = times[:max_cycles]
            if len(times) == 0:
                if ids:
                    raise InputError(
                        f"demonstration {d.id!r} ({d.odometry.duration_s:.1f} s) is shorter than the "
                        f"planning horizon ({cfg.planner.horizon_s} s)"
                    )
                short += 1
                continue
            plan.append((sc, d, times))
    if not plan:
        parts = []
        for sc, _ in jobs:
            longest = max((d.odometry.duration_s for d in sc.demonstrations), default=0.0)
            src = f", from {sc.meta['source']}" if isinstance(sc.meta, dict) and sc.meta.get("source") else ""
            parts.append(f"{sc.id!r} ({len(sc.demonstrations)} demonstration(s), the longest {longest:.1f} s{src})")
        raise InputError(
            f"no demonstration is longer than the planning horizon ({cfg.planner.horizon_s} s) in scenario "
            + "; ".join(parts)
        )
    return plan, short


@dataclass
class PlaybackCycle:
    """One playback cycle's result: the policy set, the start state (the odometry at the cycle's time), the
    vehicles uploaded (None without) and those the recorded car overlapped at the start (boxes grown by the
    margin; a cycle with any has no demonstration to learn from)."""

    ps: PolicySet
    start: dict
    traffic: TrafficInputs | None = None
    overlapping: list[str] = field(default_factory=list)


def cpu_threads() -> int:
    """The CPU cores this process may run on (Warp's CPU kernels run on the calling thread and release the
    GIL while they run, so one planner a core in threads of one process plans that many cycles at once)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def side_planners(first: Planner, make: Callable[[], Planner], threads: int | None) -> list[Planner]:
    """The planners to run beside ``first`` in threads: none on CUDA; on the CPU ``threads`` - 1 (None: one a
    core, at most 8, :func:`cpu_threads`) from ``make``, as many as memory allows."""
    if first.device.is_cuda:
        return []
    n = min(cpu_threads(), 8) if threads is None else max(1, int(threads))
    out: list[Planner] = []
    for _ in range(n - 1):
        try:
            out.append(make())
        except ResourceError:
            break
    return out


class PlannerPool:
    """Planners that work side by side in threads: each task submitted runs on whichever planner is free. A
    context manager; leaving it cancels the tasks not started and waits for the running ones."""

    def __init__(self, planners: list[Planner], name: str):
        self._free: SimpleQueue = SimpleQueue()
        for p in planners:
            self._free.put(p)
        self._pool = ThreadPoolExecutor(len(planners), thread_name_prefix=name)

    def submit(self, fn: Callable, *args) -> Future:
        """``fn(planner, *args)`` on the next free planner."""

        def task():
            p = self._free.get()
            try:
                return fn(p, *args)
            finally:
                self._free.put(p)

        return self._pool.submit(task)

    def __enter__(self) -> PlannerPool:
        return self

    def __exit__(self, *exc) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class Playback:
    """Runs playback cycles over the demonstrations of one scenario or several: one planner whose sites are the
    scenarios' maps, planning up to ``batch`` cycles per launch sequence (None: as many as the device's memory
    allows), the cycles of one batch from any of the scenarios. On the CPU, ``threads`` planners (None: one a
    core, :func:`cpu_threads`, at most 8, as memory allows) plan launch sequences side by side in threads;
    every policy set is the one a single planner gives (each cycle's inputs, map window and random draws are
    its own)."""

    def __init__(
        self,
        scenarios: Scenario | list[Scenario],
        cfg: Config,
        device: str = "cpu",
        batch: int | None = None,
        inputs: InputCache | None = None,
        threads: int | None = None,
    ):
        given = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
        self.scenarios = [sc for i, sc in enumerate(given) if not any(o is sc for o in given[:i])]
        """each scenario once (a map and planner site each)"""
        self.sc, self.cfg = self.scenarios[0], cfg
        self.inputs = InputCache(64 << 20) if inputs is None else inputs
        """the inputs of cycles and the maps asked for before (none of them is changed after it is made)"""
        self.maps = [self.inputs.road_map(sc, cfg.features) for sc in self.scenarios]
        self.fmap = self.maps[0]
        sites = [(m, sc.stop_lines) for m, sc in zip(self.maps, self.scenarios, strict=True)]
        tc = cfg.traffic
        infer = tc.infer_stop_lines and tc.max_stop_lines > 0
        self.signals = [self.inputs.signals(sc, tc) if infer and sc.vehicles else None for sc in self.scenarios]
        """per scenario the evidence its cycles' inferred stop lines come from (None: none inferred)"""
        extra = tc.max_stop_lines if any(ev is not None and ev.stops for ev in self.signals) else 0
        self.planner = Planner(cfg, sites, device=device, batch=batch, extra_stops=extra)
        self.helpers = side_planners(
            self.planner, lambda: Planner(cfg, sites, device=device, batch=batch, extra_stops=extra), threads
        )
        """the planners beside :attr:`planner` (CPU threads)"""
        h = cfg.planner.horizon_s
        self.index = [VehicleIndex(sc.vehicles, h) if sc.vehicles else None for sc in self.scenarios]
        self._site = {id(d): i for i, sc in enumerate(self.scenarios) for d in sc.demonstrations}
        self._fingerprint = (cfg.planner, cfg.vehicle, cfg.traffic)

    def site_of(self, demo: Demonstration) -> int:
        """The scenario (site) a demonstration belongs to."""
        site = self._site.get(id(demo))
        if site is None:
            if len(self.scenarios) == 1:
                return 0
            raise ValueError(f"demonstration {demo.id!r} belongs to none of the playback's scenarios")
        return site

    def request(self, demo: Demonstration, t: float, c: int, weights: np.ndarray) -> tuple[CycleRequest, list[str]]:
        """The cycle from the odometry at t among the other vehicles of its scenario (log replay: the
        demonstration's own car, a vehicle of the same id, is left out), and the vehicles the recorded car
        overlaps at t; a cycle asked for before (under other weights) is taken from :attr:`inputs`."""
        site = self.site_of(demo)
        sc = self.scenarios[site]
        key = (self._fingerprint, id(demo), id(sc.vehicles), t)
        got = self.inputs.get(key, demo, sc.vehicles)
        if got is not None:  # the same cycle under another reward
            start, traffic, overlapping, stops = got
        else:
            start = start_from_odometry(demo, t)
            traffic, overlapping, stops = None, [], None
            if sc.vehicles and self.cfg.traffic.max_vehicles > 0:
                index = self.index[site]
                traffic = traffic_inputs(sc.vehicles, start, t, self.cfg, exclude=demo.id, index=index)
                overlapping = overlapping_at(sc.vehicles, start, t, self.cfg, exclude=demo.id, index=index)
            ev = self.signals[site]
            if ev is not None and ev.stops:
                stops = cycle_stop_lines(ev, demo.id, start, t, self.cfg)
            self.inputs.put(key, demo, sc.vehicles, (start, traffic, overlapping, stops))
        req = CycleRequest(start, weights, t, c, demo.odometry, traffic, site, stops)
        return req, list(overlapping)

    def cycles(
        self, items: list[tuple], weights: np.ndarray | None = None, trajectories: bool = False, selected: bool = False
    ) -> Iterator[PlaybackCycle]:
        """The cycles (demonstration, t, cycle index), or (demonstration, t, cycle index, weights) each with its
        own weights, in order, under ``weights`` unless an item brings its own; planned up to ``planner.B`` at a
        time, results as each launch sequence finishes, so memory holds at most three batches. Pipelined: while
        the device plans one batch, the host prepares the next one's inputs and the caller works through the
        batch before; on CUDA without trajectories the next sequence is queued behind the one planned
        (planner.STAGES), so the device plans it while the host copies and hands out the one before.
        ``trajectories``, ``selected``: what is read of each policy set (Planner.read_policy_sets)."""
        if self.helpers:
            yield from self._threaded_cycles(items, weights, trajectories, selected)
            return
        B = self.planner.B
        ahead = STAGES if self.planner.device.is_cuda and not (trajectories or selected) else 1
        todo = iter(items)
        queue: list[tuple[CycleRequest, list[str]]] = []  # prepared, in order; the first sum(inflight) launched
        inflight: deque[int] = deque()  # cycles of each launch sequence not read yet, oldest first
        failed: list[Exception] = []

        def top_up(n: int) -> None:  # an error is kept until the cycles before it have been handed out
            try:
                while len(queue) < n and not failed:
                    it = next(todo, None)
                    if it is None:
                        return
                    d, t, c = it[:3]
                    queue.append(self.request(d, float(t), c, it[3] if len(it) > 3 else weights))
            except Exception as e:  # noqa: BLE001  (raised below, after the finished cycles)
                failed.append(e)

        def launch() -> None:  # up to ``ahead`` sequences in flight
            while len(inflight) < ahead and not failed:
                first = sum(inflight)
                top_up(first + B)
                if len(queue) <= first:
                    return
                try:
                    inflight.append(self.planner.launch_many([r for r, _ in queue[first:]]))
                except Exception as e:  # noqa: BLE001  (raised below, after the finished cycles)
                    failed.append(e)

        try:
            launch()
            while inflight:
                n = inflight.popleft()
                done, queue[:] = queue[:n], queue[n:]
                sets = self.planner.read_policy_sets([r.start for r, _ in done], trajectories, selected)
                launch()
                top_up(sum(inflight) + B)
                for (r, over), ps in zip(done, sets, strict=True):
                    yield PlaybackCycle(ps, r.start, r.traffic, over)
        finally:
            self.planner.drop_staged()
        if failed:
            raise failed[0]

    def _threaded_cycles(
        self, items: list[tuple], weights: np.ndarray | None, trajectories: bool, selected: bool
    ) -> Iterator[PlaybackCycle]:
        """:meth:`cycles` with a planner a thread: the host prepares each launch sequence's cycles (inputs,
        cache) and hands them to the next free planner; results in order, at most two sequences a planner in
        flight; an error is raised after the cycles before it, as in :meth:`cycles`."""
        B = self.planner.B

        def run(p: Planner, batch: list[tuple[CycleRequest, list[str]]]) -> list[PlaybackCycle]:
            sets = p.plan_many([r for r, _ in batch], trajectories, selected)
            return [PlaybackCycle(ps, r.start, r.traffic, over) for (r, over), ps in zip(batch, sets, strict=True)]

        todo = iter(items)
        pending: deque = deque()
        failed: list[Exception] = []
        n = 1 + len(self.helpers)
        with PlannerPool([self.planner, *self.helpers], "playback") as pool:
            while True:
                while len(pending) < 2 * n and not failed:
                    batch = []
                    try:
                        for it in todo:
                            d, t, c = it[:3]
                            batch.append(self.request(d, float(t), c, it[3] if len(it) > 3 else weights))
                            if len(batch) == B:
                                break
                    except Exception as e:  # noqa: BLE001  (raised below, after the finished cycles)
                        failed.append(e)
                    if not batch:
                        break
                    pending.append(pool.submit(run, batch))
                if not pending:
                    break
                yield from pending.popleft().result()
        if failed:
            raise failed[0]

    def cycle(
        self, demo: Demonstration, t: float, c: int, weights: np.ndarray, trajectories: bool = False
    ) -> tuple[PolicySet, dict]:
        """One cycle from the odometry at t (:meth:`cycles` of one)."""
        r = next(self.cycles([(demo, t, c)], weights, trajectories))
        return r.ps, r.start


def by_scenario(plan) -> list[tuple[Scenario, list[tuple[Demonstration, np.ndarray]]]]:
    """A playback plan's consecutive entries of one scenario together: (scenario, [(demonstration, times)]), in
    order (one map and planner per group)."""
    groups: list[tuple[Scenario, list]] = []
    for sc, d, times in plan:
        if not groups or groups[-1][0] is not sc:
            groups.append((sc, []))
        groups[-1][1].append((d, times))
    return groups


def cycle_record(
    r: PlaybackCycle, t: float, source: int, cfg: Config, context: np.ndarray | None = None
) -> CycleRecord:
    """A playback cycle as a buffer record, with its demonstration set (none when the recorded car overlaps
    another vehicle at the start: the recording itself collides, there is nothing to learn from)."""
    ps = r.ps
    idx, best = demo_set(ps, cfg)
    if r.overlapping:
        idx, best = np.zeros(0, dtype=np.int32), float("inf")
    return CycleRecord(
        features=ps.features,
        distance=ps.distance,
        value=ps.value,
        demo_index=idx,
        selected=ps.selected,
        start_state=np.array([r.start[k] for k in STATE_KEYS], dtype=np.float64),
        t=t,
        source=source,
        best_distance=best if np.isfinite(best) else -1.0,
        fallback=ps.fallback,
        **({} if context is None else {"context": np.asarray(context, dtype=np.float32)}),
    )


def record(
    jobs: list[tuple[Scenario, list[str] | None]],
    cfg: Config,
    weights: Weights,
    out: str,
    device: str = "cpu",
    resume: bool = False,
    stride: int = 1,
    max_cycles: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    overwrite: bool = False,
    batch: int | None = None,
    inputs: InputCache | None = None,
    into: list | None = None,
    threads: int | None = None,
) -> RecordStats:
    """Record buffers for every (scenario, demo ids or None = all) into ``out``: a new file (an existing one is
    refused unless ``overwrite``), or the continuation of ``out`` with ``resume``. ``batch``: cycles planned per
    launch sequence (None: from the device's memory); the buffer is the same for any. ``inputs``: the cycle
    inputs of earlier playbacks of the same scenarios (the buffer is the same with or without). ``into``: the
    buffer, as read_buffer would load it, is appended to this list from memory (not read back). ``threads``: CPU
    planners side by side (:class:`Playback`; the buffer is the same for any)."""
    from drive_irl.rewards.situational import context_builders, is_situational

    attrs = {
        "recording_weights": json.dumps(list(weights.theta)),
        "recording_model": weights.to_toml() if is_situational(weights) else "",
        "weights_name": weights.name,
        "config": json.dumps(cfg.to_dict(), sort_keys=True),
        "stride": int(stride),
        "max_cycles": -1 if max_cycles is None else int(max_cycles),
    }
    plan, short = playback_plan(jobs, cfg, stride, max_cycles)
    total = sum(len(t) for _, _, t in plan)
    stats = RecordStats(short_demos=short)
    builder = context_builders(cfg)
    done = 0
    chunk = policy_chunk(cfg.planner.budget)
    with BufferWriter(out, attrs, resume, overwrite, keep=into is not None, chunk_policies=chunk) as buf:
        blocks = []  # (scenario, source, demonstration, times still to record), scenario by scenario
        scenarios = []
        for sc, demos in by_scenario(plan):
            digest = scenario_digest(sc)  # once per scenario (it serializes the whole scenario)
            n_before = len(blocks)
            for d, times in demos:
                src = buf.source_index(sc.id, d.id, digest)
                skip = buf.cycles_of(src) if resume else 0
                stats.skipped_resume += skip
                done += skip
                if skip < len(times):
                    blocks.append((sc, src, d, skip, times[skip:]))
            if len(blocks) > n_before:
                scenarios.append(sc)
        contexts: dict[int, np.ndarray] = {}

        def items():
            """The cycles to plan, a demonstration at a time: its contexts (and a situational model's weights)
            are computed as the playback asks for its cycles, on the host while the device plans the ones
            before."""
            for i, (sc, _, d, skip, times) in enumerate(blocks):
                contexts[i] = builder(sc).contexts(d.odometry, times, d.id)
                th = weights.thetas(contexts[i]) if is_situational(weights) else weights.as_array()
                for j, t in enumerate(times):
                    yield (d, float(t), skip + j, th[j] if th.ndim == 2 else th)

        if blocks:
            # one planner for every scenario: a batch may hold cycles of several
            pb = Playback(scenarios, cfg, device, batch, inputs, threads)
            meta = [
                (i, j, src, float(t)) for i, (_, src, _, _, times) in enumerate(blocks) for j, t in enumerate(times)
            ]
            for (i, j, src, t), r in zip(meta, pb.cycles(items()), strict=True):
                rec = cycle_record(r, t, src, cfg, contexts[i][j])
                if j == len(blocks[i][4]) - 1:
                    del contexts[i]
                buf.append(rec)
                stats.cycles += 1
                stats.without_demo += int(len(rec.demo_index) == 0)
                stats.fallbacks += int(rec.fallback)
                stats.overlaps += int(bool(r.overlapping))
                done += 1
                if progress:
                    progress(done, total)
    if into is not None:
        into.append(buf.buffer())
    return stats


def rerecorder(
    jobs: list[tuple[Scenario, list[str] | None]],
    cfg: Config,
    out: Path,
    device: str = "cpu",
    stride: int = 1,
    max_cycles: int | None = None,
    inputs: InputCache | None = None,
) -> Callable[[Weights], list]:
    """The ``rerecord`` of irl.train.train: plays ``jobs`` again under given weights into ``out`` (replaced
    each time) and returns the buffer, kept in memory as it is written. The cycles' inputs are kept between the
    re-recordings (in ``inputs``, else in a cache of its own)."""
    inputs = InputCache() if inputs is None else inputs

    def rerecord(w: Weights) -> list:
        got: list = []
        kw = {"stride": stride, "max_cycles": max_cycles, "overwrite": True, "inputs": inputs, "into": got}
        record(jobs, cfg, w, str(out), device, **kw)
        return got

    return rerecord
