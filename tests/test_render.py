"""Seeing the planner think: the frames plan and evaluate keep, the video render draws from them (frame count,
the policies in the pixels) and the Rerun recording, read back with Rerun's own API."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib import colormaps

from drive_irl.config import load_config
from drive_irl.planner_warp.frames import MAX_POLICIES, read_frames

from .conftest import run_cli

CYCLES = 6


@pytest.fixture(scope="module")
def highway_run(tmp_path_factory):
    """A closed-loop drive among vehicles and a playback of the same scenario, small planner."""
    import sys

    d = tmp_path_factory.mktemp("render")
    cfgp = d / "p.toml"
    cfgp.write_text("[planner]\nbudget = 64\nactions_lon = 4\nactions_lat = 4\nhorizon_steps = 4\n")
    from drive_irl.cli.main import main

    def cli(args):
        old = sys.argv
        sys.argv = ["drive-irl", *map(str, args)]
        try:
            main()
        except SystemExit as e:
            assert not e.code, f"drive-irl {' '.join(map(str, args))} exited {e.code}"
        finally:
            sys.argv = old

    cli(["scenario", "make", "highway", "--length", "400", "--out", d / "h.json"])
    cli(["plan", "--scenario", d / "h.json", "--cycles", CYCLES, "--config", cfgp, "--out", d / "plan"])
    cli(
        ["evaluate", "--scenario", d / "h.json", "--weights", "expert=" + str(_expert()), "--max-cycles", CYCLES]
        + ["--config", cfgp, "--out", d / "eval"]
    )
    return d, load_config(cfgp)


def _expert():
    from drive_irl.config import configs_dir

    return configs_dir() / "weights" / "expert.toml"


def _policy_pixels(img: np.ndarray, tol: int = 40) -> int:
    """Pixels of the map view coloured like the value colour map (viridis, which no other element uses; ``tol``:
    the video encoder's colour error)."""
    from drive_irl.viz.render import MAIN_AXES

    h, w = img.shape[:2]
    x0, y0, dx, dy = MAIN_AXES
    view = img[int(h * (1 - y0 - dy)) : int(h * (1 - y0)), int(w * x0) : int(w * (x0 + dx))]
    lut = (colormaps["viridis"](np.linspace(0, 1, 64))[:, :3] * 255).astype(np.int16)
    px = view.reshape(-1, 3).astype(np.int16)
    px = px[np.ptp(px, axis=1) > 40]  # greys (road, white, black) are no viridis colour
    d = np.abs(px[:, None, :] - lut[None, :, :]).sum(axis=-1).min(axis=1)
    return int(np.sum(d < tol))


def test_plan_and_evaluate_keep_a_frame_per_cycle(highway_run):
    d, cfg = highway_run
    for run, kind in (("plan", "plan"), ("eval", "evaluate")):
        fr = read_frames(d / run / "frames.h5")
        assert fr.kind == kind and fr.n == CYCLES
        assert fr.policies_xy.shape == (CYCLES, MAX_POLICIES, cfg.planner.horizon_steps + 1, 2)
        kept = np.isfinite(fr.policies_value).sum(axis=1)
        assert np.all(kept == np.minimum(fr.n_policies, MAX_POLICIES))
        # the selected policy starts at the cycle's start state
        assert np.allclose(fr.selected_xy[:, 0], fr.start[:, :2], atol=1e-3)
    ev = read_frames(d / "eval" / "frames.h5")
    assert np.all(np.isfinite(ev.human_xy)) and np.all(np.isfinite(ev.distance))


def test_render_writes_one_frame_per_cycle_with_the_policies_drawn(highway_run, capsys):
    import imageio.v2 as imageio

    from drive_irl.viz.render import FrameDrawer, load_run

    d, cfg = highway_run
    # the same last frame without policies (values blanked): what the other elements alone score
    blank = {}
    for run in ("plan", "eval"):
        r = load_run(d / run)
        r.frames.policies_value[:] = np.nan
        drawer = FrameDrawer(r, cfg)
        blank[run] = _policy_pixels(drawer.draw(CYCLES - 1))
        drawer.close()
    for run in ("plan", "eval"):
        code, out, err = run_cli(["render", d / run, "--out", d / f"{run}.mp4", "--config", d / "p.toml"], capsys)
        assert code == 0, err
        r = imageio.get_reader(d / f"{run}.mp4")
        assert r.count_frames() == CYCLES
        img = r.get_data(CYCLES - 1)
        r.close()
        assert img.shape == (720, 960, 3)
        assert _policy_pixels(img) > blank[run] + 150, "the policy set must be visible in the frame"
    code, _, err = run_cli(["render", d / "plan", "--out", d / "x.avi"], capsys)
    assert code == 1 and "allowed: .mp4, .gif, .png" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(["render", d, "--out", d / "x.gif"], capsys)
    assert code == 1 and "frames.h5" in err and len(err.strip().splitlines()) == 1


def test_rerun_recording_reads_back_with_rerun(highway_run, capsys):
    rr = pytest.importorskip("rerun")
    d, _ = highway_run
    code, out, err = run_cli(["render", d / "eval", "--rerun", d / "e.rrd", "--config", d / "p.toml"], capsys)
    assert code == 0, err
    fr = read_frames(d / "eval" / "frames.h5")
    sid = fr.scenario[0]
    with rr.server.Server(datasets={"run": [str(d / "e.rrd")]}) as server:
        client = server.client()  # (the client must outlive the query)
        dataset = client.get_dataset("run")
        table = dataset.reader(index="cycle").to_pandas()
    assert sorted(table["cycle"].dropna().astype(int).tolist()) == list(range(CYCLES))
    rows = table.set_index("cycle").sort_index()
    strips = rows[f"/{sid}/policies:LineStrips2D:strips"]
    assert [len(s) for s in strips] == np.isfinite(fr.policies_value).sum(axis=1).tolist()
    speed = rows["/metrics/speed_mps:Scalars:scalars"].map(lambda v: float(np.ravel(v)[0])).to_numpy()
    assert np.allclose(speed, fr.start[:, 3], atol=1e-4)
    vehicles = rows[f"/{sid}/vehicles:LineStrips2D:strips"]
    assert all(len(v) > 0 for v in vehicles), "the highway's other vehicles are in every cycle"


def _browser() -> str | None:
    import shutil

    return next((b for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)


@pytest.mark.skipif(_browser() is None, reason="no Chromium here (.ci/run installs Debian's chromium)")
def test_report_html_shows_its_figures_in_a_browser(highway_run, tmp_path):
    """evaluate's report.html, opened in headless Chromium: the figures (embedded, no file beside the page)
    are drawn; the same page without them shows far fewer coloured pixels."""
    import re
    import subprocess

    import imageio.v2 as imageio

    d, _ = highway_run
    page = (d / "eval" / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') >= 3 and "<table>" in page
    alone = tmp_path / "alone"  # the page moved away from its run folder: it must not need it
    alone.mkdir()
    (alone / "report.html").write_text(page)
    (alone / "bare.html").write_text(re.sub(r"<img[^>]*>", "", page))

    def coloured(name: str) -> int:
        shot = tmp_path / f"{name}.png"
        subprocess.run(
            [_browser(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
             f"--screenshot={shot}", "--window-size=1100,2400", (alone / f"{name}.html").as_uri()],
            check=True, capture_output=True, timeout=120,
        )  # fmt: skip
        img = imageio.imread(shot)[..., :3].astype(np.int16)
        return int(np.sum(np.ptp(img, axis=-1) > 60))  # saturated pixels: bars, curves, histograms

    with_figures, without = coloured("report"), coloured("bare")
    assert with_figures > 10_000 and with_figures > 20 * max(without, 1)


def test_weights_plot_scales_each_weight_by_its_feature():
    """A huge weight on a feature that is almost always zero takes a small share of the plot."""
    from drive_irl.irl.plots import cost_shares

    theta = np.array([1.0, 2.0, 2000.0])
    mean = np.array([1.0, 0.5, 1e-6])
    share = cost_shares(theta, mean)
    assert np.isclose(share.sum(), 1.0) and share[2] < 0.01 and np.isclose(share[0], share[1])


@pytest.mark.skipif(_browser() is None, reason="no Chromium here (.ci/run installs Debian's chromium)")
def test_every_figure_of_a_report_has_a_caption_in_the_browser(highway_run):
    """evaluate's report.html as Chromium renders it: every image sits in a <figure> with a caption of a
    sentence or more, and the page names the scenario and the command it came from."""
    import subprocess
    from html.parser import HTMLParser

    d, _ = highway_run
    dom = subprocess.run(
        [_browser(), "--headless", "--no-sandbox", "--disable-gpu", "--dump-dom",
         (d / "eval" / "report.html").as_uri()],
        check=True, capture_output=True, text=True, timeout=120,
    ).stdout  # fmt: skip

    class Figures(HTMLParser):
        def __init__(self):
            super().__init__()
            self.stack, self.images, self.captions, self.text = [], 0, [], None

        def handle_starttag(self, tag, attrs):
            if tag == "img":
                self.images += 1
                assert "figure" in self.stack, "an image outside a <figure>"
            elif tag == "figcaption":
                self.text = ""
            if tag not in ("img", "br", "meta"):
                self.stack.append(tag)

        def handle_endtag(self, tag):
            if tag == "figcaption":
                self.captions.append(self.text)
                self.text = None
            if self.stack and self.stack[-1] == tag:
                self.stack.pop()

        def handle_data(self, data):
            if self.text is not None:
                self.text += data

    p = Figures()
    p.feed(dom)
    assert p.images >= 4 and len(p.captions) == p.images, (p.images, p.captions)
    assert all(len(c.split()) >= 12 for c in p.captions), p.captions
    assert "command: drive-irl evaluate" in dom and "Scenario" in dom and "lower is better" in dom


def test_evaluation_figures_draw_distances_as_they_are(tmp_path, monkeypatch):
    """Nine reward functions and baselines with skewed distances (a spike far out): every distance axis starts
    at 0 m and shows nothing below it, no panel holds more than five series, legends sit outside the data, every
    axis is labelled, and every figure has a caption of its own."""
    import matplotlib.pyplot as plt

    from drive_irl.config import Weights
    from drive_irl.irl import plots
    from drive_irl.layout import FEATURE_NAMES

    rng = np.random.default_rng(0)
    names = [f"r{i}" for i in range(7)] + ["constant_velocity", "oracle"]
    res = {}
    for n in names:
        d = np.concatenate([rng.exponential(0.3, 60), [2.8, 2.8, 2.8]])
        res[n] = {"optimal_distance": d, "expected_distance": d + 0.1, "expected_expert_value": -d}
    ws = {n: Weights(tuple(np.abs(rng.normal(size=len(FEATURE_NAMES)))), name=n) for n in names[:7]}
    figs = []
    monkeypatch.setattr(plots, "save", lambda fig, path: figs.append((Path(path).name, fig)))
    files = plots.evaluation_figures(res, ws, tmp_path)
    assert [f.name for f in files] == [n for n, _ in figs]
    assert {n for n, _ in figs} == {"weights.png", "distance_cdf.png", "distance_over_cycles.png",
                                    "value_vs_distance.png"}  # fmt: skip
    for name, fig in figs:
        assert plots.caption(name) != Path(name).stem.replace("_", " "), name
        for ax in fig.axes:
            assert ax.get_xlabel() or ax.get_ylabel(), name
            assert len(ax.get_legend_handles_labels()[1]) <= plots.MAX_SERIES, name
            for label, lim in ((ax.get_xlabel(), ax.get_xlim()), (ax.get_ylabel(), ax.get_ylim())):
                if "[m]" in label:
                    assert lim[0] >= 0.0, (name, label, lim)
            for coll in ax.collections:  # bands and scatter: nothing below 0 m on a distance axis
                if "[m]" in ax.get_ylabel() and len(coll.get_paths()):
                    assert min(p.vertices[:, 1].min() for p in coll.get_paths()) >= 0.0, name
            leg = ax.get_legend()
            if leg is not None:
                box = leg.get_window_extent(fig.canvas.get_renderer())
                assert not box.overlaps(ax.get_window_extent(fig.canvas.get_renderer())), name
        plt.close(fig)
    q = plots.running_quantiles(np.array([0.0, 0.0, 5.0, 0.0, 0.0]), 3)
    assert q.min() >= 0.0 and q.max() <= 5.0
