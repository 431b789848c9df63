"""The wheel works: built from the sources, installed (not editable) into a fresh virtual environment and run
from another folder, it finds its configs and data as package data and installs no generic top-level names."""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from .conftest import ROOT
from .test_layers import LAYERS


def _run(args, cwd, **kw):
    r = subprocess.run([str(a) for a in args], cwd=cwd, capture_output=True, text=True, timeout=600, **kw)
    assert r.returncode == 0, f"{args}: {r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    return r


def install_wheel(tmp_path: Path) -> tuple[Path, Path]:
    """The package built as a wheel from a copy of the sources and installed (not editable) into a fresh virtual
    environment that sees this one's dependencies but not this checkout: (its python, its site-packages)."""
    pytest.importorskip("setuptools")
    src = tmp_path / "src"
    keep = (*LAYERS, "configs")
    src.mkdir()
    for name in keep:
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    _run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", tmp_path / "dist", src],
        tmp_path,
    )
    (wheel,) = (tmp_path / "dist").glob("drive_irl-*.whl")
    # a fresh environment that sees this one's dependencies (warp, numpy, ...) but not this checkout
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], tmp_path)
    py = venv / "bin" / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path).stdout.strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    _run([sys.executable, "-m", "pip", "--python", py, "install", "-q", "--no-deps", "--no-index", wheel], tmp_path)
    return py, site


def test_wheel_installs_and_plans_from_another_folder(tmp_path):
    py, site = install_wheel(tmp_path)
    venv = py.parent.parent
    keep = (*LAYERS, "configs")
    installed = {p.name for p in site.iterdir()}
    assert "drive_irl" in installed
    assert not installed & {"cli", "kernels", "configs", "irl", "world", "planner_warp", "experiments"}
    work = tmp_path / "elsewhere"
    work.mkdir()
    exe = venv / "bin" / "drive-irl"
    _run([exe, "scenario", "make", "straight", "--length", "150", "--out", "s.json"], work)
    r = _run([exe, "plan", "--scenario", "s.json", "--cycles", "2", "--out", "run"], work)
    assert (work / "run" / "metrics.json").is_file(), r.stdout
    # built-in names resolve to the packaged files; render draws from the run folder
    _run(
        [exe, "plan", "--scenario", "s.json", "--cycles", "2", "--config", "demo", "--weights", "expert", "--out", "d"],
        work,
    )
    _run([exe, "render", "d", "--out", "d.gif", "--width", "320"], work)
    assert (work / "d.gif").stat().st_size > 1000
    # every module of the source tree is in the wheel and imports
    code = (
        "import importlib, pkgutil, drive_irl; mods = [m.name for m in pkgutil.walk_packages(drive_irl.__path__, "
        "'drive_irl.')]; [importlib.import_module(m) for m in mods]; print(len(mods))"
    )
    n_installed = int(_run([py, "-c", code], work).stdout.split()[-1])
    n_source = sum(1 for name in keep for _ in (ROOT / name).rglob("*.py"))
    assert n_installed == n_source - 1, (n_installed, n_source)  # drive_irl/__init__.py is the package itself
    where = _run(
        [
            py,
            "-c",
            "import drive_irl.kernels, drive_irl.config as c; print(drive_irl.kernels.__file__);print(c.configs_dir())",
        ],
        work,
    ).stdout.split()
    assert all(str(site) in w for w in where), where
