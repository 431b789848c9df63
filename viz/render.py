"""Watching the planner think: the frames a run kept (``frames.h5``, planner_warp/frames.py) as a video that follows
the car (``drive-irl render``), and as a Rerun recording to scrub through (``--rerun``, the optional viewer extra).

A video frame per planning cycle: the lane-centre feature map as ground plane, the kept policies coloured by
value, the selected policy (black; dotted: the braking fallback), the human odometry over the horizon (red) and
its projection (green, the closest policy), the other vehicles at the cycle's time (blue, with their predicted
paths over the horizon, a dot where they will be at its end; the ego orange), the
stop lines by signal state, and a panel of speed and acceleration over the drive so far."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from drive_irl.config import Config  # noqa: E402
from drive_irl.errors import InputError  # noqa: E402
from drive_irl.layout import CH_DRIVABLE, CH_LANE_CENTER, FEATURE_NAMES, STATE_KEYS  # noqa: E402
from drive_irl.planner_warp.frames import Frames, read_frames  # noqa: E402
from drive_irl.planner_warp.stop_lines import cycle_stop_lines  # noqa: E402
from drive_irl.world.maps import RoadMap  # noqa: E402
from drive_irl.world.scenario import Scenario, read_scenario  # noqa: E402
from drive_irl.world.signals import SignalEvidence  # noqa: E402
from drive_irl.world.traffic import poses_at, predict  # noqa: E402

VIDEO_SUFFIXES = (".mp4", ".gif")
IMAGE_SUFFIX = ".png"  # one frame
WIDTH_PX = 960
"""default frame width; the height is 3/4 of it, both rounded to multiples of 16 (the H.264 encoder's block size)"""
MAIN_AXES = (0.07, 0.30, 0.78, 0.65)
"""left, bottom, width, height of the map view in the frame (figure fractions)"""


@dataclass
class Run:
    """A run folder's frames (those of one demonstration) and the scenarios they were planned on."""

    frames: Frames
    scenarios: dict[str, Scenario]
    ego_id: str | None
    """the demonstration whose own recorded car is not drawn as another vehicle"""


def load_run(run_dir: str | Path, demo: str | None = None) -> Run:
    """frames.h5 and scenario.json (or scenarios/ID.json) of a ``plan`` or ``evaluate`` run folder; an
    ``evaluate`` run shows one demonstration (``demo``, default the first it holds)."""
    d = Path(run_dir)
    if not d.is_dir():
        raise InputError("not a folder (give the --out folder of drive-irl plan or evaluate)", d)
    fr = read_frames(d / "frames.h5")
    if fr.n == 0:
        raise InputError("holds no frames (the run planned no cycle)", d / "frames.h5")
    demos = list(dict.fromkeys(fr.demonstration.tolist()))
    if demo is not None and demo not in demos:
        raise InputError(f"no frames of demonstration {demo!r}; known: {', '.join(demos)}", d, "--demo")
    pick = demo if demo is not None else demos[0]
    fr = fr.select(fr.demonstration == pick)
    scenarios = {}
    for sid in dict.fromkeys(fr.scenario.tolist()):
        p = d / "scenario.json"
        if not p.is_file():
            p = d / "scenarios" / f"{sid}.json"
        scenarios[sid] = read_scenario(p)
    ego = pick or None
    if fr.kind == "plan":
        sc = next(iter(scenarios.values()))
        ego = sc.demonstrations[0].id if sc.demonstrations else None
    return Run(fr, scenarios, ego)


def _box(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    b = np.array([[0.5 * length, 0.5 * width], [-0.5 * length, 0.5 * width], [-0.5 * length, -0.5 * width]])
    b = np.vstack([b, [0.5 * length, -0.5 * width]])
    return np.stack([x + b[:, 0] * c - b[:, 1] * s, y + b[:, 0] * s + b[:, 1] * c], axis=1)


def _red(stop_line, t: float) -> bool:
    return not stop_line.red or any(a <= t < b for a, b in stop_line.red)


class FrameDrawer:
    """Draws frame i of a run into a fixed-size RGB image (the ground plane is rasterized once per scenario)."""

    def __init__(self, run: Run, cfg: Config, window_m: float = 80.0, width_px: int = WIDTH_PX):
        self.run, self.cfg, self.window = run, cfg, window_m
        self.grounds = {}
        for sid, sc in run.scenarios.items():
            ov = RoadMap(sc, cfg.features).overview()
            on_road = ov.data[..., CH_DRIVABLE] > 0.5
            self.grounds[sid] = (np.where(on_road, ov.data[..., CH_LANE_CENTER], np.nan), ov.extent())
        playback = run.frames.kind != "plan" and cfg.traffic.infer_stop_lines
        self.signals = {sid: SignalEvidence(sc.vehicles, cfg.traffic) for sid, sc in run.scenarios.items() if playback}
        """the recorded cars' head stops per scenario: the stop lines a playback cycle was given (docs/features.md)"""
        w = 16 * max(1, round(width_px / 16))
        h = 16 * max(1, round(0.75 * w / 16))
        self.fig = plt.figure(figsize=(9.6, 9.6 * h / w), dpi=w / 9.6)  # the layout of 960 px, scaled
        self.ax = self.fig.add_axes(MAIN_AXES)
        self.cax = self.fig.add_axes([0.87, 0.30, 0.02, 0.65])
        self.panel = self.fig.add_axes([0.07, 0.06, 0.78, 0.17])
        self.panel2 = self.panel.twinx()
        th = run.frames.theta.astype(np.float64)
        med = np.nanmedian(th, axis=0) if np.isfinite(th).any() else np.full(th.shape[1], np.nan)
        spread = np.nanstd(np.log(np.maximum(th, 1e-12)), axis=0) if np.isfinite(th).any() else np.zeros(0)
        live = np.flatnonzero(np.isfinite(med) & (med > 0) & (np.nan_to_num(spread) > 1e-6))
        top = live[np.argsort(-spread[live], kind="stable")][:5]
        self.moving = (top, med[top]) if len(top) else None
        """(feature indices, their median weight) of the five weights that move most over the run; None where
        the weights stay put (a linear reward) or were not recorded"""

    def draw(self, i: int) -> np.ndarray:
        fr, cfg = self.run.frames, self.cfg
        sid = fr.scenario[i]
        sc = self.run.scenarios[sid]
        ax = self.ax
        for a in (ax, self.cax, self.panel, self.panel2):
            a.cla()
        st = dict(zip(STATE_KEYS, fr.start[i], strict=True))
        x0, y0, t = st["x"], st["y"], float(fr.t[i])
        # ahead of the car: the view's centre leads it by a quarter window along its heading
        cx = x0 + 0.25 * self.window * np.cos(st["yaw"])
        cy = y0 + 0.25 * self.window * np.sin(st["yaw"])
        half = 0.5 * self.window
        ground, ext = self.grounds[sid]
        ax.imshow(ground, origin="lower", extent=ext, cmap="Greys", vmin=-0.5, vmax=1.5, interpolation="nearest")
        for e in sc.road_edges:
            ax.plot(e[:, 0], e[:, 1], color="black", lw=1.2)
        for s in sc.stop_lines:
            ax.plot(s.points[:, 0], s.points[:, 1], color="red" if _red(s, t) else "limegreen", lw=3)
        ev = self.signals.get(sid)
        if ev is not None and ev.stops:  # the cycle's lines inferred from the other cars: dashed, red now or later
            rows = cycle_stop_lines(ev, self.run.ego_id, st, t, cfg)
            for j, (x, y, c, s, hl, a, _b) in enumerate(rows):
                ax.plot(
                    [x + hl * s, x - hl * s],
                    [y - hl * c, y + hl * c],
                    color="red" if a <= t else "orange",
                    lw=2.5,
                    ls="--",
                    label="stop line the other cars imply" if j == 0 else None,
                )
        ahead = t + np.linspace(0.0, cfg.planner.horizon_s, 9)
        for j, (veh, x, y, yaw, _) in enumerate(poses_at(sc.vehicles, t, self.run.ego_id)):
            if abs(x - cx) < half + 10 and abs(y - cy) < half + 10:
                path = predict(veh, ahead, t, cfg.traffic.prediction)  # where the planner expects it
                ax.plot(path[:, 0], path[:, 1], color="tab:blue", lw=0.9, alpha=0.6)
                ax.plot(path[-1, 0], path[-1, 1], "o", color="tab:blue", ms=3, alpha=0.6)
                ax.add_patch(
                    Polygon(
                        _box(x, y, yaw, veh.length_m, veh.width_m),
                        fc="tab:blue",
                        ec="navy",
                        alpha=0.85,
                        label="other vehicles" if j == 0 else None,
                    )
                )
        vals = fr.policies_value[i]
        ok = np.isfinite(vals)
        if ok.any():
            order = np.argsort(vals[ok])
            lc = LineCollection(fr.policies_xy[i][ok][order], array=vals[ok][order], cmap="viridis", lw=1.0)
            ax.add_collection(lc)
            self.fig.colorbar(lc, cax=self.cax, label="value under the reward (-cost; higher: preferred)")
        else:
            self.cax.axis("off")
        sel = fr.selected_xy[i]
        ax.plot(
            sel[:, 0],
            sel[:, 1],
            color="black",
            lw=2.6,
            ls={0: "-", 1: ":"}.get(int(fr.fallback[i]), "--"),
            label={0: "selected policy", 1: "braking fallback"}.get(int(fr.fallback[i]), "previous plan"),
        )
        hum = fr.human_xy[i]
        if np.isfinite(hum).all():
            ax.plot(hum[:, 0], hum[:, 1], color="red", lw=2.0, label="human")
        proj = fr.projection_xy[i]
        if np.isfinite(proj).all():
            ax.plot(proj[:, 0], proj[:, 1], color="limegreen", lw=2.0, label="projection (closest policy)")
        ax.add_patch(
            Polygon(
                _box(x0, y0, st["yaw"], cfg.vehicle.length_m, cfg.vehicle.width_m), fc="orange", ec="black", label="ego"
            )
        )
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half * 0.62, cy + half * 0.62)
        ax.set_aspect("equal", adjustable="box")
        ax.legend(loc="upper left", fontsize=7, ncol=2)
        dist = "" if not np.isfinite(fr.distance[i]) else f", optimal policy {fr.distance[i]:.2f} m from the human"
        ax.set_title(f"{sid}  t = {t:.1f} s  cycle {i}: {fr.n_policies[i]} policies{dist}", fontsize=9)
        tt, v, a = fr.t[: i + 1], fr.start[: i + 1, STATE_KEYS.index("v")], fr.start[: i + 1, STATE_KEYS.index("a")]
        self.panel.plot(tt, v, color="tab:blue")
        self.panel2.plot(tt, a, color="tab:orange")
        self.panel.set_xlim(fr.t[0], max(fr.t[-1], fr.t[0] + 1e-3))
        self.panel.set_ylim(0, max(1.0, 1.1 * float(np.nanmax(fr.start[:, STATE_KEYS.index("v")]))))
        amax = max(1.0, float(np.nanmax(np.abs(fr.start[:, STATE_KEYS.index("a")]))))
        self.panel2.set_ylim(-1.1 * amax, 1.1 * amax)
        self.panel.set_ylabel("speed [m/s]", color="tab:blue", fontsize=8)
        self.panel2.yaxis.tick_right()
        self.panel2.yaxis.set_label_position("right")
        self.panel2.set_ylabel("accel. [m/s^2]", color="tab:orange", fontsize=8)
        self.panel.set_xlabel("t [s]", fontsize=8)
        self._weights_inset(i)
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def _weights_inset(self, i: int) -> None:
        """A situational reward's weights at cycle i (where they move over the run): the five that move most, each
        over its median over the run, on a log scale (1: its usual weight)."""
        if self.moving is None:
            return
        idx, med = self.moving
        ratio = self.run.frames.theta[i, idx].astype(np.float64) / med
        ins = self.ax.inset_axes([0.70, 0.66, 0.29, 0.32])
        ins.barh(np.arange(len(idx)), np.log2(np.maximum(ratio, 1e-6)), color="tab:purple")
        ins.axvline(0.0, color="black", lw=0.6)
        ins.set_yticks(np.arange(len(idx)), [FEATURE_NAMES[j] for j in idx], fontsize=6)
        ins.set_xlim(-2.2, 2.2)
        ins.set_xticks([-2, -1, 0, 1, 2], ["1/4", "1/2", "1", "2", "4"], fontsize=6)
        ins.set_title("weights this cycle / their median", fontsize=7)
        ins.patch.set_alpha(0.85)

    def close(self) -> None:
        plt.close(self.fig)


def frame_indices(n: int, every: int = 1, max_frames: int | None = None) -> np.ndarray:
    idx = np.arange(0, n, every)
    return idx if max_frames is None else idx[:max_frames]


def render_video(
    run: Run,
    cfg: Config,
    out: str | Path,
    fps: float = 10.0,
    window_m: float = 80.0,
    every: int = 1,
    max_frames: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    width_px: int = WIDTH_PX,
) -> int:
    """Writes the video (MP4 through ffmpeg, or GIF) frame by frame; returns the frames written. Interrupted, the
    frames written so far make a playable file."""
    import imageio.v2 as imageio

    out = Path(out)
    idx = frame_indices(run.frames.n, every, max_frames)
    tmp = out.with_name(out.stem + ".tmp" + out.suffix)
    if out.suffix.lower() == ".gif":
        writer = imageio.get_writer(tmp, mode="I", duration=1000.0 / fps, loop=0)
    else:
        writer = imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=16)
    drawer = FrameDrawer(run, cfg, window_m, width_px)
    n = 0
    try:
        for k, i in enumerate(idx):
            img = drawer.draw(int(i))
            writer.append_data(img)
            n += 1
            if progress:
                progress(k + 1, len(idx))
    finally:
        drawer.close()
        writer.close()
        if n:
            tmp.replace(out)
        else:
            tmp.unlink(missing_ok=True)
    return n


def render_frame(
    run: Run, cfg: Config, out: str | Path, cycle: int, window_m: float = 80.0, width_px: int = WIDTH_PX
) -> None:
    """One frame (the cycle-th of the run's frames) as a PNG, written atomically."""
    import imageio.v2 as imageio

    if not 0 <= cycle < run.frames.n:
        raise InputError(f"--cycle {cycle} is outside the run's frames (0 to {run.frames.n - 1})", key="--cycle")
    drawer = FrameDrawer(run, cfg, window_m, width_px)
    try:
        img = drawer.draw(cycle)
    finally:
        drawer.close()
    out = Path(out)
    tmp = out.with_name(out.stem + ".tmp" + out.suffix)
    imageio.imwrite(tmp, img)
    tmp.replace(out)


def log_rerun(run: Run, cfg: Config, out: str | Path, every: int = 1, max_frames: int | None = None) -> int:
    """A Rerun recording (.rrd) of the run: the map (lanes, road edges, stop lines) once, then per cycle
    (timelines ``cycle`` and ``t``) the kept policies coloured by value, the selected policy, the human and its
    projection, the ego and the other vehicles, and the metrics (speed, acceleration, policies, distance) as
    time series. Returns the cycles logged."""
    try:
        import rerun as rr
    except ImportError:
        raise InputError("needs rerun-sdk: pip install 'drive-irl[viewer]'", key="--rerun") from None
    from matplotlib import colormaps

    fr = run.frames
    rec = rr.RecordingStream("drive_irl")
    rec.save(str(out))
    for sid, sc in run.scenarios.items():
        rec.log(
            f"{sid}/map/lanes", rr.LineStrips2D([ln.centerline for ln in sc.lanes], colors=[200, 200, 200]), static=True
        )
        if sc.road_edges:
            rec.log(f"{sid}/map/edges", rr.LineStrips2D(list(sc.road_edges), colors=[0, 0, 0]), static=True)
    cmap = colormaps["viridis"]
    idx = frame_indices(fr.n, every, max_frames)
    for i in idx:
        sid, t = fr.scenario[i], float(fr.t[i])
        sc = run.scenarios[sid]
        rec.set_time("cycle", sequence=int(i))
        rec.set_time("t", duration=t)
        vals = fr.policies_value[i]
        ok = np.isfinite(vals)
        if ok.any():
            lo, hi = float(vals[ok].min()), float(vals[ok].max())
            col = (cmap((vals[ok] - lo) / max(hi - lo, 1e-9))[:, :3] * 255).astype(np.uint8)
            rec.log(f"{sid}/policies", rr.LineStrips2D(list(fr.policies_xy[i][ok]), colors=col, radii=0.05))
        rec.log(f"{sid}/selected", rr.LineStrips2D([fr.selected_xy[i]], colors=[0, 0, 0], radii=0.15))
        for name, xy, color in (
            ("human", fr.human_xy[i], [230, 0, 0]),
            ("projection", fr.projection_xy[i], [0, 200, 0]),
        ):
            if np.isfinite(xy).all():
                rec.log(f"{sid}/{name}", rr.LineStrips2D([xy], colors=color, radii=0.12))
        st = dict(zip(STATE_KEYS, fr.start[i], strict=True))
        rec.log(
            f"{sid}/ego",
            rr.LineStrips2D(
                [_box(st["x"], st["y"], st["yaw"], cfg.vehicle.length_m, cfg.vehicle.width_m)[[0, 1, 2, 3, 0]]],
                colors=[255, 140, 0],
            ),
        )
        boxes = [
            _box(x, y, yaw, v.length_m, v.width_m)[[0, 1, 2, 3, 0]]
            for v, x, y, yaw, _ in poses_at(sc.vehicles, t, run.ego_id)
        ]
        rec.log(f"{sid}/vehicles", rr.LineStrips2D(boxes, colors=[30, 90, 200]))
        rec.log("metrics/speed_mps", rr.Scalars(st["v"]))
        rec.log("metrics/acceleration_mps2", rr.Scalars(st["a"]))
        rec.log("metrics/policies", rr.Scalars(float(fr.n_policies[i])))
        if np.isfinite(fr.distance[i]):
            rec.log("metrics/optimal_distance_m", rr.Scalars(float(fr.distance[i])))
    rec.flush()
    rec.disconnect()
    return len(idx)
