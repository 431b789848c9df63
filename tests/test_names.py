"""Names are data: a name that reaches a path is checked against one rule, a name that reaches report.html shows as
text (no script runs, no file from outside the run folder is embedded)."""

import base64
import json
import re
import shutil
import subprocess

import pytest

from drive_irl.errors import InputError
from drive_irl.names import check_name, is_name, safe_name
from drive_irl.viz.report import md_escape, write_report
from drive_irl.world.generators import make
from drive_irl.world.scenario import read_scenario, write_scenario

from .conftest import run_cli

HOSTILE = [
    "../../y",
    "/tmp/x",
    "a/b",
    ".hidden",
    "",
    "x" * 101,
    "a\x00b",
    "<script>alert(1)</script>",
    "![l](/etc/passwd.png)",
]


@pytest.mark.parametrize("name", HOSTILE)
def test_the_name_rule_refuses_paths_markup_and_empty_names(name):
    assert not is_name(name)
    with pytest.raises(InputError, match="is not a valid name"):
        check_name(name, "scenario id", "f.json", "id")
    s = safe_name(name)
    assert is_name(s) and "/" not in s and not s.startswith(".")


def test_the_name_rule_keeps_the_names_of_real_data_and_the_demo():
    for n in ("USA_US101-4_1_T-1", "DEU_Ffb-1_2_S-1", "random_7", "irl_expert", "curvy-3", "IRL(random)", "peachtree"):
        assert check_name(n, "name") == n and safe_name(n) == n


def test_a_scenario_id_that_is_a_path_is_refused_in_one_line_and_nothing_is_written(tmp_path, capsys):
    sc = make("straight", seed=1, length_m=120.0)
    write_scenario(sc, tmp_path / "ok.json")
    data = json.loads((tmp_path / "ok.json").read_text())
    for i, bad in enumerate(("../../y", "/tmp/x")):
        data["id"] = bad
        f = tmp_path / f"bad{i}.json"
        f.write_text(json.dumps(data))
        with pytest.raises(InputError, match="scenario id"):
            read_scenario(f)
        out = tmp_path / "run" / "eval"
        code, _, err = run_cli(["evaluate", "--scenario", f, "--weights", "expert", "--out", out], capsys)
        assert code == 1 and len(err.strip().splitlines()) == 1 and "scenario id" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad0.json", "bad1.json", "ok.json"]


def test_a_manifest_location_or_cross_name_that_is_a_path_is_refused(tmp_path):
    from drive_irl.experiments.dataset import read_manifest

    src = tmp_path / "xml"
    src.mkdir()
    (src / "a.xml").write_text("<commonRoad/>")
    (src / "b.xml").write_text("<commonRoad/>")
    ok = '[locations.ok]\ntrain = ["a"]\ntest = ["b"]\n'
    for table in (
        '[locations."../../z"]\ntrain = ["a"]\ntest = ["b"]\n',
        ok + '[cross."/abs"]\ntrain = "ok"\ntest = ["b"]\n',
    ):
        p = tmp_path / "m.toml"
        p.write_text(f'[dataset]\nsource = "{src}"\n\n{table}')
        with pytest.raises(InputError, match="is not a valid name"):
            read_manifest(p)


def test_a_reward_name_with_markup_is_refused_by_every_command_that_takes_weights(tmp_path, capsys):
    for name in ("<script>alert(1)</script>", "../w", "![l](/etc/x.png)"):
        code, _, err = run_cli(["evaluate", "--scenario", "x.json", "--weights", f"{name}=expert", "--out",
                                tmp_path / "o"], capsys)  # fmt: skip
        assert code in (1, 2) and len(err.strip().splitlines()) == 1 and "reward name" in err, err
    assert not (tmp_path / "o").exists()


def _hostile_report(tmp_path):
    """A run folder whose report.md carries hostile names the way a report builds them (escaped), and raw ones (as
    a hand-edited report.md might): a script, an image of a file outside the folder, a javascript: link."""
    outside = tmp_path / "secret.png"
    outside.write_bytes(b"\x89PNG\r\n\x1a\n" + b"SECRET-BYTES" * 20)
    run = tmp_path / "run"
    run.mkdir()
    (run / "own.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"OWN-FIGURE" * 20)
    names = ["<script>document.body.setAttribute('data-pwned','1')</script>", f"![l]({outside})"]
    text = "\n".join(
        [
            f"# {md_escape(names[0])}",
            "",
            "| reward | m |",
            "|---|---|",
            *(f"| {md_escape(n)} | 1.0 |" for n in names),
            "",
            names[0],
            "<img src=\"x\" onerror=\"document.body.setAttribute('data-pwned','2')\">",
            f"![outside]({outside})",
            "![outside](../secret.png)",
            "[click](javascript:document.body.setAttribute('data-pwned','3'))",
            "![own](own.png)",
        ]
    )
    write_report(run, text + "\n")
    return run, outside


def test_report_html_escapes_names_and_embeds_only_the_run_folders_figures(tmp_path):
    run, outside = _hostile_report(tmp_path)
    page = (run / "report.html").read_text()
    assert "<script" not in page and "onerror=" not in page.replace("&quot;", '"').split("<body>")[0]
    assert not re.search(r"<img[^>]*onerror", page) and 'href="javascript' not in page
    assert base64.b64encode(outside.read_bytes()).decode()[:40] not in page
    own = base64.b64encode((run / "own.png").read_bytes()).decode()
    assert own in page and page.count("data:image/png;base64,") == 1
    assert "&lt;script&gt;" in page, "the hostile name shows as text"
    md = (run / "report.md").read_text()
    assert "\\[l\\]" in md and "<script>" in md  # the raw line is kept in report.md, defused in the page


def _browser():
    return next((b for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)


@pytest.mark.skipif(_browser() is None, reason="no Chromium here (.ci/run installs Debian's chromium)")
def test_a_hostile_name_runs_no_script_in_a_browser(tmp_path):
    run, _ = _hostile_report(tmp_path)
    dom = subprocess.run(
        [_browser(), "--headless", "--no-sandbox", "--disable-gpu", "--dump-dom", (run / "report.html").as_uri()],
        check=True, capture_output=True, text=True, timeout=120,
    ).stdout  # fmt: skip
    assert "<body" in dom and "data-pwned=" not in dom.replace("'data-pwned',", "")
    assert "secret.png" not in re.findall(r'<img[^>]*src="([^"]*)"', dom)
