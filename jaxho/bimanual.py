"""Absolute/relative coordinates of a dual-arm system (handover paper, Eq. 2) and their Jacobian (Eq. 3).

Per-arm poses are ``(*batch, 7)`` rows: world position y_i, then unit quaternion q_i (w, x, y, z).

Eq. 2 (as in DESIGN.md)::

    abs_pos  y_a = (y_1 + y_2) / 2            abs_quat q_a = q_1 ∗ (q̄_1 ∗ q_2)^½
    rel_pos  y_r = y_2 − y_1 (world frame)    rel_quat q_r = q̄_1 ∗ q_2 (orientation of arm 2 in arm 1's frame)

The half rotation is taken along the shortest path (the paper's R_{k12}(θ12/2) with θ12 ∈ [0, π]): the square
root of the canonical (w ≥ 0) relative quaternion s = (1 + r)/|1 + r|, which is smooth there (no trigonometry).

Velocities use world-frame angular velocities ω (q̇ = ½ ω ∗ q). Eq. 3 states J_a = [½J_1  ½J_2],
J_r = [−J_1  J_2]. Its position rows and the relative angular rows (ω_r = ω_2 − ω_1, world frame) are exact, but
the absolute angular velocity is (ω_1 + ω_2)/2 only when the arms' orientations agree. Differentiating
q_a = q_1 s, s² = q̄_1 q_2 gives exactly (derivation in :func:`absolute_relative_jacobian`)::

    ω_a = ½(ω_1 + ω_2) + ½ g × (ω_1 − ω_2),    g = R_1 s_v / s_w = tan(θ12/4) k12 (world frame)

which is what :func:`task_jacobian` uses; tests check it against ``jax.jacfwd`` through :func:`absolute_relative`.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxho import quat
from jaxho._checks import check_last

Array = jnp.ndarray


def quat_sqrt(r: Array) -> Array:
    """Shortest-path square root of unit quaternion(s) ``r`` ``(*batch, 4)``: s with s ∗ s = ±r and w ≥ 0.

    s = (1 + r̂)/|1 + r̂| with r̂ = canonical(r); exact for unit r, smooth for all r̂ with w ≥ 0.
    """
    r = quat.canonical(quat.normalize(r))
    one = jnp.zeros_like(r).at[..., 0].set(1.0)
    return quat.normalize(r + one)


def absolute_relative(pose_1: Array, pose_2: Array) -> tuple[Array, Array, Array, Array]:
    """Eq. 2: per-arm poses ``(*batch, 7)`` → (abs_pos (*b, 3), abs_quat (*b, 4), rel_pos (*b, 3), rel_quat (*b, 4)).

    Quaternions are renormalised. The square root is that of the relative *rotation*, s = √(canonical(q̄_1 ∗ q_2)):
    half the relative angle (≤ 90°) about its axis, so ``abs_quat`` = ``quat.slerp(q_1, q_2, ½)``, the midpoint of the
    shortest rotation from arm 1 to arm 2, the same rotation whatever signs q_1 and q_2 carry, with the bounded
    Jacobian of :func:`absolute_relative_jacobian`. (The principal quaternion power of a q̄_1 ∗ q_2 with w < 0 would
    give the long-way midpoint, a half turn away; it changes with the sign of q_2.) ``abs_quat`` has the sign of
    q_1 ∗ s; ``rel_quat = q̄_1 ∗ q_2`` keeps the sign of the inputs, so :func:`per_arm` inverts this map exactly.
    """
    what = " (position, then quaternion w, x, y, z)"
    pose_1, pose_2 = check_last("pose_1", pose_1, 7, what), check_last("pose_2", pose_2, 7, what)
    try:
        jnp.broadcast_shapes(pose_1.shape[:-1], pose_2.shape[:-1])
    except ValueError:
        raise ValueError(f"pose_1 and pose_2: batch shapes {pose_1.shape[:-1]} and {pose_2.shape[:-1]} do not "
                         "broadcast") from None
    y1, q1 = pose_1[..., :3], quat.normalize(pose_1[..., 3:])
    y2, q2 = pose_2[..., :3], quat.normalize(pose_2[..., 3:])
    rel_quat = quat.mul(quat.conj(q1), q2)
    abs_quat = quat.mul(q1, quat_sqrt(rel_quat))
    return 0.5 * (y1 + y2), abs_quat, y2 - y1, rel_quat


def per_arm(abs_pos: Array, abs_quat: Array, rel_pos: Array, rel_quat: Array) -> tuple[Array, Array]:
    """Inverse of Eq. 2: → (pose_1, pose_2), each ``(*batch, 7)``.

    y_1 = y_a − y_r/2, y_2 = y_a + y_r/2, q_1 = q_a ∗ s̄ (s = √q_r, shortest path), q_2 = q_1 ∗ q_r.
    """
    qa = quat.normalize(abs_quat)
    qr = quat.normalize(rel_quat)
    q1 = quat.mul(qa, quat.conj(quat_sqrt(qr)))
    q2 = quat.mul(q1, qr)
    y1 = abs_pos - 0.5 * rel_pos
    y2 = abs_pos + 0.5 * rel_pos
    return jnp.concatenate([y1, q1], -1), jnp.concatenate([y2, q2], -1)


def _skew(v: Array) -> Array:
    """Cross-product matrix [v]× ``(*batch, 3, 3)``."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)],
        axis=-2,
    )


def absolute_relative_jacobian(pose_1: Array, pose_2: Array) -> Array:
    """Exact 12 × 12 map from per-arm twists to absolute/relative twists, ``(*batch, 12, 12)``.

    Columns: [v_1, ω_1, v_2, ω_2] (world frame); rows: [v_a, ω_a, v_r, ω_r] with v_a = ẏ_a, ω_a the world-frame
    angular velocity of q_a, v_r = ẏ_r and ω_r = ω_2 − ω_1 (world frame; R_1ᵀ ω_r is the angular velocity of q_r
    in arm 1's frame, q̇_r = ½ (R_1ᵀ ω_r) ∗ q_r).

    Derivation of the ω_a rows: with r = q̄_1 q_2 (frame-1 rate ρ = R_1ᵀ(ω_2 − ω_1)) and s = √r (frame-1 rate σ),
    s² = r gives ρ = (I + R_s) σ, so σ = (I + R_s)⁻¹ ρ = ½(I − [s_v/s_w]×) ρ (a rotation by α about k has
    (I + R)⁻¹ = ½(I − tan(α/2)[k]×)). Then ω_a = ω_1 + R_1 σ = ½(ω_1 + ω_2) − ½ g × (ω_2 − ω_1), g = R_1 s_v/s_w.
    s_w = cos(θ12/4) ≥ cos(π/4), so the map is bounded.
    """
    q1 = quat.normalize(pose_1[..., 3:])
    q2 = quat.normalize(pose_2[..., 3:])
    s = quat_sqrt(quat.mul(quat.conj(q1), q2))
    g = quat.rotate(q1, s[..., 1:] / s[..., :1])  # (*b, 3)
    G = _skew(g)
    batch = g.shape[:-1]
    eye = jnp.broadcast_to(jnp.eye(3, dtype=g.dtype), batch + (3, 3))
    zero = jnp.zeros_like(eye)
    rows = [
        [0.5 * eye, zero, 0.5 * eye, zero],
        [zero, 0.5 * (eye + G), zero, 0.5 * (eye - G)],
        [-eye, zero, eye, zero],
        [zero, -eye, zero, eye],
    ]
    return jnp.concatenate([jnp.concatenate(r, axis=-1) for r in rows], axis=-2)


def task_jacobian(pose_1: Array, pose_2: Array, jac_1: Array, jac_2: Array) -> Array:
    """Eq. 3 with exact orientation rows: ``(*batch, 12, n_1 + n_2)``.

    jac_i: ``(*batch, 6, n_i)`` geometric arm Jacobians ([linear; angular], world frame). Rows as in
    :func:`absolute_relative_jacobian`: [ẏ_a, ω_a, ẏ_r, ω_2 − ω_1]. Position rows equal the paper's
    J_a = [½J_1 ½J_2], J_r = [−J_1 J_2]; the ω_a rows are ½(I + [g]×)J_1ω and ½(I − [g]×)J_2ω.
    """
    M = absolute_relative_jacobian(pose_1, pose_2)  # (*b, 12, 12)
    n1 = jac_1.shape[-1]
    n2 = jac_2.shape[-1]
    z12 = jnp.zeros(jac_1.shape[:-2] + (6, n2), jac_1.dtype)
    z21 = jnp.zeros(jac_2.shape[:-2] + (6, n1), jac_2.dtype)
    blk = jnp.concatenate(
        [jnp.concatenate([jac_1, z12], -1), jnp.concatenate([z21, jac_2], -1)], axis=-2
    )  # (*b, 12, n1 + n2)
    return M @ blk


def relative_error_world(q_1: Array, rel_quat: Array, rel_quat_target: Array) -> Array:
    """World-frame rotation vector taking ``rel_quat`` to ``rel_quat_target``: R_1 · rotvec(q_r* ∗ q̄_r), ``(*b, 3)``.

    Matches the ω_r = ω_2 − ω_1 rows of :func:`task_jacobian` (first order).
    """
    e1 = quat.to_rotvec(quat.mul(rel_quat_target, quat.conj(rel_quat)))
    return quat.rotate(q_1, e1)


__all__ = [
    "quat_sqrt",
    "absolute_relative",
    "per_arm",
    "absolute_relative_jacobian",
    "task_jacobian",
    "relative_error_world",
]
