import json

from .conftest import run_cli


def test_bench_quick_writes_json(tmp_path, capsys):
    out = tmp_path / "b.json"
    code, _, err = run_cli(["bench", "--device", "cpu", "--quick", "--sizes", "64x16", "--out", out], capsys)
    assert code == 0, err
    r = json.loads(out.read_text())
    assert r["device"] == "cpu" and r["warp_version"] and r["command"].startswith("drive-irl bench")
    s = r["sizes"][0]
    for k in ("sample_actions", "expand", "prune", "backtrack", "cycle_eager"):
        assert s[k]["median_ms"] > 0 and s[k]["repeats"] >= 5
    assert s["expand"]["gsubsteps_per_s"] > 0 and s["speedup_vs_numpy"] > 0
    # the per-operation profile of one step names every launch of a step, in order
    ops = list(s["step_ops"])
    assert ops[0] == "expand_and_insert" and ops[-1] == "gather_survivors" and "sort_by_value" in ops
    assert all(v["median_ms"] > 0 for v in s["step_ops"].values())
    assert r["record"]["cycles_per_s"] > 0 and r["train"]["cycle_gradients_per_s"] > 0
