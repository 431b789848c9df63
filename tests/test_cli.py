"""The command line: the happy paths that matter, and bad input (one-line message, exit code, no traceback)."""

import json
import re

import pytest

from drive_irl.config import load_weights

from .conftest import DATA, run_cli, small_config


def test_help_lists_every_command(capsys):
    code, out, _ = run_cli(["--help"], capsys)
    assert code == 0
    for c in ("scenario", "import", "plan", "record", "train", "evaluate", "diagnose", "bench", "demo"):
        assert c in out


def test_scenario_make_and_show(tmp_path, capsys):
    f = tmp_path / "c.json"
    code, out, err = run_cli(["scenario", "make", "curvy", "--seed", "1", "--length", "200", "--out", f], capsys)
    assert code == 0, err
    code, out, err = run_cli(["scenario", "show", "--scenario", f, "--out", tmp_path / "c.png"], capsys)
    assert code == 0, err
    assert (tmp_path / "c.png").stat().st_size > 10_000


def test_plan_drives_closed_loop(tmp_path, capsys):
    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "200", "--out", f], capsys)
    cfgp = tmp_path / "p.toml"
    cfgp.write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\n")
    code, out, err = run_cli(
        ["plan", "--scenario", f, "--cycles", "5", "--config", cfgp, "--out", tmp_path / "o"], capsys
    )
    assert code == 0, err
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    for k in (
        "median_valid_policies",
        "fallback_cycles",
        "offroad_events",
        "limit_events",
        "median_cycle_ms",
        "device",
    ):
        assert k in m["summary"]
    assert m["summary"]["cycles"] == 5 and (tmp_path / "o" / "plan.png").is_file()
    head = (tmp_path / "o" / "trajectory.csv").read_text().splitlines()[0]
    assert head == "t,x,y,yaw,v,a,delta"


def test_plan_to_the_end_reports_progress_against_the_drive_length(tmp_path, capsys):
    """Without --cycles the progress total is the demonstration's length in cycles; each line is a new tenth of
    the way, never repeated, and the summary line says how many cycles were driven."""
    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "120", "--out", f], capsys)
    demo_s = json.loads(f.read_text())["demonstrations"][0]["odometry"]["t"]
    expect = round((demo_s[-1] - demo_s[0]) / 0.2)
    cfgp = tmp_path / "p.toml"
    cfgp.write_text("[planner]\nbudget = 32\nactions_lon = 4\nactions_lat = 2\nhorizon_steps = 4\n")
    code, out, err = run_cli(["plan", "--scenario", f, "--config", cfgp, "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    lines = [ln for ln in err.splitlines() if ln.startswith("plan: ")]
    assert len(lines) >= 2 and all(ln.endswith(f"/{expect}") for ln in lines)
    done = [int(ln.split()[1].split("/")[0]) for ln in lines]
    assert done == sorted(set(done)) and done[-1] < expect and done[-1] >= 0.8 * expect, lines
    assert re.search(r"^\d+ cycles \(", out, re.M), out
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["summary"]["reached_end"]


def _bad_cases(tmp):
    (tmp / "bad.json").write_text("{oops")
    (tmp / "nolanes.json").write_text(json.dumps({"lanes": []}))
    (tmp / "bad.toml").write_text("[weights\n")
    (tmp / "unknown.toml").write_text("[weights]\nspeed = 1\n")
    (tmp / "cfg.toml").write_text("[planner]\nbudget = -1\n")
    (tmp / "notbuf.h5").write_text("not hdf5")
    return [
        (["scenario", "make", "spiral", "--out", tmp / "x.json"], 2, "unknown scenario kind"),
        (["scenario", "show", "--scenario", tmp / "missing.json", "--out", tmp / "x.png"], 1, "file not found"),
        (["scenario", "show", "--scenario", tmp / "bad.json", "--out", tmp / "x.png"], 1, "malformed JSON"),
        (["plan", "--scenario", tmp / "nolanes.json", "--out", tmp / "o"], 1, "at least one lane"),
        (
            ["plan", "--scenario", DATA / "none.json", "--weights", tmp / "bad.toml", "--out", tmp / "o"],
            1,
            "malformed TOML",
        ),
        (
            ["plan", "--scenario", tmp / "nolanes.json", "--weights", tmp / "unknown.toml", "--out", tmp / "o"],
            1,
            "unknown feature",
        ),
        (
            ["plan", "--scenario", tmp / "nolanes.json", "--config", tmp / "cfg.toml", "--out", tmp / "o"],
            1,
            "out of range",
        ),
        (["plan", "--scenario", tmp / "nolanes.json", "--cycles", "0", "--out", tmp / "o"], 2, ""),
        (["train", tmp / "notbuf.h5", "--out", tmp / "t"], 1, "not a readable HDF5"),
        (["train", tmp / "missing.h5", "--out", tmp / "t"], 1, "file not found"),
        (["diagnose", tmp / "notbuf.h5"], 1, "not a readable HDF5"),
        (["diagnose", tmp / "notbuf.h5", "--weights", "x"], 1, "no built-in of that name; built-in: expert"),
        (
            ["plan", "--config", "nonesuch", "--scenario", tmp / "bad.json", "--out", tmp / "o"],
            1,
            "built-in: planner (paper scale",
        ),
        # usage errors: one line too (click's own are three), exit 2
        (["plan", "--out", tmp / "o"], 2, "drive-irl plan: Missing option '--scenario'"),
        (["plan", "--scenario", tmp / "bad.json", "--out", tmp / "o", "--bogus"], 2, "No such option: --bogus"),
        (["train", "--out", tmp / "t"], 2, "Missing argument"),
        (["render", tmp, "--fps", "0", "--out", tmp / "v.gif"], 2, "--fps"),
        (["import", "commonroad", "--out", tmp / "real"], 2, "--sample"),
        (
            ["evaluate", "--scenario", tmp / "bad.json", "--weights", "noequals", "--out", tmp / "e"],
            1,
            "noequals: --weights: not found, and no built-in",
        ),
        (["import", "commonroad", tmp / "missing.xml", "--out", tmp / "i"], 1, ""),
        (["bench", "--sizes", "abc", "--out", tmp / "b.json"], 2, ""),
        (["record", "--scenario", tmp / "missing.json", "--out", tmp / "r.h5"], 1, "file not found"),
        (["record", "--scenario", tmp / "nolanes.json", "--out", tmp / "r.h5"], 1, "at least one lane"),
        (
            ["record", "--scenario", tmp / "bad.json", "--weights", tmp / "unknown.toml", "--out", tmp / "r.h5"],
            1,
            "unknown feature",
        ),
        (["record", "--scenario", tmp / "bad.json", "--stride", "0", "--out", tmp / "r.h5"], 2, ""),
        (["train", tmp / "notbuf.h5", "--init", tmp / "missing.toml", "--out", tmp / "t2"], 1, "not a readable"),
        (["train", tmp / "notbuf.h5", "--epochs", "0", "--out", tmp / "t2"], 2, ""),
        (
            [
                "evaluate",
                "--scenario",
                tmp / "missing.json",
                "--weights",
                f"a={tmp / 'unknown.toml'}",
                "--out",
                tmp / "e",
            ],
            1,
            "unknown feature",
        ),
        (
            ["evaluate", "--scenario", tmp / "bad.json", "--weights", f"a={tmp / 'missing.toml'}", "--out", tmp / "e"],
            1,
            "file not found",
        ),
        (["demo", "--out", tmp / "bad.json"], 1, "not a directory"),
        (["experiment", "planted", "--out", tmp / "bad.json"], 1, "not a directory"),
        (["experiment", "styles", "--pair", "bogus", "--out", tmp / "s"], 1, "unknown style pair 'bogus'"),
        (["experiment", "dataset", "--data", tmp / "nowhere", "--out", tmp / "n"], 1, "not found"),
        (["plan", "--scenario", tmp / "bad.json", "--device", "tpu", "--out", tmp / "o"], 1, "malformed JSON"),
        (["scenario", "make", "curvy", "--length", "5", "--out", tmp / "x.json"], 2, "out of range"),
        # output paths: a folder for a file, an unknown suffix, a file in the way of a folder, checked first
        (["scenario", "make", "straight", "--out", tmp], 1, "is a folder; expected a file name"),
        (["scenario", "make", "straight", "--out", tmp / "x.txt"], 1, "unsupported file type '.txt'"),
        (["scenario", "make", "straight", "--out", tmp / "bad.json" / "x.json"], 1, "is not a folder"),
        (["scenario", "show", "--scenario", DATA / "none.json", "--out", tmp / "x.xyz"], 1, ""),
        (["bench", "--sizes", "16x4", "--out", tmp], 1, "is a folder"),
        (["record", "--scenario", tmp / "nolanes.json", "--out", tmp / "r.txt"], 1, ""),
        (["diagnose", tmp / "notbuf.h5", "--out", tmp], 1, "is a folder"),
        (["plan", "--scenario", tmp / "nolanes.json", "--out", tmp / "bad.json" / "o"], 1, ""),
    ]


def test_bad_input_gives_one_line_errors(tmp_path, capsys):
    cases = _bad_cases(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    for args, want, needle in cases:
        code, out, err = run_cli(args, capsys)
        assert code == want, (args, code, err)
        assert "Traceback" not in err + out, args
        if needle or want == 1:
            lines = [ln for ln in err.strip().splitlines() if not ln.startswith("Warp")]
            assert len(lines) == 1 and lines[0].startswith("error: "), (args, err)
            assert needle in lines[0], (args, lines[0])
    # no output file left (half-)written, and the inputs untouched
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert after == before
    for name in ("x.json", "x.png", "r.h5", "b.json"):
        assert not (tmp_path / name).exists()
    assert not any(p.suffix == ".tmp" for p in tmp_path.rglob("*"))


def test_small_config_helper_is_valid():
    assert small_config().planner.actions == 16


@pytest.mark.parametrize("kind", ["straight", "urban"])
def test_make_every_kind(tmp_path, capsys, kind):
    code, _, err = run_cli(["scenario", "make", kind, "--length", "150", "--out", tmp_path / "k.json"], capsys)
    assert code == 0, err


def test_help_shows_units_and_table_names(capsys):
    """Square brackets in option help (units, TOML tables) are printed, not taken for markup."""
    code, out, _ = run_cli(["plan", "--help"], capsys)
    assert code == 0 and "MPC period [s]" in out and "[planner], [vehicle], [features]" in out


def test_weights_random_writes_the_demos_random_reward(tmp_path, capsys):
    from drive_irl.experiments.runs import random_inits

    code, out, err = run_cli(["weights", "random", "--seed", "9", "--out", str(tmp_path / "r.toml")], capsys)
    assert code == 0, err
    w = load_weights(tmp_path / "r.toml")
    assert w.theta == random_inits([9])["random_9"].theta
    code, out, err = run_cli(["weights", "random", "--seed", "9", "--out", str(tmp_path / "r.png")], capsys)
    assert code == 1 and "unsupported file type" in err


def test_every_option_has_help_and_a_readable_metavar():
    """--help of every command documents every parameter; no type noise such as <list[Path]> after a metavar."""
    import typer

    from drive_irl.cli.main import app

    missing, noisy = [], []

    def walk(cmd, path):
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                walk(sub, [*path, name])
            return
        ctx = typer.main.get_command(app).make_context("drive-irl", [], resilient_parsing=True)
        for p in cmd.params:
            if p.name != "help" and not getattr(p, "help", None):
                missing.append(f"{' '.join(path)} {p.name}")
            rec = p.get_help_record(ctx)
            if rec and "list[" in rec[0]:
                noisy.append(rec[0])

    walk(typer.main.get_command(app), ["drive-irl"])
    assert not missing, missing
    assert not noisy, noisy


def test_scenario_show_around_a_time(tmp_path, capsys):
    f = tmp_path / "h.json"
    run_cli(["scenario", "make", "highway", "--length", "300", "--out", f], capsys)
    code, out, err = run_cli(
        ["scenario", "show", "--scenario", f, "--around", "5", "--window", "60", "--out", tmp_path / "z.png"], capsys
    )
    assert code == 0, err
    assert (tmp_path / "z.png").stat().st_size > 10_000
    import re

    from drive_irl.world.scenario import read_scenario

    got = re.search(r"(\d+) vehicles; (\d+) of their stops head a queue", out)
    assert got and int(got[1]) == len(read_scenario(f).vehicles)
    args = ["scenario", "show", "--scenario", f, "--around", "500", "--out", tmp_path / "y.png"]
    code, out, err = run_cli(args, capsys)
    assert code == 1 and "outside demonstration" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "y.png").exists()


def test_record_passes_over_a_scenario_without_demonstrations_with_a_note(tmp_path, capsys):
    from dataclasses import replace

    from drive_irl.world.generators import make
    from drive_irl.world.scenario import write_scenario

    sc = make("straight", 1, length_m=150.0)
    write_scenario(sc, tmp_path / "a.json")
    write_scenario(replace(sc, id="empty", demonstrations=()), tmp_path / "empty.json")
    cfgp = tmp_path / "p.toml"
    cfgp.write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\nsubsteps = 5\n")
    common = ["--config", str(cfgp), "--max-cycles", "2"]
    both = ["--scenario", str(tmp_path / "a.json"), "--scenario", str(tmp_path / "empty.json")]
    code, out, err = run_cli(["record", *both, "--out", str(tmp_path / "b.h5"), *common], capsys)
    assert code == 0, err
    assert "passed over 1 scenario(s) without demonstrations: empty" in out
    alone = ["--scenario", str(tmp_path / "empty.json"), "--out", str(tmp_path / "c.h5")]
    code, out, err = run_cli(["record", *alone, *common], capsys)
    assert code == 1 and "has no demonstrations to play back" in err and not (tmp_path / "c.h5").exists()


def test_an_interrupted_evaluation_keeps_the_cycles_every_reward_finished(tmp_path, capsys, monkeypatch):
    """Ctrl-C in playback `evaluate` while the third cycle's first reward is scored (two rewards): summary.json,
    per_cycle.csv and the report hold the first two cycles, as a whole run scores them, the summary says it was
    interrupted, the exit status is 130, no traceback."""
    import csv

    import drive_irl.irl.evaluate as ev

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "200", "--out", f], capsys)
    cfgp = tmp_path / "p.toml"
    cfgp.write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\nsubsteps = 5\n")
    args = ["evaluate", "--scenario", f, "--config", cfgp, "--max-cycles", "4", "--weights", "expert"]
    args += ["--weights", "random_7"]
    code, _out, err = run_cli([*args, "--out", tmp_path / "whole"], capsys)
    assert code == 0, err
    real, calls = ev.execute, []

    def execute(*a, **k):  # the optimal policy driven out: after a cycle's first scores, before the rest
        calls.append(1)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(ev, "execute", execute)
    code, _out, err = run_cli([*args, "--out", tmp_path / "cut"], capsys)
    assert code == 130 and "of the 2 cycle(s) every reward function finished" in err, err
    assert "Traceback" not in err
    cut = list(csv.DictReader(open(tmp_path / "cut" / "per_cycle.csv")))
    whole = list(csv.DictReader(open(tmp_path / "whole" / "per_cycle.csv")))
    assert len(whole) > len(cut) == 2 and cut == whole[:2]  # one row a cycle, every reward's columns
    s = json.loads((tmp_path / "cut" / "summary.json").read_text())
    assert s["interrupted"] is True and s["reward_functions"]["expert"]["cycles"] == 2
    assert (tmp_path / "cut" / "report.md").exists()


def _commands():
    """(path, click command) of every leaf command of the CLI."""
    import typer

    from drive_irl.cli.main import app

    out = []

    def walk(cmd, path):
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                walk(sub, [*path, name])
        else:
            out.append((" ".join(path), cmd))

    walk(typer.main.get_command(app), [])
    return out


def test_one_grammar_for_scenario_weights_config_and_device():
    """Every command names a scenario --scenario FILE.json, a reward --weights [NAME=]FILE|NAME with one list of
    built-in names, a planner --config FILE|NAME and a device --device, with the same help; every command that
    plans takes both --config and --device (bench: --sizes sets its planners)."""
    from drive_irl.cli.main import BUILTIN_WEIGHTS, CONFIG_HELP

    bad, seen = [], set()
    for path, cmd in _commands():
        opts = {o: p for p in cmd.params for o in getattr(p, "opts", ())}
        for p in cmd.params:
            if p.name in ("scenario", "weights", "config", "device") and p.param_type_name == "argument":
                bad.append(f"{path}: {p.name} is positional")
        checks = {
            "--scenario": lambda p: p.metavar == "FILE.json",
            "--weights": lambda p: p.metavar == "[NAME=]FILE|NAME" and BUILTIN_WEIGHTS in p.help,
            "--init": lambda p: BUILTIN_WEIGHTS in p.help,
            "--config": lambda p: p.metavar == "FILE|NAME" and p.help.startswith(CONFIG_HELP),
            "--device": lambda p: p.metavar == "DEVICE" and p.help == "Warp device: cpu or cuda:0.",
        }
        for flag, ok in checks.items():
            if flag in opts:
                seen.add(flag)
                if not ok(opts[flag]):
                    bad.append(f"{path} {flag}: {opts[flag].metavar} {opts[flag].help!r}")
        if "--device" in opts and "--config" not in opts and path != "bench":
            bad.append(f"{path}: --device without --config")
    assert not bad, bad
    assert seen == {"--scenario", "--weights", "--init", "--config", "--device"}


def test_unknown_builtin_names_list_what_exists(tmp_path, capsys):
    """A reward or planner name that is neither a file nor a built-in: one line listing the built-ins, the same
    list as the help."""
    from drive_irl.cli.main import BUILTIN_CONFIGS, BUILTIN_WEIGHTS

    f = tmp_path / "s.json"
    run_cli(["scenario", "make", "straight", "--length", "150", "--out", f], capsys)
    for args in (["plan", "--scenario", f, "--weights", "nosuch", "--out", tmp_path / "p"],
                 ["evaluate", "--scenario", f, "--weights", "a=nosuch", "--out", tmp_path / "e"],
                 ["record", "--scenario", f, "--weights", "nosuch", "--out", tmp_path / "r.h5"]):  # fmt: skip
        code, _, err = run_cli(args, capsys)
        assert code == 1 and BUILTIN_WEIGHTS in err and len(err.strip().splitlines()) == 1, (args, err)
    code, _, err = run_cli(["plan", "--scenario", f, "--config", "nosuch", "--out", tmp_path / "p"], capsys)
    assert code == 1 and f"built-in: {BUILTIN_CONFIGS} (or a .toml file)" in err, err
    from drive_irl.config import configs_dir

    planners = [q.stem for q in configs_dir().glob("*.toml") if not q.stem.startswith(("ngsim", "speed_limits"))]
    assert planners and all(re.search(rf"\b{n}\b", BUILTIN_CONFIGS) for n in planners), planners
    code, _, err = run_cli(["demo", "--config", "nosuch", "--out", tmp_path / "d"], capsys)
    assert code == 1 and f"built-in: {BUILTIN_CONFIGS}" in err, err
