"""Pictures: the scenario with its feature maps, and the paper's Fig. 1 (a cycle's policy set)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from drive_irl.layout import CH_DRIVABLE, MAP_CHANNELS  # noqa: E402

from .maps import FeatureMap, RoadMap  # noqa: E402
from .scenario import Scenario  # noqa: E402


def save(fig, path: str | Path, dpi: int = 110) -> None:
    """Write atomically (temporary file, then rename)."""
    p = Path(path)
    tmp = p.with_name(p.stem + ".tmp" + p.suffix)
    fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(p)


def draw_scenario(ax, sc: Scenario, demos: bool = True) -> None:
    for ln in sc.lanes:
        ax.plot(ln.centerline[:, 0], ln.centerline[:, 1], color="white", lw=0.6, ls="--", alpha=0.8)
    for e in sc.road_edges:
        ax.plot(e[:, 0], e[:, 1], color="black", lw=1.2)
    for ca in sc.conflict_areas:
        ax.add_patch(Polygon(ca.polygon, closed=True, fc="orange", ec="darkorange", alpha=0.5))
    for s in sc.stop_lines:
        ax.plot(s.points[:, 0], s.points[:, 1], color="red", lw=2.5)
    for o in sc.obstacles:
        ax.add_patch(Polygon(o.polygon, closed=True, fc="dimgray", ec="black"))
    for i, v in enumerate(sc.vehicles[:200]):
        ax.plot(
            v.track.x,
            v.track.y,
            color="tab:blue",
            lw=0.5,
            alpha=0.5,
            label="other vehicles' tracks" if i == 0 else None,
        )
    if demos:
        draw_demonstrations(ax, sc, legend=True)


MAX_DEMOS_DRAWN = 30
LEGEND_DEMOS = 12


def demo_colors(sc: Scenario) -> list:
    """One colour per drawn demonstration (tab10, then tab20), the same in every panel."""
    n = min(len(sc.demonstrations), MAX_DEMOS_DRAWN)
    if n <= 9:  # tab10 from red on, without its blue (the other vehicles' colour)
        return [plt.get_cmap("tab10")(i) for i in (3, 1, 2, 4, 5, 6, 7, 8, 9)[:n]]
    cmap = plt.get_cmap("tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def draw_demonstrations(ax, sc: Scenario, legend: bool = False, lw: float = 1.0) -> None:
    """Each demonstration in its own colour, labelled by its id (the first LEGEND_DEMOS in the legend)."""
    for i, (d, c) in enumerate(zip(sc.demonstrations, demo_colors(sc), strict=False)):
        label = None
        if legend and i < LEGEND_DEMOS:
            label = f"demonstration {d.id}"
        elif legend and i == LEGEND_DEMOS:
            label = f"... {min(len(sc.demonstrations), MAX_DEMOS_DRAWN) - LEGEND_DEMOS} more"
        ax.plot(d.odometry.x, d.odometry.y, color=c, lw=lw, alpha=0.9, label=label)


def draw_vehicles(ax, sc: Scenario, t: float, horizon_s: float = 0.0, exclude: str | None = None) -> None:
    """The other vehicles at time t as boxes (blue), with their predicted paths over ``horizon_s`` (log replay)."""
    from .traffic import poses_at, predict

    for i, (veh, x, y, yaw, _) in enumerate(poses_at(sc.vehicles, t, exclude)):
        c, s_ = np.cos(yaw), np.sin(yaw)
        hl, hw = veh.length_m / 2, veh.width_m / 2
        box = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        pts = np.stack([x + box[:, 0] * c - box[:, 1] * s_, y + box[:, 0] * s_ + box[:, 1] * c], axis=1)
        ax.add_patch(
            Polygon(pts, closed=True, fc="tab:blue", ec="navy", alpha=0.8, label="other vehicles" if i == 0 else None)
        )
        if horizon_s > 0:
            path = predict(veh, t + np.linspace(0.0, horizon_s, 9), t, "log")
            ax.plot(path[:, 0], path[:, 1], color="tab:blue", lw=0.8, alpha=0.6)


CHANNEL_UNITS = {"target_speed": "[m/s]", "speed_limit": "[m/s]"}
"""units of the map channels that have one (the others are unitless: costs, cosines, fractions of a lane)"""


def _window(layer: np.ndarray, ext, zoom) -> np.ndarray:
    """The cells of ``layer`` (drawn over ``ext``) inside the view ``zoom`` (x0, x1, y0, y1)."""
    ny, nx = layer.shape
    fx = lambda x: int(np.clip((x - ext[0]) / max(ext[1] - ext[0], 1e-9) * nx, 0, nx))  # noqa: E731
    fy = lambda y: int(np.clip((y - ext[2]) / max(ext[3] - ext[2], 1e-9) * ny, 0, ny))  # noqa: E731
    part = layer[fy(zoom[2]) : max(fy(zoom[3]), fy(zoom[2]) + 1), fx(zoom[0]) : max(fx(zoom[1]), fx(zoom[0]) + 1)]
    return part if part.size else layer


def _crop(fmap: FeatureMap, sc: Scenario, max_cells: int = 1_500_000):
    step = max(1, int(np.ceil(np.sqrt(fmap.data.shape[0] * fmap.data.shape[1] / max_cells))))
    return fmap.data[::step, ::step], fmap.extent()


def scenario_figure(
    sc: Scenario, fmap: FeatureMap, path: str | Path, around: float | None = None, window_m: float | None = None
) -> None:
    """Lanes, edges, conflict areas and stop lines, every feature-map channel as a panel, demonstrations on top,
    one colour and a legend entry each. ``around`` T [s]: every panel shows a ``window_m`` wide view (default
    100 m) centred on the first demonstration at T, with the other vehicles at that time."""
    data, ext = _crop(fmap, sc)
    w, h = ext[1] - ext[0], ext[3] - ext[2]
    aspect = h / max(w, 1e-9)
    zoom = None
    if around is not None:
        od = sc.demonstrations[0].odometry
        p = od.at(float(np.clip(around, od.t[0], od.t[-1])))
        half = 0.5 * (window_m or 100.0)
        cx, cy = float(p["x"][0]), float(p["y"][0])
        zoom = (cx - half, cx + half, cy - 0.6 * half, cy + 0.6 * half)
        aspect = 0.6
    elif window_m is not None:
        cx, cy = (ext[0] + ext[1]) / 2, (ext[2] + ext[3]) / 2
        zoom = (cx - window_m / 2, cx + window_m / 2, cy - 0.3 * window_m, cy + 0.3 * window_m)
        aspect = 0.6
    elif aspect < 0.15:
        # A long, thin road: the channel panels show a window around the first stop line / conflict area
        # (or the middle), the first panel the whole road.
        pts = [s_.points.mean(axis=0) for s_ in sc.stop_lines] + [c.polygon.mean(axis=0) for c in sc.conflict_areas]
        cx, cy = pts[0] if pts else ((ext[0] + ext[1]) / 2, (ext[2] + ext[3]) / 2)
        half_w = max(3.0 * h, 40.0)
        zoom = (cx - half_w, cx + half_w, cy - h / 2 - 2, cy + h / 2 + 2)
        aspect = (zoom[3] - zoom[2]) / (zoom[1] - zoom[0])
    ncols = 2 if aspect < 0.3 else 3
    nrows = int(np.ceil((len(MAP_CHANNELS) + 1) / ncols))
    pw = 8.0 if ncols == 2 else 5.0
    fig, axes = plt.subplots(nrows, ncols, figsize=(pw * ncols, max(1.6, pw * aspect + 0.9) * nrows), squeeze=False)
    ax0 = axes[0, 0]
    ax0.imshow(data[..., 7], origin="lower", extent=ext, cmap="Greys_r", vmin=-1, vmax=1)
    draw_scenario(ax0, sc)
    if around is not None and sc.vehicles:
        draw_vehicles(ax0, sc, around, exclude=sc.demonstrations[0].id)
    car = None
    if around is not None:
        od = sc.demonstrations[0].odometry
        p = od.at(float(np.clip(around, od.t[0], od.t[-1])))
        car = (float(p["x"][0]), float(p["y"][0]))
    ax0.set_title(
        f"{sc.id}: road, conflict areas, stop lines, {len(sc.demonstrations)} demonstration(s)"
        + (f", t = {around:g} s" if around is not None else "")
    )
    cmaps = {"direction_cos": "coolwarm", "direction_sin": "coolwarm", "target_speed": "viridis"}
    for k, name in enumerate(MAP_CHANNELS):
        ax = axes[(k + 1) // ncols, (k + 1) % ncols]
        layer = data[..., k]
        if name not in ("drivable", "curb", "lane_center"):
            layer = np.where(data[..., 7] > 0, layer, np.nan)  # off the road these channels mean nothing
        unit = CHANNEL_UNITS.get(name, "")
        shown = layer if zoom is None else _window(layer, ext, zoom)
        finite = shown[np.isfinite(shown)]
        flat = finite.size == 0 or float(finite.max() - finite.min()) < 1e-6
        im = ax.imshow(layer, origin="lower", extent=ext, cmap=cmaps.get(name, "magma"), interpolation="nearest")
        draw_demonstrations(ax, sc, lw=0.6)
        if flat:  # one value everywhere in view: said in words, no colour bar to read
            value = f"{float(finite[0]):g}{unit.replace('[', ' ').replace(']', '')}" if finite.size else "no road here"
            ax.set_title(f"{name}: constant {value} in this view", fontsize=9)
        else:
            ax.set_title(name, fontsize=9)
            fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01, label=unit or "(unitless)")
    for k, ax in enumerate(axes.ravel()):
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        if k <= len(MAP_CHANNELS):
            ax.set_xlabel("x [m]", fontsize=8)
            ax.set_ylabel("y [m]", fontsize=8)
        if car is not None and k <= len(MAP_CHANNELS):
            ax.plot(*car, marker="*", ms=13, color="gold", mec="black", mew=0.8, ls="none",
                    label=f"{sc.demonstrations[0].id} at t = {around:g} s" if k == 0 else None)  # fmt: skip
        if zoom is not None and (k > 0 or around is not None or window_m is not None):
            ax.set_xlim(zoom[0], zoom[1])
            ax.set_ylim(zoom[2], zoom[3])
    if zoom is not None and around is None and window_m is None:
        axes[0, 0].add_patch(
            matplotlib.patches.Rectangle(
                (zoom[0], zoom[2]), zoom[1] - zoom[0], zoom[3] - zoom[2], fill=False, ec="blue", lw=1.2
            )
        )
        axes[0, 0].set_title(axes[0, 0].get_title() + " (blue: window of the other panels)", fontsize=9)
    for k in range(len(MAP_CHANNELS) + 1, nrows * ncols):
        axes[k // ncols, k % ncols].axis("off")
    handles, labels = ax0.get_legend_handles_labels()
    fig.tight_layout(rect=(0.0, 0.05 if handles else 0.0, 1.0, 1.0))
    if handles:  # below the panels: it covers no data
        fig.legend(handles, labels, loc="lower center", ncol=min(4, len(handles)), fontsize=8, frameon=False)
    save(fig, path)


def policy_figure(
    sc: Scenario,
    fmap: FeatureMap | RoadMap,
    ps,
    path: str | Path,
    driven: np.ndarray | None = None,
    odometry_xy: np.ndarray | None = None,
    channel: int = 0,
    title: str = "",
    t: float | None = None,
    horizon_s: float = 0.0,
) -> None:
    """The paper's Fig. 1: a feature map as ground plane, the policy set coloured by value, the selected policy
    in black, the human odometry in red and its projection (closest policy) in green; the other vehicles at the
    cycle's time t (blue, with their paths over the horizon); with the driven path."""
    xy = ps.xy() if ps.n else np.zeros((0, 2, 2))
    if driven is not None:
        fig = plt.figure(figsize=(11, 11))
        ax = fig.add_axes([0.06, 0.36, 0.88, 0.6])
        ax2 = fig.add_axes([0.06, 0.04, 0.88, 0.26])
    else:
        fig, ax = plt.subplots(figsize=(8, 7))
    if ps.n:
        c = xy.reshape(-1, 2)
        lo, hi = c.min(axis=0) - 8, c.max(axis=0) + 8
    else:
        s = ps.fallback_states
        lo, hi = s[:, :2].min(axis=0) - 15, s[:, :2].max(axis=0) + 15
    span = max(hi - lo) / 2
    mid = (lo + hi) / 2
    lo, hi = mid - span, mid + span
    if isinstance(fmap, RoadMap):  # the ground plane around the policies, the overview under the driven path
        near, whole = fmap.area(lo[0], lo[1], hi[0], hi[1]), fmap.overview()
    else:
        near = whole = fmap
    ax.imshow(near.data[..., channel], origin="lower", extent=near.extent(), cmap="Greys", alpha=0.6)
    draw_scenario(ax, sc, demos=False)
    if t is not None and sc.vehicles:
        draw_vehicles(ax, sc, t, horizon_s, sc.demonstrations[0].id if sc.demonstrations else None)
    if ps.n:
        order = np.argsort(ps.value)
        lc = LineCollection(xy[order], array=ps.value[order], cmap="viridis", linewidths=0.7, alpha=0.7)
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, fraction=0.04, label="value under the reward (-cost; higher: preferred)")
        sel = xy[ps.selected]
        ax.plot(sel[:, 0], sel[:, 1], color="black", lw=2.5, label="selected policy")
        if odometry_xy is not None:
            # The projection: the policy closest to the odometry (the planner's d when it measured one,
            # else the mean node distance at the same times).
            if np.any(ps.distance > 0):
                best = int(np.argmin(ps.distance))
            else:
                best = int(np.argmin(np.linalg.norm(xy - odometry_xy[None, : xy.shape[1]], axis=-1).mean(axis=1)))
            proj = xy[best]
            ax.plot(proj[:, 0], proj[:, 1], color="limegreen", lw=2.5, label="projection of the demonstration")
    else:
        s = ps.fallback_states
        ax.plot(s[:, 0], s[:, 1], color="black", lw=2.5, ls=":", label="braking fallback")
    if odometry_xy is not None:
        ax.plot(odometry_xy[:, 0], odometry_xy[:, 1], color="red", lw=2.0, label="human odometry")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or f"policy set: {ps.n} policies")
    if driven is not None:
        ax2.imshow(whole.data[..., CH_DRIVABLE], origin="lower", extent=whole.extent(), cmap="Greys_r", vmin=-1, vmax=1)
        draw_scenario(ax2, sc, demos=False)
        for d in sc.demonstrations[:1]:
            ax2.plot(d.odometry.x, d.odometry.y, color="red", lw=1.0, label="human")
        ax2.plot(driven[:, 0], driven[:, 1], color="royalblue", lw=1.5, label="driven (closed loop)")
        ax2.set_aspect("equal")
        ax2.legend(fontsize=8)
        ax2.set_title("driven path over the scenario")
    save(fig, path)
