"""Kinematic single-track vehicle and the polynomial action profiles (method.md section 2).

Twins: drive_irl.world.vehicle (NumPy)."""

import warp as wp

from .layout import PlanParams
from .trig import sin_cos


@wp.func
def smoothstep(u: float) -> float:
    """S(u) = 3u^2 - 2u^3: S(0) = 0, S(1) = 1, S'(0) = S'(1) = 0."""
    return u * u * (3.0 - 2.0 * u)


@wp.func
def smoothstep_rate(u: float) -> float:
    """S'(u) = 6u(1 - u)."""
    return 6.0 * u * (1.0 - u)


@wp.func
def ordered_range(lo: float, hi: float) -> wp.vec2:
    """An empty range (lo > hi, when limits conflict) collapses to its midpoint."""
    if lo > hi:
        m = 0.5 * (lo + hi)
        return wp.vec2(m, m)
    return wp.vec2(lo, hi)


@wp.func
def action_box(v0: float, a0: float, d0: float, p: PlanParams) -> wp.vec4:
    """The feasible end values of a transition from speed v0 [m/s], acceleration a0 [m/s^2] and wheel angle d0
    [rad]: (a1 low, a1 high, delta1 low, delta1 high). Jerk reach and the friction circle bound a1; wheel-angle,
    steering-rate and lateral-acceleration limits bound delta1 (twin: planner_warp/reference/sampling.py)."""
    alat0 = v0 * v0 * wp.tan(d0) / p.wheelbase
    fr = wp.sqrt(wp.max(p.a_fric * p.a_fric - alat0 * alat0, 0.0))
    ar = ordered_range(wp.max(wp.max(p.a_min, a0 - p.dj), -fr), wp.min(wp.min(p.a_max, a0 + p.dj), fr))
    bound = wp.min(p.delta_max, wp.atan(p.wheelbase * p.a_lat_max / wp.max(v0 * v0, 1.0e-3)))
    dr = ordered_range(wp.max(-bound, d0 - p.dd), wp.min(bound, d0 + p.dd))
    return wp.vec4(ar[0], ar[1], dr[0], dr[1])


@wp.func
def profile_speed(v0: float, a0: float, a1: float, big_t: float, tau: float, u: float) -> float:
    """v(tau) = v0 + a0 tau + (a1 - a0) T (u^3 - u^4 / 2), u = tau / T (passed in, computed by the caller with a
    multiplication): the integral of a(tau) = a0 + (a1 - a0) S(u) (a quartic velocity profile, jerk 0 at both
    ends)."""
    return v0 + a0 * tau + (a1 - a0) * big_t * (u * u * u - 0.5 * u * u * u * u)


@wp.func
def bicycle_step(
    x: float, y: float, yaw: float, v_mid: float, delta_mid: float, wheelbase: float, dt: float
) -> wp.vec3:
    """One midpoint-rule sub-step of x' = v cos(yaw), y' = v sin(yaw), yaw' = v tan(delta) / L.

    Returns (x, y, yaw) after dt [s]; v_mid, delta_mid are the speed [m/s] and wheel angle [rad] at mid-step.
    Sines and cosines come from drive_irl.kernels.trig (the same float32 operations on every backend)."""
    sd = sin_cos(delta_mid)
    yaw_rate = v_mid * sd[0] / (sd[1] * wheelbase)
    yaw_mid = yaw + 0.5 * dt * yaw_rate
    sy = sin_cos(yaw_mid)
    return wp.vec3(x + v_mid * sy[1] * dt, y + v_mid * sy[0] * dt, yaw + yaw_rate * dt)


@wp.kernel(enable_backward=False)
def drive_constant(
    x0: float,
    y0: float,
    yaw0: float,
    v: float,
    delta: float,
    wheelbase: float,
    dt: float,
    steps: int,
    out: wp.array(dtype=wp.vec3),
):
    """Drive `steps` sub-steps at constant speed and wheel angle (tests of the vehicle model)."""
    p = wp.vec3(x0, y0, yaw0)
    for k in range(steps):
        p = bicycle_step(p[0], p[1], p[2], v, delta, wheelbase, dt)
        out[k] = p
