"""What compressing a buffer's policy features would cost: the features of a recorded buffer, tiled to a number
of policies per cycle, written cycle by cycle into a growing chunked dataset (1,024 rows a chunk, as
``record`` writes them) under each HDF5 filter set; seconds per cycle and compression ratio.

Usage: python tools/buffer_codecs.py BUFFER.h5 [POLICIES_PER_CYCLE (4096)] [CYCLES (30)]"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from drive_irl.irl.buffer import CHUNK_POLICIES, read_buffer

FILTERS = {
    "none, Fletcher-32 (the buffer's)": {"fletcher32": True},
    "lzf + shuffle, Fletcher-32": {"compression": "lzf", "shuffle": True, "fletcher32": True},
    "gzip 1 + shuffle, Fletcher-32": {
        "compression": "gzip",
        "compression_opts": 1,
        "shuffle": True,
        "fletcher32": True,
    },
}


def main(path: str, n: int = 4096, cycles: int = 30) -> None:
    f = read_buffer(path).features
    if len(f) == 0:
        raise SystemExit(f"{path}: no policies")
    x = np.resize(f, (n * cycles, f.shape[1])).astype(np.float32)
    print(f"{cycles} cycles of {n} policies x {f.shape[1]} features from {path}")
    for name, opts in FILTERS.items():
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "x.h5"
            with h5py.File(p, "w") as h:
                ds = h.create_dataset(
                    "f",
                    (0, x.shape[1]),
                    np.float32,
                    maxshape=(None, x.shape[1]),
                    chunks=(CHUNK_POLICIES, x.shape[1]),
                    **opts,
                )
                t0 = time.perf_counter()
                for c in range(cycles):
                    ds.resize((c + 1) * n, axis=0)
                    ds[c * n : (c + 1) * n] = x[c * n : (c + 1) * n]
                h.flush()
                dt = time.perf_counter() - t0
            ratio = x.nbytes / p.stat().st_size
        print(f"{name}: {dt / cycles * 1e3:.2f} ms a cycle, compression {ratio:.2f}x")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1], *(int(a) for a in sys.argv[2:4]))
