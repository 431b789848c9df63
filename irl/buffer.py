"""Replay buffers in HDF5 (schema in docs/formats.md).

Cycles are written in groups. Every group starts each dataset at a chunk boundary and fills its last chunk
with padding, so a chunk holding committed rows is never written again (HDF5 moves a compressed chunk that is
rewritten and reuses the space it freed, which a kill at the wrong moment turns into a chunk of committed rows
that fails its checksum). The data are flushed first, then the commit counters (``n_cycle_rows``,
``n_policy_rows``, ``n_demo_rows``), then the file again: a recording that is interrupted (even killed) leaves a
file whose committed rows are whole. Readers trust the counters only and drop the padding. The file is opened
with HDF5's file locking, so a second writer is refused."""

from __future__ import annotations

import hashlib
import json
import math
import os
import queue
import re
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from drive_irl import __version__
from drive_irl.errors import InputError
from drive_irl.layout import CONTEXT_NAMES, FEATURE_NAMES, N_STATE, K, X
from drive_irl.space import require_space

SCHEMA = "drive-irl-replay-buffer"
SCHEMA_VERSION = 6
READABLE_VERSIONS = (4, 5, 6)
"""version 4: no cycle contexts (read with ``context`` NaN: linear training reads it, situational refuses it);
version 5: no checksums over the attributes (read as before); version 6: meta_sha256 and sources_sha256"""
SEALED = 6
"""the first version whose attributes carry checksums (``meta_sha256``, ``sources_sha256``)"""
MUTABLE_ATTRS = ("n_cycles", "n_cycle_rows", "n_policy_rows", "n_demo_rows", "sources", "meta_sha256", "sources_sha256")
"""attributes a writer changes after the file is created (outside meta_sha256; the counters are checked against
the datasets, the sources by sources_sha256)"""
OLD_VERSIONS = {1: "the 12 base features", 2: "the 12 base features", 3: "19 features and no padded chunks"}
"""what the buffers of older versions hold (refused with a one-line error)"""
RESUME_KEYS = ("recording_weights", "recording_model", "config", "stride", "max_cycles")
"""attributes a resumed recording must share with the first run"""
CHUNK_POLICIES = 1024
CHUNK_POLICIES_MAX = 4096
"""policy rows a chunk holds: those of one full cycle (the planner's budget) within these bounds
(:func:`policy_chunk`)"""
CHUNK_CYCLES = 64
CHUNK_DEMOS = 1024
GROUP_MAX = 256
"""cycles a writer hands to its thread at once, at most (its write blocks hold one group: 100 MB at 4,096 policies)"""
MANIFEST_SCHEMA = "drive-irl-replay-buffer-manifest"
MANIFEST_VERSION = 1
"""a buffer recorded by a fleet (irl/fleet.py): shards listed in playback order with their SHA-256"""
COUNTERS = ("n_cycle_rows", "n_policy_rows", "n_demo_rows")
"""the commit counters: committed rows of cycles, policies and demonstration indices (padding included)"""
PAD_SOURCE = -1
"""``cycles/source`` of a padding row"""
LOST = -2
"""what an integer dataset reads where a chunk is missing from the file's index (its fill value)"""

POLICY_SETS = {"features": (np.float32, (K,)), "distance": (np.float32, ()), "value": (np.float32, ())}
CYCLE_SETS = {
    "offset": (np.int64, ()),
    "count": (np.int32, ()),
    "demo_offset": (np.int64, ()),
    "demo_count": (np.int32, ()),
    "selected": (np.int32, ()),
    "start_state": (np.float64, (N_STATE,)),
    "t": (np.float64, ()),
    "source": (np.int32, ()),
    "best_distance": (np.float32, ()),
    "fallback": (np.bool_, ()),
    "context": (np.float32, (X,)),
}
NO_CONTEXT = np.full(X, np.nan, dtype=np.float32)
"""the context of a cycle recorded without one (a version 4 buffer)"""


@dataclass
class CycleRecord:
    features: np.ndarray  # (n, K) float32
    distance: np.ndarray  # (n,) float32 [m s]
    value: np.ndarray  # (n,) float32 under the recording weights
    demo_index: np.ndarray  # (m,) int32 indices into this cycle's policies (empty: no valid demonstration)
    selected: int
    start_state: np.ndarray  # (6,) x, y, yaw, v, a, delta
    t: float
    source: int
    best_distance: float  # time-averaged [m]
    fallback: bool = False
    context: np.ndarray = field(default_factory=lambda: NO_CONTEXT.copy())  # (X,) float32 (drive_irl.layout.CONTEXTS)


def policy_chunk(budget: int) -> int:
    """Policy rows a chunk holds for a planner of ``budget`` policies a cycle: one full cycle, 1,024 to 4,096
    rows. Every group of cycles pads its last chunk, so a chunk larger than a cycle would waste more where a
    flush holds few cycles (on the CPU); at the paper's 4,096 the writer is 15 % faster than with 1,024-row
    chunks (docs/benchmarks.md)."""
    return min(max(int(budget), CHUNK_POLICIES), CHUNK_POLICIES_MAX)


def meta_sha256(attrs) -> str:
    """SHA-256 over a buffer's attributes that never change after it is created (every one but MUTABLE_ATTRS), by
    name and value as text: a changed bit in any of them is detected when the buffer is opened."""
    h = hashlib.sha256()
    for k in sorted(k for k in attrs.keys() if k not in MUTABLE_ATTRS):
        v = attrs[k]
        h.update(f"{k}={v.decode() if isinstance(v, bytes) else v}\n".encode())
    return h.hexdigest()


def _set_sources(f, sources: list) -> None:
    text = json.dumps(sources)
    f.attrs["sources"] = text
    f.attrs["sources_sha256"] = hashlib.sha256(text.encode()).hexdigest()


def _check_sealed(attrs: dict, p: Path) -> None:
    """A version-6 buffer's attributes against their checksums (after their types are checked)."""
    if int(attrs.get("schema_version", -1)) < SEALED:
        return
    for key in ("meta_sha256", "sources_sha256"):
        if not isinstance(attrs.get(key), str):
            raise InputError(f"damaged buffer: attribute {key} is missing (the attributes cannot be checked)", p)
    if attrs["meta_sha256"] != meta_sha256(attrs):
        raise InputError(
            "damaged buffer: its attributes differ from their checksum meta_sha256 (changed after writing)", p
        )
    if attrs["sources_sha256"] != hashlib.sha256(str(attrs.get("sources", "")).encode()).hexdigest():
        raise InputError("damaged buffer: attribute sources differs from its checksum sources_sha256", p)


def _open_error(path: Path, e: Exception) -> InputError:
    """HDF5's refusal to open a file, by what its error stack says: another process's lock, a truncated file,
    or no HDF5 file at all."""
    msg = str(e)
    low = msg.lower()
    if "unable to lock file" in low or isinstance(e, BlockingIOError):
        return InputError("is open in another process (HDF5 file lock); two writers on one buffer are refused", path)
    cut = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", low)
    if cut:
        return InputError(f"damaged or incomplete buffer: the file is truncated ({cut[1]} of its {cut[2]} bytes)", path)
    return InputError(f"not a readable HDF5 file ({msg.splitlines()[0] if msg else type(e).__name__})", path)


class BufferWriter:
    """Appends cycles to a new buffer, or continues an existing one (``resume``).

    Cycles are written in groups (at most GROUP_MAX cycles) and flushed at least every ``flush_s`` seconds (and
    on close), so a killed recording loses at most that much work; every flushed cycle stays readable. The
    writes (checksums and the compression of the per-cycle sets included) run on a background thread,
    overlapping the next planning cycles on the device."""

    def __init__(
        self,
        path: str | Path,
        attrs: dict,
        resume: bool = False,
        overwrite: bool = True,
        flush_s: float = 0.5,
        keep: bool = False,
        chunk_policies: int = CHUNK_POLICIES,
    ):
        if not 1 <= chunk_policies <= CHUNK_POLICIES_MAX:
            raise ValueError(f"chunk_policies must be 1 to {CHUNK_POLICIES_MAX}, got {chunk_policies}")
        self.chunk_policies = int(chunk_policies)
        """policy rows a chunk of a new file holds (a resumed file's are rewritten so too)"""
        if keep and resume:
            raise ValueError("a resumed buffer cannot be kept in memory (its earlier cycles are on disk only)")
        self.flush_s = flush_s
        self.kept: list[CycleRecord] | None = [] if keep else None
        """with ``keep``: every record written, for :meth:`buffer`"""
        self._attrs_at_close: dict | None = None
        self.pending: list[CycleRecord] = []
        self._blocks: dict[str, np.ndarray] = {}  # the write block of each dataset, kept between writes
        self.last_flush = time.perf_counter()
        self._queue: queue.Queue = queue.Queue()
        self._error: BaseException | None = None
        self._broken = False
        """a write failed: the file keeps what was committed before it, and nothing more is written"""
        self._thread: threading.Thread | None = None
        self.path = Path(path)
        if resume and self.path.exists():
            try:
                f = h5py.File(self.path, "r")
            except (OSError, BlockingIOError) as e:
                raise _open_error(self.path, e) from None
            with f:
                check_schema(f, self.path)
                for key in RESUME_KEYS:
                    if key in attrs and str(f.attrs.get(key)) != str(attrs[key]):
                        was, now = f.attrs.get(key), attrs[key]
                        detail = f" (recorded {was}, now {now})" if len(f"{was}{now}") < 60 else ""
                        raise InputError(f"cannot resume: its {key} differs from this run's{detail}", self.path)
                kept = {k: v for k, v in f.attrs.items() if k not in (*COUNTERS, "n_cycles", "sources")}
            # Resuming never appends to a file a killed writer left: its committed cycles are copied into a fresh
            # file that replaces it (HDF5 metadata the killed process had written past its last flush could
            # otherwise be overwritten by the new writer's allocations).
            old = read_buffer(self.path)
            tmp = self._create({**kept, **attrs})
            self.f = h5py.File(tmp, "a")
            self.rows_c = self.rows_p = self.rows_d = self.n_cycles = 0
            self.sources = list(old.sources)
            _set_sources(self.f, self.sources)
            for lo in range(0, old.n_cycles, RESUME_BATCH):
                self._write([_record_of(old, c) for c in range(lo, min(lo + RESUME_BATCH, old.n_cycles))])
            self.f.flush()
            self.f.close()
            tmp.replace(self.path)
            self.f = h5py.File(self.path, "a")
        else:
            if self.path.exists() and not overwrite:
                raise InputError("exists; pass --resume to continue it or remove it", self.path)
            tmp = self._create(attrs)
            if overwrite:
                tmp.replace(self.path)
            else:
                try:
                    os.link(tmp, self.path)
                except FileExistsError:
                    raise InputError("exists: another process created it meanwhile", self.path) from None
                finally:
                    tmp.unlink(missing_ok=True)
            self.f = h5py.File(self.path, "a")
            self.sources = []
        self.n_cycles = int(self.f.attrs["n_cycles"])
        self.rows_c, self.rows_p, self.rows_d = (int(self.f.attrs[k]) for k in COUNTERS)

    def _create(self, attrs: dict) -> Path:
        """An empty buffer with ``attrs`` under a unique temporary name beside the path (closed); returns it."""
        if not self.path.parent.is_dir():
            raise InputError("its folder does not exist", self.path)
        require_space(self.path, 256 << 10, "nothing was written")
        # A new buffer is built under a unique temporary name and then linked to its name, which fails if the
        # name exists: of two recordings started at once on one new file, exactly one gets it.
        try:
            fd, tmpname = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        except OSError as e:
            raise InputError(f"cannot write here: {e.strerror}", self.path) from None
        os.close(fd)
        tmp = Path(tmpname)
        try:
            f = h5py.File(tmp, "w")  # default format: no open-for-write flag survives a kill
        except (OSError, BlockingIOError) as e:
            tmp.unlink(missing_ok=True)
            raise _open_error(tmp, e) from None
        with f:
            for k, v in attrs.items():
                if k not in MUTABLE_ATTRS:
                    f.attrs[k] = v
            f.attrs["schema"] = SCHEMA  # after the caller's (a resumed file's own): this writer's format
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["feature_names"] = json.dumps(list(FEATURE_NAMES))
            f.attrs["context_names"] = json.dumps(list(CONTEXT_NAMES))
            f.attrs["tool_version"] = __version__
            f.attrs["n_cycles"] = 0
            for name in COUNTERS:
                f.attrs[name] = 0
            _set_sources(f, [])
            f.attrs["meta_sha256"] = meta_sha256(f.attrs)
            g = f.create_group("policies")
            for name, (dt, shape) in POLICY_SETS.items():
                # not compressed: lzf would shrink them by a fifth and cost ~7 ms a cycle of 4,096 policies on one
                # core, where the uncompressed write costs ~1 ms (docs/formats.md); the writer would bound record
                _growing(g, name, dt, shape, self.chunk_policies)
            g = f.create_group("cycles")
            for name, (dt, shape) in CYCLE_SETS.items():
                _growing(g, name, dt, shape, CHUNK_CYCLES, compression="gzip", compression_opts=4)
            _growing(f, "demos/index", np.int32, (), CHUNK_DEMOS, compression="gzip", compression_opts=4)
        return tmp

    def source_index(self, scenario_id: str, demo_id: str, digest: str = "") -> int:
        """The index of (scenario, demonstration) in ``sources``, added when new; a source recorded from a
        scenario of the same id but other content (``digest``) is refused."""
        for i, s in enumerate(self.sources):
            if s["scenario"] == scenario_id and s["demo"] == demo_id:
                if digest and s.get("digest", digest) != digest:
                    raise InputError(
                        f"cannot resume: scenario {scenario_id!r} differs from the one recorded (content digest "
                        f"{s['digest']}, now {digest})",
                        self.path,
                    )
                return i
        self.sources.append({"scenario": scenario_id, "demo": demo_id, "digest": digest})
        _set_sources(self.f, self.sources)
        return len(self.sources) - 1

    def cycles_of(self, source: int) -> int:
        """Finished cycles of one source (to resume where it stopped)."""
        self.flush()
        if self.rows_c == 0:
            return 0
        return int(np.sum(self.f["cycles/source"][: self.rows_c] == source))

    def append(self, rec: CycleRecord) -> None:
        self._raise()
        self.pending.append(rec)
        if self.kept is not None:
            self.kept.append(rec)
        if len(self.pending) >= GROUP_MAX or time.perf_counter() - self.last_flush >= self.flush_s:
            self._hand_off()

    def _raise(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def _hand_off(self) -> None:
        if not self.pending:
            return
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="buffer-writer", daemon=True)
            self._thread.start()
        recs, self.pending = self.pending, []
        self._queue.put(recs)
        self.last_flush = time.perf_counter()

    def _work(self) -> None:
        while True:
            recs = self._queue.get()
            try:
                if recs is None:
                    return
                if self._error is None and not self._broken:
                    self._write(recs)
            except BaseException as e:  # reported to the caller on its next call; nothing is written after it
                self._error, self._broken = e, True
            finally:
                self._queue.task_done()

    def flush(self) -> None:
        """Write every pending cycle and wait until it is on disk (counters committed, file flushed)."""
        self._hand_off()
        if self._thread is not None:
            self._queue.join()
        self._raise()

    def _write(self, recs: list[CycleRecord]) -> None:
        """Write cycles into fresh chunks (padding the last of each dataset), flush, then commit the counters and
        flush again: the file on disk never has counters ahead of its data, nor a rewritten committed chunk."""
        p0, c0, d0 = self.rows_p, self.rows_c, self.rows_d
        counts = np.array([len(r.value) for r in recs])
        dcounts = np.array([len(r.demo_index) for r in recs])
        n, k = int(counts.sum()), len(recs)
        chunk = self.f["policies/features"].chunks[0]
        self._check_space(_padded(n, chunk))
        for name in POLICY_SETS:
            _append(self.f["policies"][name], p0, [getattr(r, name) for r in recs], chunk, 0, self._blocks)
        di = np.concatenate([r.demo_index for r in recs]).astype(np.int32)
        rows_d = _append(self.f["demos/index"], d0, [di], CHUNK_DEMOS, 0, self._blocks)
        vals = {
            "offset": p0 + np.concatenate([[0], np.cumsum(counts)[:-1]]),
            "count": counts,
            "demo_offset": d0 + np.concatenate([[0], np.cumsum(dcounts)[:-1]]),
            "demo_count": dcounts,
            "selected": [r.selected for r in recs],
            "start_state": np.stack([r.start_state for r in recs]),
            "t": [r.t for r in recs],
            "source": [r.source for r in recs],
            "best_distance": [r.best_distance for r in recs],
            "fallback": [r.fallback for r in recs],
            "context": np.stack([r.context for r in recs]),
        }
        for name, v in vals.items():
            pad = PAD_SOURCE if name == "source" else 0
            rows_c = _append(
                self.f["cycles"][name], c0, [np.asarray(v, dtype=CYCLE_SETS[name][0])], CHUNK_CYCLES, pad, self._blocks
            )
        rows_p = p0 + _padded(n, chunk)
        self.f.flush()
        # Commit last: readers trust these counters only.
        self.rows_p, self.rows_c, self.rows_d = rows_p, rows_c, rows_d
        self.n_cycles += k
        for name, value in zip(COUNTERS, (rows_c, rows_p, rows_d), strict=True):
            self.f.attrs[name] = value
        self.f.attrs["n_cycles"] = self.n_cycles
        self.f.flush()

    def _check_space(self, policy_rows: int) -> None:
        """Refuse a write the file system has no room for, before HDF5 starts it (drive_irl.space). The estimate:
        the policy rows (K + 2 four-byte numbers each), a fresh chunk of every per-cycle set and of the
        demonstration index."""
        need = int(1.25 * policy_rows * (K + 2) * 4) + CHUNK_CYCLES * 512 + CHUNK_DEMOS * 4
        require_space(
            self.path,
            need,
            f"it holds the {self.n_cycles} cycles committed before: free space and continue with --resume",
        )

    def close(self) -> None:
        if self.f and self._broken:  # a write failed: close what was committed, write nothing more
            self.pending = []
            if self._thread is not None:
                self._queue.put(None)
                self._thread.join()
                self._thread = None
            self.f.close()
            self.f = None
            self._raise()
            return
        if self.f:
            try:
                self.flush()
            finally:
                if self._thread is not None:
                    self._queue.put(None)
                    self._thread.join()
                    self._thread = None
            self.f.flush()
            if self.kept is not None:
                self._attrs_at_close = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in self.f.attrs.items()}
            self.f.close()
            self.f = None

    def buffer(self) -> Buffer:
        """After :meth:`close`, with ``keep``: what read_buffer of the file gives, built from the records in memory
        instead of read back."""
        if self.kept is None or self._attrs_at_close is None:
            raise ValueError("buffer() needs keep=True and a closed writer")
        return buffer_of(self.path, self._attrs_at_close, list(self.sources), self.kept)

    def __enter__(self) -> BufferWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


RESUME_BATCH = 256
"""cycles copied per group when a resumed buffer is rewritten"""


def _record_of(b: Buffer, c: int) -> CycleRecord:
    """Cycle c of a loaded buffer as the record that wrote it."""
    sl = slice(int(b.offset[c]), int(b.offset[c] + b.count[c]))
    dl = slice(int(b.demo_offset[c]), int(b.demo_offset[c] + b.demo_count[c]))
    return CycleRecord(
        b.features[sl],
        b.distance[sl],
        b.value[sl],
        b.demo_index[dl],
        int(b.selected[c]),
        b.start_state[c],
        float(b.t[c]),
        int(b.source[c]),
        float(b.best_distance[c]),
        bool(b.fallback[c]),
        b.context[c],
    )


def _padded(n: int, chunk: int) -> int:
    """n rows rounded up to whole chunks."""
    return -(-n // chunk) * chunk


def _append(ds: h5py.Dataset, start: int, parts: list[np.ndarray], chunk: int, pad, scratch: dict) -> int:
    """Write the rows of ``parts``, one after the other, at ``start`` (a chunk boundary), padded to whole chunks,
    in one write; returns the new row count. ``scratch`` keeps the block of each dataset between calls (at 4,096
    policies a cycle, filling fresh memory costs as much as the write)."""
    if start % chunk:
        raise ValueError(f"{ds.name}: append at row {start}, not a boundary of its {chunk}-row chunks")
    n = sum(len(p) for p in parts)
    end = start + _padded(n, chunk)
    whole = _rows_of_one_array(parts, ds.dtype)
    if whole is not None and n >= chunk:  # the whole chunks straight from the caller's memory, the rest below
        k = n // chunk * chunk
        ds.resize(end, axis=0)
        ds[start : start + k] = whole[:k]
        if k == n:
            return end
        start, n, parts = start + k, n - k, [whole[k:]]
    block = scratch.get(ds.name)
    if block is None or len(block) < end - start:
        block = scratch[ds.name] = np.empty((end - start, *ds.shape[1:]), dtype=ds.dtype)
    block = block[: end - start]
    np.concatenate(parts, out=block[:n], casting="same_kind")
    block[n:] = pad
    ds.resize(end, axis=0)
    ds[start:end] = block
    return end


def _rows_of_one_array(parts: list[np.ndarray], dtype) -> np.ndarray | None:
    """The rows of ``parts`` as one view, where they are consecutive rows of one C-contiguous array of ``dtype``
    (a batch's policy sets, as the planner reads them); else None."""
    base = parts[0].base if parts else None
    if not isinstance(base, np.ndarray) or base.dtype != dtype or not base.flags.c_contiguous or base.ndim == 0:
        return None
    row = base.strides[0]
    lo = base.__array_interface__["data"][0]
    at = parts[0].__array_interface__["data"][0]
    if (at - lo) % row:
        return None
    first = (at - lo) // row
    for p in parts:
        if p.base is not base or p.shape[1:] != base.shape[1:] or not p.flags.c_contiguous:
            return None
        if p.__array_interface__["data"][0] != at:
            return None
        at += p.shape[0] * row
    return base[first : (at - lo) // row]


def _growing(group, name: str, dt, shape: tuple, chunk: int, **compression) -> None:
    """An empty dataset that grows along its first axis, chunked, compressed as ``compression`` asks and
    checksummed (Fletcher-32 per chunk, verified on every read). Its fill value (what a chunk lost from the
    file's index reads as) is one no writer stores: NaN, or LOST for integers, so the reader's checks catch it."""
    fill = np.nan if np.issubdtype(dt, np.floating) else (LOST if np.issubdtype(dt, np.integer) else None)
    group.create_dataset(
        name,
        shape=(0, *shape),
        maxshape=(None, *shape),
        dtype=dt,
        chunks=(chunk, *shape),
        fletcher32=True,
        fillvalue=fill,
        **compression,
    )


def check_schema(f: h5py.File, path: Path) -> None:
    if f.attrs.get("schema") != SCHEMA:
        raise InputError(f"not a drive-irl replay buffer (schema attribute {f.attrs.get('schema')!r})", path)
    v = int(f.attrs.get("schema_version", -1))
    if v in OLD_VERSIONS:
        raise InputError(
            f"schema version {v} holds {OLD_VERSIONS[v]} (an older drive-irl); record the buffer again", path
        )
    if v not in READABLE_VERSIONS:
        raise InputError(
            f"schema version {v} is not supported; this tool reads versions {', '.join(map(str, READABLE_VERSIONS))}",
            path,
        )
    names = json.loads(f.attrs.get("feature_names", "[]"))
    if list(names) != list(FEATURE_NAMES):
        raise InputError(f"its feature names {names} differ from this tool's {list(FEATURE_NAMES)}", path)
    if v >= 5 and json.loads(f.attrs.get("context_names", "[]")) != list(CONTEXT_NAMES):
        raise InputError(
            f"its context names {f.attrs.get('context_names')} differ from this tool's {list(CONTEXT_NAMES)}; "
            "record the buffer again",
            path,
        )


@dataclass
class Buffer:
    """A buffer loaded into memory (all arrays NumPy)."""

    path: Path
    features: np.ndarray  # (P, K) float32
    distance: np.ndarray  # (P,)
    value: np.ndarray  # (P,)
    offset: np.ndarray  # (C,) int64
    count: np.ndarray  # (C,)
    demo_offset: np.ndarray
    demo_count: np.ndarray
    demo_index: np.ndarray  # (D,)
    selected: np.ndarray
    start_state: np.ndarray  # (C, 6)
    t: np.ndarray
    source: np.ndarray
    best_distance: np.ndarray
    fallback: np.ndarray
    attrs: dict
    sources: list
    context: np.ndarray = None  # (C, X) float32 raw contexts (NaN rows: recorded without, version 4)

    def __post_init__(self):
        if self.context is None:
            self.context = np.tile(NO_CONTEXT, (len(self.offset), 1))

    @property
    def n_cycles(self) -> int:
        return len(self.offset)

    @property
    def has_demo(self) -> np.ndarray:
        return self.demo_count > 0

    @property
    def horizon_s(self) -> float:
        """The recording planner's horizon [s] (projection distances / horizon = time-averaged distance)."""
        planner = json.loads(self.attrs["config"]).get("planner")
        if planner is None:
            raise InputError("its recording config names no planner (no horizon to average distances over)", self.path)
        planner_problem(planner, self.path)
        return planner["horizon_steps"] * planner["transition_s"]

    @property
    def feature_set(self) -> str | None:
        """The ``[features] set`` the recording planner's configuration named (None where it names none)."""
        return json.loads(self.attrs["config"]).get("features", {}).get("set")

    def valid_cycles(self):
        """Per cycle with at least one policy: (features, projection distance, demonstration indices)."""
        for c in range(self.n_cycles):
            if self.count[c] == 0:
                continue
            sl = slice(int(self.offset[c]), int(self.offset[c] + self.count[c]))
            yield (
                self.features[sl],
                self.distance[sl],
                self.demo_index[self.demo_offset[c] : self.demo_offset[c] + self.demo_count[c]],
            )

    def valid_contexts(self) -> np.ndarray:
        """(n, X) the contexts of the cycles :meth:`valid_cycles` yields, in its order."""
        return self.context[self.count > 0]

    def cycle_cars(self) -> list[str]:
        """Per cycle with at least one policy (the order of valid_cycles): its car, "scenario/demonstration"."""
        keys = [f"{s['scenario']}/{s['demo']}" for s in self.sources]
        car = lambda i: keys[i] if 0 <= i < len(keys) else f"{self.path.name}/source-{i}"  # noqa: E731
        return [car(int(self.source[c])) for c in range(self.n_cycles) if self.count[c] > 0]


def buffer_of(path: Path, attrs: dict, sources: list, recs: list[CycleRecord]) -> Buffer:
    """The loaded buffer of a file holding exactly ``recs`` (contiguous, no padding), with its attributes."""
    counts = np.array([len(r.value) for r in recs], dtype=np.int64)
    dcounts = np.array([len(r.demo_index) for r in recs], dtype=np.int64)

    def cat(parts, dtype, shape):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros((0, *shape), dtype)

    out = {name: cat([getattr(r, name) for r in recs], dt, sh) for name, (dt, sh) in POLICY_SETS.items()}
    out["demo_index"] = cat([r.demo_index for r in recs], np.int32, ())
    vals = {
        "offset": np.concatenate([[0], np.cumsum(counts)[:-1]]) if recs else [],
        "count": counts,
        "demo_offset": np.concatenate([[0], np.cumsum(dcounts)[:-1]]) if recs else [],
        "demo_count": dcounts,
        "selected": [r.selected for r in recs],
        "start_state": [r.start_state for r in recs] if recs else np.zeros((0, N_STATE)),
        "t": [r.t for r in recs],
        "source": [r.source for r in recs],
        "best_distance": [r.best_distance for r in recs],
        "fallback": [r.fallback for r in recs],
        "context": [r.context for r in recs] if recs else np.zeros((0, X)),
    }
    out.update({name: np.asarray(vals[name], dtype=dt).reshape(-1, *sh) for name, (dt, sh) in CYCLE_SETS.items()})
    return Buffer(Path(path), attrs=attrs, sources=sources, **out)


def read_buffer(path: str | Path) -> Buffer:
    """Load a buffer; any problem is an InputError naming the file."""
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", p)
    try:
        f = h5py.File(p, "r", locking=False)
    except (OSError, BlockingIOError) as e:
        raise _open_error(p, e) from None
    if f.attrs.get("schema") == MANIFEST_SCHEMA:
        with f:
            shards = _json_attr(dict(f.attrs), "shards", p, list)
        for s in shards:
            if not isinstance(s, dict) or not isinstance(s.get("file"), str) or not isinstance(s.get("sha256"), str):
                raise InputError("damaged fleet manifest: attribute shards: each entry needs file and sha256", p)
            if s["file"].startswith("/") or ".." in s["file"].split("/"):
                raise InputError(f"damaged fleet manifest: shard {s['file']!r} lies outside its folder", p)
        return _read_shards(p, shards)
    try:
        with f:
            check_schema(f, p)
            try:
                nc, npol, nd = (int(f.attrs[k]) for k in COUNTERS)
            except KeyError as e:
                raise InputError(f"damaged or incomplete buffer: attribute {e} is missing", p) from None
            out = {name: _read(f, f"policies/{name}", npol, p) for name in POLICY_SETS}
            v4 = int(f.attrs.get("schema_version", -1)) == 4
            out.update(
                {name: _read(f, f"cycles/{name}", nc, p) for name in CYCLE_SETS if not (v4 and name == "context")}
            )
            if v4:
                out["context"] = np.tile(NO_CONTEXT, (nc, 1))
            out["demo_index"] = _read(f, "demos/index", nd, p)
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
            sources = _check_attrs(attrs, p)
            _check_sealed(attrs, p)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 (a damaged file makes h5py raise many kinds of error)
        raise InputError(f"damaged or incomplete buffer: {e}", p) from None
    b = Buffer(p, attrs=attrs, sources=sources, **out)
    _validate(b, p)
    return _without_padding(b)


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes (a shard's checksum in a fleet manifest)."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_shards(p: Path, shards: list[dict]) -> Buffer:
    """The shards of a manifest as one buffer, in the manifest's (playback) order, each checked against its
    SHA-256: the same arrays and sources one process would have recorded."""
    missing = [s["file"] for s in shards if not s["sha256"]]
    if missing:
        raise InputError(
            f"incomplete fleet recording: {len(missing)} of {len(shards)} shards missing (continue it with record "
            "--workers N --resume)",
            p,
        )
    parts = []
    for s in shards:
        f = p.parent / s["file"]
        if not f.is_file():
            raise InputError(f"shard {s['file']} is missing", p)
        if sha256(f) != s["sha256"]:
            raise InputError(f"shard {s['file']} does not match its checksum (changed or damaged)", p)
        parts.append(read_buffer(f))
    if not parts:
        raise InputError("a manifest without shards", p)
    first = parts[0]
    cat = lambda name: np.concatenate([getattr(b, name) for b in parts])  # noqa: E731
    pol = np.cumsum([0] + [len(b.value) for b in parts[:-1]])
    dem = np.cumsum([0] + [len(b.demo_index) for b in parts[:-1]])
    src = np.cumsum([0] + [len(b.sources) for b in parts[:-1]])
    merged = Buffer(
        p,
        features=cat("features"),
        distance=cat("distance"),
        value=cat("value"),
        offset=np.concatenate([b.offset + o for b, o in zip(parts, pol, strict=True)]),
        count=cat("count"),
        demo_offset=np.concatenate([b.demo_offset + o for b, o in zip(parts, dem, strict=True)]),
        demo_count=cat("demo_count"),
        demo_index=cat("demo_index"),
        selected=cat("selected"),
        start_state=cat("start_state"),
        t=cat("t"),
        source=np.concatenate([b.source + o for b, o in zip(parts, src, strict=True)]).astype(first.source.dtype),
        best_distance=cat("best_distance"),
        fallback=cat("fallback"),
        context=cat("context"),
        attrs={**first.attrs, "n_cycles": sum(b.n_cycles for b in parts)},
        sources=[s_ for b in parts for s_ in b.sources],
    )
    for b in parts[1:]:
        for key in ("recording_weights", "config", "stride", "max_cycles"):
            if str(b.attrs.get(key)) != str(first.attrs.get(key)):
                raise InputError(f"shard {b.path.name} was recorded with another {key}", p)
    return merged


def _without_padding(b: Buffer) -> Buffer:
    """The buffer with its padding rows dropped and the offsets made contiguous again."""
    keep = b.source != PAD_SOURCE
    if keep.all() and len(b.value) == b.count.sum() and len(b.demo_index) == b.demo_count.sum():
        return b
    for name in CYCLE_SETS:
        setattr(b, name, getattr(b, name)[keep])

    def gather(offset, count):
        starts = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
        return np.repeat(offset - starts, count) + np.arange(int(count.sum())), starts

    rows, b.offset = gather(b.offset, b.count)
    b.features, b.distance, b.value = b.features[rows], b.distance[rows], b.value[rows]
    rows, b.demo_offset = gather(b.demo_offset, b.demo_count)
    b.demo_index = b.demo_index[rows]
    return b


def _json_attr(attrs: dict, key: str, p: Path, kind: type):
    """An attribute holding JSON of ``kind`` (list or dict); anything else names the attribute."""
    raw = attrs.get(key)
    if raw is None:
        raise InputError(f"damaged or incomplete buffer: attribute {key} is missing", p)
    try:
        value = json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
    except (ValueError, RecursionError):
        raise InputError(f"damaged buffer: attribute {key} is not JSON", p) from None
    if not isinstance(value, kind):
        raise InputError(f"damaged buffer: attribute {key} is not a JSON {kind.__name__}", p)
    return value


def _check_attrs(attrs: dict, p: Path) -> list:
    """The attributes a reader relies on, checked for type and range (hand-edited or damaged files): the
    recording config a JSON object (its planner, where it names one, with horizon_steps >= 1 and transition_s >
    0), the recording weights a JSON list of finite numbers (none, or one per feature), stride and max_cycles
    integers, the sources a list of scenario and demonstration names. Returns the sources."""
    cfg = _json_attr(attrs, "config", p, dict)
    if "planner" in cfg:
        planner_problem(cfg["planner"], p)
    w = _json_attr(attrs, "recording_weights", p, list) if "recording_weights" in attrs else []
    if len(w) not in (0, K) or not all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in w
    ):
        raise InputError(f"damaged buffer: attribute recording_weights: {K} finite numbers needed", p)
    for key in ("stride", "max_cycles"):
        v = attrs.get(key, 1)
        if not isinstance(v, int | np.integer) or isinstance(v, bool | np.bool_) or (key == "stride" and v < 1):
            raise InputError(f"damaged buffer: attribute {key} is {v!r}", p)
    sources = _json_attr(attrs, "sources", p, list) if "sources" in attrs else []
    if not all(isinstance(s, dict) and isinstance(s.get("scenario"), str) and isinstance(s.get("demo"), str)
               for s in sources):  # fmt: skip
        raise InputError("damaged buffer: attribute sources: each entry needs scenario and demo", p)
    return sources


def planner_problem(planner, p: Path) -> None:
    """A recording config's planner table as the readers use it: horizon_steps >= 1, transition_s > 0."""
    steps = planner.get("horizon_steps") if isinstance(planner, dict) else None
    dt = planner.get("transition_s") if isinstance(planner, dict) else None
    if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
        raise InputError("damaged buffer: attribute config: [planner] horizon_steps must be an integer >= 1", p)
    if not isinstance(dt, int | float) or isinstance(dt, bool) or not (math.isfinite(dt) and dt > 0):
        raise InputError("damaged buffer: attribute config: [planner] transition_s must be a number > 0", p)


def _read(f: h5py.File, name: str, n: int, p: Path) -> np.ndarray:
    """The first n rows of a dataset, checked against its schema (dtype and row shape); a failed checksum (or any
    unreadable chunk) names the dataset."""
    try:
        ds = f[name]
    except KeyError:
        raise InputError(f"damaged or incomplete buffer: dataset {name} is missing", p) from None
    if not isinstance(ds, h5py.Dataset) or not ds.shape:
        raise InputError(f"damaged buffer: {name} is not a dataset", p)
    group, _, leaf = name.partition("/")
    want = {"policies": POLICY_SETS, "cycles": CYCLE_SETS}.get(group, {}).get(leaf, (np.int32, ()))
    if ds.dtype != np.dtype(want[0]) or tuple(ds.shape[1:]) != tuple(want[1]):
        raise InputError(
            f"damaged buffer: {name} is {ds.dtype} of rows {tuple(ds.shape[1:])}, expected {np.dtype(want[0])} "
            f"of rows {tuple(want[1])}",
            p,
        )
    if ds.shape[0] < n:
        raise InputError(f"damaged or incomplete buffer: {name} holds {ds.shape[0]} rows, the header says {n}", p)
    try:
        return ds[:n]
    except Exception as e:  # noqa: BLE001 (h5py raises many kinds on a damaged file)
        what = "checksum mismatch" if "fletcher" in str(e).lower() or "checksum" in str(e).lower() else str(e)
        raise InputError(f"damaged buffer: {name}: {what} (the file was changed after it was written)", p) from None


def _validate(b: Buffer, p: Path) -> None:
    P = len(b.value)
    if len(b.features) != P or np.any(b.offset < 0) or np.any(b.count < 0) or np.any(b.offset + b.count > P):
        raise InputError("inconsistent buffer: cycle offsets run past the policies", p)
    if np.any(b.source < PAD_SOURCE):
        raise InputError("damaged buffer: cycles/source has rows no writer stores (a chunk is missing)", p)
    D = len(b.demo_index)
    if np.any(b.demo_offset < 0) or np.any(b.demo_count < 0) or np.any(b.demo_offset + b.demo_count > D):
        raise InputError("inconsistent buffer: demonstration offsets run past the index", p)
    if b.context.shape != (b.n_cycles, X):
        raise InputError(f"damaged buffer: cycles/context has shape {b.context.shape}, expected ({b.n_cycles}, {X})", p)
    if np.any(np.isinf(b.context)) or np.any(np.isnan(b.context).any(axis=1) & ~np.isnan(b.context).all(axis=1)):
        raise InputError("non-finite values in context", p)
    for name in ("features", "distance", "value", "start_state", "t", "best_distance"):
        if not np.all(np.isfinite(getattr(b, name))):
            raise InputError(f"non-finite values in {name}", p)
    for c in range(b.n_cycles):
        di = b.demo_index[b.demo_offset[c] : b.demo_offset[c] + b.demo_count[c]]
        if len(di) and (di.min() < 0 or di.max() >= b.count[c]):
            raise InputError(f"cycle {c}: demonstration index out of range", p)
