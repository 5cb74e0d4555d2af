"""Forward kinematics of the end-effector sites on ``mujoco.mjx``, and per-arm geometric Jacobians.

Poses are world-frame ``(position, quaternion (w, x, y, z))`` rows of 7; arm order is ``robot.ee_sites``
(Nextage: 0 = its left, 1 = its right). All functions are pure and un-jitted: jit/vmap them at the call site.
``q`` may carry leading batch dimensions: ``(*batch, nq)``.

Jacobians are geometric (world frame): for the site point p and hinge joint k with world anchor a_k and unit
axis z_k (from ``mjx.kinematics``), column k is ``[z_k × (p − a_k); z_k]``, i.e. rows 0-2 map joint velocities to
the site's linear velocity and rows 3-5 to its angular velocity ω (so that q̇_site = ½ ω ∗ q_site). This is the
same matrix ``mujoco.mj_jacSite`` returns (restricted to the arm's dofs), computed in closed form so one
kinematics pass gives both poses and Jacobians.

Two evaluators, chosen by ``method``, give the same numbers (to rounding; tested against each other and against
C MuJoCo):

* ``"mjx"`` (default): ``mujoco.mjx.kinematics`` — every body of the model, any joint type.
* ``"chain"``: only the bodies on the path from the world to each end-effector site, both arms at once, one
  depth level of the tree per step (body offset, then the hinge rotation). Hinge joints only, at most one per
  body, joint anchors at the body origin — true of both shipped robots; any other model raises ``ValueError``.
  It reads the same ``robot.mjx_model`` arrays (body_pos, body_quat, jnt_axis, qpos0, site_pos, site_quat), so
  a modified model is honoured. It exists for speed: MJX's generic kinematics is a sequence of scatters over all
  17 Nextage bodies (≈ 0.14 ms per call on a 2-core CPU), the chain is a few fused element-wise kernels
  (measured in ``experiments/bench_ik.py``); the IK uses it by default (``IKConfig.kinematics``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxho._mjx import mjx

from jaxho import quat
from jaxho._checks import as_real_array, check_finite
from jaxho.robots import Robot

Array = jnp.ndarray

METHODS = ("mjx", "chain")
_HINGE = 3  # mujoco.mjtJoint.mjJNT_HINGE


def _batched(robot: Robot, fn, q: Array):
    """Apply ``fn`` (defined for ``(nq,)``) over the leading dims of ``q``, after checking ``q`` at the boundary:
    shape ``(*batch, nq)`` and, when concrete, finite."""
    q = as_real_array("q", q)
    if q.ndim == 0 or q.shape[-1] != robot.nq:
        raise ValueError(f"q: expected shape (..., {robot.nq}) for {robot.name}, got {q.shape}")
    check_finite("q", q)
    if q.ndim == 1:
        return fn(q)
    batch = q.shape[:-1]
    out = jax.vmap(fn)(q.reshape((-1, q.shape[-1])))
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)


def forward(robot: Robot, q: Array) -> mjx.Data:
    """``mjx.kinematics`` at joint positions ``q`` ``(nq,)`` (no batch dims): the full MJX Data."""
    dtype = robot.mjx_data.qpos.dtype
    d = robot.mjx_data.replace(qpos=jnp.asarray(q, dtype))
    return mjx.kinematics(robot.mjx_model, d)


def _site_poses(robot: Robot, d: mjx.Data) -> Array:
    sites = jnp.array(robot.ee_sites)
    body = jnp.array(robot.mj_model.site_bodyid[list(robot.ee_sites)])
    site_quat_local = jnp.asarray(robot.mj_model.site_quat[list(robot.ee_sites)], d.xquat.dtype)
    pos = d.site_xpos[sites]
    rot = quat.normalize(quat.mul(d.xquat[body], site_quat_local))
    return jnp.concatenate([pos, rot], axis=-1)


def hinge_jacobian(anchor: Array, axis: Array, pos: Array) -> Array:
    """Geometric Jacobian of a point on a chain of hinges, columns [z_k × (p − a_k); z_k] (world frame).

    anchor, axis: (..., n, 3) joint anchors and unit axes; pos: (..., 3) the point → (..., 6, n).
    """
    lin = jnp.cross(axis, pos[..., None, :] - anchor)  # (..., n, 3)
    return jnp.concatenate([lin, axis], axis=-1).swapaxes(-1, -2)


def _site_jacobians(robot: Robot, d: mjx.Data, pos: Array) -> Array:
    jnts = jnp.array(robot.arm_jnts)  # (n_arms, n)
    return hinge_jacobian(d.xanchor[jnts], d.xaxis[jnts], pos)


# ------------------------------------------------------------------------------------------- chain evaluator


def _chain_tables(robot: Robot) -> dict[str, np.ndarray]:
    """Static index tables of the world → end-effector paths, padded at the root to one depth ``D``.

    bodies ``(A, D)`` body ids (padding: 0, the world body: zero offset, identity rotation); jnt ``(A, D)``
    joint id (padding 0), has ``(A, D)`` True where the body has its hinge; qadr ``(A, D)`` its qpos index;
    cols ``(A, arm_dof)`` the depth of each arm joint (Jacobian column order ``robot.arm_qpos``).
    """
    m = robot.mj_model
    paths = []
    for s in robot.ee_sites:
        b, path = int(m.site_bodyid[s]), []
        while b != 0:
            path.append(b)
            b = int(m.body_parentid[b])
        paths.append(path[::-1])
    A, D = len(paths), max(len(p) for p in paths)
    bodies, jnt, has, qadr = (np.zeros((A, D), np.int32) for _ in range(4))
    for a, path in enumerate(paths):
        for k, b in enumerate(path):
            d = D - len(path) + k
            bodies[a, d] = b
            if m.body_jntnum[b] > 1:
                raise ValueError(f"robot: method='chain' needs at most one joint per body; body {b} has more")
            if m.body_jntnum[b] == 1:
                j = int(m.body_jntadr[b])
                if m.jnt_type[j] != _HINGE or np.any(m.jnt_pos[j]):
                    raise ValueError(
                        f"robot: method='chain' needs hinge joints anchored at their body origin; joint {j} is not"
                    )
                jnt[a, d], has[a, d], qadr[a, d] = j, 1, m.jnt_qposadr[j]
    cols = np.array(
        [[int(np.flatnonzero((qadr[a] == i) & (has[a] == 1))[0]) for i in robot.arm_qpos[a]] for a in range(A)],
        np.int32,
    )
    return dict(bodies=bodies, jnt=jnt, has=has.astype(bool), qadr=qadr, cols=cols)


def _rot(R: Array, v: Array) -> Array:
    """``R v`` as three broadcast products (no tiny dot kernels); R ``(..., 3, 3)``, v ``(..., 3)``."""
    return R[..., 0] * v[..., 0:1] + R[..., 1] * v[..., 1:2] + R[..., 2] * v[..., 2:3]


def _chain_one(robot: Robot, q: Array, jacobians: bool):
    """Chain evaluator for one ``q`` ``(nq,)``: poses ``(A, 7)`` and, if asked, Jacobians ``(A, 6, arm_dof)``."""
    t = _chain_tables(robot)
    mm = robot.mjx_model
    dtype = jnp.result_type(q.dtype, mm.body_pos.dtype)
    q = q.astype(dtype)
    body_pos = mm.body_pos[t["bodies"]].astype(dtype)  # (A, D, 3)
    body_quat = mm.body_quat[t["bodies"]].astype(dtype)  # (A, D, 4)
    has = jnp.asarray(t["has"])
    axis = jnp.where(has[..., None], mm.jnt_axis[t["jnt"]].astype(dtype), 0.0)  # (A, D, 3)
    half = jnp.where(has, q[t["qadr"]] - mm.qpos0[t["qadr"]].astype(dtype), 0.0) * 0.5
    zero = jnp.zeros(axis.shape[:-1] + (1,), dtype)
    # body rotation times the hinge rotation: body_quat ∗ (cos h, sin h · axis), both terms at once
    local = jnp.cos(half)[..., None] * body_quat + jnp.sin(half)[..., None] * quat.mul(
        body_quat, jnp.concatenate([zero, axis], -1)
    )
    A, D = t["bodies"].shape
    pos = jnp.zeros((A, 3), dtype)
    rot = quat.identity((A,), dtype)
    R = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (A, 3, 3))
    anchors, axes = [], []
    for d in range(D):
        pos = pos + _rot(R, body_pos[:, d])
        rot = quat.normalize(quat.mul(rot, local[:, d]))
        R = quat.to_matrix(rot)
        anchors.append(pos)
        axes.append(_rot(R, axis[:, d]))
    sites = np.asarray(robot.ee_sites)
    site_pos = pos + _rot(R, mm.site_pos[sites].astype(dtype))
    site_rot = quat.normalize(quat.mul(rot, mm.site_quat[sites].astype(dtype)))
    poses = jnp.concatenate([site_pos, site_rot], -1)
    if not jacobians:
        return poses
    cols = jnp.asarray(t["cols"])[..., None]
    anchor = jnp.take_along_axis(jnp.stack(anchors, 1), cols, 1)  # (A, n, 3)
    ax = jnp.take_along_axis(jnp.stack(axes, 1), cols, 1)
    return poses, hinge_jacobian(anchor, ax, site_pos)


def _check_method(method: str) -> None:
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")


# ---------------------------------------------------------------------------------------------------- public


def ee_poses(robot: Robot, q: Array, method: str = "mjx") -> Array:
    """End-effector poses ``(*batch, n_arms, 7)``: world position, then quaternion (w, x, y, z).

    q: ``(*batch, nq)`` joint positions (all joints, qpos order). method: ``"mjx"`` or ``"chain"`` (module
    docstring).
    """
    _check_method(method)
    if method == "chain":
        return _batched(robot, lambda qi: _chain_one(robot, qi, jacobians=False), q)
    return _batched(robot, lambda qi: _site_poses(robot, forward(robot, qi)), q)


def ee_poses_and_jacobians(robot: Robot, q: Array, method: str = "mjx") -> tuple[Array, Array]:
    """Poses ``(*batch, n_arms, 7)`` and arm Jacobians ``(*batch, n_arms, 6, arm_dof)`` from one FK pass.

    Jacobian columns follow ``robot.arm_qpos[arm]``; rows are [linear; angular] velocity in the world frame.
    method: ``"mjx"`` or ``"chain"`` (module docstring).
    """
    _check_method(method)
    if method == "chain":
        return _batched(robot, lambda qi: _chain_one(robot, qi, jacobians=True), q)

    def one(qi):
        d = forward(robot, qi)
        poses = _site_poses(robot, d)
        return poses, _site_jacobians(robot, d, poses[:, :3])

    return _batched(robot, one, q)


def arm_jacobians(robot: Robot, q: Array, method: str = "mjx") -> Array:
    """Per-arm 6 × arm_dof geometric Jacobians ``(*batch, n_arms, 6, arm_dof)`` (see module docstring)."""
    return ee_poses_and_jacobians(robot, q, method)[1]


# ------------------------------------------------------------------------------ host-side (NumPy) helpers


def mujoco_ee_poses(robot: Robot, q) -> np.ndarray:
    """The same poses as :func:`ee_poses`, ``(*batch, n_arms, 7)`` float64, from C MuJoCo's ``mj_kinematics``.

    The reference the two JAX evaluators are checked against; NumPy on the host, one configuration at a time (not
    jittable). q: ``(*batch, nq)``.
    """
    import mujoco

    q = np.asarray(q, np.float64)
    if q.ndim < 1 or q.shape[-1] != robot.nq:
        raise ValueError(f"q: expected shape (..., {robot.nq}) for {robot.name}, got {q.shape}")
    m = robot.mj_model
    d = mujoco.MjData(m)
    flat = q.reshape(-1, robot.nq)
    out = np.zeros((len(flat), robot.n_arms, 7))
    for k, qk in enumerate(flat):
        d.qpos[:] = qk
        mujoco.mj_kinematics(m, d)
        for a, s in enumerate(robot.ee_sites):
            out[k, a, :3] = d.site_xpos[s]
            mujoco.mju_mat2Quat(out[k, a, 3:], d.site_xmat[s])
    return out.reshape(q.shape[:-1] + (robot.n_arms, 7))


def random_configs(robot: Robot, rng: np.random.Generator, n: int, margin: float = 0.05) -> np.ndarray:
    """``(n, nq)`` float64 configurations: arm joints uniform within their limits less ``margin`` of each range at
    both ends (``0 <= margin < 0.5``), every other joint at ``robot.q_home``. For tests and benchmarks."""
    if not 0.0 <= margin < 0.5:
        raise ValueError(f"margin: expected 0 <= margin < 0.5, got {margin}")
    q = np.tile(robot.q_home, (n, 1))
    idx = list(robot.arm_qpos_flat)
    lo, hi = robot.q_low[idx], robot.q_high[idx]
    pad = margin * (hi - lo)
    q[:, idx] = rng.uniform(lo + pad, hi - pad, size=(n, len(idx)))
    return q


__all__ = ["METHODS", "forward", "ee_poses", "ee_poses_and_jacobians", "arm_jacobians", "hinge_jacobian",
           "mujoco_ee_poses", "random_configs"]
