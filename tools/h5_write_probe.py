"""What the HDF5 checksum costs the buffer's policy writes: 256 cycles of 4,096 x 22 float32 features (one
chunk a cycle, as `record` writes them) appended three times to a growing dataset with the Fletcher-32 filter
(the buffer's), without it, and as raw chunk writes without it; cycles/s of each, three rounds, alternating.
Usage: python tools/h5_write_probe.py [DIR (/dev/shm where it exists: the disk's speed left out)]"""

import os
import sys
import tempfile
import time

import h5py
import numpy as np

CYCLES, POLICIES, FEATURES, REPS = 256, 4096, 22, 3


def cycles_per_s(kind: str, data: np.ndarray, where: str) -> float:
    with tempfile.TemporaryDirectory(dir=where) as d, h5py.File(os.path.join(d, "w.h5"), "w") as f:
        ds = f.create_dataset(
            "features",
            shape=(0, FEATURES),
            maxshape=(None, FEATURES),
            dtype=np.float32,
            chunks=(POLICIES, FEATURES),
            fletcher32=kind == "fletcher32",
            fillvalue=np.nan,
        )
        t0 = time.perf_counter()
        for _ in range(REPS):
            start = ds.shape[0]
            ds.resize(start + CYCLES * POLICIES, axis=0)
            if kind == "raw chunks":
                for c in range(CYCLES):
                    ds.id.write_direct_chunk((start + c * POLICIES, 0), data[c * POLICIES : (c + 1) * POLICIES])
            else:
                ds[start:] = data
            f.flush()
        return REPS * CYCLES / (time.perf_counter() - t0)


def main(where: str) -> None:
    data = np.random.default_rng(0).standard_normal((CYCLES * POLICIES, FEATURES)).astype(np.float32)
    for rnd in range(3):
        row = {kind: cycles_per_s(kind, data, where) for kind in ("fletcher32", "plain", "raw chunks")}
        print(f"round {rnd}: " + ", ".join(f"{k} {v:.0f} cycles/s" for k, v in row.items()))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ("/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()))
