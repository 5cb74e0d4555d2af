"""Human motions in joint space: table-tennis strokes and free-hand motions with large wrist rotations.

A motion is a smooth curve through keyframes of the 20-angle pose of :mod:`jaxho.mimic.human`
(Catmull-Rom cubic Hermite spline, zero velocity at the first and last keyframe), sampled every ``dt``.

* Strokes (:data:`STROKES`): forehand drive, forehand topspin loop, backhand drive, backhand push and smash,
  each four keyframes (backswing, contact, follow-through, back to the ready pose) with the body turn, a
  head that follows the ball, and the wrist cocking and pronating through the stroke. Every repetition
  perturbs the keyframes (``jitter`` rad) and the phase durations.
* Free motions: keyframes drawn uniformly inside the comfortable part of the range of motion (the wrist
  and forearm over most of their range), 0.6-1.4 s apart.

All functions are pure (jit/vmap over keys); sizes are static arguments.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxho._checks import finite_at_least, is_number
from jaxho.mimic import human

__all__ = ["READY", "STROKES", "STROKE_NAMES", "spline", "stroke_sequence", "free_motion", "motion",
           "single_stroke", "delay"]


def _pose(torso=(0.0, 0.25, 0.0), head=(0.0, 0.3, 0.0), right=(0.5, 0.2, 0.0, 1.4, 0.0, 0.0, 0.0),
          left=(0.4, 0.15, 0.0, 1.5, 0.0, 0.0, 0.0)):
    return np.array((*torso, *head, *right, *left), np.float64)


#: Ready stance: leaning forward, looking at the table, both elbows bent.
READY = _pose()

# right arm = (sh_flex, sh_abd, sh_rot, el_flex, pro, wr_flex, wr_dev); keyframes: backswing, contact, follow.
_STROKE_DEFS = {
    "forehand_drive": [
        _pose((-0.6, 0.25, 0.0), (0.4, 0.3, 0.0), (0.1, 0.6, -0.6, 1.0, -0.4, -0.5, 0.2)),
        _pose((0.0, 0.25, 0.0), (0.1, 0.3, 0.0), (0.9, 0.5, 0.2, 1.2, 0.3, 0.1, 0.0)),
        _pose((0.5, 0.2, 0.0), (-0.3, 0.2, 0.0), (1.6, 0.3, 0.8, 1.9, 0.6, 0.4, -0.2)),
    ],
    "forehand_loop": [
        _pose((-0.7, 0.45, -0.1), (0.5, 0.4, 0.0), (-0.3, 0.4, -0.7, 0.8, -0.6, -0.6, 0.3)),
        _pose((0.0, 0.3, 0.0), (0.1, 0.3, 0.0), (0.8, 0.5, 0.1, 1.0, 0.0, 0.0, 0.0)),
        _pose((0.4, 0.1, 0.1), (-0.3, 0.1, 0.0), (2.0, 0.5, 0.7, 2.1, 0.5, 0.3, -0.3)),
    ],
    "backhand_drive": [
        _pose((0.3, 0.25, 0.0), (-0.2, 0.3, 0.0), (0.6, 0.1, 1.0, 1.9, -0.9, 0.7, 0.0)),
        _pose((0.0, 0.25, 0.0), (0.0, 0.3, 0.0), (0.8, 0.3, 0.5, 1.5, -0.5, 0.0, 0.1)),
        _pose((-0.3, 0.2, 0.0), (0.2, 0.2, 0.0), (1.2, 0.6, -0.1, 1.0, -0.2, -0.5, 0.3)),
    ],
    "backhand_push": [
        _pose((0.2, 0.3, 0.0), (-0.1, 0.4, 0.0), (0.5, 0.2, 0.8, 1.8, 0.8, 0.3, 0.0)),
        _pose((0.1, 0.3, 0.0), (0.0, 0.4, 0.0), (0.9, 0.2, 0.6, 1.3, 0.9, 0.1, 0.0)),
        _pose((0.0, 0.3, 0.0), (0.0, 0.4, 0.0), (1.1, 0.3, 0.4, 1.1, 1.0, 0.0, 0.1)),
    ],
    "smash": [
        _pose((-0.7, 0.0, 0.0), (0.5, -0.3, 0.0), (1.8, 0.9, -1.0, 1.6, -0.3, -0.7, 0.2)),
        _pose((0.0, 0.2, 0.0), (0.0, 0.0, 0.0), (2.2, 0.6, 0.0, 0.5, 0.4, 0.3, 0.0)),
        _pose((0.5, 0.45, 0.0), (-0.3, 0.5, 0.0), (0.7, 0.2, 0.9, 1.2, 0.9, 0.8, -0.2)),
    ],
}
STROKE_NAMES = tuple(_STROKE_DEFS)
#: (n_strokes, 4, 20): backswing, contact, follow-through, ready.
STROKES = np.stack([np.stack([*v, READY]) for v in _STROKE_DEFS.values()])
# Phase durations (s): ranges of the segments ending at each keyframe.
# Strokes are played at about half match speed (a mimicking session; hand speeds up to about 2 m/s).
_PHASE_LO = np.array([0.55, 0.30, 0.40, 0.70])
_PHASE_HI = np.array([0.90, 0.50, 0.70, 1.20])
_LOW = np.asarray(human.POSE_LOW)
_HIGH = np.asarray(human.POSE_HIGH)


def spline(times: jax.Array, keys: jax.Array, t: jax.Array) -> jax.Array:
    """Catmull-Rom (C¹) curve through keyframes: times (K,) increasing, keys (K, d), t (T,) → (T, d).

    Tangents (y_{k+1} − y_{k−1}) / (t_{k+1} − t_{k−1}) inside, zero at both ends; constant outside [t_0, t_K−1].
    """
    K = times.shape[0]
    dy = keys[2:] - keys[:-2]
    dtk = (times[2:] - times[:-2])[:, None]
    m = jnp.concatenate([jnp.zeros_like(keys[:1]), dy / dtk, jnp.zeros_like(keys[:1])], 0)
    t = jnp.clip(t, times[0], times[-1])
    k = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, K - 2)
    t0, t1 = times[k], times[k + 1]
    h = jnp.maximum(t1 - t0, 1e-9)
    s = ((t - t0) / h)[:, None]
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    hh = h[:, None]
    return h00 * keys[k] + h10 * hh * m[k] + h01 * keys[k + 1] + h11 * hh * m[k + 1]


def stroke_sequence(key: jax.Array, n_samples: int, dt: float, jitter: float = 0.1,
                    lead_in: float = 0.3) -> jax.Array:
    """A rally of random strokes from the ready pose: (n_samples, 20), clipped to the range of motion."""
    duration = n_samples * dt
    n_strokes = int(np.ceil((duration - lead_in) / float(_PHASE_LO.sum()))) + 1
    k_type, k_dur, k_jit, k_amp = jax.random.split(key, 4)
    types = jax.random.randint(k_type, (n_strokes,), 0, STROKES.shape[0])
    kf = jnp.asarray(STROKES)[types]  # (n, 4, 20)
    amp = jax.random.uniform(k_amp, (n_strokes, 1, 1), minval=0.75, maxval=1.15)
    ready = jnp.asarray(READY)
    kf = ready + amp * (kf - ready) + jitter * jax.random.normal(k_jit, kf.shape)
    kf = kf.at[:, 3].set(ready + 0.3 * (kf[:, 3] - ready))  # recoveries stay near the ready pose
    durs = jax.random.uniform(k_dur, (n_strokes, 4), minval=_PHASE_LO, maxval=_PHASE_HI)
    times = jnp.concatenate([jnp.zeros(1), lead_in + jnp.cumsum(durs.reshape(-1))])
    keys = jnp.concatenate([ready[None], kf.reshape(-1, human.N_POSE)], 0)
    t = jnp.arange(n_samples) * dt
    return human.clip_pose(spline(times, keys, t))


# comfortable sub-box for free motions: fraction of each range used, centred at the ready pose's range centre
_FREE_LO = np.array((-0.5, 0.0, -0.15, -0.6, -0.2, -0.2, -0.5, 0.0, -1.0, 0.3, -1.3, -1.0, -0.35,
                     0.0, 0.0, -0.5, 0.6, -0.8, -0.5, -0.2))
_FREE_HI = np.array((0.5, 0.5, 0.15, 0.6, 0.7, 0.2, 2.3, 1.6, 1.1, 2.3, 1.3, 1.0, 0.45,
                     1.2, 0.8, 0.5, 2.0, 0.8, 0.5, 0.3))


def free_motion(key: jax.Array, n_samples: int, dt: float, gap=(0.6, 1.4)) -> jax.Array:
    """Random smooth motion from the ready pose: (n_samples, 20), keyframes ``gap`` s apart."""
    duration = n_samples * dt
    K = int(np.ceil(duration / gap[0])) + 2
    k_t, k_y = jax.random.split(key)
    gaps = jax.random.uniform(k_t, (K - 1,), minval=gap[0], maxval=gap[1])
    times = jnp.concatenate([jnp.zeros(1), jnp.cumsum(gaps)])
    ys = jax.random.uniform(k_y, (K, human.N_POSE), minval=_FREE_LO, maxval=_FREE_HI)
    ys = ys.at[0].set(jnp.asarray(READY))
    t = jnp.arange(n_samples) * dt
    return human.clip_pose(spline(times, ys, t))


def motion(key: jax.Array, n_samples: int, dt: float, stroke_fraction: float) -> jax.Array:
    """A stroke rally with probability ``stroke_fraction``, else a free motion: (n_samples, 20)."""
    k_c, k_s, k_f = jax.random.split(key, 3)
    use_stroke = jax.random.uniform(k_c) < stroke_fraction
    return jnp.where(use_stroke, stroke_sequence(k_s, n_samples, dt), free_motion(k_f, n_samples, dt))


def single_stroke(name: str = "forehand_drive", start: float = 1.0, duration: float = 3.4,
                  rest_after: float = 1.0, dt: float = 0.025, n_samples: int | None = None) -> tuple[jax.Array, float]:
    """One slow stroke of ``duration`` s after ``start`` s at rest, for the task metrics (Table 3).

    Returns (poses (T, 20), start time); the hand is at rest before ``start`` and after ``start + duration``;
    T = ``n_samples`` if given (it must cover the stroke), else the stroke plus ``rest_after``.
    """
    if name not in _STROKE_DEFS:
        raise ValueError(f"name must be one of {STROKE_NAMES}, got {name!r}")
    for nm, v, strict in (("duration", duration, True), ("start", start, False), ("dt", dt, True),
                          ("rest_after", rest_after, False)):
        finite_at_least(nm, v, 0.0, strict=strict)
    if n_samples is not None and not is_number(n_samples, integer=True):
        raise ValueError(f"n_samples must be an int or None, got {n_samples!r}")
    kf = STROKES[STROKE_NAMES.index(name)]
    frac = np.array([0.0, 0.35, 0.55, 0.78, 1.0])
    times = jnp.asarray(start + duration * frac)
    keys = jnp.asarray(np.concatenate([READY[None], kf], 0))
    n = int(round((start + duration + rest_after) / dt)) + 1 if n_samples is None else int(n_samples)
    if (n - 1) * dt < start + duration - 1e-9:  # the last sample, at (n − 1)·dt, must reach the stroke's end
        raise ValueError(f"n_samples={n} does not cover the stroke ({start + duration} s at dt={dt})")
    return human.clip_pose(spline(times, keys, jnp.arange(n) * dt)), start


def delay(y: jax.Array, lag: jax.Array, dt: float) -> jax.Array:
    """y delayed by ``lag`` seconds (scalar or (T,)): y(t − lag), linear interpolation, held at the start.

    y: (T, d) → (T, d).
    """
    T = y.shape[0]
    s = jnp.clip(jnp.arange(T) - jnp.asarray(lag) / dt, 0.0, T - 1.0)
    i0 = jnp.floor(s).astype(jnp.int32)
    i1 = jnp.minimum(i0 + 1, T - 1)
    w = (s - i0)[:, None].astype(y.dtype)
    return (1 - w) * y[i0] + w * y[i1]
