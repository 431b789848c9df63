"""Block-level sorts (wp.tile_sort, one block per cycle) against CUB's radix sort (radix_sort_pairs) at the
pruning's sizes, each timed as a CUDA graph of eight sorts: where a tile of a step's keys fits a block's shared
memory at all, and what it costs. A kernel that does not build is reported with its error.
Usage: python tools/tile_sort_probe.py OUT.json"""

import json
import sys
import time

import numpy as np
import warp as wp

# (label, pairs a block, key dtype, payload dtype)
TILES = (
    ("u64_int_1024", 1024, wp.uint64, int),
    ("u64_int_2048", 2048, wp.uint64, int),
    ("u64_int_4096", 4096, wp.uint64, int),
    ("i32_u8_4096", 4096, int, wp.uint8),
    ("i32_u8_32768", 32768, int, wp.uint8),
)
CUB = ((4096, 32, wp.uint64), (32768, 16, int), (262144, 32, wp.uint64))


def tile_kernel(n: int, kdt, vdt):
    length = wp.constant(n)

    def sort_rows(keys: wp.array2d(dtype=kdt), vals: wp.array2d(dtype=vdt)):
        b = wp.tid()
        k = wp.tile_load(keys[b], shape=length, storage="shared")
        v = wp.tile_load(vals[b], shape=length, storage="shared")
        wp.tile_sort(k, v)
        wp.tile_store(keys[b], k)
        wp.tile_store(vals[b], v)

    sort_rows.__name__ = f"sort_rows_{n}_{kdt.__name__}_{vdt.__name__}"
    return wp.kernel(enable_backward=False, module="unique")(sort_rows)


def graph_ms(launch, dev, repeats: int = 20) -> float:
    launch()
    with wp.ScopedCapture(device=dev) as cap:
        for _ in range(8):
            launch()
    wp.capture_launch(cap.graph)
    wp.synchronize_device(dev)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        wp.capture_launch(cap.graph)
        wp.synchronize_device(dev)
        ts.append((time.perf_counter() - t0) * 1e3 / 8)
    return float(np.median(ts))


def main(out_path: str) -> None:
    wp.init()
    dev = wp.get_device("cuda:0")
    rng = np.random.default_rng(0)
    out = {"device_name": dev.name, "warp_version": wp.config.version, "tile_sort": {}, "cub": {}}
    for label, n, kdt, vdt in TILES:
        kern = tile_kernel(n, kdt, vdt)
        for batch in (1, 64):
            for block in (256, 1024):
                name = f"{label}_B{batch}_block{block}"
                keys = wp.array(rng.permutation(batch * n).reshape(batch, n), dtype=kdt, device=dev)
                vals = wp.zeros((batch, n), dtype=vdt, device=dev)
                try:
                    ms = graph_ms(
                        lambda k=kern, b=batch, bd=block, x=keys, v=vals: wp.launch_tiled(
                            k, dim=[b], inputs=[x, v], block_dim=bd, device=dev
                        ),
                        dev,
                    )
                    ok = bool(np.all(np.diff(keys.numpy().astype(np.int64), axis=1) > 0))
                    out["tile_sort"][name] = {"ms_per_sort": ms, "sorted": ok}
                except Exception as e:  # noqa: BLE001 - a kernel that does not build is a result here
                    out["tile_sort"][name] = {"error": str(e).splitlines()[0][:200]}
                print(name, out["tile_sort"][name], flush=True)
    for n, bits, kdt in CUB:
        for batch in (1, 64):
            high = (batch - 1).bit_length()
            keys = wp.array(rng.integers(0, 1 << bits, 2 * batch * n), dtype=kdt, device=dev)
            vals = wp.zeros(2 * batch * n, dtype=int, device=dev)
            ms = graph_ms(
                lambda k=keys, v=vals, m=batch * n, e=bits + high: wp.utils.radix_sort_pairs(k, v, m, 0, e), dev
            )
            out["cub"][f"{n}x{bits}bit_B{batch}"] = {"ms_per_sort": ms}
            print("cub", n, bits, batch, ms, flush=True)
    json.dump(out, open(out_path, "w"), indent=1)


if __name__ == "__main__":
    main(sys.argv[1])
