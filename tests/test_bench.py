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
    assert r["traffic"]["vehicles"] == 32 and r["traffic"]["host_inputs_ms_per_cycle"] > 0
    w = r["record"]["write"]  # the writer thread's cost at the paper's budget, whatever the planner benched
    assert w["policies"] == 4096 and w["ms_per_cycle"] > 0 and abs(w["cycles_per_s"] * w["ms_per_cycle"] - 1e3) < 1e-6


def test_recording_many_scenarios_on_one_planner_gives_the_buffers_of_one_planner_each():
    """The bench case behind `record` of many files: one call for six scenarios (one planner, batches running
    on from one scenario into the next) records the same arrays as six calls, one planner each."""
    import warp as wp

    from drive_irl.benchmarks.bench import bench_record_scenarios
    from drive_irl.config import Config, PlannerConfig
    from drive_irl.planner_warp.warp_init import init_warp

    init_warp()
    cfg = Config(PlannerConfig(budget=64, actions_lon=4, actions_lat=4))
    r = bench_record_scenarios(cfg, wp.get_device("cpu"), 4, lambda _msg: None)
    assert r["cycles"] == 36 and r["same_buffer"] is True
    assert r["together_cycles_per_s"] > 0 and r["apart_cycles_per_s"] > 0
