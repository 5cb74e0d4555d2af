"""Reference trajectories: minimum-jerk positions (Flash & Hogan) and minimum-jerk-timed SLERP orientations.

Used to build DMP training targets (Section III-E of the handover paper). Functions evaluated at arbitrary
times (``*_at``) are vmappable with traced durations; the sampled versions need a concrete duration because
they return ``round(T / dt) + 1`` samples.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxho import quat
from jaxho._checks import finite_at_least, is_concrete

Array = jnp.ndarray


def minimum_jerk_profile(s: Array) -> Array:
    """Normalised minimum-jerk profile 10s³ − 15s⁴ + 6s⁵ for s clipped to [0, 1]: same shape as s."""
    s = jnp.clip(s, 0.0, 1.0)
    return s**3 * (10.0 + s * (-15.0 + 6.0 * s))


def minimum_jerk_at(y0: Array, y1: Array, T: Array, t: Array) -> Array:
    """Minimum-jerk path from y0 to y1 (…, d) of duration T, at times t (n,): (n, …, d); holds y1 after T.

    A concrete T must be a finite number > 0 (ValueError naming ``T``); it is used as a Python float, so float32
    endpoints give float32 results under x64 too."""
    y0, y1, t = jnp.asarray(y0), jnp.asarray(y1), jnp.asarray(t)
    s = minimum_jerk_profile(t / _duration(T))
    s = s.reshape(s.shape + (1,) * jnp.ndim(y0))
    return y0 + (y1 - y0) * s


def _duration(T):
    """A concrete T checked (finite, > 0) and made a Python float (weakly typed); a traced T as it is."""
    return finite_at_least("T", T, 0.0, strict=True) if is_concrete(T) and jnp.ndim(T) == 0 else T


def _times(T, dt, dtype):
    """(T, sample times (round(T/dt) + 1,) in ``dtype``) of a sampled trajectory; T and dt concrete, seconds."""
    T, dt = finite_at_least("T", T, 0.0, strict=True), finite_at_least("dt", dt, 0.0, strict=True)
    n = int(round(T / dt)) + 1
    return T, jnp.arange(n, dtype=dtype) * dt


def _float_dtype(a):
    a = jnp.asarray(a)
    return a.dtype if jnp.issubdtype(a.dtype, jnp.floating) else jnp.result_type(float)


def minimum_jerk(y0: Array, y1: Array, T: float, dt: float) -> Array:
    """Minimum-jerk trajectory sampled every dt from 0 to T: (round(T/dt) + 1, d), in y0's float dtype."""
    T, t = _times(T, dt, _float_dtype(y0))
    return minimum_jerk_at(jnp.asarray(y0), jnp.asarray(y1), T, t)


def slerp_minimum_jerk_at(q0: Array, q1: Array, T: Array, t: Array) -> Array:
    """SLERP from q0 to q1 (4,) along the shortest path, timed by the minimum-jerk profile: (n, 4); T as in
    :func:`minimum_jerk_at`."""
    s = minimum_jerk_profile(jnp.asarray(t) / _duration(T))
    return quat.slerp(q0, q1, s)


def slerp_minimum_jerk(q0: Array, q1: Array, T: float, dt: float) -> Array:
    """Minimum-jerk-timed SLERP sampled every dt from 0 to T: (round(T/dt) + 1, 4), in q0's float dtype."""
    T, t = _times(T, dt, _float_dtype(q0))
    return slerp_minimum_jerk_at(jnp.asarray(q0), jnp.asarray(q1), T, t)


__all__ = ["minimum_jerk_profile", "minimum_jerk_at", "minimum_jerk", "slerp_minimum_jerk_at", "slerp_minimum_jerk"]
