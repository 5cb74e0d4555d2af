"""Forward kinematics of the end-effector sites on ``mujoco.mjx``, and per-arm geometric Jacobians.

Poses are world-frame ``(position, quaternion (w, x, y, z))`` rows of 7; arm order is ``robot.ee_sites``
(Nextage: 0 = its left, 1 = its right). All functions are pure and un-jitted: jit/vmap them at the call site.
``q`` may carry leading batch dimensions: ``(*batch, nq)``.

Jacobians are geometric (world frame): for the site point p and hinge joint k with world anchor a_k and unit
axis z_k (from ``mjx.kinematics``), column k is ``[z_k × (p − a_k); z_k]``, i.e. rows 0-2 map joint velocities to
the site's linear velocity and rows 3-5 to its angular velocity ω (so that q̇_site = ½ ω ∗ q_site). This is the
same matrix ``mujoco.mj_jacSite`` returns (restricted to the arm's dofs), computed in closed form so one
kinematics pass gives both poses and Jacobians.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxho._mjx import mjx

from jaxho import quat
from jaxho.robots import Robot

Array = jnp.ndarray


def _batched(fn, q: Array):
    """Apply ``fn`` (defined for ``(nq,)``) over the leading dims of ``q``."""
    q = jnp.asarray(q)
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


def _site_jacobians(robot: Robot, d: mjx.Data, pos: Array) -> Array:
    jnts = jnp.array(robot.arm_jnts)  # (n_arms, n)
    anchor = d.xanchor[jnts]  # (n_arms, n, 3)
    axis = d.xaxis[jnts]  # (n_arms, n, 3)
    lin = jnp.cross(axis, pos[:, None, :] - anchor)  # (n_arms, n, 3)
    return jnp.concatenate([lin, axis], axis=-1).swapaxes(-1, -2)  # (n_arms, 6, n)


def ee_poses(robot: Robot, q: Array) -> Array:
    """End-effector poses ``(*batch, n_arms, 7)``: world position, then quaternion (w, x, y, z).

    q: ``(*batch, nq)`` joint positions (all joints, qpos order).
    """
    return _batched(lambda qi: _site_poses(robot, forward(robot, qi)), q)


def ee_poses_and_jacobians(robot: Robot, q: Array) -> tuple[Array, Array]:
    """Poses ``(*batch, n_arms, 7)`` and arm Jacobians ``(*batch, n_arms, 6, arm_dof)`` from one FK pass.

    Jacobian columns follow ``robot.arm_qpos[arm]``; rows are [linear; angular] velocity in the world frame.
    """

    def one(qi):
        d = forward(robot, qi)
        poses = _site_poses(robot, d)
        return poses, _site_jacobians(robot, d, poses[:, :3])

    return _batched(one, q)


def arm_jacobians(robot: Robot, q: Array) -> Array:
    """Per-arm 6 × arm_dof geometric Jacobians ``(*batch, n_arms, 6, arm_dof)`` (see module docstring)."""
    return ee_poses_and_jacobians(robot, q)[1]


__all__ = ["forward", "ee_poses", "ee_poses_and_jacobians", "arm_jacobians"]
