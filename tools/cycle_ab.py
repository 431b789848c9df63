"""The planning cycle of this checkout against another's, timed alternately in one run on the CPU (a ratio
measured under the same load). Usage: python tools/cycle_ab.py OTHER_CHECKOUT [ROUNDS]"""

import subprocess
import sys
from pathlib import Path

CODE = """
import time
from drive_irl.config import Config, PlannerConfig, configs_dir, load_weights
from drive_irl.planner_warp.planner import Planner
from drive_irl.world.generators import make
from drive_irl.world.maps import rasterize
sc = make("curvy", 3, length_m=400.0)
cfg = Config(PlannerConfig(budget=512, actions_lon=8, actions_lat=4))
w = load_weights(configs_dir() / "weights" / "expert.toml").as_array()
pl = Planner(cfg, rasterize(sc), sc.stop_lines, "cpu")
d = sc.demonstrations[0]
s = d.odometry.at(10.0)
start = {k: float(s[k][0]) for k in ("x", "y", "yaw", "v", "a", "delta")}
pl.plan(start, w, t0=10.0, cycle=0, odometry=d.odometry)
t = time.perf_counter()
for c in range(5):
    pl.plan(start, w, t0=10.0, cycle=c, odometry=d.odometry)
print((time.perf_counter() - t) / 5)
"""


def cycle_s(root: Path) -> float:
    r = subprocess.run(
        [sys.executable, "-c", CODE], cwd=root, env={"PYTHONPATH": str(root)}, capture_output=True, text=True
    )
    return float(r.stdout.strip().splitlines()[-1])


def main() -> None:
    other, here = Path(sys.argv[1]).resolve(), Path(__file__).resolve().parents[1]
    rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    a, b = [], []
    for _ in range(rounds):
        a.append(cycle_s(other))
        b.append(cycle_s(here))
    ms = lambda xs: [round(x * 1e3, 1) for x in xs]  # noqa: E731
    print(f"other {ms(a)} ms, this {ms(b)} ms, best-of ratio {min(b) / min(a):.2f}")


if __name__ == "__main__":
    main()
