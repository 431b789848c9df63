"""Changing the number of features is one change in drive_irl/layout.py (plus an integrand in the kernel): a
planner built with one more registered feature runs, carries K + 1 columns through the kernels, the policy set,
the replay buffer and the weights files, and plans the same policies (the new feature has no integrand yet, so
it stays 0)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np

from drive_irl.layout import FEATURE_NAMES, K

from .conftest import ROOT

PROBE = textwrap.dedent(
    """
    import importlib.util, json, sys
    import numpy as np
    spec = importlib.util.find_spec("drive_irl.layout")
    src = open(spec.origin).read()
    line = '    Feature("probe", False, "", "a registered feature without an integrand"),\\n'
    assert ")  # end of FEATURES" in src
    src = src.replace(")  # end of FEATURES", line + ")  # end of FEATURES")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["drive_irl.layout"] = mod
    exec(compile(src, spec.origin, "exec"), mod.__dict__)
    from tests.test_feature_count import plan_one
    out = plan_one(sys.argv[1])
    json.dump(out, open(sys.argv[2], "w"))
    """
)


def plan_one(tmp: str) -> dict:
    """Plan one cycle on a small straight road, record it into a buffer and write the weights; what K saw."""
    from pathlib import Path

    from drive_irl.config import Weights, load_weights
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.record import record
    from drive_irl.layout import FEATURE_NAMES as names
    from drive_irl.layout import K as k
    from drive_irl.planner_warp.planner import Planner
    from drive_irl.world.generators import make
    from drive_irl.world.maps import rasterize
    from tests.conftest import small_config

    sc = make("straight", 2, length_m=150.0)
    fmap = rasterize(sc)
    cfg = small_config()
    w = np.array([0.0 if n == "probe" else 0.1 + 0.07 * i for i, n in enumerate(names)], np.float32)
    od = sc.demonstrations[0].odometry
    s = od.at(3.0)
    start = {key: float(s[key][0]) for key in ("x", "y", "yaw", "v", "a", "delta")}
    ps = Planner(cfg, fmap, sc.stop_lines, "cpu").plan(start, w, t0=3.0, odometry=od)
    path = Path(tmp) / f"w{k}.toml"
    path.write_text(Weights.from_array(w).to_toml())
    record([(sc, None)], cfg, load_weights(path), str(Path(tmp) / f"b{k}.h5"), max_cycles=2)
    buf = read_buffer(Path(tmp) / f"b{k}.h5")
    return {
        "K": k,
        "names": list(names),
        "features": ps.features.tolist(),
        "value": ps.value.tolist(),
        "buffer_columns": int(buf.features.shape[1]),
        "weights": len(load_weights(path).theta),
    }


def test_one_more_registered_feature_runs_through_the_planner_and_the_files(tmp_path):
    here = plan_one(str(tmp_path))
    out = tmp_path / "probe.json"
    r = subprocess.run(
        [sys.executable, "-c", PROBE, str(tmp_path), str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stderr[-3000:]
    probe = json.loads(out.read_text())
    assert here["K"] == K and probe["K"] == K + 1
    assert probe["names"] == [*FEATURE_NAMES, "probe"]
    assert probe["buffer_columns"] == K + 1 and probe["weights"] == K + 1
    f12, f13 = np.array(here["features"]), np.array(probe["features"])
    assert f13.shape == (len(f12), K + 1)
    np.testing.assert_array_equal(f13[:, :K], f12)  # the same policies, the same integrals
    assert np.all(f13[:, K] == 0.0)
    np.testing.assert_array_equal(probe["value"], here["value"])
