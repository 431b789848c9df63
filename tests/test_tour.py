"""The README's CLI tour, typed as a user would in an empty folder: every command of its code block runs (at a
small size: the demo planner replaced by a tiny one, the drive cut short) and writes what the comment promises."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from .conftest import run_cli

README = Path(__file__).resolve().parent.parent / "README.md"
SMALL = "[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\n"


def tour_commands() -> list[list[str]]:
    """The commands of the block after '## CLI tour' (continuation lines joined, comments dropped)."""
    text = README.read_text()
    block = text.split("## CLI tour", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    block = block.replace("\\\n", " ")
    return [shlex.split(line, comments=True) for line in block.splitlines() if line.strip()]


def small(args: list[str], cfg: Path) -> list[str]:
    """The same command at test size: --config demo -> a 64-state planner, a closed-loop drive of 6 cycles, the
    quick bench at one small size, closed-loop evaluation of 6 cycles."""
    out = [str(cfg) if a == "demo" and i > 0 and args[i - 1] == "--config" else a for i, a in enumerate(args)]
    if out[1] == "plan":
        out += ["--cycles", "6"]
    if "--closed-loop" in out:
        out += ["--max-cycles", "6"]
    if out[1] == "bench":
        out += ["--sizes", "64x8"]
    return out


@pytest.mark.slow  # the verbatim run below covers it at full size
def test_readme_tour_runs_verbatim_in_an_empty_folder(tmp_path, monkeypatch, capsys):
    cmds = tour_commands()
    assert [c[0] for c in cmds] == ["drive-irl"] * len(cmds) and len(cmds) >= 10
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    work = tmp_path / "empty"
    work.mkdir()
    monkeypatch.chdir(work)
    for c in cmds:
        code, out, err = run_cli(small(c, cfg)[1:], capsys)
        assert code == 0, f"{shlex.join(c)}: {err.strip().splitlines()[-1:] if err.strip() else out[-300:]}"
    for f in ("c.json", "test.json", "c.png", "real/USA_US101-4_1_T-1.json", "run/metrics.json", "run/frames.h5",
              "drive.gif", "rec.h5", "irl/weights.toml", "irl/training.png", "eval/summary.json", "eval/report.html",
              "closed/per_drive.csv", "sit/model.toml", "r.toml", "bench.json"):  # fmt: skip
        assert (work / f).is_file(), f"{f} was not written"


def _blocks(path: Path, heading: str) -> list[str]:
    """The command lines of the first bash block after ``heading`` (continuation lines joined, as typed)."""
    text = path.read_text()
    block = text.split(heading, 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    return [line for line in block.replace("\\\n", " ").splitlines() if line.strip()]


@pytest.mark.slow
def test_readme_tour_verbatim_after_a_non_editable_install(tmp_path):
    """The README's tour and docs/your_data.md's worked example, each line as written, by the `drive-irl` a
    non-editable install put on PATH, in an empty folder: every line exits 0, and the tour's learned reward
    drives closer to the held-out human than the random reward it started from, as its comment says."""
    import json
    import os
    import subprocess

    from .test_wheel import install_wheel

    py, _ = install_wheel(tmp_path)
    env = {**os.environ, "PATH": f"{py.parent}{os.pathsep}{os.environ['PATH']}", "PYTHONPATH": ""}
    work = tmp_path / "empty"
    work.mkdir()
    lines = _blocks(README, "## CLI tour") + _blocks(README.parent / "docs" / "your_data.md", "## A worked example")
    for line in lines:
        r = subprocess.run(["bash", "-c", line], cwd=work, env=env, capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, f"{line}\n{r.stdout[-1500:]}\n{r.stderr[-1500:]}"
        assert "Traceback" not in r.stderr, f"{line}\n{r.stderr[-1500:]}"
    rf = json.loads((work / "eval" / "summary.json").read_text())["reward_functions"]
    assert rf["irl"]["mean_optimal_distance"] < rf["random_7"]["mean_optimal_distance"], rf
    assert (work / "sample_run" / "report.html").is_file()
