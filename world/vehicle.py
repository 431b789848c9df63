"""NumPy twin of kernels/vehicle.py: the kinematic single-track model and the action profiles."""

from __future__ import annotations

import math

import numpy as np

from .trig import sin_cos

f32 = np.float32


def smoothstep(u):
    return u * u * (3.0 - 2.0 * u)


def smoothstep_rate(u):
    return 6.0 * u * (1.0 - u)


def profile_speed(v0, a0, a1, big_t, tau, u=None):
    u = tau / big_t if u is None else u
    return v0 + a0 * tau + (a1 - a0) * big_t * (u * u * u - 0.5 * u * u * u * u)


def bicycle_step(x, y, yaw, v_mid, delta_mid, wheelbase, dt):
    """Midpoint rule; works on scalars or arrays of any float dtype. Scalars are stepped on Python floats, without
    numpy scalars (math's cosine and sine gave numpy's values to the last bit on 50,000 random angles; its
    tangent did not, so that one stays numpy's)."""
    if isinstance(yaw, float) and isinstance(delta_mid, float):
        cos, sin, tan = math.cos, math.sin, float(np.tan(delta_mid))
    else:
        cos, sin, tan = np.cos, np.sin, np.tan(delta_mid)
    yaw_rate = v_mid * tan / wheelbase
    yaw_mid = yaw + 0.5 * dt * yaw_rate
    return x + v_mid * cos(yaw_mid) * dt, y + v_mid * sin(yaw_mid) * dt, yaw + yaw_rate * dt


def bicycle_step_f32(x, y, yaw, v_mid, delta_mid, wheelbase, dt):
    """Twin of the kernel's midpoint step (float32 arrays): tangent, sine and cosine from drive_irl.world.trig."""
    sd, cd = sin_cos(delta_mid)
    yaw_rate = v_mid * sd / (cd * wheelbase)
    yaw_mid = yaw + np.float32(0.5) * dt * yaw_rate
    sy, cy = sin_cos(yaw_mid)
    return x + v_mid * cy * dt, y + v_mid * sy * dt, yaw + yaw_rate * dt


def integrate_transition(
    state: dict, a1: float, d1: float, big_t: float, substeps: int, wheelbase: float, until: float | None = None
) -> dict[str, np.ndarray]:
    """Sub-step states of one transition from ``state`` (x, y, yaw, v, a, delta) with end values (a1, d1).

    Same rules as the expansion kernel: speed never below 0, stop and hold (a = 0 once stopped).
    Returns arrays (substeps + 1,) including the start; ``until`` [s] cuts the transition short (MPC)."""
    dt = big_t / substeps
    x, y, yaw = float(state["x"]), float(state["y"]), float(state["yaw"])
    v0, a0, d0 = float(state["v"]), float(state["a"]), float(state["delta"])
    rows = [(x, y, yaw, v0, a0, d0, 0.0)]
    stopped = False
    n = substeps if until is None else max(1, int(round(until / dt)))
    for k in range(n):
        tau_m = (k + 0.5) * dt
        v_m = 0.0 if stopped else max(profile_speed(v0, a0, a1, big_t, tau_m), 0.0)
        d_m = d0 + (d1 - d0) * smoothstep(tau_m / big_t)
        x, y, yaw = bicycle_step(x, y, yaw, v_m, d_m, wheelbase, dt)
        tau = (k + 1) * dt
        u = min(tau / big_t, 1.0)
        v = profile_speed(v0, a0, a1, big_t, tau)
        if stopped or v <= 0.0:
            stopped = True
            v, a = 0.0, 0.0
        else:
            a = a0 + (a1 - a0) * smoothstep(u)
        rows.append((x, y, yaw, v, a, d0 + (d1 - d0) * smoothstep(u), tau))
    cols = np.ascontiguousarray(np.array(rows, dtype=np.float64).T)
    return dict(zip(("x", "y", "yaw", "v", "a", "delta", "t"), cols, strict=True))
