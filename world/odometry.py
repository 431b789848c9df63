"""Human odometry: a time series of vehicle states, with CSV I/O, validation and interpolation."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drive_irl.config import VehicleConfig
from drive_irl.errors import InputError
from drive_irl.numbers import COORD_MAX_M, check_size

WHEELBASE_M = VehicleConfig().wheelbase_m  # [m] wheel angles derived from odometry use the vehicle's default

REQUIRED_COLUMNS = ("t", "x", "y", "yaw", "v")
OPTIONAL_COLUMNS = ("a", "delta")
MIN_ROWS = 2


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class Odometry:
    """A recorded drive; all arrays (n,) float64, times strictly increasing."""

    t: np.ndarray
    """[s] times"""
    x: np.ndarray
    """[m]"""
    y: np.ndarray
    """[m]"""
    yaw: np.ndarray
    """[rad] heading"""
    v: np.ndarray
    """[m/s] speed (>= 0)"""
    a: np.ndarray | None = None
    """[m/s^2] longitudinal acceleration, where known"""
    delta: np.ndarray | None = None
    """[rad] wheel angle, where known"""

    @staticmethod
    def from_columns(
        cols: dict[str, object], source: object = "<odometry>", wheelbase_m: float = WHEELBASE_M
    ) -> Odometry:
        """Validate columns (lists or arrays) and build an Odometry; derive a and delta when absent."""
        missing = [c for c in REQUIRED_COLUMNS if c not in cols or cols[c] is None]
        if missing:
            raise InputError(f"missing column(s) {', '.join(missing)}; required: {', '.join(REQUIRED_COLUMNS)}", source)
        arrs: dict[str, np.ndarray] = {}
        for name in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
            if name not in cols or cols[name] is None:
                continue
            try:
                arr = np.asarray(cols[name], dtype=np.float64)
            except (TypeError, ValueError):
                raise InputError("column holds non-numeric values", source, name) from None
            if arr.ndim != 1:
                raise InputError("column must be one-dimensional", source, name)
            if not np.all(np.isfinite(arr)):
                bad = int(np.flatnonzero(~np.isfinite(arr))[0])
                raise InputError(f"NaN or infinite value at row {bad + 1}", source, name)
            if np.any(np.abs(arr) > COORD_MAX_M):  # no time, position, angle or speed is this large
                bad = int(np.flatnonzero(np.abs(arr) > COORD_MAX_M)[0])
                raise InputError(f"value beyond {COORD_MAX_M:g} at row {bad + 1}", source, name)
            arrs[name] = arr
        n = len(arrs["t"])
        for name, arr in arrs.items():
            if len(arr) != n:
                raise InputError(f"has {len(arr)} rows, column t has {n}", source, name)
        if n < MIN_ROWS:
            raise InputError(f"too few rows ({n}); at least {MIN_ROWS} are needed", source)
        dt = np.diff(arrs["t"])
        if np.any(dt == 0):
            i = int(np.flatnonzero(dt == 0)[0])
            raise InputError(f"duplicate time {arrs['t'][i]} at rows {i + 1} and {i + 2}", source, "t")
        if np.any(dt < 0):
            i = int(np.flatnonzero(dt < 0)[0])
            raise InputError(f"times are not sorted: {arrs['t'][i]} then {arrs['t'][i + 1]} (row {i + 2})", source, "t")
        if np.any(arrs["v"] < 0):
            raise InputError("speed must be >= 0", source, "v")
        yaw = np.unwrap(arrs["yaw"])
        a = arrs.get("a")
        if a is None:
            a = np.gradient(arrs["v"], arrs["t"]) if n >= 3 else np.zeros(n)
        delta = arrs.get("delta")
        if delta is None:
            yaw_rate = np.gradient(yaw, arrs["t"]) if n >= 3 else np.zeros(n)
            delta = np.arctan(wheelbase_m * yaw_rate / np.maximum(arrs["v"], 1.0))
        return Odometry(arrs["t"], arrs["x"], arrs["y"], yaw, arrs["v"], a, delta)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    def __len__(self) -> int:
        return len(self.t)

    def at(
        self, times: np.ndarray | float, keys: tuple[str, ...] = ("x", "y", "yaw", "v", "a", "delta")
    ) -> dict[str, np.ndarray]:
        """Linear interpolation at any time(s) within the record (yaw unwrapped); raises outside it."""
        tq = np.atleast_1d(np.asarray(times, dtype=np.float64))
        eps = 1e-9
        if tq.min() < self.t[0] - eps or tq.max() > self.t[-1] + eps:
            raise InputError(
                f"time {tq.min():.3f}..{tq.max():.3f} s is outside the record {self.t[0]:.3f}..{self.t[-1]:.3f} s"
            )
        out = {"t": tq}
        for name in keys:
            out[name] = np.interp(tq, self.t, getattr(self, name))
        return out

    def to_columns(self) -> dict[str, list[float]]:
        cols = {n: getattr(self, n).tolist() for n in REQUIRED_COLUMNS}
        cols["a"] = self.a.tolist()
        cols["delta"] = self.delta.tolist()
        return cols

    def write_csv(self, path: str | Path) -> None:
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        with tmp.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
            for row in zip(self.t, self.x, self.y, self.yaw, self.v, self.a, self.delta, strict=True):
                w.writerow([f"{float(v):.6f}" for v in row])
        tmp.replace(p)


def read_odometry_csv(path: str | Path, wheelbase_m: float = WHEELBASE_M) -> Odometry:
    """Read a CSV with a header naming at least ``t,x,y,yaw,v`` (optionally ``a,delta``)."""
    p = Path(path)
    check_size(p, "odometry")
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError("file not found", p) from None
    except UnicodeDecodeError:
        raise InputError("not a text CSV file", p) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", p) from None
    return parse_odometry_csv(text, p, wheelbase_m)


def parse_odometry_csv(text: str, source: object = "<csv>", wheelbase_m: float = WHEELBASE_M) -> Odometry:
    rows = list(csv.reader(io.StringIO(text)))
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise InputError("empty file; expected a header t,x,y,yaw,v and rows", source)
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise InputError(f"duplicate column names in header {header}", source)
    cols: dict[str, list[float]] = {h: [] for h in header}
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise InputError(f"line {i} has {len(row)} fields, the header has {len(header)}", source)
        for h, cell in zip(header, row, strict=True):
            try:
                val = float(cell)
            except ValueError:
                raise InputError(f"line {i}: {cell!r} is not a number", source, h) from None
            if math.isnan(val) or math.isinf(val):
                raise InputError(f"line {i}: NaN or infinite value", source, h)
            cols[h].append(val)
    known = {c: cols[c] for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS if c in cols}
    for c in REQUIRED_COLUMNS:
        if c not in cols:
            raise InputError(f"missing column {c!r}; the header must name {','.join(REQUIRED_COLUMNS)}", source)
    return Odometry.from_columns(known, source, wheelbase_m)
