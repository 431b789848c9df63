"""report.html: a report.md as one self-contained page (its figures embedded), for reading in any browser or
sending on without the run folder."""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path

import markdown

STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.5em 0; }
figure { margin: 1.2em 0; }
figcaption { font-size: 0.9em; color: #444; max-width: 900px; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""
MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".gif": "image/gif", ".svg": "image/svg+xml"}


SAFE_HREF = re.compile(r"(?i)(https?://|mailto:|#)|[A-Za-z0-9_.-]+(\.html?|\.md|\.json|\.csv|\.toml)?(#.*)?$")
"""where a link of a report may point: the web, an anchor, or a file name beside the page (no folder, no scheme)"""


def md_escape(text: object) -> str:
    """A name (reward, scenario, folder, location) as literal Markdown text within a line: the characters that
    could open markup there (code, emphasis, a link or image, a table cell, a tag, an entity) backslash-escaped or
    written as entities, so the name shows as it is and builds nothing; other characters stay as they are, so
    report.md reads plainly."""
    s = re.sub(r"([\\`*\[\]|])", r"\\\1", str(text).replace("\n", " "))
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _figure(match: re.Match, folder: Path) -> str:
    """An <img> of the page: a figure file of the run folder (a relative path of plain names, an image suffix, no
    link out of the folder) as a data URI; anything else (an absolute path, a URL, a missing file) dropped, its alt
    text kept as text."""
    tag = match.group(0)
    src = re.search(r'\ssrc="([^"]*)"', tag)
    alt = re.search(r'\salt="([^"]*)"', tag)
    name = html.unescape(src.group(1)) if src else ""
    p = folder / name
    mime = MIME.get(Path(name).suffix.lower())
    part = r"[A-Za-z0-9][A-Za-z0-9_.+()-]*"
    inside = re.fullmatch(rf"{part}(/{part})*", name) is not None and ".." not in name.split("/")
    if not inside or mime is None or not p.is_file() or not p.resolve().is_relative_to(folder.resolve()):
        return f"<em>{alt.group(1) if alt else ''}</em>"
    data = base64.b64encode(p.read_bytes()).decode("ascii")
    return f'<img alt="{alt.group(1) if alt else ""}" src="data:{mime};base64,{data}">'


def _link(match: re.Match) -> str:
    href = html.unescape(match.group(2))
    return match.group(0) if SAFE_HREF.match(href) else f'{match.group(1)}"#"'


def _markdown_without_html():
    """A Markdown converter that reads raw HTML in the text as text (Python-Markdown's HTML block and inline
    patterns removed): a name that holds a tag shows as the tag's characters and never becomes one."""
    md = markdown.Markdown(extensions=["tables", "fenced_code"])
    md.preprocessors.deregister("html_block")
    md.inlinePatterns.deregister("html")
    return md


def _captioned(match: re.Match) -> str:
    """A paragraph of figures -> a <figure> each, its alt text as caption."""
    out = []
    for tag in re.findall(r"<img\b[^>]*>", match.group(1)):
        alt = re.search(r'\salt="([^"]*)"', tag)
        out.append(f"<figure>{tag}<figcaption>{alt.group(1) if alt else ''}</figcaption></figure>")
    return "\n".join(out)


def write_report(folder: str | Path, text: str) -> None:
    """``folder/report.md`` (atomically) and, beside it, the self-contained report.html."""
    md = Path(folder) / "report.md"
    tmp = md.with_name(md.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(md)
    write_html_report(md)


def write_html_report(md_path: str | Path) -> Path:
    """report.html beside ``md_path``: the Markdown (tables included) as HTML, every figure of the run folder as a
    data URI; written atomically. Returns its path. Raw HTML in the Markdown shows as text, images other than the
    run folder's figure files are dropped and links only point at the web, an anchor or a file beside the page, so
    no name that reaches the report (a reward, folder, scenario or location) can run a script or embed a file."""
    md_path = Path(md_path)
    text = md_path.read_text()
    title = next((ln.lstrip("# ").strip() for ln in text.splitlines() if ln.startswith("#")), md_path.stem)
    title = re.sub(r"\\(.)", r"\1", title)
    body = _markdown_without_html().convert(text)
    body = re.sub(r"<img\b[^>]*>", lambda m: _figure(m, md_path.parent), body)
    body = re.sub(r"<p>((?:<img\b[^>]*>\s*)+)</p>", _captioned, body)
    body = re.sub(r'(<a\b[^>]*?\shref=)"([^"]*)"', _link, body)
    page = (
        f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta http-equiv="Content-Security-Policy" content="default-src \'none\'; img-src data:; '
        f"style-src 'unsafe-inline'\">\n<title>{html.escape(html.unescape(title))}</title>\n"
        f"<style>{STYLE}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n"
    )
    out = md_path.with_suffix(".html")
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(page)
    tmp.replace(out)
    return out


def contacts(r: dict) -> str:
    """collisions / follower contacts of an evaluated reward function (empty without vehicles)."""
    return (
        f"{r['vehicle_collision_cycles']} / {r['follower_contact_cycles']}" if "vehicle_collision_cycles" in r else ""
    )


def reduction_rows(reductions: dict, groups: str = "demonstrations") -> list[str]:
    """A Markdown table of an evaluation's reductions with their 95 % intervals over ``groups``."""
    rows = [f"| reduction | vs | change | 95 % interval over {groups} | {groups} |", "|---|---|---|---|---|"]
    for n, r in reductions.items():
        lo, hi = r["optimal_distance_ci"]
        rows.append(
            f"| {md_escape(n)} | {md_escape(r['vs'])} | {-100 * r['optimal_distance']:+.0f} % "
            f"| {-100 * hi:+.0f} to {-100 * lo:+.0f} % "
            f"| {r['demonstrations']} |"
        )
    return rows


def metres(x: float | None) -> str:
    """A distance for a table: 3 decimals, '-' where there is none."""
    return "-" if x is None else f"{x:.3f}"


def along_across(r: dict) -> str:
    """The optimal policy's error along / across the human's heading for a table, '-' where there is none."""
    return f"{metres(r.get('mean_optimal_along'))} / {metres(r.get('mean_optimal_across'))}"


GLOSSARY = (
    "Terms: the *human* is the recorded drive of a demonstration; a reward's *distance* is the mean distance [m] "
    "between the path of the policy the planner picks under it (its *optimal policy*) and the human's path over "
    "the planning horizon, lower is better; the *closest policy* (oracle) is the policy of the same set nearest "
    "the human, the floor any reward could reach; *expert* is the hand-set reward (configs/weights/expert.toml), "
    "not the human; *random_SEED* a random one; *irl_X* the reward learned from the humans starting from X "
    "(*sit_X*: a situational model over irl_X, its weights set every cycle); *constant_velocity* and *ctrv* "
    "(constant turn rate and velocity) extrapolate the human's start state without a planner; *EVD* (expected "
    "value difference) compares the human's drive with the policy set's expected drive under the reward being "
    "learned, *ED* is the set's expected distance to the human."
)


def figure_markdown(rel: str | Path, text: str) -> str:
    """A figure of the run folder with its caption (the image's alt text, shown under it in report.html)."""
    return f"![{md_escape(text)}]({Path(rel).as_posix()})"


def evaluation_markdown(summary: dict, figures: list[Path], title: str, source: str = "") -> str:
    """report.md of ``drive-irl evaluate``: where it came from, every reward function and baseline, the
    reductions with their 95 % intervals, the figures with their captions."""
    from drive_irl.irl.plots import caption

    lines = [
        f"# {md_escape(title)}",
        "",
        *([md_escape(source), ""] if source else []),
        GLOSSARY,
        "",
        "| reward function or baseline | cycles | mean optimal distance [m] | std [m] "
        "| along / across the human's heading [m] | closest policy of its set [m] | collisions / follower contacts |",
        "|---|---|---|---|---|---|---|",
    ]
    for n, r in summary["reward_functions"].items():
        lines.append(
            f"| {md_escape(n)} | {r['cycles']} | {r['mean_optimal_distance']:.3f} | {r['std_optimal_distance']:.3f} "
            f"| {along_across(r)} | {metres(r.get('mean_closest_distance'))} | {contacts(r)} |"
        )
    if summary["reductions"]:
        lines += ["", *reduction_rows(summary["reductions"])]
    if summary.get("cycles_left_out"):
        lines += ["", f"{summary['cycles_left_out']} cycle(s) some reward function could not plan: left out for all."]
    lines.append("")
    lines += [figure_markdown(Path(f).name, caption(f)) for f in figures]
    return "\n".join(lines) + "\n"
