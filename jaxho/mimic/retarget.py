"""Ground-truth retargeting: human hand pose → Baxter end-effector pose → joints, with a human-like elbow.

Workspace mapping. The calibrated tracking frame is the robot's world frame (:mod:`jaxho.mimic.human`), so the
desired end-effector position is the right controller's position itself, P_d = P_R, and its orientation
R_d = R_R · R_c2ee with the fixed R_c2ee = C_handᵀ · R_x(π) (C_hand: :func:`~jaxho.mimic.tracking.controller_offset`),
so the gripper's approach axis z points along the hand (out of the fingers, like a racket handle), its x axis
toward the thumb. Keeping P_d = P_R is what makes Eq. 6 (J = P_d − wv, with P_d the tracked hand position)
meaningful for architecture A.

Wrist point and wrist vector (Sec. 3.1, Eq. 6). J is the origin of Baxter's wrist-pitch joint w1 (the start of
the short wrist links; the robot-arm joints s0..e1 and the forearm roll w0 place it), and

    wv = p_ee − J        (world frame; "the end-effector position in a local frame at J with the global
                          frame's orientation", which is what the paper's rotation by the arm's R gives)

Redundancy. Baxter's arm has 7 joints for a 6-D pose; the one-dimensional self-motion is resolved toward the
human's elbow: the robot elbow point (joint e1's origin) is pulled, along the null space of the end-effector
task, toward s1 + L_upper · u, where u is the unit direction from the human's shoulder to the elbow and L_upper
Baxter's s1→e1 distance, with a weak push away from the joint limits. One step (task-priority damped least
squares, Siciliano & Slotine 1991, specialised to a 1-D null space):

    Δq₁ = W Jᵀ (J Jᵀ + λ₁ I)⁻¹ e_pose      (joints at a limit with an outward step frozen, as in jaxho.ik)
    n   = the null vector of J (last right-singular vector), v = J_el n
    α   = k_el · vᵀ (e_el − J_el Δq₁) / (vᵀ v + λ₂) − k_lim · nᵀ ∇ Σ((q − q_mid)/q_half)²/2,  |α| ≤ α_max
    q  ← clip(q + Δq₁ + α n, q_low, q_high)

``jaxho.ik`` solves the end-effector task only (no secondary task), so this module adds the null-space step
on top of ``mjx.kinematics`` (:func:`jaxho.kinematics.forward`); the first sample of a trajectory gets
``n_init_iters`` iterations from q_home; later samples warm-start from the
previous solution, so joint trajectories are continuous. Optionally (``n_fallback_iters`` > 0) a sample whose
tracked solution is stuck at joint limits (residual above ``fallback_tol``) is re-solved from q_home and the
better result kept; this is off by default: the restarts land on other IK branches, and labels that jump
between branches (wrist flips) make the human→joint mapping multi-valued and unlearnable (measured: with
restarts 93 % of 8 s trajectories had a joint jump > 0.5 rad and every network regressed to the mean).

Damping. Many tracked hand poses (the backswing, low or far reaches) are outside Baxter's workspace; with
light damping (λ₁ = 1e-4) and large steps the warm-started solver chatters between joint limits there, and
the labels jump by up to 1 rad from one tick to the next even without restarts. The defaults
(λ₁ = 3e-2 m², steps ≤ 0.15 rad, 6 iterations per tick) trade a little convergence on reachable targets for
continuity; measured on 16 clean 8 s rallies: trajectories with a jump > 0.5 rad 81 % → 12 %, RMS
end-effector residual 10.2 → 6.3 cm (more iterations per tick make the chatter worse again).

Wrist posture. With the hand's axis as the approach axis, a straight human wrist puts Baxter's wrist at its
singularity (w1 ≈ 0), where only w0 + w2 is fixed: w0 − w2 drifted with the history and the two rolls ran
into their ±3.06 limits and flipped (w0 and w2 spread over their whole range, std ≈ 2 rad, a third of the
samples at a limit), so the same hand pose got labels a full turn apart. The end-effector step therefore
carries a small posture term (``posture_gain`` μ on ``posture_joints``, w0 and w2, pulled toward 0):

    Δq₁ = (Jᵀ J + λ₁ I + μ D)⁻¹ (Jᵀ e_pose − μ D q)

which fixes the free combination and keeps the rolls mid-range (measured, 16 clean rallies: w0 / w2 std
1.98 / 1.87 → 0.25 / 0.43 rad, none within 0.26 rad of a limit; RMS residual 6.3 → 4.2 cm).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxho import kinematics, quat
from jaxho._checks import finite_at_least, inward, is_number
from jaxho.mimic.human import rot_x
from jaxho.mimic.tracking import controller_offset
from jaxho.robots import Robot

__all__ = [
    "RetargetConfig", "RetargetInfo", "WRIST_JOINT", "ELBOW_JOINT", "SHOULDER_JOINT", "arm_points",
    "wrist_vector", "ee_pose", "c2ee", "desired_pose", "elbow_target", "ik_step", "solve_trajectory",
]

WRIST_JOINT = "right_w1"  # J of Eq. 6
ELBOW_JOINT = "right_e1"
SHOULDER_JOINT = "right_s1"


@flax.struct.dataclass
class RetargetConfig:
    """Static solver settings. rot_weight: m/rad; lam_pose, lam_elbow: damping (m²); elbow_gain ∈ [0, 1]."""

    n_iters: int = flax.struct.field(pytree_node=False, default=6)
    n_init_iters: int = flax.struct.field(pytree_node=False, default=40)
    rot_weight: float = flax.struct.field(pytree_node=False, default=0.3)
    lam_pose: float = flax.struct.field(pytree_node=False, default=3e-2)
    lam_elbow: float = flax.struct.field(pytree_node=False, default=1e-3)
    elbow_gain: float = flax.struct.field(pytree_node=False, default=0.1)
    limit_gain: float = flax.struct.field(pytree_node=False, default=0.05)
    max_null_step: float = flax.struct.field(pytree_node=False, default=0.03)
    max_step: float = flax.struct.field(pytree_node=False, default=0.15)
    fallback_tol: float = flax.struct.field(pytree_node=False, default=0.01)
    n_fallback_iters: int = flax.struct.field(pytree_node=False, default=0)
    posture_gain: float = flax.struct.field(pytree_node=False, default=0.01)
    posture_joints: tuple = flax.struct.field(pytree_node=False, default=(4, 6))

    def __post_init__(self):
        for name, low in (("n_iters", 1), ("n_init_iters", 0), ("n_fallback_iters", 0)):
            v = getattr(self, name)
            if not (is_number(v, integer=True) and v >= low):
                raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
        for name in ("rot_weight", "lam_pose", "lam_elbow", "elbow_gain", "limit_gain", "max_null_step", "max_step",
                     "fallback_tol", "posture_gain"):
            finite_at_least(name, getattr(self, name), 0.0)


@flax.struct.dataclass
class RetargetInfo:
    """Residuals along a trajectory: pos_err (T,) m, rot_err (T,) rad, elbow_err (T,) m."""

    pos_err: jax.Array
    rot_err: jax.Array
    elbow_err: jax.Array


def _jnt(robot: Robot, name: str) -> int:
    return int(robot.mj_model.joint(name).id)


def arm_points(robot: Robot, q: jax.Array) -> dict[str, jax.Array]:
    """World positions (3,) of the s1, e1 and w1 joint origins at q (nq,): keys shoulder, elbow, wrist."""
    d = kinematics.forward(robot, q)
    return {"shoulder": d.xanchor[_jnt(robot, SHOULDER_JOINT)], "elbow": d.xanchor[_jnt(robot, ELBOW_JOINT)],
            "wrist": d.xanchor[_jnt(robot, WRIST_JOINT)]}


def ee_pose(robot: Robot, q: jax.Array) -> jax.Array:
    """End-effector pose (*batch, 7) (position, quaternion w, x, y, z) of Baxter's only arm; q (*batch, nq)."""
    return kinematics.ee_poses(robot, q)[..., 0, :]


def wrist_vector(robot: Robot, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(wv, J) at q (nq,): J the w1 joint origin, wv = p_ee − J (both (3,), world frame; Eq. 6)."""
    J = arm_points(robot, q)["wrist"]
    return ee_pose(robot, q)[:3] - J, J


def c2ee(dtype=None) -> jax.Array:
    """The fixed controller → end-effector rotation R_c2ee as a quaternion (4,) (module docstring)."""
    C = controller_offset(dtype)
    return quat.from_matrix(C.T @ rot_x(jnp.asarray(np.pi, C.dtype)))


def desired_pose(ctrl_pos: jax.Array, ctrl_quat: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Desired end-effector pose from the right controller's pose: (*batch, 3), (*batch, 4) → same."""
    q = quat.normalize(ctrl_quat)
    return ctrl_pos, quat.mul(q, jnp.broadcast_to(c2ee(q.dtype), q.shape))


def _upper_len(robot: Robot) -> float:
    """Shoulder (s1) → elbow (e1) joint-origin distance at q_home, from MuJoCo's C kinematics: a constant
    for the trace (an eager MJX pass here cost 2-10 s on every trace of :func:`ik_step`)."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(robot.q_home, np.float64)
    mujoco.mj_kinematics(m, d)
    return float(np.linalg.norm(d.xanchor[_jnt(robot, ELBOW_JOINT)] - d.xanchor[_jnt(robot, SHOULDER_JOINT)]))


def elbow_target(robot: Robot, shoulder: jax.Array, elbow_dir: jax.Array) -> jax.Array:
    """Robot elbow target (3,): s1 origin + L_upper · unit(elbow_dir)."""
    u = elbow_dir / jnp.maximum(jnp.linalg.norm(elbow_dir), 1e-9)
    return shoulder + _upper_len(robot) * u


def ik_step(robot: Robot, cfg: RetargetConfig, q, pos, rot, elbow_dir, null_on=True):
    """One task-priority step (module docstring) at q (nq,) toward pose (pos (3,), rot (4,)) with the elbow
    pulled toward ``elbow_dir`` (3,) → (q_new (nq,), pos_err, rot_err, elbow_err) (errors at q);
    ``null_on=False`` takes the end-effector step only.

    One ``mjx.kinematics`` pass: the end-effector and elbow Jacobians are :func:`jaxho.kinematics.hinge_jacobian`
    of the joint anchors and axes.
    """
    dt = q.dtype
    idx = jnp.array(robot.arm_qpos[0])
    jn = jnp.array(robot.arm_jnts[0])
    site = robot.ee_sites[0]
    d = kinematics.forward(robot, q)
    anchors, axes = d.xanchor[jn], d.xaxis[jn]  # (n, 3)
    p = d.site_xpos[site]
    r = quat.from_matrix(d.site_xmat[site].reshape(3, 3))
    Jee = kinematics.hinge_jacobian(anchors, axes, p)  # (6, n)
    e_p = pos - p
    e_r = quat.to_rotvec(quat.mul(rot, quat.conj(r)))
    w = jnp.array([1, 1, 1, cfg.rot_weight, cfg.rot_weight, cfg.rot_weight], dt)
    J = Jee * w[:, None]
    e = jnp.concatenate([e_p, e_r]) * w
    n = J.shape[1]
    lo, hi = (jnp.asarray(b)[idx] for b in inward(robot.q_low, robot.q_high, dt))  # within the float64 limits
    x = q[idx]
    eye6 = cfg.lam_pose * jnp.eye(6, dtype=dt)

    # posture term (posture_gain > 0): the wrist rolls are pulled toward 0 with weight mu, which fixes the
    # otherwise free w0 - w2 at the wrist singularity (w1 ~ 0) and keeps the rolls away from their limits:
    # dq = (J^T J + lam I + mu D)^-1 (J^T e - mu D x)
    D = jnp.zeros((n,), dt).at[jnp.array(cfg.posture_joints, jnp.int32)].set(cfg.posture_gain)

    def dls(Jm, free):
        if cfg.posture_gain > 0:
            Dm = D * free
            A = Jm.T @ Jm + cfg.lam_pose * jnp.eye(n, dtype=dt) + jnp.diag(Dm)
            return jnp.linalg.solve(A, Jm.T @ e - Dm * x)
        return Jm.T @ jnp.linalg.solve(Jm @ Jm.T + eye6, e)

    dq1 = dls(J, jnp.ones((n,), dt))
    # joints at a limit whose step points outward are frozen and the step recomputed (as jaxho.ik does)
    blocked = ((x <= lo) & (dq1 < 0)) | ((x >= hi) & (dq1 > 0))
    free = (~blocked).astype(dt)
    dq1 = jnp.where(blocked, 0.0, dls(J * free[None, :], free))
    # self-motion: the 1-D null space of the 6 x 7 Jacobian
    nvec = jnp.linalg.svd(J, full_matrices=True)[2][-1]  # (n,)
    # elbow task: the e1 origin moves with the joints proximal to it only
    k_el = robot.arm_jnts[0].index(_jnt(robot, ELBOW_JOINT))
    p_el = d.xanchor[_jnt(robot, ELBOW_JOINT)]
    mask = (jnp.arange(n) < k_el).astype(dt)
    J_el = kinematics.hinge_jacobian(anchors, axes, p_el)[:3] * mask  # (3, n), translation rows
    e_el = elbow_target(robot, d.xanchor[_jnt(robot, SHOULDER_JOINT)], elbow_dir) - p_el
    v = J_el @ nvec
    a_el = v @ (e_el - J_el @ dq1) / (v @ v + cfg.lam_elbow)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    a_lim = -cfg.limit_gain * nvec @ ((x - mid) / (half * half))
    alpha = jnp.clip(cfg.elbow_gain * a_el + a_lim, -cfg.max_null_step, cfg.max_null_step)
    dq = dq1 + jnp.where(null_on, alpha, 0.0) * nvec
    dq = jnp.where(jnp.all(jnp.isfinite(dq)), dq, 0.0)
    dq = dq * jnp.minimum(1.0, cfg.max_step / jnp.maximum(jnp.max(jnp.abs(dq)), 1e-12))
    x = jnp.clip(x + dq, lo, hi)
    return q.at[idx].set(x), jnp.linalg.norm(e_p), jnp.linalg.norm(e_r), jnp.linalg.norm(e_el)


def solve_trajectory(robot: Robot, pos: jax.Array, rot: jax.Array, elbow_dir: jax.Array,
                     cfg: RetargetConfig = RetargetConfig(), q_init: jax.Array | None = None):
    """Joint trajectory for a desired end-effector trajectory with a human-like elbow.

    pos (T, 3), rot (T, 4), elbow_dir (T, 3) (human shoulder → elbow, world frame); q_init (nq,) start of
    the iterations on the first sample (default q_home), which gets ``n_init_iters`` iterations, every later
    sample ``n_iters`` warm-started from the previous solution. Returns (q (T, nq), :class:`RetargetInfo`
    with the residuals at the returned q); q is within the joint limits and finite. Pure; jit/vmap outside.
    """
    dt = robot.mjx_data.qpos.dtype
    pos, rot, elbow_dir = (jnp.asarray(a, dt) for a in (pos, rot, elbow_dir))
    T = pos.shape[0]
    if pos.shape != (T, 3) or rot.shape != (T, 4) or elbow_dir.shape != (T, 3):
        raise ValueError(f"pos, rot, elbow_dir must be (T, 3), (T, 4), (T, 3); got {pos.shape}, {rot.shape}, "
                         f"{elbow_dir.shape}")
    q = jnp.asarray(robot.q_home if q_init is None else q_init, dt)
    if q.shape != (robot.nq,):
        raise ValueError(f"q_init must have shape ({robot.nq},), got {q.shape}")
    n_lead = -(-cfg.n_init_iters // cfg.n_iters)  # ticks on the first target before the trajectory starts
    lead = lambda a: jnp.concatenate([jnp.repeat(a[:1], n_lead, 0), a], 0)  # noqa: E731
    rot = quat.normalize(rot)

    home = jnp.asarray(robot.q_home, dt)
    n_it, n_fb = cfg.n_iters, cfg.n_fallback_iters

    def tick(q, target):
        p, r, u = target

        # iterations 0..n_it-1 track from the previous solution (the last one end-effector only); at n_it the
        # residual is read; if it exceeds fallback_tol, iterations n_it+1..n_it+n_fb restart from q_home (a
        # tracked solution stuck at joint limits), and the better of the two is kept.
        def it(i, carry):
            q, best_q, best_err, errs = carry
            null_on = (i < n_it - 1) | ((i > n_it) & (i < n_it + n_fb))
            q_new, pe, re, ee = ik_step(robot, cfg, q, p, r, u, null_on=null_on)
            err = pe + cfg.rot_weight * re
            at_check = i == n_it
            better = err < best_err
            best_q = jnp.where(at_check | (better & (i > n_it)), q, best_q)
            best_err = jnp.where(at_check | (better & (i > n_it)), err, best_err)
            errs = jnp.where(at_check | (better & (i > n_it)), jnp.stack([pe, re, ee]), errs)
            stuck = at_check & (pe > cfg.fallback_tol) & (n_fb > 0)
            q_next = jnp.where(i < n_it, q_new, jnp.where(stuck, home, jnp.where(at_check, q, q_new)))
            # a lane that is not stuck stops moving after the check
            q_next = jnp.where((i >= n_it) & (best_err <= cfg.fallback_tol) & ~stuck, q, q_next)
            return q_next, best_q, best_err, errs

        init = (q, q, jnp.asarray(jnp.inf, dt), jnp.zeros(3, dt))
        _, q, _, errs = jax.lax.fori_loop(0, n_it + 1 + n_fb + 1, it, init)
        return q, (q, errs)

    _, (qs, errs) = jax.lax.scan(tick, q, (lead(pos), lead(rot), lead(elbow_dir)))
    qs, errs = qs[n_lead:], errs[n_lead:]
    return qs, RetargetInfo(pos_err=errs[:, 0], rot_err=errs[:, 1], elbow_err=errs[:, 2])
