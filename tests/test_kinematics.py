"""End-effector kinematics (both evaluators: MJX and the serial chain) against MuJoCo's C kinematics, Jacobians
against mj_jacSite and finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxho import kinematics, robots

B = 24  # fixed batch: one compile per robot and function
NEXTAGE = robots.load("nextage")
BAXTER = robots.load("baxter")
ROBOTS = {"nextage": NEXTAGE, "baxter": BAXTER}

METHODS = kinematics.METHODS
POSES_JACS = {
    (name, m): jax.jit(lambda q, r=r, m=m: kinematics.ee_poses_and_jacobians(r, q, m))
    for name, r in ROBOTS.items()
    for m in METHODS
}
NEXTAGE_POSES = {m: jax.jit(lambda q, m=m: kinematics.ee_poses(NEXTAGE, q, m)) for m in METHODS}


def random_configs(robot, seed, n=B):
    return np.random.default_rng(seed).uniform(robot.q_low, robot.q_high, size=(n, robot.nq))


def c_reference(robot, q):
    """(poses (n_arms, 7), jacobians (n_arms, 6, arm_dof)) from C MuJoCo in float64."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    poses, jacs = [], []
    for site, dofs in zip(robot.ee_sites, robot.arm_dofs):
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, d.site_xmat[site])
        poses.append(np.concatenate([d.site_xpos[site], quat]))
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, site)
        jacs.append(np.concatenate([jacp, jacr])[:, list(dofs)])
    return np.array(poses), np.array(jacs)


def c_fd_jacobian(robot, q, eps=1e-6):
    """Central finite differences of the C poses; angular rows from the rotation between the two quaternions."""
    cols = []
    for arm, idx in enumerate(robot.arm_qpos):
        arm_cols = []
        for i in idx:
            dq = np.zeros_like(q)
            dq[i] = eps
            pp = c_reference(robot, q + dq)[0][arm]
            pm = c_reference(robot, q - dq)[0][arm]
            v = (pp[:3] - pm[:3]) / (2 * eps)
            # rotation vector of pp * conj(pm) (small angle: 2 * vector part, sign-aligned)
            w0, v0 = pm[3], -pm[4:]
            w1, v1 = pp[3], pp[4:]
            rel_w = w1 * w0 - v1 @ v0
            rel_v = w1 * v0 + w0 * v1 + np.cross(v1, v0)
            arm_cols.append(np.concatenate([v, 2 * np.sign(rel_w) * rel_v / (2 * eps)]))
        cols.append(np.stack(arm_cols, -1))
    return np.stack(cols)


def assert_same_quat(a, b, atol):
    dot = np.abs(np.sum(a * b, axis=-1))
    np.testing.assert_allclose(dot, 1.0, atol=atol)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["nextage", "baxter"])
def test_poses_and_jacobians_match_c(name, method):
    robot = ROBOTS[name]
    q = random_configs(robot, seed=1)
    poses, jacs = map(np.asarray, POSES_JACS[name, method](q))
    assert poses.shape == (B, robot.n_arms, 7)
    assert jacs.shape == (B, robot.n_arms, 6, robot.arm_dof)
    for k in range(B):
        ref_pose, ref_jac = c_reference(robot, q[k])
        np.testing.assert_allclose(poses[k, :, :3], ref_pose[:, :3], atol=1e-5)
        assert_same_quat(poses[k, :, 3:], ref_pose[:, 3:], 1e-5)
        np.testing.assert_allclose(jacs[k], ref_jac, atol=1e-5)


@pytest.mark.parametrize("method", METHODS)
def test_ee_poses_match_c_and_pose_jacobian_pass(method):
    q = random_configs(NEXTAGE, seed=2)
    poses = np.asarray(NEXTAGE_POSES[method](q))
    np.testing.assert_allclose(np.linalg.norm(poses[..., 3:], axis=-1), 1.0, atol=1e-6)
    for k in range(B):
        ref_pose, _ = c_reference(NEXTAGE, q[k])
        np.testing.assert_allclose(poses[k, :, :3], ref_pose[:, :3], atol=1e-5)
        assert_same_quat(poses[k, :, 3:], ref_pose[:, 3:], 1e-5)
    np.testing.assert_allclose(np.asarray(POSES_JACS["nextage", method](q)[0]), poses, atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ["nextage", "baxter"])
def test_jacobians_match_finite_differences(name, method):
    robot = ROBOTS[name]
    q = random_configs(robot, seed=3, n=B)
    jacs = np.asarray(POSES_JACS[name, method](q)[1])
    for k in range(4):
        np.testing.assert_allclose(jacs[k], c_fd_jacobian(robot, q[k]), atol=1e-4)


@pytest.mark.parametrize("method", METHODS)
def test_other_joints_move_the_arms_but_not_the_jacobian_columns(method):
    """Chest yaw rotates both end effectors about the vertical; Jacobians stay per-arm (6 columns)."""
    q = np.tile(NEXTAGE.q_home, (B, 1))
    chest = NEXTAGE.mj_model.joint("CHEST_JOINT0").id
    q[1:, NEXTAGE.mj_model.jnt_qposadr[chest]] = np.linspace(-1, 1, B - 1)
    poses = np.asarray(NEXTAGE_POSES[method](q))
    waist = np.array([0.0, 0.0, 0.97])
    r0 = poses[0, :, :3] - waist
    r = poses[:, :, :3] - waist
    np.testing.assert_allclose(r[..., 2], np.broadcast_to(r0[:, 2], r[..., 2].shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(r[..., :2], axis=-1), np.broadcast_to(np.linalg.norm(r0[:, :2], axis=-1), r.shape[:2]), atol=1e-5)


@pytest.mark.parametrize("method", METHODS)
def test_batch_shapes_and_vmap(method):
    """Leading batch dims are supported and agree with vmap (shape-level, no compile)."""
    q = jax.ShapeDtypeStruct((2, 3, NEXTAGE.nq), jnp.float32)
    assert jax.eval_shape(lambda q: kinematics.ee_poses(NEXTAGE, q, method), q).shape == (2, 3, 2, 7)
    qb = jax.ShapeDtypeStruct((5, BAXTER.nq), jnp.float32)
    vm = jax.eval_shape(jax.vmap(lambda q: kinematics.arm_jacobians(BAXTER, q, method)), qb)
    assert vm.shape == (5, 1, 6, 7)


def test_chain_reads_the_mjx_model_arrays():
    """A robot whose MJX link offsets were changed (e.g. randomised lengths): both evaluators see the change."""
    mm = NEXTAGE.mjx_model
    body = NEXTAGE.mj_model.body("LARM_JOINT4_Link").id
    longer = NEXTAGE.replace(mjx_model=mm.replace(body_pos=mm.body_pos.at[body, 2].add(-0.05)))
    q = random_configs(NEXTAGE, seed=4)
    a = np.asarray(jax.jit(lambda q: kinematics.ee_poses(longer, q, "mjx"))(q))
    b = np.asarray(jax.jit(lambda q: kinematics.ee_poses(longer, q, "chain"))(q))
    base = np.asarray(NEXTAGE_POSES["chain"](q))
    np.testing.assert_allclose(b, a, atol=1e-5)
    assert np.all(np.linalg.norm(b[:, 0, :3] - base[:, 0, :3], axis=-1) > 0.01)  # the left arm did change
    np.testing.assert_allclose(b[:, 1], base[:, 1], atol=1e-6)  # the right arm did not


def test_chain_refuses_unsupported_models_and_bad_methods():
    spec = mujoco.MjSpec.from_file(robots.xml_path("baxter"))
    spec.joint("right_e0").type = mujoco.mjtJoint.mjJNT_SLIDE
    slide = BAXTER.replace(mj_model=spec.compile())
    q = jax.ShapeDtypeStruct((BAXTER.nq,), jnp.float32)
    with pytest.raises(ValueError, match="method='chain' needs hinge"):
        jax.eval_shape(lambda q: kinematics.ee_poses(slide, q, "chain"), q)
    with pytest.raises(ValueError, match="method"):
        kinematics.ee_poses(NEXTAGE, np.zeros(NEXTAGE.nq), "fast")


def test_host_reference_helpers():
    """kinematics.mujoco_ee_poses is c_reference's poses over any batch shape; random_configs keeps the margin."""
    rng = np.random.default_rng(7)
    q = kinematics.random_configs(NEXTAGE, rng, 6, margin=0.1)
    idx = list(NEXTAGE.arm_qpos_flat)
    lo, hi = NEXTAGE.q_low[idx], NEXTAGE.q_high[idx]
    assert np.all(q[:, idx] >= lo + 0.1 * (hi - lo) - 1e-12) and np.all(q[:, idx] <= hi - 0.1 * (hi - lo) + 1e-12)
    other = [i for i in range(NEXTAGE.nq) if i not in idx]
    np.testing.assert_array_equal(q[:, other], np.broadcast_to(NEXTAGE.q_home[other], (6, len(other))))
    got = kinematics.mujoco_ee_poses(NEXTAGE, q.reshape(2, 3, -1))
    assert got.shape == (2, 3, NEXTAGE.n_arms, 7)
    for k in range(6):
        np.testing.assert_array_equal(got.reshape(6, NEXTAGE.n_arms, 7)[k], c_reference(NEXTAGE, q[k])[0])
    with pytest.raises(ValueError, match="q: expected shape"):
        kinematics.mujoco_ee_poses(NEXTAGE, np.zeros(BAXTER.nq))
    for method in ("mjx", "chain"):  # the chain evaluator used to read a short q silently
        for bad in (NEXTAGE.q_home[:-1], np.append(NEXTAGE.q_home, 0.0)):
            with pytest.raises(ValueError, match="q: expected shape"):
                kinematics.ee_poses(NEXTAGE, bad, method=method)
        with pytest.raises(ValueError, match="q contains NaN"):
            kinematics.ee_poses(NEXTAGE, np.full(NEXTAGE.nq, np.nan), method=method)
    with pytest.raises(ValueError, match="margin"):
        kinematics.random_configs(NEXTAGE, rng, 2, margin=0.5)
