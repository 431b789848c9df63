"""Where a planning cycle's device time goes, kernel by kernel: reads the CSV of
``ncu --csv --metrics gpu__time_duration.sum python tools/expand_profile.py`` (two eager cycles; the second is
counted, the first compiles and warms up) and writes, per kernel name, its launches and summed duration, and
the cycle's total. Usage: python tools/cycle_kernels.py NCU.csv OUT.json"""

import csv
import json
import sys
from collections import defaultdict


def main() -> None:
    rows = []
    with open(sys.argv[1]) as f:
        lines = [x for x in f if x.startswith('"')]  # the profiler's own messages start with "=="
    for r in csv.DictReader(lines):
        if r.get("Metric Name") == "gpu__time_duration.sum":
            scale = {"nsecond": 1e-3, "ns": 1e-3, "usecond": 1.0, "us": 1.0, "msecond": 1e3, "ms": 1e3}[
                r["Metric Unit"]
            ]
            rows.append((r["Kernel Name"], float(r["Metric Value"].replace(",", "")) * scale))
    second = rows[len(rows) // 2 :]  # two identical cycles, one after the other
    by = defaultdict(lambda: [0, 0.0])
    for name, us in second:
        short = name.split("(")[0].split("<")[0].replace("void ", "").strip()
        by[short][0] += 1
        by[short][1] += us
    total = sum(us for _, us in second)
    out = {
        "launches": len(second),
        "total_us": total,
        "kernels": {
            k: {"launches": n, "us": round(us, 2), "share": round(us / total, 4)}
            for k, (n, us) in sorted(by.items(), key=lambda kv: -kv[1][1])
        },
    }
    json.dump(out, open(sys.argv[2], "w"), indent=1)
    print(f"{len(second)} launches, {total:.1f} us of device time")
    for k, v in out["kernels"].items():
        print(f"  {v['us']:9.1f} us {v['share'] * 100:5.1f} %  {v['launches']:3d} x {k}")


if __name__ == "__main__":
    main()
