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


def test_readme_tour_runs_verbatim_in_an_empty_folder(tmp_path, monkeypatch, capsys):
    pytest.importorskip("commonroad")  # import commonroad --sample needs the extra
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
              "drive.gif", "expert.h5", "irl/weights.toml", "eval/summary.json", "eval/report.html",
              "closed/per_drive.csv", "r.toml", "bench.json"):  # fmt: skip
        assert (work / f).is_file(), f"{f} was not written"
