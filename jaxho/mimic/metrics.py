"""The paper's error measures (Eqs. 12-14) and task metrics (Table 3).

Eq. 12, position error of a trajectory (the paper calls it "average"; it is the root mean square):

    e_pos = [ (1/n) Σ_i |p_h,i − p_r,i|² ]^½

Eq. 13, quaternion error: e_quat = [ (1/n) Σ_i |Q_R,i − Q_B,i| ]^½, with the difference taken between the
nearer representatives (|q − p| and |q + p| describe the same rotation pair; the smaller is used), so
|Q_R − Q_B| = 2 sin(θ/4) with θ of Eq. 14.

Eq. 14, angle between two orientations: θ = 2 arccos |Q_R · Q_B| ∈ [0, π] (computed as
2 atan2(|vec(Q̄_R Q_B)|, |w|), accurate near 0).

Task metrics (Table 3) on an end-effector path p (T, 3) sampled every dt: start-mission time St (the first
time the speed exceeds ``v_start``), end-mission time Et (the time after which the speed stays below
``v_stop``), travel time Tt = Et − St and travel distance Td (path length between St and Et).

:func:`position_error`, :func:`quat_distance`, :func:`quaternion_error` and :func:`angle` are pure jnp
(jittable, vmappable) and accept leading batch dimensions where shapes say so. :func:`task_metrics` and
:func:`summary` are host-side reporting functions: task_metrics computes in NumPy (float64) and both return
Python floats, so neither can be jitted or vmapped.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxho import quat
from jaxho._checks import finite_at_least

__all__ = ["position_error", "quat_distance", "quaternion_error", "angle", "task_metrics", "summary"]


def _check(name, a, last):
    if a.shape[-1] != last:
        raise ValueError(f"{name} must end in {last}, got shape {a.shape}")


def _same(names: str, a: jax.Array, b: jax.Array) -> None:
    """The human and robot trajectories compared sample by sample: equal shapes (a broadcast (1, 3) or a
    shorter trajectory gave a number instead of an error)."""
    if a.shape != b.shape:
        raise ValueError(f"{names} must have the same shape, got {a.shape} and {b.shape}")


def position_error(p_h: jax.Array, p_r: jax.Array) -> jax.Array:
    """Eq. 12: RMS distance over the last-but-one axis; p_h, p_r (..., n, 3), the same shape → (...)."""
    p_h, p_r = jnp.asarray(p_h), jnp.asarray(p_r)
    _check("p_h", p_h, 3)
    _check("p_r", p_r, 3)
    _same("p_h and p_r", p_h, p_r)
    return jnp.sqrt(jnp.mean(jnp.sum((p_h - p_r) ** 2, -1), -1))


def quat_distance(q1: jax.Array, q2: jax.Array) -> jax.Array:
    """min(|q1 − q2|, |q1 + q2|) of unit quaternions (..., 4) → (...); equals 2 sin(θ/4)."""
    q1, q2 = quat.normalize(jnp.asarray(q1)), quat.normalize(jnp.asarray(q2))
    return jnp.minimum(jnp.linalg.norm(q1 - q2, axis=-1), jnp.linalg.norm(q1 + q2, axis=-1))


def quaternion_error(q_h: jax.Array, q_r: jax.Array) -> jax.Array:
    """Eq. 13: [mean |Q_R − Q_B|]^½ over the last-but-one axis; (..., n, 4), the same shape → (...)."""
    q_h, q_r = jnp.asarray(q_h), jnp.asarray(q_r)
    _check("q_h", q_h, 4)
    _check("q_r", q_r, 4)
    _same("q_h and q_r", q_h, q_r)
    return jnp.sqrt(jnp.mean(quat_distance(q_h, q_r), -1))


def angle(q1: jax.Array, q2: jax.Array) -> jax.Array:
    """Eq. 14: θ = 2 arccos|q1 · q2| ∈ [0, π] (rad); (..., 4) → (...)."""
    q1, q2 = quat.normalize(jnp.asarray(q1)), quat.normalize(jnp.asarray(q2))
    rel = quat.mul(quat.conj(q1), q2)
    sq = jnp.sum(rel[..., 1:] ** 2, -1)
    tiny = sq < 1e-24
    v = jnp.where(tiny, 0.0, jnp.sqrt(jnp.where(tiny, 1.0, sq)))  # |vector part|, gradient 0 (not NaN) at q1 = ±q2
    return 2.0 * jnp.arctan2(v, jnp.abs(rel[..., 0]))


def task_metrics(p: jax.Array, dt: float, v_start: float = 0.05, v_stop: float = 0.05,
                 min_duration: float = 0.1) -> dict:
    """Table 3 for one path p (T, 3): dict St, Et, Tt (s) and Td (m), as Python floats (times from sample 0).
    Host-side NumPy (float64), not jittable: call it on concrete arrays.

    Speeds are central differences of p; moving means faster than the threshold for at least
    ``min_duration`` s in a row (so single jitter spikes do not start a mission). The path is not smoothed:
    jitter adds distance, as in the paper.
    """
    p = np.asarray(p, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise ValueError(f"p must have shape (T >= 3, 3), got {p.shape}")
    for name, val in (("dt", dt), ("v_start", v_start), ("v_stop", v_stop)):
        finite_at_least(name, val, 0.0, strict=True)
    finite_at_least("min_duration", min_duration, 0.0)
    v = np.linalg.norm(np.gradient(p, dt, axis=0), axis=-1)
    k = max(1, int(round(min_duration / dt)))

    def sustained(mask):  # start indices of runs of >= k True samples
        run = np.convolve(mask.astype(int), np.ones(k, int), mode="valid") == k
        return np.where(run)[0]

    moving = sustained(v > v_start)
    if len(moving) == 0:
        return {"St": float("nan"), "Et": float("nan"), "Tt": float("nan"), "Td": 0.0}
    i0 = int(moving[0])
    fast = sustained(v > v_stop)
    fast = fast[fast >= i0]
    # the end: after the last sustained run above v_stop (v_stop > v_start may leave none: it ends at once)
    i1 = int(min(fast[-1] + k, len(p) - 1)) if len(fast) else i0
    seg = np.linalg.norm(np.diff(p[i0 : i1 + 1], axis=0), axis=-1).sum()
    return {"St": i0 * dt, "Et": i1 * dt, "Tt": (i1 - i0) * dt, "Td": float(seg)}


def summary(p_h, q_h, p_r, q_r) -> dict:
    """Eqs. 12-14 over a set of trajectories (..., n, 3|4) → dict of floats: pos (m, Eq. 12 over all
    samples), quat (Eq. 13), angle_mean (rad, mean of Eq. 14), pos_mean (m, mean distance)."""
    p_h, q_h, p_r, q_r = (jnp.asarray(a) for a in (p_h, q_h, p_r, q_r))
    _same("p_h and p_r", p_h, p_r)
    _same("q_h and q_r", q_h, q_r)
    ph, pr = p_h.reshape(-1, 3), p_r.reshape(-1, 3)
    qh, qr = q_h.reshape(-1, 4), q_r.reshape(-1, 4)
    return {
        "pos": float(position_error(ph, pr)),
        "pos_mean": float(jnp.mean(jnp.linalg.norm(ph - pr, axis=-1))),
        "quat": float(quaternion_error(qh, qr)),
        "angle_mean": float(jnp.mean(angle(qh, qr))),
    }

