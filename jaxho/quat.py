"""Unit quaternions as raw ``(w, x, y, z)`` arrays, batched by broadcasting.

Conventions (used everywhere in jaxho):

* ordering ``(w, x, y, z)``; convert ``xyzw`` sources with :func:`from_xyzw` at the boundary;
* ``log(q)`` is the quaternion logarithm: for ``q = (cos φ, u sin φ)`` it returns the 3-vector ``u φ``; the
  rotation vector of ``q`` is therefore ``2 log(q)`` (Eqs. 4-9 of the handover paper);
* ``exp(v)`` is its inverse, ``exp(v) = (cos |v|, v/|v| sin |v|)``;
* ``mul(a, b)`` is the Hamilton product, so ``rotate(mul(a, b), v) = rotate(a, rotate(b, v))``.

Every function is small-angle safe: values and gradients stay finite at the identity (double ``where``)
and at a rotation by π.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxho._checks import check_last

Array = jnp.ndarray

_EPS = 1e-12


def identity(shape: tuple[int, ...] = (), dtype=None) -> Array:
    """Identity quaternion(s) of batch shape ``shape``: ``(*shape, 4)``."""
    q = jnp.zeros(shape + (4,), dtype=dtype or jnp.result_type(float))
    return q.at[..., 0].set(1.0)


def mul(a: Array, b: Array) -> Array:
    """Hamilton product ``a * b``; ``(*batch, 4) x (*batch, 4) -> (*batch, 4)``."""
    a, b = check_last("a", a, 4), check_last("b", b, 4)
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def conj(q: Array) -> Array:
    """Conjugate ``q̄`` (the inverse of a unit quaternion); ``(*batch, 4)``."""
    q = check_last("q", q, 4)
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def _safe_norm(v: Array, axis: int = -1, keepdims: bool = False) -> tuple[Array, Array]:
    """Norm with a finite gradient at zero: returns (norm, is_small)."""
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    small = sq < _EPS
    n = jnp.sqrt(jnp.where(small, 1.0, sq))
    return jnp.where(small, 0.0, n), small


def normalize(q: Array) -> Array:
    """Unit-norm copy of ``q`` (identity where ``q`` is zero); ``(*batch, 4)``."""
    q = check_last("q", q, 4)
    n, small = _safe_norm(q, keepdims=True)
    return jnp.where(small, identity(q.shape[:-1], q.dtype), q / jnp.where(small, 1.0, n))


def canonical(q: Array) -> Array:
    """Representative of ``±q`` with ``w ≥ 0`` (the shorter rotation); ``(*batch, 4)``."""
    return jnp.where(q[..., :1] < 0, -q, q)


def log(q: Array) -> Array:
    """Quaternion logarithm ``u φ`` of a unit quaternion ``(cos φ, u sin φ)``; ``(*batch, 4) -> (*batch, 3)``.

    φ ∈ [0, π]. Near the identity ``log ≈ v`` (the vector part); at φ = π the result has norm π.
    """
    q = check_last("q", q, 4)
    w = q[..., 0]
    v = q[..., 1:]
    vn, tiny = _safe_norm(v)
    phi = jnp.arctan2(vn, jnp.where(tiny, 1.0, w))  # used only where v is not tiny (finite gradients at q = 0)
    near_id = tiny & (w > 0)  # log ≈ v / w: finite values and gradients at the identity
    antipodal = tiny & (w < 0)  # q ≈ −1: a rotation by 2π, log has norm π about an arbitrary axis; q = 0 → 0
    scale = jnp.where(tiny, 1.0 / jnp.where(near_id, w, 1.0), phi / jnp.where(tiny, 1.0, vn))
    out = v * jnp.where(antipodal, 0.0, scale)[..., None]
    e_x = jnp.zeros_like(out).at[..., 0].set(jnp.pi)
    return jnp.where(antipodal[..., None], e_x, out)


def exp(v: Array) -> Array:
    """Inverse of :func:`log`: ``(*batch, 3) -> (*batch, 4)``, ``(cos |v|, v/|v| sin |v|)``."""
    v = check_last("v", v, 3)
    n, small = _safe_norm(v)
    safe_n = jnp.where(small, 1.0, n)
    sinc = jnp.where(small, 1.0 - n * n / 6.0, jnp.sin(safe_n) / safe_n)
    w = jnp.where(small, 1.0 - n * n / 2.0, jnp.cos(safe_n))
    return jnp.concatenate([w[..., None], v * sinc[..., None]], axis=-1)


def from_rotvec(r: Array) -> Array:
    """Quaternion of rotation vector ``r`` (axis · angle): ``exp(r / 2)``; ``(*batch, 3) -> (*batch, 4)``."""
    return exp(0.5 * r)


def to_rotvec(q: Array) -> Array:
    """Rotation vector (shortest path, angle ≤ π) of ``q``: ``2 log(canonical(q))``."""
    return 2.0 * log(canonical(q))


def from_axis_angle(axis: Array, angle: Array) -> Array:
    """Quaternion of a rotation by ``angle`` about the unit ``axis``; axis ``(*batch, 3)``, angle ``(*batch,)``."""
    angle = jnp.asarray(angle)
    half = 0.5 * angle[..., None]
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * axis], axis=-1)


def to_axis_angle(q: Array) -> tuple[Array, Array]:
    """(axis ``(*batch, 3)``, angle ``(*batch,)`` in [0, π]); the axis is (1, 0, 0) at the identity."""
    r = to_rotvec(q)
    angle, small = _safe_norm(r)
    axis = jnp.where(small[..., None], jnp.array([1.0, 0.0, 0.0], dtype=r.dtype), r / jnp.where(small, 1.0, angle)[..., None])
    return axis, angle


def angle_between(a: Array, b: Array) -> Array:
    """Rotation angle in [0, π] from ``a`` to ``b`` (double-cover aware); ``(*batch,)``; finite gradient at a = b."""
    return _safe_norm(to_rotvec(mul(b, conj(a))))[0]


def slerp(q0: Array, q1: Array, t: Array) -> Array:
    """Spherical linear interpolation along the shortest path; ``t`` broadcasts against the batch.

    ``slerp(q0, q1, 0) = q0``, ``slerp(q0, q1, 1) = ±q1`` (the representative nearest ``q0``), constant
    angular speed in ``t``.
    """
    q0, q1, t = check_last("q0", q0, 4), check_last("q1", q1, 4), jnp.asarray(t)
    d = jnp.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = jnp.where(d < 0, -q1, q1)
    rel = log(mul(q1, conj(q0)))
    return mul(exp(t[..., None] * rel), q0)


def rotate(q: Array, v: Array) -> Array:
    """Rotate 3-vectors ``v`` by unit quaternions ``q``; ``(*batch, 4), (*batch, 3) -> (*batch, 3)``."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def to_matrix(q: Array) -> Array:
    """Rotation matrix of unit ``q``; ``(*batch, 4) -> (*batch, 3, 3)``."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def from_matrix(R: Array) -> Array:
    """Unit quaternion (w ≥ 0) of a rotation matrix; ``(*batch, 3, 3) -> (*batch, 4)``.

    Branch-free: all four Shepperd candidates are formed and the best-conditioned one is selected.
    """
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = jnp.stack(
        [
            jnp.stack([1 + tr, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
            jnp.stack([R[..., 2, 1] - R[..., 1, 2], 1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]], -1),
            jnp.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1]], -1),
            jnp.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )  # (*batch, 4, 4); row k has component k equal to 4 q_k^2 (times the others 4 q_k q_j)
    diag = jnp.stack([1 + tr, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = jnp.argmax(diag, axis=-1)
    best = jnp.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    return canonical(normalize(best))


def from_xyzw(q_xyzw: Array) -> Array:
    """Reorder an ``(x, y, z, w)`` quaternion to jaxho's ``(w, x, y, z)``."""
    return jnp.concatenate([q_xyzw[..., 3:], q_xyzw[..., :3]], axis=-1)


def to_xyzw(q: Array) -> Array:
    """Reorder ``(w, x, y, z)`` to ``(x, y, z, w)``."""
    return jnp.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def from_yaw(beta: Array) -> Array:
    """Rotation about the world z axis by ``beta`` (rad); ``(*batch,) -> (*batch, 4)``."""
    beta = jnp.asarray(beta)
    z = jnp.zeros_like(beta)
    return jnp.stack([jnp.cos(0.5 * beta), z, z, jnp.sin(0.5 * beta)], axis=-1)


__all__ = [
    "identity", "mul", "conj", "normalize", "canonical", "log", "exp", "from_rotvec", "to_rotvec",
    "from_axis_angle", "to_axis_angle", "angle_between", "slerp", "rotate", "to_matrix", "from_matrix",
    "from_xyzw", "to_xyzw", "from_yaw",
]
