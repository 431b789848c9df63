"""``drive-irl``: the command line. Parses arguments, loads configs, calls the library, prints.

Every error the library reports (``DriveIrlError``) becomes a one-line message and exit status 1; usage errors
(bad flags) exit with 2. No traceback is shown for either."""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import shlex
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from drive_irl.errors import DriveIrlError, InputError
from drive_irl.names import check_name, safe_name


def _metavar_alone() -> None:
    """Typer (>= 0.22) prints a parameter's type after its metavar in --help (``FILE.json <list[Path]>``); where a
    metavar is given it says what to type, so the type is left out."""
    import typer.core as tc

    for cls in (getattr(tc, "TyperArgument", None), getattr(tc, "TyperOption", None)):
        orig = getattr(cls, "display_type", None)
        if orig is not None:
            cls.display_type = lambda self, ctx, _orig=orig: "" if self.metavar else _orig(self, ctx)


_metavar_alone()

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
    help="drive-irl: learn a driving style from human demonstrations (Driving with Style, IROS 2019).",
)
scenario_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Make and look at scenarios.")
import_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Import scenarios from other formats.")
weights_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Write reward weights.")
app.add_typer(scenario_app, name="scenario")
app.add_typer(import_app, name="import")
app.add_typer(weights_app, name="weights")

DeviceOpt = Annotated[str, typer.Option("--device", metavar="DEVICE", help="Warp device: cpu or cuda:0.")]
BUILTIN_CONFIGS = (
    "planner (paper scale, 4,096 states x 64 actions), demo (512 x 32, for the CPU), style_features and "
    "paper_features (fewer reward features), style_features_cpu and paper_features_cpu (the same at demo scale)"
)
CONFIG_HELP = f"Planner TOML ([planner], [vehicle], [features], [traffic]) or a built-in name: {BUILTIN_CONFIGS}"
ConfigOpt = Annotated[
    Path | None, typer.Option("--config", metavar="FILE|NAME", help=f"{CONFIG_HELP}. Default: planner.")
]
DemoConfigOpt = Annotated[
    Path | None,
    typer.Option("--config", metavar="FILE|NAME", help=f"{CONFIG_HELP}. Default: demo on the CPU, planner on CUDA."),
]
BUILTIN_WEIGHTS = "expert (hand-set weights), planted, random_SEED (random weights from an integer seed)"
WEIGHTS_HELP = f"Reward: a weights or model TOML or a built-in name, {BUILTIN_WEIGHTS}; NAME= names it in the outputs"
WeightsOpt = Annotated[
    str | None, typer.Option("--weights", metavar="[NAME=]FILE|NAME", help=f"{WEIGHTS_HELP}. Default: expert.")
]
ScenarioOpt = Annotated[Path, typer.Option("--scenario", metavar="FILE.json", help="Scenario JSON.")]
TrainConfigOpt = Annotated[
    Path | None, typer.Option("--train-config", help="TOML with a [train] table (defaults: docs/configuration.md).")
]


def fail(msg: str, code: int = 1) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(code)


@contextmanager
def stop_on_ctrl_c(out: Path):
    """Ctrl-C in a long experiment: a one-line message, exit status 130; the experiment writes its summary only
    once complete, so nothing in ``out`` looks finished."""
    try:
        yield
    except KeyboardInterrupt:
        typer.echo(f"interrupted; {out} holds partial results and no summary.json of this run", err=True)
        raise typer.Exit(130) from None


@contextmanager
def progress_bar(total: int, label: str):
    """A rich progress bar on a terminal; elsewhere (pipes, CI) a line at every tenth of the work.
    Yields a callback (done, total)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    if not sys.stderr.isatty():
        state = {"next": 0.1}

        def plain(done: int, tot: int | None = None) -> None:  # tenths of the way, not the end (the caller says it)
            tot = tot or total
            if tot and done < tot and done / tot >= state["next"] - 1e-9:
                typer.echo(f"{label}: {done}/{tot}", err=True)
                state["next"] = done / tot + 0.1

        yield plain
        return
    with Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), transient=False) as prog:
        task = prog.add_task(label, total=total)

        def cb(done: int, tot: int | None = None) -> None:
            prog.update(task, completed=done, total=tot or total)

        yield cb


def _builtin(path: Path, folder: Path, flag: str) -> Path:
    """A file, or the name of a packaged one (``demo`` for configs/demo.toml, ``expert`` for
    configs/weights/expert.toml): a bare name that is no file here resolves to the package's."""
    if path.exists() or path.suffix or len(path.parts) > 1:
        return path
    f = folder / f"{path.name}.toml"
    if f.is_file():
        return f
    known = BUILTIN_WEIGHTS if folder.name == "weights" else BUILTIN_CONFIGS
    raise InputError(f"not found, and no built-in of that name; built-in: {known} (or a .toml file)", path, flag)


def _load_cfg(config: Path | None, device: str | None = None):
    """--config: a file or a built-in name; without one, planner.toml, or with ``device`` given, the size for it
    (demo.toml on the CPU, planner.toml on CUDA)."""
    from drive_irl.config import configs_dir, load_config

    if config is None:
        light = device is not None and not device.startswith("cuda")
        return load_config(configs_dir() / ("demo.toml" if light else "planner.toml"))
    return load_config(_builtin(config, configs_dir(), "--config"))


def _weights_file(path: Path | str, flag: str = "--weights"):
    """Weights from a TOML file (linear weights or a situational model) or a built-in name (expert, planted,
    random_SEED)."""
    from dataclasses import replace

    from drive_irl.config import FeatureConfig, configs_dir, random_weights
    from drive_irl.rewards.situational import load_reward

    p = Path(path)
    if not p.exists() and p.name.startswith("random_") and p.name[7:].isdigit() and len(p.parts) == 1:
        # the demo's random_SEED, as `weights random --seed SEED` writes it: over the default feature set
        return replace(random_weights(int(p.name[7:]), FeatureConfig().set), name=p.name)
    return load_reward(_builtin(p, configs_dir() / "weights", flag))


def _feature_set(name: str, flag: str) -> str:
    from drive_irl.layout import FEATURE_SETS

    if name not in FEATURE_SETS:
        raise InputError(f"unknown feature set {name!r}; known: {', '.join(FEATURE_SETS)}", key=flag)
    return name


def _load_weights(item: str | None):
    """--weights [NAME=]FILE|NAME, once (default: expert), named as given."""
    from dataclasses import replace

    ((name, w),) = _named_weights([item or "expert"]).items()
    return replace(w, name=name) if item and "=" in item and hasattr(w, "name") else w


def _out_dir(out: Path) -> Path:
    """An output folder: created with its parents and locked for the rest of the command (:func:`_lock_folder`);
    a file of that name, an unwritable place or a folder another command writes into is an error."""
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a directory", out, "--out")
    _writable_folder(out, out, "--out", "this folder")
    _lock_folder(out)
    _OUTPUTS.append(out)
    return out


_HELD: dict[Path, int] = {}
"""the output folders this command has locked, with their descriptors (released when it ends: main)"""


def _lock_folder(folder: Path, flag: str = "--out") -> None:
    """An exclusive lock on an output folder until the command ends: a second drive-irl command writing into it
    stops at once with one line. The lock is flock(2) on the folder itself, so nothing is written into it."""
    try:
        import fcntl
    except ImportError:  # not a POSIX system: no lock
        return
    key = folder.resolve()
    if key in _HELD:
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        msg = "another drive-irl command is writing into this folder; wait for it to end, or write elsewhere"
        raise InputError(msg, folder, flag) from None
    _HELD[key] = fd


def _drop_partial(name) -> str | None:
    """After a failed write: remove the temporary file it was writing (every output is written to NAME.tmp, or
    NAME.tmp.SUFFIX, and renamed when complete), so nothing partial is left under any name. Returns the name of
    the output the error is about."""
    if not isinstance(name, str) or ".tmp" not in Path(name).name:
        return name if isinstance(name, str) else None
    try:
        Path(name).unlink(missing_ok=True)
    except OSError:
        pass
    p = Path(name)
    return str(p.with_name(p.name.replace(".tmp", "", 1)))


_OUTPUTS: list[Path] = []
"""the outputs this command writes (--out files and folders), for the error of a write that names no file"""


def _drop_partial_outputs() -> str | None:
    """After a failed write that names no file: remove the temporary files of this command's file outputs
    (NAME.tmp.SUFFIX, NAME.tmp) and return the output the command was writing (its last)."""
    for out in _OUTPUTS:
        temps = [out.with_name(out.stem + ".tmp" + out.suffix), out.with_name(out.name + ".tmp")]
        if out.is_dir():  # this command's folder (it holds the lock): its temporary files, at any depth
            temps += [p for p in out.rglob("*") if p.name.endswith(".tmp") or ".tmp." in p.name]
        for tmp in temps:
            if tmp.is_file():
                tmp.unlink(missing_ok=True)
    return str(_OUTPUTS[-1]) if _OUTPUTS else None


def _release_folders() -> None:
    for fd in _HELD.values():
        os.close(fd)
    _HELD.clear()


def _writable_folder(folder: Path, out: Path, flag: str, what: str) -> None:
    """Create ``folder`` with its parents; an error naming ``out`` and ``flag`` when that fails or it is not
    writable."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create {what}: {e.strerror}", out, flag) from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{what} is not writable", out, flag)


def _out_file(out: Path, suffixes: tuple[str, ...], flag: str = "--out") -> Path:
    """An output file, checked before any work is done: not a folder, a known suffix, a writable folder
    (created with its parents when missing)."""
    if out.is_dir():
        raise InputError("is a folder; expected a file name", out, flag)
    if out.suffix.lower() not in suffixes:
        raise InputError(f"unsupported file type {out.suffix or '(none)'!r}; allowed: {', '.join(suffixes)}", out, flag)
    if out.parent.exists() and not out.parent.is_dir():
        raise InputError(f"{out.parent} is not a folder", out, flag)
    _writable_folder(out.parent, out, flag, "its folder")
    _OUTPUTS.append(out)
    return out


def _image_suffixes() -> tuple[str, ...]:
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(f".{k}" for k in sorted(FigureCanvasBase.get_supported_filetypes()))


def _named_weights(items: list[str]) -> dict:
    """--weights [NAME=]FILE.toml or a built-in name (expert, random_7: the name is its own NAME), repeated ->
    {NAME: Weights}; names non-empty and unique."""
    ws = {}
    for item in items:
        name, path = item.split("=", 1) if "=" in item else (safe_name(Path(item).stem, "weights"), item)
        if name in ws:
            fail(f"--weights {item!r}: names must be unique", 2)
        check_name(name, "reward name", key="--weights")
        ws[name] = _weights_file(path)
    return ws


def _command_line() -> str:
    """The command as typed, for the outputs that name where they came from."""
    return shlex.join(["drive-irl", *sys.argv[1:]])


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(obj, indent=2))
        tmp.replace(path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write: {e.strerror}", path, "--out") from None


# ----------------------------------------------------------------------------------------------- scenario
@scenario_app.command("make")
def scenario_make(
    kind: Annotated[str, typer.Argument(help="straight, curvy, urban or highway (a multi-lane road in traffic)")],
    out: Annotated[Path, typer.Option("--out", help="Scenario JSON to write.")],
    seed: Annotated[int, typer.Option("--seed", help="Seed of the road and the driver.")] = 0,
    driver: Annotated[
        list[str] | None,
        typer.Option(
            "--driver",
            metavar="STYLE",
            help="Driver style name (configs/drivers) or TOML file; repeat for several drives.",
        ),
    ] = None,
    length: Annotated[float | None, typer.Option("--length", help="Road length [m] (default per kind).")] = None,
):
    """Generate a built-in scenario with a synthetic human drive on it."""
    from drive_irl.world.generators import KINDS, make
    from drive_irl.world.scenario import write_scenario

    if kind not in KINDS:
        fail(f"unknown scenario kind {kind!r}; choose one of {', '.join(KINDS)}", 2)
    if length is not None and not (50.0 <= length <= 20000.0):
        fail(f"--length {length} out of range [50, 20000] m", 2)
    styles = tuple(_driver_style(d) for d in (driver or ["calm"]))
    kw = {"length_m": length} if length is not None else {}
    sc = make(kind, seed, styles=styles, **kw)
    write_scenario(sc, _out_file(out, (".json",)))
    d = sc.demonstrations[0].odometry
    typer.echo(
        f"wrote {out}: {kind}, {len(sc.lanes)} lanes, {len(sc.demonstrations)} demonstration(s) of {d.duration_s:.0f} s"
        + (f", {len(sc.vehicles)} other vehicles" if sc.vehicles else "")
    )


def _driver_style(name: str):
    from drive_irl.config import configs_dir, load_driver_style

    p = Path(name)
    if p.suffix == ".toml":
        return load_driver_style(p)
    f = configs_dir() / "drivers" / f"{name}.toml"
    if not f.is_file():
        known = ", ".join(sorted(q.stem for q in (configs_dir() / "drivers").glob("*.toml")))
        raise InputError(f"unknown driver style {name!r}; known: {known} (or a .toml file)", key="--driver")
    return load_driver_style(f)


@scenario_app.command("show")
def scenario_show(
    scenario: ScenarioOpt,
    out: Annotated[Path, typer.Option("--out", help="Image to write (.png, .pdf, .svg, ...).")],
    around: Annotated[
        float | None,
        typer.Option("--around", help="Time [s]: a view centred on the first demonstration then, vehicles drawn."),
    ] = None,
    window: Annotated[
        float | None, typer.Option("--window", min=5.0, max=100000.0, help="Width of the view [m] (default 100).")
    ] = None,
    config: ConfigOpt = None,
):
    """Draw lanes, edges, conflict areas, every feature map as a panel, and the demonstrations (one colour each)."""
    from drive_irl.world.maps import RoadMap
    from drive_irl.world.plots import scenario_figure
    from drive_irl.world.scenario import read_scenario

    cfg = _load_cfg(config)
    sc = read_scenario(scenario)
    if around is not None:
        if not sc.demonstrations:
            raise InputError(
                "--around needs a demonstration to centre on; this scenario has none", scenario, "--around"
            )
        od = sc.demonstrations[0].odometry
        if not od.t[0] <= around <= od.t[-1]:
            raise InputError(
                f"--around {around:g} s is outside demonstration {sc.demonstrations[0].id} "
                f"({od.t[0]:g} to {od.t[-1]:g} s)",
                scenario,
                "--around",
            )
    road = RoadMap(sc, cfg.features)
    fmap = road.overview()
    if around is not None or window is not None:  # a window: the map at full resolution there
        c = sc.demonstrations[0].odometry.at(around) if around is not None else None
        if c is not None:
            half = 0.5 * (window or 100.0)
            cx, cy = float(c["x"][0]), float(c["y"][0])
            fmap = road.area(cx - half, cy - half, cx + half, cy + half)
    scenario_figure(sc, fmap, _out_file(out, _image_suffixes()), around, window)
    (nx, ny), shown = road.cells, "" if fmap.resolution == road.resolution else f", drawn at {fmap.resolution:g} m"
    typer.echo(f"wrote {out}: {nx} x {ny} cells at {road.resolution} m{shown}")
    if sc.vehicles and cfg.traffic.infer_stop_lines:
        from drive_irl.world.signals import SignalEvidence

        n = len(SignalEvidence(sc.vehicles, cfg.traffic).stops)
        typer.echo(
            f"{len(sc.vehicles)} vehicles; {n} of their stops head a queue with nothing ahead: each makes a stop line "
            "red for the other cars' cycles in record and evaluate ([traffic] infer_stop_lines, docs/features.md)"
        )


@import_app.command("commonroad")
def import_commonroad_cmd(
    out: Annotated[Path, typer.Option("--out", help="Folder for the scenario JSON (one per file).")],
    paths: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="PATH",
            help="CommonRoad files (2020a XML, or a 2024 scenario NAME-SC.pb with its map and dynamic files beside "
            "it), folders (searched for both) or globs.",
        ),
    ] = None,
    sample: Annotated[
        bool,
        typer.Option(
            "--sample",
            help="Import the CommonRoad samples packaged with drive-irl too: two NGSIM recordings, Peachtree Street "
            "(USA_Peach-4_8_T-1) and US-101 (USA_US101-4_1_T-1); BSD-3.",
        ),
    ] = False,
    min_duration: Annotated[
        float | None,
        typer.Option("--min-duration", min=0.0, help="Shortest track kept [s] (default: the planning horizon)."),
    ] = None,
    speed_limit: Annotated[
        float | None,
        typer.Option(
            "--speed-limit",
            min=0.1,
            max=100.0,
            help="Speed limit [m/s] for every lanelet (default: the file's own, else configs/speed_limits.toml).",
        ),
    ] = None,
    config: ConfigOpt = None,
):
    """Import CommonRoad scenarios: lanelets become lanes and edges, recorded cars vehicles and demonstrations."""
    from drive_irl.irl.record import cycle_times
    from drive_irl.world.commonroad_import import SCENARIO_PB, import_commonroad, scenario_name
    from drive_irl.world.scenario import write_scenario

    cfg = _load_cfg(config)
    if not paths and not sample:
        fail("give CommonRoad files, folders or globs (PATH...), or --sample for the packaged one", 2)
    files = _expand_paths(paths, (".xml", SCENARIO_PB)) if paths else []
    if sample:
        import importlib.resources

        data = Path(str(importlib.resources.files("drive_irl.world"))) / "data"
        files += [data / f"{name}.xml" for name in SAMPLES]
    stems: dict[str, Path] = {}
    for f in files:
        name = scenario_name(f)
        if name in stems:
            raise InputError(f"two inputs would both be written as {name}.json: {stems[name]} and {f}", key="PATHS")
        stems[name] = f
    d = _out_dir(out)
    horizon = cfg.planner.horizon_s
    shortest = horizon if min_duration is None else min_duration
    rows, skipped, broken = [], 0, []
    with progress_bar(len(files), "import") as cb:
        for i, f in enumerate(files):
            try:
                sc = import_commonroad(f, shortest, speed_limit)
            except InputError as e:  # one unreadable file does not stop the others
                broken.append(str(e))
                typer.echo(f"error: {e}", err=True)
                cb(i + 1, len(files))
                continue
            for line in sc.meta.get("import_warnings", []):
                typer.echo(f"warning: {line}", err=True)
            usable = [dm for dm in sc.demonstrations if dm.odometry.duration_s > horizon]
            cycles = sum(len(cycle_times(dm, cfg)) for dm in usable)
            if usable:
                write_scenario(sc, d / (scenario_name(f) + ".json"))
            else:
                skipped += 1
                typer.echo(
                    f"warning: {f}: no recorded car longer than the {horizon:g} s horizon; not written", err=True
                )
            row = (sc.meta.get("recorded_cars", len(sc.demonstrations)), len(usable), cycles, len(sc.vehicles))
            rows.append((f.name, *row, len(sc.stop_lines), len(sc.obstacles)))
            cb(i + 1, len(files))
    width = max([len("file"), *(len(r[0]) for r in rows)])
    heads = ("cars", "usable", "cycles", "vehicles", "stop lines", "obstacles")
    typer.echo(f"{'file':<{width}}  " + "  ".join(heads))
    for name, *vals in rows:
        typer.echo(f"{name:<{width}}  " + "  ".join(f"{v:>{len(h)}}" for v, h in zip(vals, heads, strict=True)))
    typer.echo(f"wrote {len(rows) - skipped} of {len(files)} scenario(s) to {d}")
    if broken:
        fail(f"{len(broken)} of {len(files)} file(s) could not be read (listed above); the others were imported")
    if skipped == len(rows):
        fail(f"{d}: no file had a recorded car longer than the {horizon:g} s horizon")


SAMPLES = ("USA_Peach-4_8_T-1", "USA_US101-4_1_T-1")
"""the CommonRoad files packaged in world/data (BSD-3, from commonroad-io's test scenarios)"""


@import_app.command("manifest")
def import_manifest_cmd(
    source: Annotated[
        Path,
        typer.Argument(
            metavar="SOURCE", help="A folder of CommonRoad XML or of imported scenario JSON, or a .tar.xz of XML."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Manifest TOML to write.")],
    train: Annotated[
        list[str], typer.Option("--train", metavar="PATTERN", help="Training files: names or globs (repeat).")
    ],
    test: Annotated[list[str], typer.Option("--test", metavar="PATTERN", help="Test files: names or globs (repeat).")],
    validation: Annotated[
        list[str] | None,
        typer.Option(
            "--validation",
            metavar="PATTERN",
            help="Validation files, which choose the training epoch (repeat; default: held-out training cars).",
        ),
    ] = None,
    location: Annotated[str, typer.Option("--location", metavar="NAME", help="The location's name.")] = "mine",
):
    """Write a dataset manifest for experiment dataset, record --dataset and evaluate --dataset: named splits
    of SOURCE's files and the SHA-256 of each, so a run uses exactly these files."""
    from drive_irl.experiments.dataset import manifest_toml, read_manifest

    check_name(location, "location", key="--location")
    if out.exists():
        raise InputError("exists; remove it first or name another file", out, "--out")
    text = manifest_toml(source, location, {"train": train, "validation": validation or [], "test": test})
    _out_file(out, (".toml",))
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text)
    try:
        m = read_manifest(tmp)
    except InputError:
        tmp.unlink()
        raise
    tmp.replace(out)
    n = {k: len(v) for k, v in m.locations[location].items()}
    typer.echo(f"wrote {out}: location {location}, " + ", ".join(f"{v} {k} file(s)" for k, v in n.items()))


def _expand_paths(paths: list[str], endings: tuple[str, ...]) -> list[Path]:
    """Files, folders (searched recursively for names with one of ``endings``) and glob patterns (the same
    filter), sorted naturally, no duplicates."""
    import glob
    import re

    def wanted(h: Path) -> bool:
        return h.is_file() and h.name.lower().endswith(tuple(e.lower() for e in endings))

    found: list[Path] = []
    for arg in paths:
        p = Path(arg)
        if any(ch in arg for ch in "*?["):
            hits = [h for h in map(Path, glob.glob(arg, recursive=True)) if wanted(h)]
        elif p.is_dir():
            hits = [h for h in p.rglob("*") if wanted(h)]
        elif p.is_file():
            hits = [p]
        else:
            raise InputError("not found", p)
        if not hits:
            raise InputError(f"no {' or '.join(endings)} file here", p)
        found += hits

    def natural(q: Path):  # US101-2 before US101-10
        return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(q))]

    return sorted(dict.fromkeys(q.resolve() for q in found), key=natural)


# ----------------------------------------------------------------------------------------------- plan
@app.command("plan")
def plan_cmd(
    scenario: ScenarioOpt,
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    weights: WeightsOpt = None,
    device: DeviceOpt = "cpu",
    cycles: Annotated[
        int | None,
        typer.Option(
            "--cycles",
            min=1,
            help="Planning cycles (default: to the end of the road, at most 5000; a car that moves less than 1 m "
            "in 60 s ends the drive).",
        ),
    ] = None,
    period: Annotated[float | None, typer.Option("--period", min=0.01, max=5.0, help="MPC period [s].")] = None,
    figure_cycle: Annotated[int | None, typer.Option("--figure-cycle", min=0, help="Cycle drawn in plan.png.")] = None,
    demo: Annotated[
        str | None,
        typer.Option(
            "--demo",
            metavar="ID",
            help="Start from this demonstration's first state, its recorded car out of the traffic (default: the "
            "first).",
        ),
    ] = None,
    config: ConfigOpt = None,
):
    """Drive a scenario closed-loop (model-predictive control) with a reward function. Plans at the paper's scale
    (4,096 states x 64 actions) unless --config names a lighter planner (demo: 512 x 32, for the CPU); keeps a
    frame per cycle for drive-irl render."""
    from drive_irl.planner_warp.frames import FrameLog
    from drive_irl.planner_warp.mpc import drive_closed_loop
    from drive_irl.planner_warp.planner import Planner
    from drive_irl.rewards.situational import closed_loop_weights, is_situational
    from drive_irl.world.context import ContextBuilder
    from drive_irl.world.maps import RoadMap
    from drive_irl.world.scenario import read_scenario, write_scenario

    cfg = _load_cfg(config)
    w = _load_weights(weights)
    sc = read_scenario(scenario)
    if demo is not None:  # the chosen demonstration first: the drive starts from it
        ids = [dm.id for dm in sc.demonstrations]
        if demo not in ids:
            shown = ", ".join(ids[:8]) + (", ..." if len(ids) > 8 else "")
            raise InputError(f"no demonstration {demo!r} in {scenario}; it has {shown or 'none'}", key="--demo")
        first = sc.demonstrations[ids.index(demo)]
        sc = dataclasses.replace(sc, demonstrations=(first, *(dm for dm in sc.demonstrations if dm.id != demo)))
    d = _out_dir(out)
    fmap = RoadMap(sc, cfg.features)
    first_id = sc.demonstrations[0].id if sc.demonstrations else None  # the car it drives (left out of the traffic)
    # closed loop: a follower that hits the ego counts (the ego could have moved away)
    cfg = dataclasses.replace(cfg, traffic=dataclasses.replace(cfg.traffic, ignore_followers=False))
    planner = Planner(cfg, fmap, sc.stop_lines, device)
    total = cycles or _expected_cycles(sc, period or cfg.planner.period_s)
    with progress_bar(total, "plan") as bar:
        note = _cpu_estimate(cfg, str(planner.device), "plan")

        def cb(done: int, _limit: int) -> None:  # the loop's own limit (MAX_CYCLES) would stall the bar
            note(done, total)
            bar(min(done, total), total)

        frames = FrameLog(d / "frames.h5", "plan", cfg.planner.horizon_steps, {"scenario": sc.id, "weights": w.name})
        try:
            theta = closed_loop_weights(w, ContextBuilder(sc, cfg, fmap) if is_situational(w) else None, first_id)
            res = drive_closed_loop(sc, fmap, cfg, theta, planner, cycles, period, figure_cycle, cb, frames=frames)
        finally:
            frames.close()
        bar(total, total)
    if res.agents is not None:  # the reactive vehicles where they drove (the ego's own recorded car as it was)
        driven = {v.id: v for v in res.agents.driven()}
        sc = dataclasses.replace(sc, vehicles=tuple(driven.get(v.id, v) for v in sc.vehicles))
    write_scenario(sc, d / "scenario.json")  # what drive-irl render draws the frames on
    s = _write_plan_outputs(d, res, cfg, str(planner.device), sc, fmap)
    typer.echo(
        f"{s['cycles']} cycles ({res.stopped}): median "
        f"{s['median_valid_policies']:.0f} policies, {s['fallback_cycles']} fallbacks"
        + (f" ({s['kept_plan_cycles']} drove on the previous plan)" if s["kept_plan_cycles"] else "")
        + ", "
        f"{s['offroad_events']} off-road, {s['limit_events']} limit events, "
        + (
            f"{s['vehicle_collision_cycles']} vehicle collisions, min gap {_fmt(s['min_gap_m'], 'm')}, "
            f"min headway {_fmt(s['min_thw_s'], 's')}, "
            + (
                f"{s['agents_held_back']} vehicles held back (at most {s['max_agent_delay_s']:.1f} s), "
                if "agents_held_back" in s
                else ""
            )
            if sc.vehicles
            else ""
        )
        + f"{s['median_cycle_ms']:.1f} ms per cycle on {s['device']}; wrote {d}"
    )
    if res.interrupted:
        raise typer.Exit(130)
    if res.stopped.startswith(("no progress", "cycle limit")):
        at = res.rows[-1]
        typer.echo(
            f"stopped before the end of the road: {res.stopped}, at ({at[1]:.1f}, {at[2]:.1f}) m, t = {at[0]:.1f} s",
            err=True,
        )


def _cpu_estimate(cfg, device: str, what: str):
    """A progress hook: on the CPU with a planner larger than configs/demo.toml, after the first cycle, one line
    with the measured time per cycle, the time the whole run will take and the lighter config."""
    import time

    heavy = device == "cpu" and cfg.planner.budget * cfg.planner.actions > 4 * 512 * 32
    state = {"t0": time.perf_counter(), "said": not heavy}

    def note(done: int, total: int) -> None:
        if state["said"] or done < 1:
            return
        state["said"] = True
        per = (time.perf_counter() - state["t0"]) / done
        typer.echo(
            f"note: {what} plans {cfg.planner.budget} states x {cfg.planner.actions} actions on the CPU: "
            f"{per:.1f} s per cycle, about {_duration(per * total)} for {total} cycles; "
            "--config demo (512 x 32) is about 10x faster, --device cuda:0 plans this size in milliseconds",
            err=True,
        )

    return note


def _duration(seconds: float) -> str:
    return (
        f"{seconds:.0f} s"
        if seconds < 120
        else f"{seconds / 60:.0f} min"
        if seconds < 7200
        else f"{seconds / 3600:.1f} h"
    )


def _expected_cycles(sc, period_s: float) -> int:
    """Cycles a drive to the end of the road is likely to take (for the progress bar only): the first
    demonstration's duration, else the preferred lane's length at its speed limit."""
    import numpy as np

    if sc.demonstrations:
        t = sc.demonstrations[0].odometry.t
        return max(1, int(round((float(t[-1]) - float(t[0])) / period_s)))
    lane = min(sc.lanes, key=lambda ln: ln.cost)
    length = float(np.sum(np.hypot(*np.diff(lane.centerline, axis=0).T)))
    return max(1, int(round(length / max(lane.speed_limit_mps, 1.0) / period_s)))


def _write_plan_outputs(d: Path, res, cfg, device: str, sc, fmap) -> dict:
    """trajectory.csv, metrics.json and plan.png; returns the summary."""
    import numpy as np

    from drive_irl.planner_warp.mpc import human_at, summarize
    from drive_irl.world.plots import policy_figure

    traj = res.trajectory()
    tmp = d / "trajectory.csv.tmp"
    np.savetxt(tmp, traj, delimiter=",", header="t,x,y,yaw,v,a,delta", comments="", fmt="%.6f")
    tmp.replace(d / "trajectory.csv")
    summary = summarize(res, cfg, device)
    _write_json(d / "metrics.json", {"summary": summary, "cycles": res.cycles})
    if res.figure_policy_set is not None:
        odo_xy = human_at(sc, res.cycles[res.figure_cycle]["t"], cfg)
        policy_figure(
            sc,
            fmap,
            res.figure_policy_set,
            d / "plan.png",
            driven=traj[:, 1:3],
            odometry_xy=odo_xy,
            title=f"cycle {res.figure_cycle}: {res.figure_policy_set.n} policies",
            t=res.cycles[res.figure_cycle]["t"],
            horizon_s=cfg.planner.horizon_s,
        )
    return summary


@app.command("render")
def render_cmd(
    run_dir: Annotated[Path, typer.Argument(help="Output folder of drive-irl plan or evaluate (holds frames.h5).")],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Video to write: .mp4 (H.264 through ffmpeg) or .gif; or .png: the frame of --cycle."
        ),
    ] = None,
    cycle: Annotated[int, typer.Option("--cycle", min=0, help="The frame a .png --out shows.")] = 0,
    rerun: Annotated[
        Path | None, typer.Option("--rerun", help="Also (or only) a Rerun recording (.rrd) to scrub through.")
    ] = None,
    demo: Annotated[
        str | None, typer.Option("--demo", help="Demonstration of an evaluate run (default: the first).")
    ] = None,
    fps: Annotated[
        float, typer.Option("--fps", min=0.5, max=60.0, help="Frames per second (one frame per cycle).")
    ] = 10.0,
    window: Annotated[float, typer.Option("--window", min=10.0, max=2000.0, help="Width of the view [m].")] = 80.0,
    every: Annotated[int, typer.Option("--every", min=1, max=1000, help="Draw every n-th cycle.")] = 1,
    max_frames: Annotated[int | None, typer.Option("--max-frames", min=1, help="At most this many frames.")] = None,
    width: Annotated[
        int, typer.Option("--width", min=160, max=3840, help="Frame width [px] (height 3/4 of it).")
    ] = 960,
    config: ConfigOpt = None,
):
    """A video of a drive, one frame per planning cycle, following the car: the policy set coloured by value, the
    selected policy, the human and its projection, the other vehicles, speed and acceleration."""
    from drive_irl.viz.render import IMAGE_SUFFIX, VIDEO_SUFFIXES, load_run, log_rerun, render_frame, render_video

    if out is None and rerun is None:
        fail("give --out drive.mp4 (or .gif) and/or --rerun drive.rrd", 2)
    if out is not None:
        _out_file(out, (*VIDEO_SUFFIXES, IMAGE_SUFFIX))
    if rerun is not None:
        _out_file(rerun, (".rrd",), "--rerun")
    cfg = _load_cfg(config)
    run = load_run(run_dir, demo)
    if rerun is not None:
        n = log_rerun(run, cfg, rerun, every, max_frames)
        typer.echo(f"wrote {rerun}: {n} cycles (open with: rerun {rerun})")
    if out is not None and out.suffix.lower() == IMAGE_SUFFIX:
        render_frame(run, cfg, out, cycle, window, width)
        typer.echo(f"wrote {out}: cycle {cycle} of {run.frames.n}")
    elif out is not None:
        with progress_bar(1, "render") as cb:
            try:
                n = render_video(run, cfg, out, fps, window, every, max_frames, cb, width)
            except KeyboardInterrupt:
                typer.echo(f"interrupted; {out} holds the frames drawn so far", err=True)
                raise typer.Exit(130) from None
        typer.echo(f"wrote {out}: {n} frames at {fps:g} fps")


# ----------------------------------------------------------------------------------------------- learning
DatasetOpt = Annotated[
    Path | None, typer.Option("--dataset", help="Dataset manifest TOML (docs/formats.md); use with --split.")
]
SplitOpt = Annotated[
    str | None,
    typer.Option("--split", help="LOCATION/SPLIT of --dataset (e.g. us101/train, or CROSS/test of a cross entry)."),
]
StrideOpt = Annotated[int, typer.Option("--stride", min=1, max=100, help="Play back every n-th cycle.")]
MaxCyclesOpt = Annotated[
    int | None, typer.Option("--max-cycles", min=1, help="At most this many cycles per demonstration.")
]
BatchOpt = Annotated[
    int | None,
    typer.Option(
        "--batch",
        min=1,
        max=1024,
        help="Cycles planned per launch sequence (default: as many as half the free GPU memory holds, up to 256; "
        "1 on the CPU). The results are the same for any.",
    ),
]
DataOpt = Annotated[Path | None, typer.Option("--data", help="The manifest's files elsewhere (archive or folder).")]


def _scenario_paths(
    scenarios: list[Path] | None, dataset: Path | None, split: str | None, data: Path | None, cfg, work: Path
) -> list[Path]:
    """--scenario files, and the scenarios of a dataset split (imported into ``work``, checksums checked)."""
    from drive_irl.experiments.dataset import read_manifest
    from drive_irl.experiments.dataset import scenarios as dataset_scenarios

    paths = list(scenarios or [])
    if (dataset is None) != (split is None):
        raise InputError("--dataset and --split go together", key="--split")
    if dataset is not None:
        m = read_manifest(dataset, data)
        where, _, part = split.partition("/")
        if where in m.locations and part in m.locations[where]:
            files = m.locations[where][part]
        elif where in m.cross and part == "test":
            files = m.cross[where]["test"]
        else:
            known = [f"{loc}/{k}" for loc, sp in m.locations.items() for k in sp] + [f"{c}/test" for c in m.cross]
            raise InputError(f"{split!r} is no split of {dataset}; known: {', '.join(known)}", key="--split")
        paths += dataset_scenarios(m, files, work, cfg.planner.horizon_s)
    if not paths:
        raise InputError("give --scenario files or --dataset with --split", key="--scenario")
    return paths


def _evaluate_closed_loop(jobs, cfg, ws: dict, device: str, max_cycles: int | None, d: Path) -> None:
    """evaluate --closed-loop: the drives, summary.json, per_drive.csv and a line per reward."""
    import csv

    from drive_irl.irl.closed_loop import DRIVE_KEYS, evaluate_closed_loop, summarize_drives

    rows: list[dict] = []
    left_out: list[str] = []

    def write(interrupted: bool) -> dict:
        with open(d / "per_drive.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=DRIVE_KEYS)
            w.writeheader()
            w.writerows({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()} for r in rows)
        summary = {
            "kind": "closed-loop",
            "agents": cfg.traffic.agents,
            "reward_functions": summarize_drives(rows, list(ws)),
            "left_out": left_out,
            **({"interrupted": True} if interrupted else {}),
        }
        _write_json(d / "summary.json", summary)
        return summary

    try:
        with progress_bar(1, "evaluate") as cb:
            evaluate_closed_loop(
                jobs, cfg, ws, device, max_cycles=max_cycles, progress=cb, rows=rows, left_out=left_out
            )
    except KeyboardInterrupt:
        if rows:
            write(True)
        n = len({(r["scenario"], r["demonstration"]) for r in rows})
        typer.echo(f"interrupted; {d} holds the drives of the {n} demonstration(s) every reward finished", err=True)
        raise typer.Exit(130) from None
    if left_out:
        shown = ", ".join(left_out[:5]) + (", ..." if len(left_out) > 5 else "")
        typer.echo(f"left out {len(left_out)} demonstration(s) whose recorded car starts overlapping another: {shown}")
    if not rows:
        fail("no demonstration recorded for at least 1 s to drive")
    summary = write(False)
    for n, r in summary["reward_functions"].items():
        typer.echo(
            f"{n}: {r['drives']} drives ({r['seconds']:.0f} s), {r['mean_distance_m']:.3f} m from the human on "
            f"average ({r['mean_common_distance_m']:.3f} m over the {r['common_seconds']:.0f} s every reward drove), "
            f"{r['mean_final_distance_m']:.3f} m at the end; {r['collision_drives']} drives touching a "
            f"vehicle, {r['fallback_cycles']} fallback cycles, {r['offroad_events']} off-road"
        )
    typer.echo(f"wrote {d / 'summary.json'} and {d / 'per_drive.csv'}")


def _jobs(scenarios: list[Path], demo: list[str] | None):
    """(scenario, demonstration ids) of every scenario file; those without demonstrations are passed over with a
    note where others have some (a dataset split may hold a file whose cars are all shorter than a horizon)."""
    from drive_irl.world.scenario import read_scenario

    jobs, empty = [], []
    for p in scenarios:
        sc = read_scenario(p)
        if not sc.demonstrations and not demo:
            empty.append((p, sc))
            continue
        ids = demo or None
        if ids:
            ids = [i for i in ids if any(d.id == i for d in sc.demonstrations)]
            if not ids:
                known = ", ".join(d.id for d in sc.demonstrations) or "none"
                raise InputError(f"none of --demo {', '.join(demo)} is in this scenario; known: {known}", p)
        jobs.append((sc, ids))
    if empty and not jobs:
        raise InputError(f"scenario {empty[0][1].id!r} has no demonstrations to play back", empty[0][0])
    if empty:
        ids = ", ".join(sc.id for _, sc in empty)
        typer.echo(f"passed over {len(empty)} scenario(s) without demonstrations: {ids}")
    return jobs


@app.command("record")
def record_cmd(
    out: Annotated[Path, typer.Option("--out", help="Replay buffer (HDF5) to write.")],
    scenario: Annotated[
        list[Path] | None, typer.Option("--scenario", metavar="FILE.json", help="Scenario JSON (repeat for several).")
    ] = None,
    dataset: DatasetOpt = None,
    split: SplitOpt = None,
    data: DataOpt = None,
    weights: WeightsOpt = None,
    demo: Annotated[
        list[str] | None, typer.Option("--demo", metavar="ID", help="Demonstration id (repeat; default all).")
    ] = None,
    device: DeviceOpt = "cpu",
    resume: Annotated[bool, typer.Option("--resume", help="Continue an interrupted recording.")] = False,
    stride: StrideOpt = 1,
    max_cycles: MaxCyclesOpt = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers", min=1, max=4096, help="Record on a local Ray cluster of N processes (extra distributed)."
        ),
    ] = None,
    address: Annotated[
        str | None, typer.Option("--address", help="Record on the Ray cluster at this address (e.g. auto).")
    ] = None,
    batch: BatchOpt = None,
    config: ConfigOpt = None,
):
    """Play back demonstrations and write a replay buffer (HDF5), cycle by cycle. Plans at the paper's scale
    (4,096 states x 64 actions) unless --config names a lighter planner (demo: 512 x 32, for the CPU)."""
    from drive_irl.irl.record import record

    cfg = _load_cfg(config)
    w = _load_weights(weights)
    with tempfile.TemporaryDirectory() as work:
        jobs = _jobs(_scenario_paths(scenario, dataset, split, data, cfg, Path(work)), demo)
    if out.exists() and not resume:
        fail(f"{out}: exists; pass --resume to continue it, or remove it first")
    _out_file(out, (".h5", ".hdf5"))
    with progress_bar(1, "record") as bar:
        note = _cpu_estimate(cfg, device, "record")

        def cb(done: int, total: int | None = None) -> None:
            note(done, total or 1)
            bar(done, total)

        try:
            if workers is not None or address is not None:
                from drive_irl.irl.fleet import record_fleet

                st = record_fleet(jobs, cfg, w, out, workers, address, device, resume, stride, max_cycles, bar, batch)
            else:
                st = record(jobs, cfg, w, str(out), device, resume, stride, max_cycles, cb, batch=batch)
        except KeyboardInterrupt:
            typer.echo(f"interrupted; {out} holds every finished cycle (continue with --resume)", err=True)
            raise typer.Exit(130) from None
    typer.echo(
        f"wrote {out}: {st.cycles} new cycles ({st.skipped_resume} already there), {st.without_demo} "
        f"without a valid demonstration, {st.fallbacks} fallbacks"
        + (f", {st.short_demos} demonstration(s) shorter than the horizon skipped" if st.short_demos else "")
    )
    if st.overlaps:
        typer.echo(
            f"warning: in {st.overlaps} cycle(s) the recorded car overlaps another vehicle at the start (boxes grown "
            "by [traffic] margin_m); counted as without demonstration",
            err=True,
        )


def _fmt(value: float | None, unit: str) -> str:
    return "none" if value is None else f"{value:.2f} {unit}"


@weights_app.command("random")
def weights_random_cmd(
    out: Annotated[Path, typer.Option("--out", help="Weights TOML to write.")],
    seed: Annotated[int, typer.Option("--seed", min=0, max=2**31 - 1, help="Seed (the demo's are 7 to 11).")] = 7,
    config: ConfigOpt = None,
):
    """A random reward: the weights of the config's feature set uniform in [0, 1) from the seed, as the demo's
    random_SEED."""
    from dataclasses import replace

    from drive_irl.config import random_weights

    w = replace(random_weights(seed, _load_cfg(config).features.set), name=f"random_{seed}")
    p = _out_file(out, (".toml",))
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(w.to_toml())
    tmp.replace(p)
    typer.echo(f"wrote {p} (random_{seed})")


@app.command("train")
def train_cmd(
    buffers: Annotated[list[Path], typer.Argument(metavar="BUFFER.h5", help="Replay buffers (HDF5).")],
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    init: Annotated[
        str,
        typer.Option(
            "--init",
            metavar="FILE|NAME",
            help=f"Initial weights: a TOML, random (from --seed) or a built-in name, {BUILTIN_WEIGHTS}.",
        ),
    ] = "random",
    train_config: TrainConfigOpt = None,
    epochs: Annotated[
        int | None, typer.Option("--epochs", min=1, max=100000, help="Largest number of epochs [train] epochs: 60.")
    ] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", min=1, max=100000, help="Cycles per mini-batch [train] batch_size: 8.")
    ] = None,
    lr: Annotated[
        float | None,
        typer.Option("--lr", min=1e-6, max=10.0, help="Adam step size, normalized space [train] learning_rate: 0.05."),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option(
            "--seed", min=0, help="Seed of the validation split, the mini-batches and --init random [train] seed: 0."
        ),
    ] = None,
    val_fraction: Annotated[
        float | None,
        typer.Option(
            "--val-fraction", min=0.0, max=0.9, help="Share of the cycles held out [train] val_fraction: 0.2."
        ),
    ] = None,
    patience: Annotated[
        int | None,
        typer.Option(
            "--patience", min=0, help="Stop after this many epochs without progress, 0: never [train] patience: 10."
        ),
    ] = None,
    allow_negative: Annotated[bool, typer.Option("--allow-negative", help="Do not project weights onto >= 0.")] = False,
    rerecord_every: Annotated[
        int | None,
        typer.Option(
            "--rerecord-every",
            min=0,
            help="Add policy sets recorded under the weights learned so far every K epochs, 0: never (needs "
            "--scenario) [train] rerecord_every: 15.",
        ),
    ] = None,
    scenario: Annotated[
        list[Path] | None,
        typer.Option("--scenario", metavar="FILE.json", help="Scenarios of the buffers, for --rerecord-every."),
    ] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from --out's checkpoint.")] = False,
    situational: Annotated[
        bool,
        typer.Option(
            "--situational",
            help="Learn a situational model over the linear weights of --init (weights.toml of a linear training): "
            "each cycle its own weights from its context; writes model.toml. Buffers need contexts.",
        ),
    ] = False,
    device: DeviceOpt = "cpu",
    config: ConfigOpt = None,
):
    """Learn reward weights with path-integral maximum-entropy IRL (linear, or --situational)."""
    from dataclasses import replace

    from drive_irl.config import configs_dir, load_train_config, load_weights, random_weights
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.plots import training_figure
    from drive_irl.irl.record import rerecorder
    from drive_irl.irl.train import chosen_line, train

    tc = load_train_config(
        train_config,
        epochs=epochs,
        batch_size=batch_size,
        learning_rate=lr,
        seed=seed,
        val_fraction=val_fraction,
        patience=patience,
        rerecord_every=rerecord_every,
        nonnegative=False if allow_negative else None,
    )
    bufs = [read_buffer(b) for b in buffers]
    if situational:
        _train_situational(bufs, init, tc, epochs, lr, out)
        return
    fs = _load_cfg(config).features.set
    if init == "random":
        w0 = replace(random_weights(tc.seed, fs), name="random")
    elif init == "expert":
        w0 = load_weights(configs_dir() / "weights" / "expert.toml").restricted_to(fs)
    else:
        w0 = _weights_file(init, "--init")
    rerec = None
    d = _out_dir(out)
    if tc.rerecord_every and scenario:
        a = bufs[0].attrs  # played again as the (first) buffer was recorded: its stride and cycles per demonstration
        most = int(a.get("max_cycles", -1))
        rerec = rerecorder(
            _jobs(scenario, None),
            _load_cfg(config),
            d / "rerecorded.h5",
            device,
            int(a.get("stride", 1)),
            None if most < 0 else most,
        )
    elif rerecord_every:
        fail("--rerecord-every needs --scenario (the scenarios the buffers were recorded on)", 2)
    elif tc.rerecord_every:
        typer.echo(
            f"trained on the buffers as given: re-recording them every {tc.rerecord_every} epochs under the weights "
            "learned so far needs --scenario (the scenarios they were recorded on)"
        )

    with progress_bar(tc.epochs, "train") as cb:
        res = train(
            bufs,
            w0,
            tc,
            d,
            cb,
            rerec,
            name=f"irl_{init if init in ('random', 'expert') else Path(init).stem}",
            resume=resume,
            device=device,
        )
    training_figure(res.history, d / "training.png", "IRL from " + str(init).replace("$", r"\$"))
    h = res.history[-1]
    typer.echo(
        f"{len(res.history) - 1} epochs ({res.stop_reason}): mean |EVD| "
        f"{res.history[0]['train_evd_abs']:.4g} -> {h['train_evd_abs']:.4g} ({-100 * res.evd_abs_reduction:+.0f} %;"
        f" signed EVD {-100 * res.evd_reduction:+.0f} %), ED "
        f"{res.history[0]['train_ed']:.4g} -> {h['train_ed']:.4g} m ({-100 * res.ed_reduction:+.0f} %), optimal "
        f"policy {res.history[0]['train_od']:.4g} -> {h['train_od']:.4g} m; wrote {d / 'weights.toml'}: "
        f"{chosen_line(res)}"
    )
    tried = ", ".join(f"{a:g} (validation ED {b:.3f} m)" for a, b in res.prior_search)
    typer.echo(f"L2 prior {res.l2:g}" + (f", chosen among {tried}" if tried else ""))
    if res.unidentified:
        typer.echo(f"not identified by the data (their weights rest on the prior): {', '.join(res.unidentified)}")
    if res.interrupted:
        raise typer.Exit(130)


def _train_situational(bufs, init: str, tc, epochs: int | None, lr: float | None, out: Path) -> None:
    """train --situational: a model over --init's linear weights from the buffers' cycles and contexts."""
    import math

    from drive_irl.irl.plots import situational_figure
    from drive_irl.irl.situational import SituationalConfig, fit_situational, write_history
    from drive_irl.rewards.situational import is_situational, write_model

    if init in ("random", "expert"):
        fail("--situational needs --init WEIGHTS.toml: the linear weights a training learned (with normalization)", 2)
    base = _weights_file(init, "--init")
    if is_situational(base):
        base = base.base
    kw = {"seed": tc.seed} | ({"epochs": epochs} if epochs else {}) | ({"lr": lr} if lr else {})
    scfg = SituationalConfig(**kw)
    d = _out_dir(out)
    with progress_bar(scfg.epochs, "train") as cb:
        res = fit_situational(
            bufs, base, cfg=scfg, val_fraction=tc.val_fraction, progress=lambda r: cb(r["epoch"], scfg.epochs),
            name=f"situational_{Path(init).stem}",
        )  # fmt: skip
    write_model(res.model, d / "model.toml")
    write_history(d / "history.csv", res.history)
    situational_figure(res.history, d / "training.png")
    h0, hc = res.history[0], res.history[res.chosen_epoch]
    val = f", validation cars {h0['val_od']:.3f} -> {hc['val_od']:.3f} m" if math.isfinite(h0["val_od"]) else ""
    typer.echo(
        f"{len(res.history) - 1} epochs ({res.stop_reason}); optimal policy on the recorded sets: training cars "
        f"{h0['train_od']:.3f} -> {hc['train_od']:.3f} m{val}; kept epoch {res.chosen_epoch}; wrote {d / 'model.toml'}"
    )


@app.command("evaluate")
def evaluate_cmd(
    weights: Annotated[
        list[str],
        typer.Option(
            "--weights",
            metavar="[NAME=]FILE|NAME",
            help=f"{WEIGHTS_HELP}; repeat: one test drive each.",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    scenario: Annotated[
        list[Path] | None, typer.Option("--scenario", metavar="FILE.json", help="Held-out scenario JSON (repeat).")
    ] = None,
    dataset: DatasetOpt = None,
    split: SplitOpt = None,
    data: DataOpt = None,
    demo: Annotated[
        list[str] | None, typer.Option("--demo", metavar="ID", help="Demonstration id (repeat; default all).")
    ] = None,
    expert: Annotated[
        Path | None,
        typer.Option("--expert", help="Expert weights for the expected value (default configs/weights/expert.toml)."),
    ] = None,
    device: DeviceOpt = "cpu",
    stride: StrideOpt = 1,
    max_cycles: MaxCyclesOpt = None,
    frames: Annotated[
        str | None,
        typer.Option("--frames", help="Reward function whose test drives frames.h5 keeps for render (default: first)."),
    ] = None,
    batch: BatchOpt = None,
    closed_loop: Annotated[
        bool,
        typer.Option(
            "--closed-loop",
            help="Each reward drives each demonstration itself, from the human's first state for as long as the "
            "human was recorded (plan's loop, [traffic] agents), scored against the human's drive at the same times: "
            "summary.json and per_drive.csv.",
        ),
    ] = False,
    config: ConfigOpt = None,
):
    """Compare reward functions in playback on held-out segments (the paper's Fig. 4), or closed-loop."""
    from drive_irl.irl.evaluate import Interrupted, evaluate, summarize, write_per_cycle
    from drive_irl.irl.plots import evaluation_figures, situational_figures
    from drive_irl.planner_warp.frames import FrameLog
    from drive_irl.viz.report import along_across, evaluation_markdown, metres, write_report
    from drive_irl.world.scenario import write_scenario

    ws = _named_weights(weights)
    cfg = _load_cfg(config)
    ex = _weights_file(expert or "expert", "--expert")
    with tempfile.TemporaryDirectory() as work:
        jobs = _jobs(_scenario_paths(scenario, dataset, split, data, cfg, Path(work)), demo)
    if frames is not None and frames not in ws:
        raise InputError(f"{frames!r} is none of the --weights names ({', '.join(ws)})", key="--frames")
    if closed_loop and (frames is not None or stride != 1):
        flag = "--frames" if frames is not None else "--stride"
        raise InputError("closed-loop drives keep no frames and plan every period (plan --demo ID draws one)", key=flag)
    d = _out_dir(out)
    if closed_loop:
        _evaluate_closed_loop(jobs, cfg, ws, device, max_cycles, d)
        return
    log = FrameLog(d / "frames.h5", "evaluate", cfg.planner.horizon_steps)
    interrupted = False
    with progress_bar(1, "evaluate") as cb:
        try:
            res = evaluate(jobs, cfg, ws, ex, device, stride, max_cycles, cb, log, frames, batch)
        except Interrupted as e:  # Ctrl-C: the summary of the cycles every reward function finished
            res, interrupted = e.partial, True
        finally:
            log.close()
    n_done = len(next(iter(res.values()))["t"]) if res else 0
    if interrupted and n_done == 0:
        typer.echo(f"interrupted with no finished cycle to summarize; {d} holds frames.h5 only", err=True)
        raise typer.Exit(130)
    if len(jobs) == 1:
        write_scenario(jobs[0][0], d / "scenario.json")  # what drive-irl render draws the frames on
    else:
        scenarios = d / "scenarios"
        scenarios.mkdir(exist_ok=True)
        for i, (sc, _) in enumerate(jobs):  # the file name by the id's one rule, a job index where ids repeat
            name = safe_name(sc.id, "scenario")
            unique = sum(s.id == sc.id for s, _ in jobs) == 1
            write_scenario(sc, scenarios / (f"{name}.json" if unique else f"{i}-{name}.json"))
    summary = summarize(res)
    if interrupted:
        summary["interrupted"] = True
    _write_json(d / "summary.json", summary)
    write_per_cycle(d / "per_cycle.csv", res)
    figs = evaluation_figures(res, ws, d) + situational_figures(jobs, cfg, ws, d, stride, max_cycles)
    ids = sorted({sc.id for sc, _ in jobs})
    source = f"Scenario{'s' if len(ids) > 1 else ''} {', '.join(ids)}; command: {_command_line()}"
    write_report(d, evaluation_markdown(summary, figs, f"drive-irl evaluate: {d.name}", source))
    if interrupted:
        typer.echo(
            f"interrupted; {d} holds the summary, per_cycle.csv and report of the {n_done} cycle(s) every reward "
            "function finished, and their frames",
            err=True,
        )
        raise typer.Exit(130)
    for n, r in summary["reward_functions"].items():
        typer.echo(
            f"{n}: {r['cycles']} cycles, optimal-policy distance {r['mean_optimal_distance']:.3f} "
            f"+/- {r['std_optimal_distance']:.3f} m ({along_across(r)} m along / across the human's heading), "
            f"expected {r['mean_expected_distance']:.3f} m, closest of its policies "
            f"{metres(r.get('mean_closest_distance'))} m"
            + (
                f", {r['vehicle_collision_cycles']} colliding with a vehicle ({r['follower_contact_cycles']} more "
                "only run into by a replayed follower)"
                if "vehicle_collision_cycles" in r
                else ""
            )
        )
    for n, r in summary["reductions"].items():
        lo, hi = (100 * x for x in r["optimal_distance_ci"])
        typer.echo(
            f"{n} vs {r['vs']}: {100 * r['optimal_distance']:.0f} % lower optimal-policy distance (95 % interval "
            f"{lo:.0f} to {hi:.0f} %, {r['demonstrations']} demonstrations)"
        )
    if summary.get("cycles_left_out"):
        typer.echo(f"{summary['cycles_left_out']} cycle(s) some reward function could not plan: left out for all")
    typer.echo(
        f"wrote {d / 'summary.json'}, {d / 'per_cycle.csv'}, {d / 'report.md'} and {d / 'report.html'}; "
        f"{d / 'frames.h5'} for render"
    )


@app.command("diagnose")
def diagnose_cmd(
    buffers: Annotated[list[Path], typer.Argument(metavar="BUFFER.h5", help="Replay buffers (HDF5).")],
    weights: Annotated[
        list[str] | None,
        typer.Option(
            "--weights",
            metavar="[NAME=]FILE|NAME",
            help=f"{WEIGHTS_HELP}; repeat: each scored besides the recording weights.",
        ),
    ] = None,
    iterations: Annotated[int, typer.Option("--iterations", min=0, max=1_000_000, help="Search steps.")] = 600,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the search and of its held-out split.")] = 0,
    restarts: Annotated[
        int,
        typer.Option(
            "--restarts",
            min=1,
            max=1000,
            help="Climbs of --iterations steps each: the first from the given and recording weights, the others "
            "from random weights; the best is kept.",
        ),
    ] = 1,
    feature_set: Annotated[
        str | None,
        typer.Option(
            "--feature-set",
            help="The weights the search may move: base, style or traffic (default: the [features] set the "
            "buffers were recorded with, the widest where they differ).",
        ),
    ] = None,
    per_cycle: Annotated[
        int,
        typer.Option(
            "--per-cycle",
            min=0,
            max=1_000_000,
            help="Cycles (spread evenly) on which to find the per-cycle linear ceiling: the closest policy some "
            "non-negative weights make optimal, one linear program per candidate; 0: not computed.",
        ),
    ] = 200,
    out: Annotated[Path | None, typer.Option("--out", help="Write the figures as JSON.")] = None,
):
    """How close can a reward bring the optimal policy to the human on these policy sets? Three ceilings side by
    side (the closest policy, the best single linear reward, the per-cycle linear ceiling) and where each given
    reward (linear weights or a situational model) lands."""
    if feature_set is not None:
        _feature_set(feature_set, "--feature-set")
    if out:
        _out_file(out, (".json",))  # before the search runs
    from drive_irl.config import FeatureConfig
    from drive_irl.irl.buffer import read_buffer
    from drive_irl.irl.diagnose import describe_gaps, diagnose
    from drive_irl.layout import FEATURE_SETS

    ws = _named_weights(weights or [])
    bufs = [read_buffer(b) for b in buffers]
    if feature_set is None:
        known = [b.feature_set for b in bufs if b.feature_set in FEATURE_SETS] or [FeatureConfig().set]
        feature_set = max(known, key=list(FEATURE_SETS).index)
    with progress_bar(iterations * restarts, "search") as cb:
        r = diagnose(bufs, ws, iterations, seed, cb, feature_set, restarts, per_cycle)
    c, pc = r["linear_ceiling"], r["per_cycle_ceiling"]
    typer.echo(
        f"{r['cycles']} cycles; mean distance to the human [m]: best policy in the sets "
        f"{r['best_policy_distance']:.3f}; best linear reward found {c['fit_distance']:.3f} on the cycles it "
        f"was fitted to, {c['held_out_distance']:.3f} on the others"
        + (
            f"; per-cycle linear ceiling {pc['distance']:.3f} on {pc['cycles']} cycles ({pc['capped']} beyond "
            f"{pc['candidates']} candidates)"
            if pc
            else ""
        )
    )
    for n, d in r["optimal_distance"].items():
        gaps = describe_gaps(r["features"], n)
        typer.echo(f"  {n}: {d:.3f}" + (f"; its optimal policy against the closest: {gaps}" if gaps else ""))
    if out:
        _write_json(out, r)
        typer.echo(f"wrote {out}")


@app.command("demo")
def demo_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")] = Path("demo_out"),
    full: Annotated[
        bool,
        typer.Option(
            "--full",
            help="The whole experiment: longer segments, 150 training and 150 test cycles each, five random seeds, "
            "the prior strength searched on validation cars, a situational model per segment (on a GPU at the "
            "paper's scale, 4,096 x 64: about 7 minutes; on a 2-core CPU at 512 x 32: about 30 minutes). "
            "Without it: short segments, two random seeds, no situational model, a first look in minutes.",
        ),
    ] = False,
    device: DeviceOpt = "cpu",
    rerecord_every: Annotated[
        int | None,
        typer.Option(
            "--rerecord-every",
            min=0,
            help="Add policy sets recorded under the weights learned so far every K epochs, 0: never "
            "[train] rerecord_every: 15.",
        ),
    ] = None,
    config: DemoConfigOpt = None,
    segment: Annotated[
        list[str] | None,
        typer.Option(
            "--segment",
            metavar="KIND",
            help="Segment type to run (repeat; default: straight, curvy, urban, traffic, real_us101).",
        ),
    ] = None,
):
    """The paper's experiment end to end on the built-in default: synthetic drivers on four synthetic roads (one in
    traffic) and one real NGSIM segment; for each, rewards learned from random and hand-set ones are compared on
    held-out drives (summary.json, report.md, report.html)."""
    from dataclasses import replace

    from drive_irl.experiments.runs import SEGMENT_KINDS, DemoSettings, run_demo

    for k in segment or ():
        if k not in SEGMENT_KINDS:
            raise InputError(f"unknown segment type {k!r}; allowed: {', '.join(SEGMENT_KINDS)}", key="--segment")
    cfg = _load_cfg(config, device)
    d = _out_dir(out)
    st = DemoSettings() if full else DemoSettings.quick()
    if rerecord_every is not None:
        st = replace(st, train=replace(st.train, rerecord_every=rerecord_every))
    st = replace(st, only=tuple(segment or ()))
    with stop_on_ctrl_c(d):
        s = run_demo(d, device, cfg=cfg, settings=st, log=typer.echo, command=_command_line())
    for kind, seg in s["segments"].items():
        sp = seg["random_seeds"]["reduction"]
        typer.echo(
            f"{kind}: irl_random {-100 * sp['mean']:+.0f} % vs random over {len(seg['random_seeds']['seeds'])} random "
            f"seeds ({-100 * sp['max']:+.0f} to {-100 * sp['min']:+.0f} %), optimal-policy distance"
        )
        r = seg["reductions"]["irl_expert"]
        typer.echo(f"{kind}: irl_expert {-100 * r['optimal_distance']:+.0f} % vs expert, optimal-policy distance")
    typer.echo(f"wrote {d / 'summary.json'} and {d / 'report.md'} in {s['elapsed_s']} s")


experiment_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Experiments beyond the built-in demo.")
app.add_typer(experiment_app, name="experiment")


@experiment_app.command("planted")
def planted_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    device: DeviceOpt = "cpu",
    quick: Annotated[
        bool, typer.Option("--quick", help="A shorter drive (60 training cycles instead of 200).")
    ] = False,
    train_config: TrainConfigOpt = None,
    config: DemoConfigOpt = None,
):
    """Demonstrations driven by the planner under hidden weights (configs/weights/planted.toml); IRL(random)
    should find a reward that drives like them."""
    from drive_irl.config import load_train_config
    from drive_irl.experiments.runs import run_planted

    tc = load_train_config(train_config)
    cfg = _load_cfg(config, device)
    d = _out_dir(out)
    with stop_on_ctrl_c(d):
        s = run_planted(d, device, cfg, quick=quick, log=typer.echo, train_cfg=tc)
    for n, r in s["test"]["reward_functions"].items():
        typer.echo(f"{n}: optimal-policy distance {r['mean_optimal_distance']:.3f} m over {r['cycles']} cycles")
    typer.echo(json.dumps(s["checks"]))


@experiment_app.command("styles")
def styles_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    device: DeviceOpt = "cpu",
    quick: Annotated[bool, typer.Option("--quick", help="Shorter roads and fewer cycles.")] = False,
    config: DemoConfigOpt = None,
    pair: Annotated[
        list[str] | None,
        typer.Option("--pair", metavar="NAME", help="Run this pair only (curve_speed, cruise_speed; repeat)."),
    ] = None,
):
    """Pairs of synthetic driving styles that differ in one trait (curve speed, cruise speed): is each style's
    learned reward closer to its own held-out drives than the other style's?"""
    from drive_irl.experiments.styles import StyleSettings, check_pairs, run_styles

    check_pairs(tuple(pair or ()))
    cfg = _load_cfg(config, device)
    d = _out_dir(out)
    with stop_on_ctrl_c(d):
        settings = StyleSettings.quick() if quick else StyleSettings()
        s = run_styles(d, device, cfg, settings, log=typer.echo, pairs=tuple(pair or ()))
    for pair, e in s["pairs"].items():
        typer.echo(f"{pair}: {'told apart' if e['told_apart'] else 'not told apart'}")
    typer.echo(f"wrote {d / 'summary.json'}")


@experiment_app.command("dataset")
def dataset_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    dataset: Annotated[
        Path | None,
        typer.Option(
            "--dataset", help="Dataset manifest TOML (default: configs/ngsim.toml, the shipped NGSIM splits)."
        ),
    ] = None,
    data: Annotated[
        Path | None,
        typer.Option(
            "--data", help="The files: ngsim.tar.xz, a folder of XML or of imported JSON (default: the manifest's)."
        ),
    ] = None,
    location: Annotated[
        list[str] | None,
        typer.Option("--location", metavar="NAME", help="Location of the manifest (repeat; default: all)."),
    ] = None,
    max_cycles: Annotated[
        int | None, typer.Option("--max-cycles", min=1, help="Cycles per demonstration (default: all).")
    ] = None,
    device: DeviceOpt = "cpu",
    config: DemoConfigOpt = None,
    random_seed: Annotated[
        list[int] | None,
        typer.Option(
            "--random-seed", metavar="SEED", min=0, help="Seed of a random initial reward (repeat; default: 7 to 11)."
        ),
    ] = None,
    train_config: TrainConfigOpt = None,
):
    """Real drivers from a dataset manifest: train on each location's train split, choose the epoch on its
    validation split, report on its test split, then the cross-location entries."""
    from drive_irl.config import configs_dir, load_train_config
    from drive_irl.experiments.dataset import read_manifest
    from drive_irl.experiments.runs import run_dataset

    m = read_manifest(dataset or configs_dir() / "ngsim.toml", data)
    m.check_locations(location)  # before the output folder is made
    cfg = _load_cfg(config, device)
    d = _out_dir(out)
    with stop_on_ctrl_c(d):
        s = run_dataset(
            m,
            d,
            device,
            cfg,
            location,
            max_cycles,
            typer.echo,
            load_train_config(train_config),
            tuple(random_seed) if random_seed else (7, 8, 9, 10, 11),
        )
    for where, r in [*s["locations"].items(), *s["cross"].items()]:
        sp = r["test"].get("random_seeds")
        if sp and sp["reduction"]:
            red = sp["reduction"]
            typer.echo(
                f"{where}: irl_random over {len(sp['seeds'])} random seeds {-100 * red['mean']:+.0f} % vs random "
                f"({-100 * red['max']:+.0f} to {-100 * red['min']:+.0f} %)"
            )
        for n, red in r["test"]["reductions"].items():
            lo, hi = red["optimal_distance_ci"]
            typer.echo(
                f"{where}: {n} {-100 * red['optimal_distance']:+.0f} % vs {red['vs']} "
                f"(95 % interval {-100 * hi:+.0f} to {-100 * lo:+.0f} %, {red['demonstrations']} cars)"
            )


@app.command("bench")
def bench_cmd(
    out: Annotated[Path, typer.Option("--out", help="JSON file to write.")],
    device: DeviceOpt = "cpu",
    sizes: Annotated[
        str | None, typer.Option("--sizes", help="STATESxACTIONS,... (default: a sweep per device).")
    ] = None,
    quick: Annotated[bool, typer.Option("--quick", help="Fewer sizes and repeats (CI-sized).")] = False,
    fleet: Annotated[
        list[int] | None,
        typer.Option(
            "--fleet",
            metavar="N",
            min=1,
            max=256,
            help="Also record on local Ray fleets of N workers "
            "(repeat, e.g. --fleet 1 --fleet 2; minutes; extra distributed).",
        ),
    ] = None,
):
    """Time the kernels, the full cycle (eager and CUDA graph), record and train; write JSON."""
    from drive_irl.benchmarks.bench import bench, parse_sizes

    try:
        sz = parse_sizes(sizes) if sizes else None
    except InputError as e:
        fail(str(e), 2)
    _out_file(out, (".json",))  # before the benchmark runs
    res = bench(device, sz, quick, log=typer.echo, fleet=tuple(fleet or ()))
    res["command"] = _command_line()
    _write_json(out, res)
    typer.echo(f"wrote {out}")


def main() -> None:
    try:  # the click that typer runs on: its own copy (typer >= 0.22) or the click package
        from typer._click import exceptions as cx
    except ImportError:
        from click import exceptions as cx

    try:
        code = app(standalone_mode=False)
    except cx.UsageError as e:  # one line, as every other error (click's own is three)
        if type(e).__name__ == "NoArgsIsHelpError" and e.ctx is not None:  # a group without a command: its help
            typer.echo(e.ctx.get_help())
            sys.exit(0)
        where = f"{e.ctx.command_path}: " if e.ctx is not None else ""
        hint = f" (see {e.ctx.command_path} --help)" if e.ctx is not None else ""
        typer.echo(f"error: {where}{e.format_message()}{hint}".replace("\n", " "), err=True)
        sys.exit(2)
    except typer.Abort:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except DriveIrlError as e:
        typer.echo(f"error: {e}", err=True)
        sys.exit(1)
    except OSError as e:  # a write the command could not finish (a full disk, a folder gone, a quota)
        name = _drop_partial(e.filename) or _drop_partial_outputs()
        full = e.errno == errno.ENOSPC or "errno = 28" in str(e)  # HDF5 puts the errno in its text
        why = "No space left on device" if full else (e.strerror or str(e)).splitlines()[0]
        typer.echo(f"error: {name + ': ' if name else ''}{why}", err=True)
        sys.unraisablehook = lambda _u: None  # writers closed again when collected fail alike: said once above
        sys.exit(1)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    finally:
        _release_folders()
        _OUTPUTS.clear()
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
