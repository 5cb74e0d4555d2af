"""Absolute/relative coordinates (Eq. 2) and the exact Eq. 3 Jacobian."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st

from jaxho import bimanual, quat

B = 16  # fixed batch: one compile per function
qmul = jax.jit(quat.mul)


def random_poses(seed: int, n: int = B, max_angle: float = np.pi) -> tuple[np.ndarray, np.ndarray]:
    """Two batches of poses; arm 2's orientation is arm 1's rotated by up to ``max_angle``."""
    rng = np.random.default_rng(seed)
    y1, y2 = rng.normal(size=(2, n, 3))
    q1 = rng.normal(size=(n, 4))
    q1 /= np.linalg.norm(q1, axis=-1, keepdims=True)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, max_angle, size=n)
    r = np.concatenate([np.cos(angle / 2)[:, None], np.sin(angle / 2)[:, None] * axis], -1)
    q2 = np.array(qmul(q1.astype(np.float32), r.astype(np.float32)), dtype=np.float64)
    q2 /= np.linalg.norm(q2, axis=-1, keepdims=True)
    q2 *= rng.choice([-1.0, 1.0], size=(n, 1))  # either sign of the double cover
    return np.concatenate([y1, q1], -1), np.concatenate([y2, q2], -1)


angle_between = jax.jit(quat.angle_between)
absolute_relative = jax.jit(bimanual.absolute_relative)
per_arm = jax.jit(bimanual.per_arm)
ar_jacobian = jax.jit(bimanual.absolute_relative_jacobian)


def same_rotation(a, b, atol):
    """Quaternions equal up to sign."""
    dot = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    np.testing.assert_allclose(dot, 1.0, atol=atol)


@given(st.integers(0, 2**31 - 1))
def test_round_trip_per_arm(seed):
    p1, p2 = random_poses(seed, max_angle=3.1)
    b1, b2 = per_arm(*absolute_relative(p1, p2))
    np.testing.assert_allclose(b1, p1, atol=2e-6)  # exact sign, not just the same rotation
    np.testing.assert_allclose(b2, p2, atol=2e-6)


@given(st.integers(0, 2**31 - 1))
def test_round_trip_absolute_relative(seed):
    rng = np.random.default_rng(seed)
    ap, rp = rng.normal(size=(2, B, 3))
    aq, rq = rng.normal(size=(2, B, 4))
    aq /= np.linalg.norm(aq, axis=-1, keepdims=True)
    rq /= np.linalg.norm(rq, axis=-1, keepdims=True)
    ap2, aq2, rp2, rq2 = absolute_relative(*per_arm(ap, aq, rp, rq))
    np.testing.assert_allclose(ap2, ap, atol=2e-6)
    np.testing.assert_allclose(rp2, rp, atol=2e-6)
    same_rotation(aq2, aq, 2e-6)
    same_rotation(rq2, rq, 2e-6)


@given(st.integers(0, 2**31 - 1))
def test_definitions(seed):
    """Eq. 2: midpoint, difference, q_r = q̄1 q2 and q_a halfway between q1 and q2 on the shortest path."""
    p1, p2 = random_poses(seed, max_angle=3.0)
    ap, aq, rp, rq = absolute_relative(p1, p2)
    np.testing.assert_allclose(ap, (p1[:, :3] + p2[:, :3]) / 2, atol=1e-6)
    np.testing.assert_allclose(rp, p2[:, :3] - p1[:, :3], atol=1e-6)
    same_rotation(qmul(p1[:, 3:], rq), p2[:, 3:], 1e-6)
    a1 = np.asarray(angle_between(p1[:, 3:], aq))
    a2 = np.asarray(angle_between(aq, p2[:, 3:]))
    a12 = np.asarray(angle_between(p1[:, 3:], p2[:, 3:]))
    np.testing.assert_allclose(a1, a12 / 2, atol=1e-3)
    np.testing.assert_allclose(a2, a12 / 2, atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(aq, axis=-1), 1.0, atol=1e-6)
    # the square root is the rotation's: q_a is slerp(q1, q2, 1/2), whatever sign either quaternion carries
    same_rotation(aq, quat.slerp(p1[:, 3:], p2[:, 3:], 0.5), 1e-5)
    flipped = p2.copy()
    flipped[:, 3:] *= -1.0
    same_rotation(absolute_relative(p1, flipped)[1], aq, 1e-6)


def test_equal_orientations_and_symmetry():
    p1, p2 = random_poses(7, max_angle=2.5)
    p2_same = p2.copy()
    p2_same[:, 3:] = p1[:, 3:]
    _, aq, _, rq = absolute_relative(p1, p2_same)
    same_rotation(aq, p1[:, 3:], 1e-6)
    same_rotation(rq, np.tile([1.0, 0, 0, 0], (B, 1)), 1e-6)
    # the halfway orientation does not depend on which arm is "1"
    same_rotation(absolute_relative(p1, p2)[1], absolute_relative(p2, p1)[1], 1e-5)


def test_quat_sqrt():
    rng = np.random.default_rng(3)
    r = rng.normal(size=(B, 4))
    r /= np.linalg.norm(r, axis=-1, keepdims=True)
    s = np.asarray(jax.jit(bimanual.quat_sqrt)(r))
    assert np.all(s[:, 0] >= 0)
    same_rotation(qmul(s, s), r, 1e-6)


def twist_map(p1, p2):
    """Numerical 12x12 map [v1, w1, v2, w2] -> [v_a, w_a, v_r, w_r] through the exact Eq. 2 (jax.jacfwd)."""
    a0 = bimanual.absolute_relative(p1, p2)

    def f(tw):
        b1 = jnp.concatenate([p1[:3] + tw[0:3], quat.mul(quat.from_rotvec(tw[3:6]), p1[3:])])
        b2 = jnp.concatenate([p2[:3] + tw[6:9], quat.mul(quat.from_rotvec(tw[9:12]), p2[3:])])
        ap, aq, rp, rq = bimanual.absolute_relative(b1, b2)
        w_a = quat.to_rotvec(quat.mul(aq, quat.conj(a0[1])))
        w_r = quat.rotate(p1[3:], quat.to_rotvec(quat.mul(rq, quat.conj(a0[3]))))  # world frame
        return jnp.concatenate([ap - a0[0], w_a, rp - a0[2], w_r])

    return jax.jacfwd(f)(jnp.zeros(12, p1.dtype))


twist_map_batched = jax.jit(jax.vmap(twist_map))


@pytest.mark.parametrize("max_angle", [0.0, 1.0, 3.0])
def test_jacobian_matches_jacfwd(max_angle):
    p1, p2 = random_poses(11, max_angle=max_angle)
    num = np.asarray(twist_map_batched(p1, p2))
    ana = np.asarray(ar_jacobian(p1, p2))
    np.testing.assert_allclose(ana, num, atol=2e-4)


def test_jacobian_differs_from_naive_average_when_orientations_differ():
    """The paper's ½(ω1 + ω2) rows are exact only for aligned arms; ours follow the exact map."""
    p1, p2 = random_poses(5, max_angle=2.0)
    ana = np.asarray(ar_jacobian(p1, p2))
    naive = np.zeros((12, 12))
    naive[3:6, 3:6] = naive[3:6, 9:12] = 0.5 * np.eye(3)
    assert np.abs(ana[:, 3:6] - naive[3:6]).max() > 0.05
    p2[:, 3:] = p1[:, 3:]
    aligned = np.asarray(ar_jacobian(p1, p2))
    np.testing.assert_allclose(aligned[:, 3:6, :], np.broadcast_to(naive[3:6], (B, 3, 12)), atol=1e-6)


def test_task_jacobian_is_eq3():
    p1, p2 = random_poses(2, max_angle=1.5)
    rng = np.random.default_rng(0)
    j1, j2 = rng.normal(size=(2, B, 6, 6))
    J = np.asarray(jax.jit(bimanual.task_jacobian)(p1, p2, j1, j2))
    assert J.shape == (B, 12, 12)
    # position rows: J_a = [J1/2, J2/2], J_r = [-J1, J2] (Eq. 3)
    np.testing.assert_allclose(J[:, 0:3], np.concatenate([j1[:, :3] / 2, j2[:, :3] / 2], -1), atol=1e-5)
    np.testing.assert_allclose(J[:, 6:9], np.concatenate([-j1[:, :3], j2[:, :3]], -1), atol=1e-5)
    np.testing.assert_allclose(J[:, 9:12], np.concatenate([-j1[:, 3:], j2[:, 3:]], -1), atol=1e-5)
    # orientation rows through the exact twist map
    M = np.asarray(ar_jacobian(p1, p2))
    np.testing.assert_allclose(J[:, 3:6, :6], M[:, 3:6, 3:6] @ j1[:, 3:], atol=1e-5)
    np.testing.assert_allclose(J[:, 3:6, 6:], M[:, 3:6, 9:12] @ j2[:, 3:], atol=1e-5)


def test_float64():
    """Round trips hold to 1e-12 with float64 enabled; the Jacobian agrees with the float32 one."""
    with jax.enable_x64(True):
        p1, p2 = random_poses(9, max_angle=3.0)
        b1, b2 = per_arm(*absolute_relative(jnp.asarray(p1), jnp.asarray(p2)))
        assert b1.dtype == jnp.float64
        np.testing.assert_allclose(b1, p1, atol=1e-12)
        np.testing.assert_allclose(b2, p2, atol=1e-12)
        ana = ar_jacobian(jnp.asarray(p1), jnp.asarray(p2))
        assert ana.dtype == jnp.float64
        with jax.enable_x64(False):
            ana32 = np.asarray(ar_jacobian(p1.astype(np.float32), p2.astype(np.float32)))
        np.testing.assert_allclose(np.asarray(ana), ana32, atol=1e-5)


def test_lists_accepted_and_bad_widths_named():
    p1, p2 = [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0], [0.2, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    got = bimanual.absolute_relative(p1, p2)
    want = bimanual.absolute_relative(jnp.asarray(p1), jnp.asarray(p2))
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w)
    with pytest.raises(ValueError, match="pose_1 must have shape"):
        bimanual.absolute_relative(np.zeros(6), p2)
    with pytest.raises(ValueError, match="pose_2 must have shape"):
        bimanual.absolute_relative(p1, np.zeros((2, 5)))
