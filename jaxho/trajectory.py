"""Reference trajectories: minimum-jerk positions (Flash & Hogan) and minimum-jerk-timed SLERP orientations.

Used to build DMP training targets (Section III-E of the handover paper). Functions evaluated at arbitrary
times (``*_at``) are vmappable with traced durations; the sampled versions need a concrete duration because
they return ``round(T / dt) + 1`` samples.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxho import quat
from jaxho._checks import finite_at_least

Array = jnp.ndarray


def minimum_jerk_profile(s: Array) -> Array:
    """Normalised minimum-jerk profile 10s³ − 15s⁴ + 6s⁵ for s clipped to [0, 1]: same shape as s."""
    s = jnp.clip(s, 0.0, 1.0)
    return s**3 * (10.0 + s * (-15.0 + 6.0 * s))


def minimum_jerk_at(y0: Array, y1: Array, T: Array, t: Array) -> Array:
    """Minimum-jerk path from y0 to y1 (…, d) of duration T, at times t (n,): (n, …, d); holds y1 after T."""
    y0, y1, t = jnp.asarray(y0), jnp.asarray(y1), jnp.asarray(t)
    s = minimum_jerk_profile(t / T)
    s = s.reshape(s.shape + (1,) * jnp.ndim(y0))
    return y0 + (y1 - y0) * s


def _n_samples(T, dt) -> int:
    T, dt = finite_at_least("T", T, 0.0, strict=True), finite_at_least("dt", dt, 0.0, strict=True)  # seconds
    return int(round(T / dt)) + 1


def minimum_jerk(y0: Array, y1: Array, T: float, dt: float) -> Array:
    """Minimum-jerk trajectory sampled every dt from 0 to T: (round(T/dt) + 1, d)."""
    n = _n_samples(T, dt)
    return minimum_jerk_at(jnp.asarray(y0), jnp.asarray(y1), T, jnp.arange(n) * dt)


def slerp_minimum_jerk_at(q0: Array, q1: Array, T: Array, t: Array) -> Array:
    """SLERP from q0 to q1 (4,) along the shortest path, timed by the minimum-jerk profile: (n, 4)."""
    s = minimum_jerk_profile(jnp.asarray(t) / T)
    return quat.slerp(q0, q1, s)


def slerp_minimum_jerk(q0: Array, q1: Array, T: float, dt: float) -> Array:
    """Minimum-jerk-timed SLERP sampled every dt from 0 to T: (round(T/dt) + 1, 4)."""
    n = _n_samples(T, dt)
    return slerp_minimum_jerk_at(jnp.asarray(q0), jnp.asarray(q1), T, jnp.arange(n) * dt)


__all__ = ["minimum_jerk_profile", "minimum_jerk_at", "minimum_jerk", "slerp_minimum_jerk_at", "slerp_minimum_jerk"]
