"""Quaternion algebra on component tuples, for the inner loops of DMP rollouts.

The same formulas and small-angle safeguards as :mod:`jaxho.quat`, but a quaternion is a tuple ``(w, x, y, z)``
and a 3-vector a tuple ``(x, y, z)`` of equally shaped arrays. Under ``vmap`` every component becomes one
contiguous batch array, so XLA sees only dense element-wise work (no component slicing, stacking or
transposes inside a ``lax.scan`` body) — about twice as fast on CPU as the packed ``(…, 4)`` form.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxho.quat import _EPS

Quat = tuple  # (w, x, y, z)
Vec = tuple  # (x, y, z)


def materialize(t: tuple) -> tuple:
    """The same components, computed once: a fusion boundary for XLA:CPU.

    XLA's CPU fusion copies cheap element-wise producers into every consumer fusion, so a quaternion product
    feeding several consumers is recomputed in each (the RKMK4 sub-step held ~5,900 element operations per lane
    where ~1,500 are needed). ``optimization_barrier`` is removed before fusion; a sum over a stacked zero is
    not, so its result is materialised once (x + 0 = x exactly, up to the sign of a zero). For unbatched
    (scalar) components XLA folds it away, so single rollouts are unchanged.
    """
    return tuple(jnp.sum(jnp.stack([c, jnp.zeros_like(c)]), axis=0) for c in t)


def unpack(a) -> tuple:
    """Components of a packed ``(…, k)`` array, last axis first."""
    return tuple(a[..., i] for i in range(a.shape[-1]))


def pack(t: tuple):
    """Inverse of :func:`unpack`."""
    return jnp.stack(t, axis=-1)


def mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def conj(q: Quat) -> Quat:
    w, x, y, z = q
    return (w, -x, -y, -z)


def _safe_norm(*c):
    sq = sum(ci * ci for ci in c)
    small = sq < _EPS
    n = jnp.sqrt(jnp.where(small, 1.0, sq))
    return jnp.where(small, 0.0, n), small


def normalize(q: Quat) -> Quat:
    n, small = _safe_norm(*q)
    inv = 1.0 / jnp.where(small, 1.0, n)
    w, x, y, z = q
    return (jnp.where(small, 1.0, w * inv),) + tuple(jnp.where(small, 0.0, c * inv) for c in (x, y, z))


def sign_w(q: Quat):
    """±1: the sign of q's w (1 at w = 0), so that ``sign_w(q) · q`` is :func:`quat.canonical`'s representative."""
    return jnp.where(q[0] < 0, -1.0, 1.0)


def log(q: Quat) -> Vec:
    """``quat.log(q)`` on S³ (no sign flip): u φ with φ ∈ [0, π]."""
    w, x, y, z = q
    vn, tiny = _safe_norm(x, y, z)
    phi = jnp.arctan2(vn, w)
    near_id = tiny & (w > 0)
    antipodal = tiny & (w <= 0)
    scale = jnp.where(tiny, 1.0 / jnp.where(near_id, w, 1.0), phi / jnp.where(tiny, 1.0, vn))
    scale = jnp.where(antipodal, 0.0, scale)
    return (jnp.where(antipodal, jnp.pi, x * scale), y * scale, z * scale)


def exp(v: Vec) -> Quat:
    """``quat.exp``: ``(cos |v|, v/|v| sin |v|)``."""
    n, small = _safe_norm(*v)
    safe_n = jnp.where(small, 1.0, n)
    sinc = jnp.where(small, 1.0 - n * n / 6.0, jnp.sin(safe_n) / safe_n)
    w = jnp.where(small, 1.0 - n * n / 2.0, jnp.cos(safe_n))
    return (w,) + tuple(c * sinc for c in v)


def cross(a: Vec, b: Vec) -> Vec:
    ax, ay, az = a
    bx, by, bz = b
    return (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


def axpy(a, x: tuple, y: tuple) -> tuple:
    """``a x + y`` component-wise (``a`` a scalar or an array of the components' shape)."""
    return tuple(a * xi + yi for xi, yi in zip(x, y))


def scale(a, x: tuple) -> tuple:
    return tuple(a * xi for xi in x)
