"""A hash of the policy sets a checkout plans for a recorded scenario's cars (playback, the expert weights), to
check that a change of the kernels keeps real cycles the same: the bench's scenes do not cover windowed maps
or recorded traffic. Run it in two checkouts (PYTHONPATH=CHECKOUT) and compare the lines.
Usage: python tools/playback_hash.py SCENARIO.json [CARS (12)] [CYCLES_A_CAR (3)] [DEVICE (cpu)]"""

import hashlib
import sys

import numpy as np

from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.irl.record import Playback, cycle_times
from drive_irl.world.scenario import read_scenario


def main(path: str, cars: int = 12, per_car: int = 3, device: str = "cpu") -> None:
    sc = read_scenario(path)
    cfg = Config(PlannerConfig(budget=512, actions_lon=8, actions_lat=4))
    theta = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
    items = []
    for d in sc.demonstrations[:cars]:
        ts = cycle_times(d, cfg)
        items += [(d, float(ts[c]), c) for c in range(0, len(ts), max(1, len(ts) // per_car))][:per_car]
    h = hashlib.sha256()
    for r in Playback(sc, cfg, device, 4).cycles(items, theta):
        for a in (r.ps.features, r.ps.distance, r.ps.value):
            h.update(np.ascontiguousarray(a).tobytes())
    print(f"{sc.id}: {len(items)} cycles, {h.hexdigest()[:16]}")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], *(int(x) for x in a[1:3]), *a[3:4])
