"""Retargeting onto Baxter (jaxho.mimic.retarget): wrist vector of Eq. 6, IK with a human-like elbow."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxho  # noqa: F401
from jaxho import quat, robots
from jaxho.mimic import retarget, train

ROBOT = robots.load("baxter")
N = 8


@jax.jit
def _fk(q):
    """q (N, 7) → (wv, J, end-effector pose): one compile shared by the tests."""
    wv, J = train.fk_labels(ROBOT, q)
    return wv, J, jax.vmap(lambda t: retarget.ee_pose(ROBOT, t))(q)


def test_wrist_vector_geometry():
    """|wv| is fixed by the wrist links (w1 -> w2 -> end effector), and J does not move with w1 or w2."""
    rng = np.random.default_rng(0)
    q = rng.uniform(ROBOT.q_low, ROBOT.q_high, (N, 7)).astype(np.float32)
    wv, J, ee = _fk(jnp.asarray(q))
    n = np.linalg.norm(np.asarray(wv), axis=-1)
    np.testing.assert_allclose(n, n[0], atol=1e-5)
    assert 0.15 < n[0] < 0.26  # 0.116 m and 0.139 m links
    q2 = q.copy()
    q2[:, 5:] = rng.uniform(ROBOT.q_low[5:], ROBOT.q_high[5:], (N, 2))
    _, J2, _ = _fk(jnp.asarray(q2))
    np.testing.assert_allclose(J2, J, atol=1e-5)
    np.testing.assert_allclose(np.asarray(wv) + np.asarray(J), np.asarray(ee)[:, :3], atol=1e-5)


def test_trajectory_ik_reaches_reachable_targets_within_limits():
    T = N
    s = jnp.linspace(0, 1, T)[:, None]
    q_a = jnp.asarray(ROBOT.q_home, jnp.float32)
    q_b = q_a + jnp.array([0.3, 0.2, -0.2, 0.3, 0.4, -0.3, 0.5])
    q_path = q_a + s * (q_b - q_a)
    ee = _fk(q_path)[2]
    elbow = jnp.tile(jnp.array([0.3, -0.5, -0.8]), (T, 1))
    # the defaults (what the data uses): heavier damping and the wrist-roll posture term trade exact tracking
    # for continuous labels; one compile
    solve = jax.jit(lambda p, r, u: retarget.solve_trajectory(ROBOT, p, r, u, retarget.RetargetConfig()))
    q, info = solve(ee[:, :3], ee[:, 3:], elbow)
    q = np.asarray(q)
    # within the float64 limits exactly (float32 limits rounded outwards let labels exceed them by 5e-8 rad)
    assert np.all(np.isfinite(q)) and np.all(q.astype(np.float64) >= ROBOT.q_low) and np.all(
        q.astype(np.float64) <= ROBOT.q_high)
    with pytest.raises(ValueError, match="q_init"):
        retarget.solve_trajectory(ROBOT, ee[:, :3], ee[:, 3:], elbow, q_init=np.zeros(3))
    # the first sample (q_home's pose, rolls at 0: no posture bias) converges from q_home
    assert float(info.pos_err[0]) < 2e-3 and float(info.rot_err[0]) < 2e-2
    # along the path (w0, w2 up to 0.5 rad, pulled toward 0) within a centimetre and 0.1 rad
    assert float(np.max(info.pos_err)) < 1e-2 and float(np.max(info.rot_err)) < 0.1
    got = _fk(jnp.asarray(q, jnp.float32))[2]
    np.testing.assert_allclose(np.asarray(got[:, :3]), np.asarray(ee[:, :3]), atol=1e-2)
    assert float(np.max(np.asarray(quat.angle_between(got[:, 3:], ee[:, 3:])))) < 0.1
    assert np.max(np.abs(np.diff(q, axis=0))) < 0.5  # continuous: warm-started
