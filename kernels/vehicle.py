"""Kinematic single-track vehicle and the polynomial action profiles (method.md section 2).

Twins: drive_irl.world.vehicle (NumPy)."""

import warp as wp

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
