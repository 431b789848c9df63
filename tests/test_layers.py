"""The package structure: every import goes to the same or a lower layer (so no cycle between packages), no
package holds more than a quarter of the code, and nothing below the CLI imports typer."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# lowest first: the base modules of drive_irl itself, then each subpackage (folder) in order
LAYERS = ("drive_irl", "world", "rewards", "kernels", "planner_warp", "irl", "viz", "experiments", "benchmarks", "cli")


def package_files() -> dict[str, list[Path]]:
    out = {"drive_irl": sorted((ROOT / "drive_irl").glob("*.py"))}
    for layer in LAYERS[1:]:
        out[layer] = sorted((ROOT / layer).rglob("*.py"))
    return out


def imported_layers(path: Path, layer: str) -> set[tuple[str, str]]:
    """(layer, module) of every drive_irl import in ``path``; relative imports stay in ``layer``."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                rel = path.relative_to(ROOT / (layer if layer != "drive_irl" else "drive_irl")).parts
                up = len(rel) - node.level  # folders left after going up
                if layer != "drive_irl" and up < 0:
                    raise AssertionError(f"{path}: relative import leaves its package")
                continue
            names = [node.module or ""]
            if node.module == "drive_irl":
                names = [f"drive_irl.{a.name}" for a in node.names]
        for n in names:
            parts = n.split(".")
            if parts[0] in LAYERS[1:] or parts[0] == "typer":
                found.add((parts[0], n))  # a bare top-level import (not through drive_irl) or typer
            elif parts[0] == "drive_irl":
                sub = parts[1] if len(parts) > 1 else ""
                found.add((sub if sub in LAYERS else "drive_irl", n))
    return found


def test_imports_go_down_the_layers_only():
    rank = {name: i for i, name in enumerate(LAYERS)}
    bad = []
    for layer, files in package_files().items():
        for f in files:
            for target, module in imported_layers(f, layer):
                if target == "typer":
                    if layer != "cli":
                        bad.append(f"{f.relative_to(ROOT)} imports typer")
                elif not module.startswith("drive_irl"):
                    bad.append(f"{f.relative_to(ROOT)} imports {module} (not as drive_irl.{module})")
                elif rank[target] > rank[layer]:
                    bad.append(f"{f.relative_to(ROOT)} ({layer}) imports {module} ({target}, a higher layer)")
    assert not bad, "\n".join(bad)


def test_world_and_base_do_not_import_warp():
    for layer in ("drive_irl", "world"):
        for f in package_files()[layer]:
            mods = {n.split(".")[0] for n in _all_imports(f)}
            assert "warp" not in mods, f"{f.relative_to(ROOT)} imports warp"


def test_no_package_holds_more_than_a_quarter_of_the_code():
    lines = {layer: sum(_code_lines(f) for f in files) for layer, files in package_files().items()}
    total = sum(lines.values())
    largest = max(lines, key=lines.get)
    assert lines[largest] < 0.25 * total, f"{largest}: {lines[largest]} of {total} lines"


def _all_imports(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            out.append(node.module or "")
    return out


def _code_lines(path: Path) -> int:
    return sum(1 for line in path.read_text().splitlines() if line.strip() and not line.strip().startswith("#"))
