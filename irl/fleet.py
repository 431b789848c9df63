"""Recording fleets on Ray (``record --workers N`` / ``--address``; extra ``distributed``).

The work is split by demonstration: each scenario's demonstrations, in playback order, form groups of at most
GROUP_DEMOS, and each group is one Ray task that records a buffer shard (its own planner and map, written under
a temporary name and moved into place when complete, with its SHA-256). A task whose worker dies is run again
(elsewhere, by Ray's task retries). ``OUT`` becomes a manifest: a small HDF5 file listing the shards in playback
order with their checksums, which ``read_buffer`` reads as one buffer, identical to what one process records,
whatever the number of workers or the order they finish in. The groups depend on the scenarios alone, so an
interrupted fleet (Ctrl-C, a lost cluster) continues with ``--resume``: shards already there are kept."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py

from drive_irl.config import Config, Weights
from drive_irl.errors import InputError
from drive_irl.world.scenario import Scenario

from .buffer import MANIFEST_SCHEMA, MANIFEST_VERSION, sha256
from .record import RecordStats, playback_plan, record

GROUP_DEMOS = 4
"""demonstrations per task (of one scenario): one map and planner built per task"""


@dataclass
class Group:
    index: int
    scenario: int
    """index into the jobs"""
    demos: list[str]

    @property
    def name(self) -> str:
        return f"shard-{self.index:05d}.h5"


def groups_of(jobs: list[tuple[Scenario, list[str] | None]], cfg: Config, stride: int, max_cycles: int | None):
    """The fleet's tasks, in playback order (what one process would record, in the same order)."""
    plan, _ = playback_plan(jobs, cfg, stride, max_cycles)
    by_sc: dict[int, list[str]] = {}
    for sc, d, _times in plan:
        k = next(i for i, (s, _) in enumerate(jobs) if s is sc)
        by_sc.setdefault(k, []).append(d.id)
    out = []
    for k, ids in by_sc.items():
        for j in range(0, len(ids), GROUP_DEMOS):
            out.append(Group(len(out), k, ids[j : j + GROUP_DEMOS]))
    return out


def record_group(
    sc: Scenario,
    demos: list[str],
    cfg: Config,
    weights: Weights,
    path: str,
    device: str,
    stride: int,
    max_cycles: int | None,
    batch: int | None = None,
    share: float = 1.0,
) -> tuple[str, str, dict]:
    """One task: the group's demonstrations into a shard at ``path`` (built as ``path.PID.tmp``, the worker's
    process id in its name, then renamed). Returns (path, SHA-256, stats). ``share``: of the device memory a
    batch may take (planner_warp.planner.memory_share), where several workers plan on one GPU."""
    from drive_irl.planner_warp.planner import memory_share

    p = Path(path)
    tmp = p.with_name(f"{p.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    with memory_share(share):
        st = record(
            [(sc, demos)],
            cfg,
            weights,
            str(tmp),
            device,
            stride=stride,
            max_cycles=max_cycles,
            overwrite=True,
            batch=batch,
            threads=1,  # a worker a core already
        )
    digest = sha256(tmp)
    tmp.replace(p)
    return str(p), digest, st.__dict__


def record_fleet(
    jobs: list[tuple[Scenario, list[str] | None]],
    cfg: Config,
    weights: Weights,
    out: str | Path,
    workers: int | None = None,
    address: str | None = None,
    device: str = "cpu",
    resume: bool = False,
    stride: int = 1,
    max_cycles: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    batch: int | None = None,
) -> RecordStats:
    """Record ``jobs`` on a Ray cluster (a local one of ``workers`` processes, or the one at ``address``) into
    shards beside ``out`` (``OUT.shards/``) and the manifest ``out``; each worker plans ``batch`` cycles per launch
    sequence (None: from its device's memory; the local workers on one GPU size theirs for an equal share of
    it)."""
    try:
        import ray
    except ImportError:
        raise InputError("needs Ray: pip install 'drive-irl[distributed]'", key="--workers") from None
    out = Path(out)
    folder = out.with_name(out.name + ".shards")
    if out.exists() and not resume:
        raise InputError("exists; pass --resume to continue it or remove it", out)
    folder.mkdir(parents=True, exist_ok=True)
    groups = groups_of(jobs, cfg, stride, max_cycles)
    known = _manifest_shards(out) if resume and out.exists() else {}
    stats = RecordStats()
    todo, done_shards, kept = [], dict(known), 0
    for g in groups:
        f = folder / g.name
        if g.name in known and f.is_file() and sha256(f) == known[g.name]:
            with h5py.File(f, "r") as h:
                stats.skipped_resume += int(h.attrs["n_cycles"])  # cycles already there
            kept += 1
        else:
            todo.append(g)
    started = not ray.is_initialized()
    if started:
        kw = {"address": address} if address else {"num_cpus": workers or os.cpu_count() or 1}
        ray.init(include_dashboard=False, logging_level="ERROR", log_to_driver=False, **kw)
    try:
        task = ray.remote(num_cpus=1, max_retries=3, retry_exceptions=False)(record_group)
        # the local workers plan on one device: on a GPU each sizes its batch for its share of the memory
        share = 1.0
        if address is None and device.startswith("cuda"):
            share = 1.0 / max(1, min(workers or os.cpu_count() or 1, len(todo)))
        pending = {
            task.remote(
                jobs[g.scenario][0],
                g.demos,
                cfg,
                weights,
                str(folder / g.name),
                device,
                stride,
                max_cycles,
                batch,
                share,
            ): g
            for g in todo
        }
        n = len(groups)
        finished = kept
        if progress:
            progress(finished, n)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                g = pending.pop(ref)
                try:
                    path, digest, st = ray.get(ref)
                except ray.exceptions.RayError as e:
                    raise InputError(f"task of shard {g.name} failed: {str(e).splitlines()[0]}", out) from None
                done_shards[g.name] = digest
                for k, v in st.items():
                    setattr(stats, k, getattr(stats, k) + v)
                finished += 1
                _write_manifest(out, groups, done_shards, weights, cfg)  # after every shard: resumable
                if progress:
                    progress(finished, n)
    finally:
        if started:
            ray.shutdown()
    for f in folder.glob("*.tmp"):  # left by workers that died (their tasks ran again elsewhere)
        f.unlink(missing_ok=True)
    for f in folder.glob(".*.tmp"):
        f.unlink(missing_ok=True)
    _write_manifest(out, groups, done_shards, weights, cfg)
    return stats


def _manifest_shards(out: Path) -> dict[str, str]:
    try:
        with h5py.File(out, "r") as f:
            if f.attrs.get("schema") != MANIFEST_SCHEMA:
                raise InputError("exists and is no shard manifest; remove it or record without --workers", out)
            return {s["file"].split("/")[-1]: s["sha256"] for s in json.loads(f.attrs["shards"]) if s["sha256"]}
    except OSError as e:
        raise InputError(f"cannot read the manifest: {e}", out) from None


def _write_manifest(out: Path, groups: list[Group], done: dict[str, str], weights: Weights, cfg: Config) -> None:
    """The manifest, replaced atomically: every shard in playback order, its checksum ("" while missing)."""
    rel = out.name + ".shards"
    shards = [{"file": f"{rel}/{g.name}", "sha256": done.get(g.name, ""), "demos": g.demos} for g in groups]
    tmp = out.with_name(f".{out.name}.manifest.tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["schema"] = MANIFEST_SCHEMA
        f.attrs["schema_version"] = MANIFEST_VERSION
        f.attrs["shards"] = json.dumps(shards)
        f.attrs["complete"] = all(s["sha256"] for s in shards)
        f.attrs["weights_name"] = weights.name
    tmp.replace(out)
