"""Prediction errors by share of observed motion (handover paper, Section IV-B and Fig. 3).

Four errors per motion and share, all in the robot frame (metres, radians):

* **trajectory**: mean Euclidean distance between the decoded predicted absolute trajectory (the DMP rolled
  out, :func:`absolute_trajectory`) and the ground-truth receiver trajectory (the minimum-jerk path from the
  robot's initial absolute position to the true goal, duration τ), at the same times t = 0, dt, … ≤ τ_true;
* **goal**: ‖g_pred − g_true‖ of the absolute goal;
* **angle**: |wrap(β_pred − β_true)| of the final object yaw;
* **distance**: |s_pred − s_true| of the final end-effector distance.

Separate-arm (D_s, m = 164) predictions are converted first (:func:`summarize_separate`): absolute trajectory =
mean of the two arm rollouts, goal = midpoint of the two goals, β and s from the goal difference
(:func:`jaxho.data.targets.separate_to_absolute`). The ground truth always comes from the D_a targets.

Everything is a pure function of arrays (vmapped over motions and shares); the caller owns ``jit``. Shapes:
N motions, S shares, T padded frames, m outputs, K = n_steps + 1 trajectory samples.
"""

from __future__ import annotations

import math
import warnings

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import dmp as dmp_lib
from jaxho import trajectory
from jaxho._checks import check_field_types, check_finite, is_concrete
from jaxho.data import targets as targets_lib
from jaxho.data.batching import SHARES, share_lengths

__all__ = [
    "METRICS", "Summary", "EvalConfig", "summarize_absolute", "summarize_separate", "truth_summary",
    "absolute_trajectory", "errors", "prefix_outputs", "evaluate", "mean_by_share", "wrap_angle",
]

#: Names of the four Fig. 3 errors, in plotting order.
METRICS = ("trajectory", "goal", "angle", "distance")


@flax.struct.dataclass
class EvalConfig:
    """How trajectories are sampled (static): dt (s) between samples, n_steps samples after t = 0 (cover the
    longest true τ), min_tau (s): predicted τ is clipped to at least this before a rollout."""

    dt: float = flax.struct.field(pytree_node=False, default=0.02)
    n_steps: int = flax.struct.field(pytree_node=False, default=160)
    min_tau: float = flax.struct.field(pytree_node=False, default=0.1)

    def __post_init__(self):
        check_field_types(self)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be positive, got {self.dt!r}")
        if int(self.n_steps) != self.n_steps or self.n_steps < 1:
            raise ValueError(f"n_steps must be a positive int, got {self.n_steps!r}")
        if not (math.isfinite(self.min_tau) and self.min_tau > 0):
            raise ValueError(f"min_tau must be positive, got {self.min_tau!r}")


@flax.struct.dataclass
class Summary:
    """What the errors compare, in absolute terms: traj (*batch, K, 3) absolute trajectory; goal (*batch, 3);
    beta (*batch,) final yaw; s (*batch,) final end-effector distance."""

    traj: jax.Array
    goal: jax.Array
    beta: jax.Array
    s: jax.Array


def wrap_angle(a: jax.Array) -> jax.Array:
    """Angle to (−π, π]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def absolute_trajectory(cfg: targets_lib.TargetConfig, ecfg: EvalConfig, p: dmp_lib.PositionDMP) -> jax.Array:
    """Roll out one position DMP (start (3,), goal (3,), weights (n_basis, 3), tau ()) at ``ecfg.dt``:
    (n_steps + 1, 3). τ is clipped to ≥ ``ecfg.min_tau``; vmap for batches."""
    p = p.replace(tau=jnp.maximum(p.tau, ecfg.min_tau))
    return dmp_lib.integrate_position(cfg.dmp, p, dmp_lib.init_position(cfg.dmp, p), ecfg.dt, ecfg.n_steps)


def _check_m(name: str, v, m: int) -> jax.Array:
    v = jnp.asarray(v)
    if v.ndim < 1 or v.shape[-1] != m:
        raise ValueError(f"{name} must have shape (..., {m}), got {v.shape}")
    return v


def _batched(fn, v: jax.Array, k: int) -> jax.Array:
    """Apply a one-sample function over all leading dims of v (*batch, k)."""
    lead = v.shape[:-1]
    out = jax.vmap(fn)(v.reshape((-1, k)))
    return jax.tree.map(lambda a: a.reshape(lead + a.shape[1:]), out)


def summarize_absolute(cfg: targets_lib.TargetConfig, ecfg: EvalConfig, v: jax.Array) -> Summary:
    """Un-standardised D_a vectors (*batch, 3N + 9) → :class:`Summary` (the DMP rolled out)."""
    m = 3 * cfg.dmp.n_basis + 9
    v = _check_m("v", v, m)

    def one(x):
        t = targets_lib.decode_absolute(x, cfg.dmp.n_basis)
        return Summary(traj=absolute_trajectory(cfg, ecfg, t.dmp), goal=t.dmp.goal, beta=t.beta, s=t.s)

    return _batched(one, v, m)


def summarize_separate(cfg: targets_lib.TargetConfig, ecfg: EvalConfig, v: jax.Array) -> Summary:
    """Un-standardised D_s vectors (*batch, 2(3N + 7)) → :class:`Summary` in absolute terms: trajectory = mean
    of the two arm rollouts; goal, β, s from :func:`jaxho.data.targets.separate_to_absolute`."""
    m = 2 * (3 * cfg.dmp.n_basis + 7)
    v = _check_m("v", v, m)

    def one(x):
        p = targets_lib.decode_separate(x, cfg.dmp.n_basis)  # arm axis first
        trajs = jax.vmap(lambda q: absolute_trajectory(cfg, ecfg, q))(p)  # (2, K, 3)
        goal, beta, s = targets_lib.separate_to_absolute(p)
        return Summary(traj=trajs.mean(0), goal=goal, beta=beta, s=s)

    return _batched(one, v, m)


def _check_truth_tau(name: str, ecfg: EvalConfig, tau: jax.Array) -> None:
    """Concrete true τ (*batch,) must be finite and positive (ValueError naming ``name``); one longer than the
    horizon ``n_steps · dt`` warns: the trajectory error then ignores the motion's tail."""
    if not is_concrete(tau) or tau.size == 0:
        return
    check_finite(f"{name}'s true tau", tau)
    tau = np.asarray(tau, np.float64)
    if not np.all(tau > 0):
        raise ValueError(f"{name}: the true tau must be positive, got {tau[tau <= 0][:5].tolist()}")
    horizon = ecfg.n_steps * ecfg.dt
    if tau.max() > horizon + 1e-6:
        warnings.warn(f"{name}: the longest true tau ({tau.max():.3f} s) exceeds the evaluation horizon "
                      f"EvalConfig.n_steps * dt = {ecfg.n_steps} * {ecfg.dt} = {horizon:.3f} s: the trajectory error "
                      f"ignores the motion after it; raise EvalConfig.n_steps to cover it", stacklevel=4)


def _truth(cfg: targets_lib.TargetConfig, ecfg: EvalConfig, v_abs: jax.Array, name: str) -> tuple[Summary, jax.Array]:
    """:func:`truth_summary` with the argument's name for the messages."""
    m = 3 * cfg.dmp.n_basis + 9
    v_abs = _check_m(name, v_abs, m)
    t = targets_lib.decode_absolute(v_abs, cfg.dmp.n_basis)
    _check_truth_tau(name, ecfg, t.dmp.tau)
    times = jnp.arange(ecfg.n_steps + 1, dtype=v_abs.dtype) * ecfg.dt  # (K,)
    tau = t.dmp.tau[..., None]  # (*batch, 1)
    s = trajectory.minimum_jerk_profile(jnp.clip(times / tau, 0.0, 1.0))[..., None]  # (*batch, K, 1)
    traj = t.dmp.start[..., None, :] + (t.dmp.goal - t.dmp.start)[..., None, :] * s
    mask = times <= tau + 1e-6
    return Summary(traj=traj, goal=t.dmp.goal, beta=t.beta, s=t.s), mask


def truth_summary(cfg: targets_lib.TargetConfig, ecfg: EvalConfig, v_abs: jax.Array) -> tuple[Summary, jax.Array]:
    """Ground truth from true D_a vectors (*batch, 3N + 9): (Summary with the exact minimum-jerk trajectory
    from start to goal over τ, mask (*batch, K) of samples with t ≤ τ).

    When concrete, every true τ must be positive and finite (else ValueError); a τ beyond the horizon
    ``ecfg.n_steps · ecfg.dt`` warns (its samples after the horizon do not count: raise ``n_steps``)."""
    return _truth(cfg, ecfg, v_abs, "v_abs")


def errors(pred: Summary, truth: Summary, mask: jax.Array) -> dict[str, jax.Array]:
    """The four errors (*batch,) of matching Summaries (broadcastable) and a trajectory mask (*batch, K)."""
    d = jnp.linalg.norm(pred.traj - truth.traj, axis=-1)  # (*batch, K)
    w = jnp.asarray(mask, d.dtype)
    traj = (d * w).sum(-1) / jnp.maximum(w.sum(-1), 1.0)
    return {"trajectory": traj, "goal": jnp.linalg.norm(pred.goal - truth.goal, axis=-1),
            "angle": jnp.abs(wrap_angle(pred.beta - truth.beta)), "distance": jnp.abs(pred.s - truth.s)}


def prefix_outputs(outputs: jax.Array, lengths: jax.Array, shares: tuple[int, ...] = SHARES) -> jax.Array:
    """Predictions after each share of observed motion from a causal model's per-frame outputs.

    outputs (N, T, m): row t = prediction after frames 0..t; lengths (N,) int → (N, S, m), the row
    ``max(1, ceil(share · L)) − 1`` for each share (:func:`jaxho.data.batching.share_lengths`).
    """
    outputs = jnp.asarray(outputs)
    if outputs.ndim != 3:
        raise ValueError(f"outputs must have shape (N, T, m), got {outputs.shape}")
    lengths = jnp.asarray(lengths)
    if lengths.shape != outputs.shape[:1]:
        raise ValueError(f"lengths must have shape ({outputs.shape[0]},), got {lengths.shape}")
    if is_concrete(lengths) and lengths.size and int(lengths.max()) > outputs.shape[1]:
        raise ValueError(f"lengths must be <= T = {outputs.shape[1]}")
    idx = share_lengths(lengths, shares) - 1  # (N, S)
    return jnp.take_along_axis(outputs, idx[..., None], axis=1)


def evaluate(cfg: targets_lib.TargetConfig, ecfg: EvalConfig, pred: jax.Array, truth_abs: jax.Array,
             kind: str) -> dict[str, jax.Array]:
    """Errors of un-standardised predictions ``pred`` (*batch, m) of ``kind`` "absolute" (m = 84) or
    "separate" (m = 164) against the true D_a vectors ``truth_abs`` (broadcastable to (*batch, 84)).

    E.g. pred (N, S, m) from :func:`prefix_outputs` and truth_abs (N, 1, 84) → four (N, S) arrays. The true τ
    are checked as in :func:`truth_summary`.
    """
    if kind not in ("absolute", "separate"):
        raise ValueError(f"kind must be 'absolute' or 'separate', got {kind!r}")
    pred = _check_m("pred", pred, 3 * cfg.dmp.n_basis + 9 if kind == "absolute" else 2 * (3 * cfg.dmp.n_basis + 7))
    truth_abs = _check_m("truth_abs", truth_abs, 3 * cfg.dmp.n_basis + 9)
    t, mask = _truth(cfg, ecfg, truth_abs, "truth_abs")
    summ = summarize_absolute if kind == "absolute" else summarize_separate
    p = summ(cfg, ecfg, pred)
    try:
        jnp.broadcast_shapes(p.goal.shape, t.goal.shape)
    except ValueError as e:
        raise ValueError(f"truth_abs batch shape {truth_abs.shape[:-1]} does not broadcast with pred "
                         f"{pred.shape[:-1]}") from e
    return errors(p, t, mask)


def mean_by_share(errs: dict[str, jax.Array], valid: jax.Array | None = None) -> dict[str, np.ndarray]:
    """Mean over motions of (N, S) errors → {metric: (S,) numpy}; ``valid`` (N,) selects motions."""
    out = {}
    for k, e in errs.items():
        e = np.asarray(e, np.float64)
        if e.ndim != 2:
            raise ValueError(f"errs[{k!r}] must have shape (N, S), got {e.shape}")
        w = np.ones(e.shape[0]) if valid is None else np.asarray(valid, np.float64)
        out[k] = (w[:, None] * np.where(w[:, None] > 0, e, 0.0)).sum(0) / max(w.sum(), 1.0)  # NaN rows masked
    return out
