"""Damped-least-squares (Levenberg–Marquardt) inverse kinematics: one arm, and two arms in absolute/relative
coordinates (handover paper, Eqs. 2-3).

Unknowns are the arm joints only (``robot.arm_qpos``); the other joints (Nextage chest and head) keep the values
of ``q0``. Each iteration linearises the stacked error e = [e_a; e_r] (bimanual) or e = [e_pos; e_rot] (one arm)

    e_pos = y* − y,   e_rot = rotvec(q* ∗ q̄)   (world frame; relative: R_1 rotvec(q_r* ∗ q̄_r))

with the exact Eq. 3 Jacobian (:func:`jaxho.bimanual.task_jacobian`), weights orientation rows by
``cfg.rot_weight`` (metres per radian) and takes the Levenberg–Marquardt step

    (Jᵀ J + λ I) Δ = Jᵀ e,   λ = μ · ½|e|² + λ_0

(error-scaled damping, Sugihara 2011, times an adaptive factor μ: divided by ``mu_down`` after a step that lowers
the cost, multiplied by ``mu_up`` and the step rejected otherwise), solved by an unrolled 12 × 12 Cholesky. Joint
limits are always respected: joints at a limit whose descent direction Jᵀe points outwards are frozen for that
step (their column removed) and the result is clipped into [q_low, q_high] (rounded inwards in float32).

Starts and restarts (per arm): each arm's target pose (from Eq. 2 inverted, :func:`jaxho.bimanual.per_arm`) is
looked up in a fixed table of ``cfg.table_size`` uniform arm configurations and their C-MuJoCo end-effector poses
(voxel-indexed, built once per process). After evaluating q0, an arm whose nearest table pose is closer to its
target than q0's pose starts from that table configuration; an arm that has not converged ``cfg.stall_iters``
iterations after its last start restarts from the next-nearest one (up to ``cfg.restarts``). A fixed iteration
budget with early exit runs under ``lax.while_loop``; under ``vmap`` each lane stops changing once it has
converged (per-lane convergence mask) and the loop ends when every lane is done. The best configuration seen is
returned, so an unreachable target yields the closest reachable pose found and its residual. Steps are guarded
against non-finite values: the result is never NaN.

``track_bimanual`` / ``track_arm``: ``n_iters`` damped steps from a warm start (no rejection, no restarts), for
a control tick.

All functions are pure and un-jitted (callers jit). Inputs may carry matching/broadcastable leading batch
dimensions; the solver is vmapped over them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import lax

from jaxho import bimanual, kinematics, quat
from jaxho._checks import check_field_types, finite_at_least, inward, is_concrete, is_number
from jaxho.robots import Robot

Array = jnp.ndarray


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Solver settings (static; hashable, so it can be a ``static_argnames`` of ``jax.jit``).

    max_iters:     iteration budget of :func:`solve_bimanual` / :func:`solve_arm` (one FK + Jacobian each).
    pos_tol:       convergence threshold on every position residual (m).
    rot_tol:       convergence threshold on every orientation residual (rad).
    rot_weight:    weight of orientation rows relative to position rows (m/rad).
    mu0, mu_down, mu_up, mu_min, mu_max: adaptive damping factor μ (see module docstring).
    lambda0:       constant damping floor λ_0 (m²), keeps the step bounded at singularities.
    max_step:      largest joint change per iteration (rad, ∞-norm).
    restarts:      seed configurations tried per arm after stalls (0 disables restarts): the arm configurations
                   of a fixed table (``table_size`` uniform samples in the limits) whose end-effector poses
                   are nearest the arm's target, nearest first.
    stall_iters:   an arm restarts when it has not converged this many iterations after its last start.
    table_size:    size of that table per arm.
    compact_after, compact_fraction: batched solves (vmapped lanes stop together, at the slowest one) run every
                   lane for ``compact_after`` iterations, then only the ``ceil(compact_fraction · batch)``
                   lanes that have not converged (lowest cost first, so unreachable targets do not take the
                   slots of slow reachable ones) go on to ``max_iters``; lanes beyond that count keep their best
                   configuration so far. ``compact_after = 0`` disables it.
    kinematics:    forward-kinematics evaluator, ``"chain"`` or ``"mjx"`` (:mod:`jaxho.kinematics`; same
                   results to rounding, the chain is faster — ``experiments/bench_ik.py``).
    """

    max_iters: int = 80
    pos_tol: float = 1e-4
    rot_tol: float = 1e-3
    rot_weight: float = 0.2
    mu0: float = 1.0
    mu_down: float = 3.0
    mu_up: float = 6.0
    mu_min: float = 1e-3
    mu_max: float = 1e6
    lambda0: float = 1e-7
    max_step: float = 0.6
    restarts: int = 8
    stall_iters: int = 8
    table_size: int = 16384
    compact_after: int = 16
    compact_fraction: float = 0.25
    kinematics: str = "chain"

    def __post_init__(self):
        check_field_types(self)  # IKConfig(rot_weight="a") names the field instead of a TypeError
        for name in ("max_iters", "restarts", "stall_iters", "table_size", "compact_after"):
            v = getattr(self, name)
            if not is_number(v, integer=True) or v < (1 if name in ("max_iters", "table_size") else 0):
                raise ValueError(f"IKConfig.{name} must be a non-negative int (max_iters, table_size ≥ 1), got {v!r}")
        if self.kinematics not in kinematics.METHODS:
            raise ValueError(f"IKConfig.kinematics must be one of {kinematics.METHODS}, got {self.kinematics!r}")
        if not 0.0 < self.compact_fraction <= 1.0:
            raise ValueError(f"IKConfig.compact_fraction must be in (0, 1], got {self.compact_fraction!r}")
        for name in ("pos_tol", "rot_tol", "rot_weight", "mu0", "mu_down", "mu_up", "mu_min", "mu_max", "max_step"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"IKConfig.{name} must be a finite positive number, got {v!r}")
        finite_at_least("IKConfig.lambda0", self.lambda0, 0.0)  # NaN rejected every step; < 0 undamps it
        if self.mu_min > self.mu_max:
            raise ValueError(f"IKConfig.mu_min ({self.mu_min!r}) must not exceed mu_max ({self.mu_max!r})")


@flax.struct.dataclass
class IKInfo:
    """Residuals of an IK result (per lane under vmap).

    pos_err:    ``(k,)`` position residual norms (m); bimanual k = 2: [absolute, relative]; one arm k = 1.
    rot_err:    ``(k,)`` orientation residual angles (rad), same order.
    converged:  ``()`` bool, every residual within tolerance.
    iterations: ``()`` int32, iterations used (FK + Jacobian evaluations after the initial one).
    """

    pos_err: Array
    rot_err: Array
    converged: Array
    iterations: Array


# ----------------------------------------------------------------------------------------------- residuals


def _weights(k: int, rot_weight: float, dtype) -> Array:
    """Row weights ``(6k,)``: [1, 1, 1, w, w, w] per task."""
    return jnp.tile(jnp.array([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight], dtype), k)


def _pose_err(target: Array, pose: Array) -> tuple[Array, Array]:
    """Position (m) and orientation (rad) error norms between 7-vector poses."""
    return jnp.linalg.norm(target[:3] - pose[:3]), quat.angle_between(pose[3:], target[3:])


def _pose_dist(cfg: IKConfig, target: Array, poses: Array) -> Array:
    """Seed-ranking distance |Δy|² + w² θ² with θ² ≈ 8 (1 − |⟨q, q*⟩|); poses ``(..., 7)`` → ``(...)``."""
    dp = jnp.sum((poses[..., :3] - target[:3]) ** 2, axis=-1)
    dot = jnp.abs(poses[..., 3:] @ quat.normalize(target[3:]))
    return dp + cfg.rot_weight**2 * 8.0 * (1.0 - dot)


def _bimanual_residual(robot: Robot, q_fixed: Array, target: tuple[Array, ...], cfg: IKConfig):
    """x (12,) → (e (12,), J (12, 12), pos_err (2,), rot_err (2,), arm_ok (2,), arm_dist (2,))."""
    abs_pos, abs_quat, rel_pos, rel_quat = target
    arm_targets = bimanual.per_arm(abs_pos, abs_quat, rel_pos, rel_quat)
    idx = jnp.array(robot.arm_qpos_flat)

    def fn(x):
        q = q_fixed.at[idx].set(x)
        poses, jacs = kinematics.ee_poses_and_jacobians(robot, q, cfg.kinematics)
        p1, p2 = poses[0], poses[1]
        e_ap, e_ar, e_rp, e_rr = _bimanual_errors(target, p1, p2)
        e = jnp.concatenate([e_ap, e_ar, e_rp, e_rr])
        J = bimanual.task_jacobian(p1, p2, jacs[0], jacs[1])
        pos_err = jnp.stack([jnp.linalg.norm(e_ap), jnp.linalg.norm(e_rp)])
        rot_err = jnp.stack([_norm(e_ar), _norm(e_rr)])
        arm_ok = jnp.stack([_within(cfg, *_pose_err(t, p)) for t, p in zip(arm_targets, (p1, p2))])
        arm_dist = jnp.stack([_pose_dist(cfg, t, p) for t, p in zip(arm_targets, (p1, p2))])
        return e, J, pos_err, rot_err, arm_ok, arm_dist

    return fn


def _bimanual_errors(target: tuple[Array, ...], p1: Array, p2: Array) -> tuple[Array, ...]:
    """Absolute position, absolute rotation-vector, relative position and relative rotation errors (3,) each."""
    abs_pos, abs_quat, rel_pos, rel_quat = target
    ya, qa, yr, qr = bimanual.absolute_relative(p1, p2)
    return (abs_pos - ya, quat.to_rotvec(quat.mul(abs_quat, quat.conj(qa))), rel_pos - yr,
            bimanual.relative_error_world(p1[3:], qr, rel_quat))


def _bimanual_final(robot: Robot, q_fixed: Array, target: tuple[Array, ...], cfg: IKConfig):
    """x (12,) → (pos_err (2,), rot_err (2,)) [absolute, relative], forward kinematics only."""
    idx = jnp.array(robot.arm_qpos_flat)

    def fn(x):
        poses = kinematics.ee_poses(robot, q_fixed.at[idx].set(x), cfg.kinematics)
        e_ap, e_ar, e_rp, e_rr = _bimanual_errors(target, poses[0], poses[1])
        return jnp.stack([jnp.linalg.norm(e_ap), jnp.linalg.norm(e_rp)]), jnp.stack([_norm(e_ar), _norm(e_rr)])

    return fn


def _arm_errors(target: tuple[Array, Array], pose: Array) -> tuple[Array, Array]:
    """Position error (3,) and rotation-vector error (3,) of a 7-vector pose against (pos, rot)."""
    pos, rot = target
    return pos - pose[:3], quat.to_rotvec(quat.mul(rot, quat.conj(pose[3:])))


def _arm_final(robot: Robot, arm: int, q_fixed: Array, target: tuple[Array, ...], cfg: IKConfig):
    """x (n,) → (pos_err (1,), rot_err (1,)), forward kinematics only."""
    idx = jnp.array(robot.arm_qpos[arm])

    def fn(x):
        e_p, e_r = _arm_errors(target, kinematics.ee_poses(robot, q_fixed.at[idx].set(x), cfg.kinematics)[arm])
        return jnp.linalg.norm(e_p)[None], _norm(e_r)[None]

    return fn


def _arm_residual(robot: Robot, arm: int, q_fixed: Array, target: tuple[Array, ...], cfg: IKConfig):
    """x (n,) → (e (6,), J (6, n), pos_err (1,), rot_err (1,), arm_ok (1,), arm_dist (1,))."""
    pos, rot = target
    idx = jnp.array(robot.arm_qpos[arm])

    def fn(x):
        q = q_fixed.at[idx].set(x)
        poses, jacs = kinematics.ee_poses_and_jacobians(robot, q, cfg.kinematics)
        e_p, e_r = _arm_errors(target, poses[arm])
        pe, re = jnp.linalg.norm(e_p)[None], _norm(e_r)[None]
        dist = _pose_dist(cfg, jnp.concatenate([pos, rot]), poses[arm])[None]
        return jnp.concatenate([e_p, e_r]), jacs[arm], pe, re, _within(cfg, pe, re), dist

    return fn


def _norm(v: Array) -> Array:
    """Euclidean norm with a finite gradient at 0."""
    sq = jnp.sum(v * v, axis=-1)
    return jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), jnp.where(jnp.isnan(sq), sq, 0.0))  # NaN stays


def _within(cfg: IKConfig, pos_err: Array, rot_err: Array) -> Array:
    return jnp.all(pos_err <= cfg.pos_tol) & jnp.all(rot_err <= cfg.rot_tol)


# ----------------------------------------------------------------------------------------------- seeds


_TABLE_SEED = 0


@functools.lru_cache(maxsize=None)
def _table_np(robot_name: str, arm: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(configs (size, n), poses (size, 7)): uniform configurations of one arm and its end-effector poses.

    C MuJoCo forward kinematics at the Python boundary (numpy constants for the traced solver), cached per
    (robot, arm, size); the same fixed-seed table on every call.
    """
    from jaxho import robots

    r = robots.load(robot_name)
    m = r.mj_model
    d = mujoco.MjData(m)
    idx = list(r.arm_qpos[arm])
    site = r.ee_sites[arm]
    rng = np.random.default_rng(_TABLE_SEED)
    qs = rng.uniform(r.q_low[idx], r.q_high[idx], size=(size, len(idx)))
    poses = np.empty((size, 7))
    for k, qa in enumerate(qs):
        d.qpos[:] = r.q_home
        d.qpos[idx] = qa
        mujoco.mj_kinematics(m, d)
        poses[k, :3] = d.site_xpos[site]
        mujoco.mju_mat2Quat(poses[k, 3:], d.site_xmat[site])
    return qs, poses


_GRID = 12  # voxels per axis of the seed index
_CANDIDATES = 256  # table entries stored per voxel


@functools.lru_cache(maxsize=None)
def _index_np(robot_name: str, arm: int, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel index of the table: (lower corner (3,), voxel size (3,), candidates (G³, C) int32), where
    candidates[v] are the C table entries whose positions are nearest the centre of voxel v."""
    _, poses = _table_np(robot_name, arm, size)
    p = poses[:, :3]
    lo, hi = p.min(0), p.max(0)
    h = (hi - lo) / _GRID
    g = (np.arange(_GRID) + 0.5)
    centres = lo + np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) * h
    c = min(_CANDIDATES, size)
    cand = np.empty((len(centres), c), np.int32)
    for i0 in range(0, len(centres), 256):
        d = np.sum((centres[i0:i0 + 256, None, :] - p[None]) ** 2, -1)
        cand[i0:i0 + 256] = np.argpartition(d, c - 1, axis=1)[:, :c]
    return lo, h, cand


def _table(robot: Robot, arm: int, size: int, dtype):
    qs, poses = _table_np(robot.name, arm, size)
    lo, h, cand = _index_np(robot.name, arm, size)
    return (jnp.asarray(qs, dtype), jnp.asarray(poses, dtype), jnp.asarray(lo, dtype), jnp.asarray(h, dtype),
            jnp.asarray(cand))


def _table_frame(robot: Robot, q0: Array, targets: list[Array], arms: tuple[int, ...], lo: Array,
                 hi: Array) -> list[Array]:
    """Arm targets (each ``(m, 7)``) carried into the frame of the seed table, which was built with the non-arm
    joints at q_home. A q0 whose other joints differ (a turned chest) moves each arm's base by a rigid motion M,
    and the arm joints that reach target T there reach M ∘ T in the table: M = B ∘ A⁻¹, with A, B the arm's
    end-effector pose at its home arm joints with q0's, resp. q_home's, other joints. M keeps pose distances, so
    the seed distances keep their meaning. q0 ``(m, nq)``."""
    dtype = q0.dtype
    ix = jnp.array(robot.arm_qpos_flat)
    home = jnp.asarray(robot.q_home, dtype)
    a_pose = kinematics.ee_poses(robot, jnp.clip(q0, lo, hi).at[:, ix].set(home[ix]), method="chain")
    b_pose = kinematics.ee_poses(robot, home, method="chain")
    out = []
    for arm, t in zip(arms, targets):
        qm = quat.mul(b_pose[arm, 3:], quat.conj(a_pose[:, arm, 3:]))  # (m, 4)
        tm = b_pose[arm, :3] - quat.rotate(qm, a_pose[:, arm, :3])
        out.append(jnp.concatenate([tm + quat.rotate(qm, t[:, :3]), quat.mul(qm, t[:, 3:])], -1))
    return out


def _nearest_seeds(cfg: IKConfig, table, target: Array, n: int) -> tuple[Array, Array]:
    """``n`` table configurations near ``target`` (7,), nearest first: (configs ``(n, arm_dof)``, distances
    ``(n,)``; the metric of :func:`_pose_dist`).

    Looks up the voxel of the target position and ranks that voxel's C precomputed position-nearest table
    entries by the full pose distance (C = 256 of 16,384: cheap per lane, unlike a scan of the whole table).
    """
    qs, poses, lo, h, cand = table
    v = jnp.clip(jnp.floor((target[:3] - lo) / h).astype(jnp.int32), 0, _GRID - 1)
    rows = cand[(v[0] * _GRID + v[1]) * _GRID + v[2]]  # (C,)
    dist = _pose_dist(cfg, target, poses[rows])
    picks = []
    for _ in range(n):
        k = jnp.argmin(dist)
        picks.append(k)
        dist = dist.at[k].set(jnp.inf)
    k = jnp.stack(picks)
    return qs[rows[k]], _pose_dist(cfg, target, poses[rows[k]])


# ----------------------------------------------------------------------------------------------- LM core


class _State(flax.struct.PyTreeNode):
    x: Array  # current iterate (n,)
    e: Array  # weighted error at x
    J: Array  # weighted Jacobian at x
    cost: Array
    pos_err: Array
    rot_err: Array
    arm_ok: Array  # (n_arms,) per-arm pose within tolerance
    arm_dist: Array  # (n_arms,) per-arm seed-ranking distance to the arm's target
    mu: Array
    it: Array  # iterations done
    since_start: Array  # (n_arms,) iterations since the arm's last (re)start
    n_restarts: Array  # (n_arms,)
    best_x: Array
    best_cost: Array
    best_pos: Array
    best_rot: Array
    done: Array


def _lm_step(cfg: IKConfig, x, e, J, cost, mu, lo, hi):
    """One limit-aware damped least-squares step (no FK); returns the clipped trial point."""
    n = x.shape[-1]
    eye = jnp.eye(n, dtype=x.dtype)
    lam = mu * cost + cfg.lambda0

    # Joints at a limit whose descent direction (Jᵀe) points outwards are frozen for this step.
    g = J.T @ e
    blocked = ((x <= lo) & (g < 0)) | ((x >= hi) & (g > 0))
    Jm = J * (~blocked)[None, :].astype(J.dtype)
    A = Jm.T @ Jm + lam * eye
    d = _chol_solve(A, Jm.T @ e)
    d = jnp.where(blocked, 0.0, d)
    d = jnp.where(jnp.all(jnp.isfinite(d)), d, 0.0)
    scale = jnp.minimum(1.0, cfg.max_step / jnp.maximum(jnp.max(jnp.abs(d)), 1e-12))
    return jnp.clip(x + scale * d, lo, hi)


def _chol_solve(A: Array, b: Array) -> Array:
    """Solve the SPD system A x = b (n ≤ ~16), unrolled Cholesky; ``(n, n), (n,) -> (n,)``.

    Written out because batched LAPACK calls on tiny matrices dominate the IK step on CPU; unrolled, the
    factorisation vectorises across vmapped lanes.
    """
    n = A.shape[-1]
    cols = []
    L = A
    for k in range(n):
        dk = jnp.sqrt(jnp.maximum(L[k, k], 1e-30))
        col = L[k:, k] / dk
        cols.append(col)
        rest = col[1:]
        L = L.at[k + 1 :, k + 1 :].add(-rest[:, None] * rest[None, :])
    y = []
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc = acc - cols[k][i - k] * y[k]
        y.append(acc / cols[i][0])
    x = [None] * n
    for i in reversed(range(n)):
        acc = y[i]
        for k in range(i + 1, n):
            acc = acc - cols[i][k - i] * x[k]
        x[i] = acc / cols[i][0]
    return jnp.stack(x)


def _solve(cfg: IKConfig, residual: Callable, x0: Array, lo: Array, hi: Array, seeds: Array, seed_dist: Array,
           segments, k: int, state=None, budget: int | None = None):
    """LM with per-arm restarts. seeds: ``(S, n)``; on its r-th restart arm a's joints (``segments[a]``, a
    (start, stop) pair) are set to ``seeds[r, start:stop]``. seed_dist ``(S, n_arms)``: pose distance of each
    seed; after evaluating x0, an arm whose first seed is closer to its target than x0 starts from that seed.
    ``state`` (a :class:`_State` from an earlier call with the same arguments) resumes a solve; ``budget``
    (default ``cfg.max_iters``) caps its iterations. Returns (x, info, state)."""
    w = _weights(k, cfg.rot_weight, x0.dtype)
    n_arms = len(segments)
    n_seeds = seeds.shape[0]
    seg_mask = np.zeros((n_arms, x0.shape[-1]), bool)
    for a, (i0, i1) in enumerate(segments):
        seg_mask[a, i0:i1] = True
    seg_mask = jnp.asarray(seg_mask)

    def evaluate(x):
        e, J, pe, re, ok, dist = residual(x)
        e = e * w
        J = J * w[:, None]
        good = jnp.all(jnp.isfinite(e)) & jnp.all(jnp.isfinite(J))
        e = jnp.where(good, e, 0.0)
        J = jnp.where(good, J, 0.0)
        cost = jnp.where(good, 0.5 * jnp.sum(e * e), jnp.inf)
        pe = jnp.where(good, pe, jnp.inf)
        re = jnp.where(good, re, jnp.inf)
        return e, J, cost, pe, re, ok & good, jnp.where(good, dist, jnp.inf)

    # The first loop iteration evaluates x0 itself (e = 0, J = 0 give a zero step; cost = inf accepts it), so
    # the kinematics is traced once.
    x0 = jnp.clip(x0, lo, hi)
    m = k * 6
    zero = jnp.zeros((), x0.dtype)
    inf_k = jnp.full((k,), jnp.inf, x0.dtype)
    zi = jnp.zeros((n_arms,), jnp.int32)
    s = state if state is not None else _State(
        x=x0, e=jnp.zeros((m,), x0.dtype), J=jnp.zeros((m, x0.shape[-1]), x0.dtype), cost=zero + jnp.inf,
        pos_err=inf_k, rot_err=inf_k, arm_ok=jnp.zeros((n_arms,), bool),
        arm_dist=jnp.full((n_arms,), jnp.inf, x0.dtype), mu=zero + cfg.mu0,
        it=jnp.zeros((), jnp.int32), since_start=zi, n_restarts=zi,
        best_x=x0, best_cost=zero + jnp.inf, best_pos=inf_k, best_rot=inf_k, done=jnp.zeros((), bool),
    )

    budget = cfg.max_iters if budget is None else int(budget)

    def cond(s):
        return (~s.done) & (s.it < budget + 1)

    def body(s):
        stalled = s.since_start >= cfg.stall_iters
        seed_closer = (s.it == 1) & (seed_dist[0] < s.arm_dist)  # right after evaluating x0
        restart = (stalled | seed_closer) & (s.n_restarts < min(cfg.restarts, n_seeds)) & ~s.arm_ok  # (n_arms,)
        any_restart = jnp.any(restart)
        x_trial = _lm_step(cfg, s.x, s.e, s.J, s.cost, s.mu, lo, hi)
        seed_rows = seeds[jnp.minimum(s.n_restarts, n_seeds - 1)]  # (n_arms, n)
        seed_x = jnp.sum(jnp.where(seg_mask, seed_rows, 0.0), axis=0)
        reset = jnp.any(seg_mask & restart[:, None], axis=0)  # (n,)
        x_trial = jnp.where(reset, seed_x, x_trial)
        e, J, cost, pe, re, ok, dist = evaluate(x_trial)
        accept = (cost < s.cost) | any_restart
        sel = lambda a, b: jnp.where(accept, a, b)
        mu = jnp.where(any_restart, cfg.mu0, jnp.where(accept, s.mu / cfg.mu_down, s.mu * cfg.mu_up))
        mu = jnp.clip(mu, cfg.mu_min, cfg.mu_max)
        better = cost < s.best_cost
        selb = lambda a, b: jnp.where(better, a, b)
        conv = _within(cfg, pe, re) & accept
        return _State(
            x=sel(x_trial, s.x), e=sel(e, s.e), J=sel(J, s.J), cost=sel(cost, s.cost),
            pos_err=sel(pe, s.pos_err), rot_err=sel(re, s.rot_err), arm_ok=sel(ok, s.arm_ok),
            arm_dist=sel(dist, s.arm_dist), mu=mu,
            it=s.it + 1,
            since_start=jnp.where(restart, 0, s.since_start + 1),
            n_restarts=s.n_restarts + restart.astype(jnp.int32),
            best_x=selb(x_trial, s.best_x), best_cost=selb(cost, s.best_cost),
            best_pos=selb(pe, s.best_pos), best_rot=selb(re, s.best_rot),
            done=conv | s.done,
        )

    s = lax.while_loop(cond, body, s)
    info = IKInfo(
        pos_err=s.best_pos, rot_err=s.best_rot, converged=_within(cfg, s.best_pos, s.best_rot),
        iterations=s.it - 1,
    )
    return s.best_x, info, s


def _compacted(cfg: IKConfig, run: Callable, inputs: tuple, m: int):
    """vmap ``run(*lane_inputs, state, budget) -> (q, info, state)`` over m lanes, compacting slow lanes.

    Under ``vmap`` a while loop runs until its slowest lane stops (p50 4 iterations, some lanes 80): all lanes run
    ``cfg.compact_after`` iterations, then the ``ceil(cfg.compact_fraction · m)`` unconverged lanes are gathered
    and resumed to ``cfg.max_iters``, and scattered back.
    """
    n_keep = int(math.ceil(m * cfg.compact_fraction))
    if not 0 < cfg.compact_after < cfg.max_iters or n_keep >= m:
        return jax.vmap(lambda *a: run(*a, None, cfg.max_iters))(*inputs)[:2]
    q1, info1, s1 = jax.vmap(lambda *a: run(*a, None, cfg.compact_after))(*inputs)
    # unconverged lanes, lowest cost first: the ones nearest convergence get the remaining budget, so a batch's
    # unreachable targets (which never converge) do not crowd out reachable ones that are slow
    sel = jnp.argsort(jnp.where(s1.done, jnp.inf, s1.best_cost), stable=True)[:n_keep]
    take = lambda t: jax.tree_util.tree_map(lambda a: a[sel], t)  # noqa: E731
    q2, info2, _ = jax.vmap(lambda *a: run(*a[:-1], a[-1], cfg.max_iters))(*take(inputs), take(s1))
    put = lambda a, b: a.at[sel].set(b)  # noqa: E731
    return jax.tree_util.tree_map(put, q1, q2), jax.tree_util.tree_map(put, info1, info2)


def _track(cfg: IKConfig, residual: Callable, x0: Array, lo: Array, hi: Array, k: int, n_iters: int, mu: float,
           final: Callable):
    """``n_iters`` damped steps from a warm start, every step accepted; residual at the final configuration.

    The steps run in one ``lax.fori_loop`` (unrolled they are slower on CPU); the final residual comes from
    ``final(x)`` → (pos_err, rot_err), forward kinematics only, outside the loop, so a caller that drops the info
    (the controller) lets XLA remove it.
    """
    w = _weights(k, cfg.rot_weight, x0.dtype)

    def body(_, x):
        e, J = residual(x)[:2]
        e = e * w
        J = J * w[:, None]
        good = jnp.all(jnp.isfinite(e)) & jnp.all(jnp.isfinite(J))
        e = jnp.where(good, e, 0.0)
        J = jnp.where(good, J, 0.0)
        return jnp.where(good, _lm_step(cfg, x, e, J, 0.5 * jnp.sum(e * e), mu, lo, hi), x)

    x = lax.fori_loop(0, int(n_iters), body, jnp.clip(x0, lo, hi))
    pe, re = final(x)
    good = jnp.isfinite(pe) & jnp.isfinite(re)
    pe, re = jnp.where(good, pe, jnp.inf), jnp.where(good, re, jnp.inf)
    return x, IKInfo(pos_err=pe, rot_err=re, converged=_within(cfg, pe, re), iterations=jnp.int32(n_iters))


# ----------------------------------------------------------------------------------------------- validation


def _check(name: str, x, last: int) -> Array:
    """Shape ``(*batch, last)`` check; finiteness check when ``x`` is concrete. Raises ValueError naming ``name``."""
    if x is None:
        raise ValueError(f"{name}: required")
    if is_concrete(x):
        try:
            x = np.asarray(x) if not isinstance(x, jax.Array) else x
        except (TypeError, ValueError) as err:  # ragged lists and the like
            raise ValueError(f"{name}: not a numeric array ({err})") from None
        if x.dtype.kind not in "biuf":
            raise ValueError(f"{name}: expected real numbers, got dtype {x.dtype}")
    if x.ndim < 1 or x.shape[-1] != last:
        raise ValueError(f"{name}: expected shape (*batch, {last}), got {tuple(x.shape)}")
    if is_concrete(x) and not bool(np.all(np.isfinite(np.asarray(x)))):
        raise ValueError(f"{name}: contains non-finite values")
    return x


def _broadcast_batch(named: dict[str, Array]) -> tuple[int, ...]:
    try:
        return jnp.broadcast_shapes(*(v.shape[:-1] for v in named.values()))
    except ValueError as err:
        shapes = {k: tuple(v.shape) for k, v in named.items()}
        raise ValueError(f"batch dimensions of {', '.join(named)} do not broadcast: {shapes}") from err


def _flatten(batch: tuple[int, ...], args: tuple[Array, ...]) -> tuple[Array, ...]:
    """Broadcast args to ``batch`` leading dims and flatten them to one leading dim (1 for an empty batch)."""
    n = int(np.prod(batch)) if batch else 1
    return tuple(jnp.broadcast_to(a, batch + a.shape[-1:]).reshape((n,) + a.shape[-1:]) for a in args)


def _unflatten(batch: tuple[int, ...], out):
    return jax.tree_util.tree_map(lambda y: y.reshape(batch + y.shape[1:]), out)


def _dtype(robot: Robot):
    return robot.mjx_data.qpos.dtype


def _limits(robot: Robot, dtype) -> tuple[Array, Array]:
    """Joint limits in ``dtype``, rounded inwards so clipped values satisfy the float64 limits exactly."""
    lo, hi = inward(robot.q_low, robot.q_high, dtype)  # traced limits (the robot through jit) too
    return jnp.asarray(lo), jnp.asarray(hi)


def _prepare(robot: Robot, named: dict[str, Array]):
    batch = _broadcast_batch(named)
    dtype = _dtype(robot)
    vals = [jnp.asarray(v, dtype) for v in named.values()]
    # the start configuration (first): a non-finite joint (only reachable under jit, where values are not
    # checked) starts from q_home instead, so no NaN comes back, not even in the joints the IK does not move
    vals[0] = jnp.where(jnp.isfinite(vals[0]), vals[0], jnp.asarray(robot.q_home, dtype))
    return batch, dtype, tuple(vals)


def _bimanual_args(robot: Robot, q, abs_pos, abs_quat, rel_pos, rel_quat, q_name: str):
    if robot.n_arms != 2:
        raise ValueError(f"robot: bimanual IK needs a two-arm robot, {robot.name!r} has {robot.n_arms}")
    return _prepare(
        robot,
        {
            q_name: _check(q_name, q, robot.nq),
            "abs_pos": _check("abs_pos", abs_pos, 3),
            "abs_quat": _check("abs_quat", abs_quat, 4),
            "rel_pos": _check("rel_pos", rel_pos, 3),
            "rel_quat": _check("rel_quat", rel_quat, 4),
        },
    )


def _arm_args(robot: Robot, q, pos, rot, arm, q_name: str):
    if not (isinstance(arm, (int, np.integer)) and 0 <= arm < robot.n_arms):
        raise ValueError(f"arm: {arm!r} is not an arm index of {robot.name!r} ({robot.n_arms} arm(s))")
    return _prepare(
        robot, {q_name: _check(q_name, q, robot.nq), "pos": _check("pos", pos, 3), "rot": _check("rot", rot, 4)}
    )


def _segments(robot: Robot, arms: tuple[int, ...]) -> tuple[tuple[int, int], ...]:
    out, i = [], 0
    for a in arms:
        n = len(robot.arm_qpos[a])
        out.append((i, i + n))
        i += n
    return tuple(out)


# ----------------------------------------------------------------------------------------------- public API


def solve_bimanual(
    robot: Robot,
    q0: Array,
    abs_pos: Array,
    abs_quat: Array,
    rel_pos: Array,
    rel_quat: Array,
    cfg: IKConfig = IKConfig(),
) -> tuple[Array, IKInfo]:
    """Dual-arm IK to absolute/relative targets (Eq. 2 coordinates, Eq. 3 Jacobian).

    q0: ``(*batch, nq)`` start configuration (non-arm joints are kept). abs_pos, rel_pos: ``(*batch, 3)`` (world
    frame; rel_pos = y_2 − y_1); abs_quat, rel_quat: ``(*batch, 4)`` (w, x, y, z), renormalised; rel_quat = q̄_1 ∗ q_2.
    Batch dimensions broadcast. Returns q ``(*batch, nq)`` within the joint limits and :class:`IKInfo`
    (residuals ``(*batch, 2)``: [absolute, relative]).
    """
    batch, dtype, args = _bimanual_args(robot, q0, abs_pos, abs_quat, rel_pos, rel_quat, "q0")
    idx = robot.arm_qpos_flat
    lo, hi = _limits(robot, dtype)
    segments = _segments(robot, (0, 1))
    q0, ap, aq, rp, rq = _flatten(batch, args)
    aq, rq = quat.normalize(aq), quat.normalize(rq)
    m = q0.shape[0]
    if cfg.restarts:
        arm_targets = _table_frame(robot, q0, list(bimanual.per_arm(ap, aq, rp, rq)), (0, 1), lo, hi)  # 2 x (m, 7)
        picked = [jax.vmap(lambda t, tab=_table(robot, a, cfg.table_size, dtype): _nearest_seeds(cfg, tab, t, cfg.restarts))(arm_targets[a])
                  for a in range(2)]
        seeds = jnp.concatenate([p[0] for p in picked], axis=-1)  # (m, S, 12)
        seed_dist = jnp.stack([p[1] for p in picked], axis=-1)  # (m, S, 2)
    else:
        seeds = jnp.clip(q0, lo, hi)[:, None, jnp.array(idx)]
        seed_dist = jnp.full((m, 1, 2), jnp.inf, dtype)

    def one(q0, ap, aq, rp, rq, seeds, seed_dist, state, budget):
        q0 = jnp.clip(q0, lo, hi)
        res = _bimanual_residual(robot, q0, (ap, aq, rp, rq), cfg)
        ix = jnp.array(idx)
        x, info, s = _solve(cfg, res, q0[ix], lo[ix], hi[ix], seeds, seed_dist, segments, 2, state, budget)
        return q0.at[ix].set(x), info, s

    return _unflatten(batch, _compacted(cfg, one, (q0, ap, aq, rp, rq, seeds, seed_dist), m))


def track_bimanual(
    robot: Robot,
    q: Array,
    abs_pos: Array,
    abs_quat: Array,
    rel_pos: Array,
    rel_quat: Array,
    n_iters: int = 1,
    cfg: IKConfig = IKConfig(),
    mu: float = 0.05,
) -> tuple[Array, IKInfo]:
    """Warm-started dual-arm IK update for a control tick: ``n_iters`` (static, 1-3) damped steps from ``q``.

    Same arguments and outputs as :func:`solve_bimanual`; residuals are those at the returned configuration.
    No step rejection and no restarts: one FK + Jacobian per iteration plus one FK for the residual (which XLA
    drops when the caller ignores the info, as the controller does).
    ``mu`` is the fixed damping factor (λ = mu · ½|e|² + λ_0).
    """
    batch, dtype, args = _bimanual_args(robot, q, abs_pos, abs_quat, rel_pos, rel_quat, "q")
    idx = robot.arm_qpos_flat
    lo, hi = _limits(robot, dtype)

    def one(q, ap, aq, rp, rq):
        q = jnp.clip(q, lo, hi)
        target = (ap, quat.normalize(aq), rp, quat.normalize(rq))
        res = _bimanual_residual(robot, q, target, cfg)
        ix = jnp.array(idx)
        x, info = _track(cfg, res, q[ix], lo[ix], hi[ix], 2, int(n_iters), mu, _bimanual_final(robot, q, target, cfg))
        return q.at[ix].set(x), info

    return _unflatten(batch, jax.vmap(one)(*_flatten(batch, args)))


def solve_arm(
    robot: Robot,
    q0: Array,
    pos: Array,
    rot: Array,
    arm: int = 0,
    cfg: IKConfig = IKConfig(),
) -> tuple[Array, IKInfo]:
    """Single-arm IK of arm ``arm`` (Baxter: its only arm) to a world-frame pose.

    q0: ``(*batch, nq)``; pos ``(*batch, 3)``; rot ``(*batch, 4)`` (w, x, y, z), renormalised. Returns q
    ``(*batch, nq)`` (only that arm's joints change) and :class:`IKInfo` with residuals ``(*batch, 1)``.
    """
    batch, dtype, args = _arm_args(robot, q0, pos, rot, arm, "q0")
    idx = robot.arm_qpos[arm]
    lo, hi = _limits(robot, dtype)
    segments = _segments(robot, (arm,))
    q0, p, r = _flatten(batch, args)
    r = quat.normalize(r)
    m = q0.shape[0]
    if cfg.restarts:
        tab = _table(robot, arm, cfg.table_size, dtype)
        (target,) = _table_frame(robot, q0, [jnp.concatenate([p, r], -1)], (arm,), lo, hi)
        seeds, seed_dist = jax.vmap(lambda t: _nearest_seeds(cfg, tab, t, cfg.restarts))(target)
        seed_dist = seed_dist[..., None]  # (m, S, 1)
    else:
        seeds = jnp.clip(q0, lo, hi)[:, None, jnp.array(idx)]
        seed_dist = jnp.full((m, 1, 1), jnp.inf, dtype)

    def one(q0, p, r, seeds, seed_dist, state, budget):
        q0 = jnp.clip(q0, lo, hi)
        res = _arm_residual(robot, arm, q0, (p, r), cfg)
        ix = jnp.array(idx)
        x, info, s = _solve(cfg, res, q0[ix], lo[ix], hi[ix], seeds, seed_dist, segments, 1, state, budget)
        return q0.at[ix].set(x), info, s

    return _unflatten(batch, _compacted(cfg, one, (q0, p, r, seeds, seed_dist), m))


def track_arm(
    robot: Robot,
    q: Array,
    pos: Array,
    rot: Array,
    arm: int = 0,
    n_iters: int = 1,
    cfg: IKConfig = IKConfig(),
    mu: float = 0.05,
) -> tuple[Array, IKInfo]:
    """Warm-started single-arm update for a control tick (see :func:`track_bimanual`)."""
    batch, dtype, args = _arm_args(robot, q, pos, rot, arm, "q")
    idx = robot.arm_qpos[arm]
    lo, hi = _limits(robot, dtype)

    def one(q, p, r):
        q = jnp.clip(q, lo, hi)
        target = (p, quat.normalize(r))
        res = _arm_residual(robot, arm, q, target, cfg)
        ix = jnp.array(idx)
        x, info = _track(cfg, res, q[ix], lo[ix], hi[ix], 1, int(n_iters), mu, _arm_final(robot, arm, q, target, cfg))
        return q.at[ix].set(x), info

    return _unflatten(batch, jax.vmap(one)(*_flatten(batch, args)))


__all__ = ["IKConfig", "IKInfo", "solve_bimanual", "track_bimanual", "solve_arm", "track_arm"]
