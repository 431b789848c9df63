"""Twin of kernels/sampling.py: the stratified, counter-based action sampler, float32."""

from __future__ import annotations

import numpy as np

from .rng import GOLDEN, U32, pcg_hash, unit_float

f32 = np.float32
STEADY_TIE = 1.0e-3  # kernels.sampling.STEADY_TIE


def ordered_range(lo, hi):
    m = f32(0.5) * (lo + hi)
    bad = lo > hi
    return np.where(bad, m, lo), np.where(bad, m, hi)


def stratum_value(lo, hi, i, n: int, u):
    """Twin of kernels.sampling.stratum_value; i: integer stratum indices."""
    return lo + (i.astype(f32) + u) / f32(n) * (hi - lo)


def steady_stratum(lo, hi, s, n: int):
    """Twin of kernels.sampling.steady_stratum."""
    with np.errstate(divide="ignore", invalid="ignore"):
        i = np.floor((s - lo) / (hi - lo) * f32(n) + f32(STEADY_TIE))
    return np.where(hi > lo, np.clip(np.nan_to_num(i), 0, n - 1), 0).astype(np.int64)


def sample_actions(v0, a0, d0, parent, layer, cycle, p) -> tuple[np.ndarray, np.ndarray]:
    """(P,) parent states -> (P, A) end accelerations and wheel angles (method.md section 2)."""
    A = p.n_actions
    action = np.arange(A, dtype=np.int64)[None, :]
    pid = (parent[:, None].astype(np.int64) * A + action).astype(U32)
    h = pcg_hash(U32(p.seed) ^ pcg_hash(U32(cycle) ^ pcg_hash(U32(layer) ^ pcg_hash(pid))))
    u_lon = unit_float(pcg_hash(h))
    u_lat = unit_float(pcg_hash(h ^ GOLDEN))
    i_lon = action // p.n_lat
    i_lat = action % p.n_lat
    v0, a0, d0 = v0[:, None], a0[:, None], d0[:, None]
    L = f32(p.wheelbase)
    alat0 = v0 * v0 * np.tan(d0) / L
    fr = np.sqrt(np.maximum(f32(p.a_fric) * f32(p.a_fric) - alat0 * alat0, f32(0.0)))
    lo, hi = ordered_range(
        np.maximum(np.maximum(f32(p.a_min), a0 - f32(p.dj)), -fr),
        np.minimum(np.minimum(f32(p.a_max), a0 + f32(p.dj)), fr),
    )
    a1 = stratum_value(lo, hi, i_lon, p.n_lon, u_lon)
    steady = i_lon == steady_stratum(lo, hi, np.clip(f32(0.0), lo, hi), p.n_lon)
    a_s = np.clip(f32(0.0), lo, hi)
    bound = np.minimum(f32(p.delta_max), np.arctan(L * f32(p.a_lat_max) / np.maximum(v0 * v0, f32(1e-3))))
    lo, hi = ordered_range(np.maximum(-bound, d0 - f32(p.dd)), np.minimum(bound, d0 + f32(p.dd)))
    d1 = stratum_value(lo, hi, i_lat, p.n_lat, u_lat)
    d_s = np.clip(d0, lo, hi)
    steady &= i_lat == steady_stratum(lo, hi, d_s, p.n_lat)  # the steady action, exactly (kernels.sampling)
    a1 = np.where(steady, a_s, a1)
    d1 = np.where(steady, d_s, d1)
    return a1.astype(f32), d1.astype(f32)
