"""Dataset manifests: named splits (train, validation, test) of CommonRoad files per location, a cross-location
entry, and a SHA-256 checksum of every file (format: docs/formats.md, the default: configs/ngsim.toml).

A file belongs to one split only: the NGSIM files of one map are disjoint time windows (no moving car of one
drives the path of a car of another at the same speeds, checked for US-101 map 10 and Lankershim map 2), so
splitting by file keeps the cars of the splits apart. A manifest that lists a file in two splits, has a pattern
that matches nothing, or a file whose checksum differs is refused."""

from __future__ import annotations

import fnmatch
import hashlib
import lzma
import re
import tarfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from drive_irl.errors import InputError
from drive_irl.names import check_name

SPLITS = ("train", "validation", "test")


@dataclass(frozen=True)
class Manifest:
    path: Path
    source: Path
    """the archive (.tar.xz) or folder holding the files"""
    locations: dict[str, dict[str, list[str]]]
    """location -> split -> file names (sorted naturally)"""
    cross: dict[str, dict] = field(default_factory=dict)
    """name -> {"train": location, "test": [file names]}"""
    checksums: dict[str, str] = field(default_factory=dict)
    index: dict[str, str | Path] = field(default_factory=dict)
    """the source's files by name (source_files), listed once: listing a .tar.xz decompresses all of it"""

    def check_locations(self, names) -> None:
        """An InputError (flag --location) for a name that is no location of the manifest."""
        for n in names or ():
            if n not in self.locations:
                raise InputError(
                    f"unknown location {n!r}; the manifest has {', '.join(self.locations)}", key="--location"
                )


def natural_key(name: str) -> list:
    """Sort key that orders numbers by value (US101-2 before US101-10)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def source_files(source: Path) -> dict[str, str | Path]:
    """The XML files of a folder (searched recursively) or a .tar.xz archive, by file name; for a folder of
    imported scenario JSON, their source XML names."""
    if source.is_dir():
        xml = {p.name: p for p in source.rglob("*.xml")}
        return xml or {p.stem + ".xml": p for p in source.rglob("*.json")}
    if not source.is_file():
        raise InputError(
            "dataset source not found (a folder of CommonRoad XML or imported JSON, or a .tar.xz archive; relative "
            "to the current folder); pass --data",
            source,
        )
    try:
        with tarfile.open(source) as tf:
            return {Path(m.name).name: m.name for m in tf.getmembers() if m.isfile() and m.name.endswith(".xml")}
    except (tarfile.TarError, OSError, EOFError):
        raise InputError("not a readable .tar.xz archive (nor a folder)", source) from None


def read_manifest(path: str | Path, source: str | Path | None = None) -> Manifest:
    """Read and check a manifest; ``source`` overrides its [dataset] source (relative paths: from the current
    folder)."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            d = tomllib.load(f)
    except FileNotFoundError:
        raise InputError("manifest not found", p) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError) as e:
        raise InputError(f"not a readable TOML file: {e}", p) from None
    for table in ("dataset", "locations", "cross", "checksums"):
        if not isinstance(d.get(table, {}), dict):
            raise InputError(f"{table} must be a table ([{table}] ...), got {type(d[table]).__name__}", p)
    raw = str(d.get("dataset", {}).get("source", "")) if source is None else str(source)
    if not raw.strip():
        raise InputError("[dataset] source is missing or empty (or pass --data)", p)
    src = Path(raw)
    index = source_files(src)
    names = sorted(index, key=natural_key)

    def expand(patterns, where: str) -> list[str]:
        if isinstance(patterns, str):
            patterns = [patterns]
        if not isinstance(patterns, list) or not all(isinstance(x, str) for x in patterns):
            raise InputError(f"{where}: a list of file names or globs", p)
        out = []
        for pat in patterns:
            hit = [n for n in names if fnmatch.fnmatch(n, pat) or fnmatch.fnmatch(n, pat + ".xml")]
            if not hit:
                raise InputError(f"{where}: {pat!r} matches no file of {src}", p)
            out += [h for h in hit if h not in out]
        return out

    locations: dict[str, dict[str, list[str]]] = {}
    for loc, splits in (d.get("locations") or {}).items():
        check_name(loc, "location", p, f"[locations.{str(loc)[:60]}]")
        if not isinstance(splits, dict) or set(splits) - set(SPLITS) or not {"train", "test"} <= set(splits):
            raise InputError(f"[locations.{loc}]: needs train and test (and may have validation), nothing else", p)
        locations[loc] = {k: expand(splits[k], f"[locations.{loc}] {k}") for k in SPLITS if k in splits}
        seen: dict[str, str] = {}
        for k, files in locations[loc].items():
            for f in files:
                if f in seen:
                    raise InputError(f"[locations.{loc}]: {f} is in both {seen[f]} and {k}", p)
                seen[f] = k
    if not locations:
        raise InputError("no [locations.NAME] table", p)
    cross = {}
    for name, c in (d.get("cross") or {}).items():
        check_name(name, "cross entry", p, f"[cross.{str(name)[:60]}]")
        if not isinstance(c, dict) or c.get("train") not in locations or "test" not in c:
            raise InputError(f"[cross.{name}]: train = a location of [locations], test = files or globs", p)
        test = expand(c["test"], f"[cross.{name}] test")
        used = {f for split in locations[c["train"]].values() for f in split}
        both = sorted(set(test) & used)
        if both:
            raise InputError(f"[cross.{name}]: {both[0]} is also in location {c['train']}", p)
        cross[name] = {"train": c["train"], "test": test}
    sums = d.get("checksums") or {}
    if not isinstance(sums, dict) or not all(isinstance(v, str) for v in sums.values()):
        raise InputError("[checksums]: file name = sha256 hex digest", p)
    return Manifest(p, src, locations, cross, dict(sums), index)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _member_bytes(ref, tf, source) -> bytes:
    """A file of the source (a path, or a member of the open archive ``tf``), its size checked before it is read;
    a damaged archive is one line naming it."""
    from drive_irl.numbers import FILE_MAX_BYTES, check_size

    if isinstance(ref, Path):
        check_size(ref, "commonroad")
        return ref.read_bytes()
    try:
        info = tf.getmember(ref)
        if info.size > FILE_MAX_BYTES["archive member"]:
            raise InputError(f"member {ref} holds {info.size >> 20} MiB, larger than any CommonRoad file read", source)
        return tf.extractfile(info).read()
    except (tarfile.TarError, OSError, EOFError, lzma.LZMAError) as e:
        raise InputError(f"damaged archive: {ref}: {e}", source) from None


def manifest_toml(source: str | Path, location: str, splits: dict[str, list[str]]) -> str:
    """A manifest of one location over ``source`` (as given: relative paths are read from the current folder):
    its splits (file names or globs, each matching some file) and the SHA-256 of every file they match (of an
    imported JSON: of the XML it came from). Checked as any manifest is by :func:`read_manifest`."""
    import json

    from drive_irl.world.scenario import read_scenario

    src = Path(source)
    index = source_files(src)
    names = sorted(index, key=natural_key)
    lines = ["[dataset]", f"source = {json.dumps(str(src))}", "", f"[locations.{location}]"]
    used: list[str] = []
    for split, patterns in splits.items():
        if not patterns:
            continue
        for pat in patterns:
            hit = [n for n in names if fnmatch.fnmatch(n, pat) or fnmatch.fnmatch(n, pat + ".xml")]
            if not hit:
                raise InputError(f"--{split} {pat!r} matches no file of {src}")
            used += [h for h in hit if h not in used]
        lines.append(f"{split} = [{', '.join(json.dumps(x) for x in patterns)}]")
    lines += ["", "[checksums]"]
    tf = tarfile.open(src) if not src.is_dir() else None
    try:
        for name in sorted(used, key=natural_key):
            ref = index[name]
            if isinstance(ref, Path) and ref.suffix == ".json":
                digest = read_scenario(ref).meta.get("source_sha256", "")
                if not digest:
                    raise InputError("imported scenario without meta.source_sha256 (import it again)", ref)
            else:
                digest = sha256(_member_bytes(ref, tf, src))
            lines.append(f"{json.dumps(name)} = {json.dumps(digest)}")
    finally:
        if tf is not None:
            tf.close()
    return "\n".join(lines) + "\n"


def scenarios(m: Manifest, files: list[str], workdir: Path, min_duration_s: float) -> list[Path]:
    """Scenario JSON of ``files``, each checked against its checksum: imported from the source's XML into workdir
    (kept there for the next run), or taken from a source folder of imported JSON, whose ``source_sha256`` (the
    XML it was imported from) must match. An InputError names a file whose content differs or that has no
    checksum."""
    from drive_irl.world.commonroad_import import import_commonroad
    from drive_irl.world.scenario import read_scenario, write_scenario

    where = m.index
    workdir.mkdir(parents=True, exist_ok=True)
    tf = tarfile.open(m.source) if not m.source.is_dir() else None
    try:
        out = []
        for name in files:
            want = m.checksums.get(name)
            if want is None:
                raise InputError(f"{name} has no checksum in [checksums]", m.path)
            ref = where[name]
            if isinstance(ref, Path) and ref.suffix == ".json":
                got = read_scenario(ref).meta.get("source_sha256", "")
                if got != want:
                    raise InputError(f"imported from other content than the manifest's {name} (sha256 {got[:12]})", ref)
                out.append(ref)
                continue
            data = _member_bytes(ref, tf, m.source)
            if sha256(data) != want:
                raise InputError(
                    f"{name} differs from the manifest's checksum (sha256 {sha256(data)[:12]}...)", m.source
                )
            j = workdir / (Path(name).stem + ".json")
            if not (j.is_file() and read_scenario(j).meta.get("source_sha256") == want):
                x = workdir / name
                x.write_bytes(data)
                write_scenario(import_commonroad(x, min_duration_s), j)
                x.unlink()
            out.append(j)
        return out
    finally:
        if tf is not None:
            tf.close()
