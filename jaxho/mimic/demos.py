"""Demonstration pairs (tracking input, robot joints) collected three ways, each with its own errors (Sec. 2.3,
2.4, 4.1), plus clean pairs for evaluation.

Every pair set comes from one template, so all methods share one compiled function:

    x(t) = Vive(h_in(t))          θ(t) = IK(mover(target(h_label(t))))

* **LfD** (the robot mimics the human): a robot-mover watches the demonstrator and moves Baxter's arm. The
  demonstrator's motion h is tracked as is (h_in = h); the robot copies it late and imperfectly:
  h_label = h(t − L(t)) with a lag L of ``lfd_lag`` s (uniform per trajectory, slowly wandering ±0.03 s);
  copying errors (smooth AR(1) position and orientation offsets); the height difference Δh between mover and
  demonstrator (a vertical offset ``lfd_height_gain``·Δh and a reach scaling about the shoulder); and at
  **hidden points**, where the mover cannot see the hand behind the demonstrator's torso (the mover's eye
  stands at the demonstrator's front right), the mover holds the last pose seen and the errors grow. The arm
  follows the mover's intention through a first-order lag (``lfd_follow_tau``).
* **LfDr** (the human mimics the robot): Baxter plays pre-defined trajectories (retargeted reference motions,
  so every one is reachable by the demonstrator) and the demonstrator, who has watched them before, follows:
  h_label = h, h_in = h(t − L_r) + ε with a short lag L_r of ``lfdr_lag`` s and small smooth joint-space
  imitation errors ε (``lfdr_joint_err`` rad).
* **clean**: h_in = h_label = h (tracking noise only); the evaluation ground truth.
* **hybrid**: half of the LfD and half of the LfDr trajectories, picked at random: the same total size.

Motions: table-tennis rallies with probability ``stroke_fraction`` (per method), otherwise free motions
(:mod:`jaxho.mimic.motions`). Each trajectory has its own demonstrator (``n_demonstrators`` statures drawn
from N(``stature_mean``, ``stature_std``)) and, for LfD, its own robot-mover.

Sizes are configurable (``n_vectors``, ``traj_len``); the paper's ~55,000 vectors are the default.
"""

from __future__ import annotations

import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import quat
from jaxho._checks import finite_at_least, is_number
from jaxho.mimic import human, motions, retarget, tracking
from jaxho.robots import Robot

__all__ = ["CollectConfig", "Pairs", "METHODS", "collect", "hybrid", "pairs_from_motion", "label_targets", "pairs_batch", "concat",
           "n_traj"]

METHODS = {"lfd": 0, "lfdr": 1, "clean": 2}


@flax.struct.dataclass
class CollectConfig:
    """Static collection settings (seconds, metres, radians)."""

    dt: float = flax.struct.field(pytree_node=False, default=0.025)
    traj_len: int = flax.struct.field(pytree_node=False, default=320)
    n_vectors: int = flax.struct.field(pytree_node=False, default=55_000)
    n_demonstrators: int = flax.struct.field(pytree_node=False, default=13)
    stature_mean: float = flax.struct.field(pytree_node=False, default=1.72)
    stature_std: float = flax.struct.field(pytree_node=False, default=0.08)
    stroke_fraction: tuple = flax.struct.field(pytree_node=False, default=(0.7, 0.5, 1.0))  # lfd, lfdr, clean
    noise: tracking.NoiseConfig = flax.struct.field(pytree_node=False, default=tracking.NoiseConfig())
    lfd_lag: tuple = flax.struct.field(pytree_node=False, default=(0.1, 0.3))
    lfd_lag_wander: float = flax.struct.field(pytree_node=False, default=0.03)
    lfd_copy_pos: float = flax.struct.field(pytree_node=False, default=0.015)
    lfd_copy_rot: float = flax.struct.field(pytree_node=False, default=0.08)
    lfd_copy_tau: float = flax.struct.field(pytree_node=False, default=0.6)
    lfd_height_gain: float = flax.struct.field(pytree_node=False, default=0.5)
    lfd_reach_gain: float = flax.struct.field(pytree_node=False, default=0.5)
    lfd_hidden_pos: float = flax.struct.field(pytree_node=False, default=0.04)
    lfd_hidden_rot: float = flax.struct.field(pytree_node=False, default=0.25)
    lfd_follow_tau: float = flax.struct.field(pytree_node=False, default=0.05)
    lfdr_lag: tuple = flax.struct.field(pytree_node=False, default=(0.0, 0.08))
    lfdr_joint_err: float = flax.struct.field(pytree_node=False, default=0.012)
    lfdr_tau: float = flax.struct.field(pytree_node=False, default=0.4)
    retarget: retarget.RetargetConfig = flax.struct.field(pytree_node=False, default=retarget.RetargetConfig())
    chunk: int = flax.struct.field(pytree_node=False, default=32)

    def validate(self) -> "CollectConfig":
        if not self.dt > 0:
            raise ValueError(f"cfg.dt must be positive, got {self.dt!r}")
        for name in ("traj_len", "n_vectors", "n_demonstrators", "chunk"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"cfg.{name} must be a positive int, got {v!r}")
        if self.traj_len < 16:
            raise ValueError(f"cfg.traj_len must be at least 16 samples, got {self.traj_len}")
        for name in ("lfd_lag", "lfdr_lag"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"cfg.{name} must be (lo, hi) with 0 <= lo <= hi, got {(lo, hi)!r}")
        for name in ("lfd_follow_tau", "lfd_copy_tau", "lfdr_tau"):  # time constants (s)
            finite_at_least(f"cfg.{name}", getattr(self, name), 0.0, strict=True)
        sf = self.stroke_fraction
        if not (len(sf) == len(METHODS) and all(is_number(v) and 0 <= v <= 1 for v in sf)):
            raise ValueError(f"cfg.stroke_fraction must be {len(METHODS)} shares in [0, 1] (lfd, lfdr, clean), "
                             f"got {sf!r}")
        return self


@flax.struct.dataclass
class Pairs:
    """Demonstration pairs, one row per trajectory (n trajectories of T samples).

    x (n, T, 28): tracked inputs; theta (n, T, 7): recorded Baxter joints (s0..w2);
    hand_pos (n, T, 3), hand_quat (n, T, 4): desired end-effector pose of the demonstrator's actual
    (untracked, noise-free) hand, the evaluation ground truth; hidden (n, T) bool: LfD hidden points;
    ik_pos_err (n, T): retargeting residual of the recorded joints (m); method (n,) int (:data:`METHODS`);
    stature (n,): demonstrator height (m).
    """

    x: jax.Array
    theta: jax.Array
    hand_pos: jax.Array
    hand_quat: jax.Array
    hidden: jax.Array
    ik_pos_err: jax.Array
    method: jax.Array
    stature: jax.Array

    @property
    def n_vectors(self) -> int:
        return int(self.x.shape[0] * self.x.shape[1])


def n_traj(cfg: CollectConfig) -> int:
    """Trajectories needed for ``cfg.n_vectors`` vectors."""
    return max(1, math.ceil(cfg.n_vectors / cfg.traj_len))


def _ar1(key, T, shape, sigma, tau, dt, dtype):
    return tracking._ar1(key, T, shape, 1.0, float(np.exp(-dt / tau)), dtype) * sigma


def _hidden(frames: human.Frames, body: human.Body) -> jax.Array:
    """(T,) bool: the right hand is hidden from a mover standing at the demonstrator's front right.

    Hidden when, seen horizontally from the mover's eye, the hand lies behind the torso's centre line within
    the torso's half-width (+5 cm) and between hip and shoulder height (+15 cm), or behind the back.
    """
    hip = body.base[:2]
    fwd = jnp.stack([jnp.cos(body.base_yaw), jnp.sin(body.base_yaw)])
    left = jnp.stack([-fwd[1], fwd[0]])
    eye = hip + 1.4 * fwd - 1.2 * left
    hand = frames.r_hand_pos
    c = hip + 0.0 * fwd
    d = (c - eye) / jnp.linalg.norm(c - eye)
    rel = hand[:, :2] - c
    along = rel @ d
    lateral = jnp.abs(rel @ jnp.stack([-d[1], d[0]]))
    z = hand[:, 2]
    in_band = (z > body.hip_h - 0.1) & (z < body.shoulder_h + 0.15)
    behind_torso = (along > 0.0) & (lateral < body.half_width + 0.05) & in_band
    behind_back = (rel @ fwd) < -0.15
    return behind_torso | behind_back


def _hold(hidden, *seqs):
    """Sample-and-hold each (T, d) sequence while ``hidden`` (T,) is true (the first sample is always seen)."""
    hidden = hidden.at[0].set(False)

    def body(prev, inp):
        h, cur = inp
        out = jax.tree_util.tree_map(lambda p, c: jnp.where(h, p, c), prev, cur)
        return out, out

    first = tuple(s[0] for s in seqs)
    _, out = jax.lax.scan(body, first, (hidden, tuple(seqs)))
    return out


def _follow(pos, rot, alpha):
    """First-order follower: y ← y + α (target − y) (slerp for rotations); α scalar in (0, 1]."""

    def body(carry, inp):
        p, r = carry
        tp, tr = inp
        p = p + alpha * (tp - p)
        r = quat.normalize(quat.slerp(r, tr, alpha))
        return (p, r), (p, r)

    _, (ps, rs) = jax.lax.scan(body, (pos[0], rot[0]), (pos, rot))
    return ps, rs


def label_targets(key, cfg: CollectConfig, h, stature, stature_mover, method) -> dict:
    """Everything of :func:`pairs_from_motion` before the IK: dict with x (T, 28), hand_pos (T, 3),
    hand_quat (T, 4) (the tracked person's actual hand, desired-pose convention), the pose the robot is put
    in P (T, 3), R (T, 4), the elbow direction u (T, 3) used for its redundancy, and hidden (T,). Pure."""
    T = h.shape[0]
    dt = cfg.dt
    dtype = h.dtype
    is_lfd = method == 0
    is_lfdr = method == 1
    ks = jax.random.split(key, 10)
    body = human.scaled_body(stature)
    fk = jax.vmap(human.forward, in_axes=(None, 0))
    # input side: what the Vive records
    lag_in = jnp.where(is_lfdr, jax.random.uniform(ks[0], (), dtype, *cfg.lfdr_lag), 0.0)
    eps = _ar1(ks[1], T, (human.N_POSE,), cfg.lfdr_joint_err, cfg.lfdr_tau, dt, dtype)
    eps = eps * jnp.where(is_lfdr, 1.0, 0.0)
    h_in = human.clip_pose(motions.delay(h, lag_in, dt) + eps)
    x, dev_in = tracking.track(ks[2], body, h_in, cfg.noise, dt)
    hand_pos, hand_quat = retarget.desired_pose(dev_in.pos[:, 0], dev_in.quat[:, 0])
    # label side: the pose the robot is put in
    lag0 = jax.random.uniform(ks[3], (), dtype, *cfg.lfd_lag)
    lag = lag0 + _ar1(ks[4], T, (), cfg.lfd_lag_wander, 1.0, dt, dtype)
    lag = jnp.where(is_lfd, jnp.maximum(lag, 0.0), 0.0)
    h_lab = motions.delay(h, lag, dt)
    fr = fk(body, h_lab)
    dev = jax.vmap(tracking.device_poses)(fr)
    P, R = retarget.desired_pose(dev.pos[:, 0], dev.quat[:, 0])
    u = fr.r_elbow - fr.r_shoulder
    hidden = _hidden(fr, body) & is_lfd
    P, R, u = _hold(hidden, P, R, u)
    soft = _follow(hidden.astype(dtype)[:, None], quat.identity((T,), dtype), 0.2)[0][:, 0]
    e_p = _ar1(ks[5], T, (3,), 1.0, cfg.lfd_copy_tau, dt, dtype) * (cfg.lfd_copy_pos + cfg.lfd_hidden_pos * soft)[:, None]
    e_r = _ar1(ks[6], T, (3,), 1.0, cfg.lfd_copy_tau, dt, dtype) * (cfg.lfd_copy_rot + cfg.lfd_hidden_rot * soft)[:, None]
    dh = stature_mover - stature
    off = cfg.lfd_height_gain * dh * jnp.asarray([0.0, 0.0, 1.0], dtype)
    reach = cfg.lfd_reach_gain * dh / stature * (P - fr.r_shoulder)
    lfd = jnp.where(is_lfd, 1.0, 0.0)
    P = P + lfd * (off + reach + e_p)
    R = quat.normalize(quat.mul(R, quat.from_rotvec(lfd * e_r)))
    alpha = jnp.where(is_lfd, min(1.0, dt / cfg.lfd_follow_tau), 1.0)
    P, R = _follow(P, R, alpha)
    return dict(x=x, hand_pos=hand_pos, hand_quat=hand_quat, P=P, R=R, u=u, hidden=hidden)


def pairs_from_motion(key, robot: Robot, cfg: CollectConfig, h, stature, stature_mover, method) -> dict:
    """One trajectory of pairs from the demonstrator's motion h (T, 20) by ``method`` (0 LfD, 1 LfDr, 2 clean;
    traced) → dict of the :class:`Pairs` fields for this trajectory (no leading n axis). Pure; vmap outside."""
    d = label_targets(key, cfg, h, stature, stature_mover, method)
    q, info = retarget.solve_trajectory(robot, d["P"], d["R"], d["u"], cfg.retarget)
    dtype = h.dtype
    theta = q[:, jnp.array(robot.arm_qpos[0])]
    return dict(x=d["x"], theta=theta.astype(dtype), hand_pos=d["hand_pos"], hand_quat=d["hand_quat"],
                hidden=d["hidden"], ik_pos_err=info.pos_err.astype(dtype), method=jnp.asarray(method, jnp.int32),
                stature=jnp.asarray(stature, dtype))


_COMPILED: dict = {}


def pairs_batch(robot: Robot, cfg: CollectConfig, keys, h, stature, stature_mover, method) -> dict:
    """:func:`pairs_from_motion` vmapped over a batch: keys (B, 2), h (B, T, 20), stature, stature_mover,
    method (B,). Jitted once per (robot, cfg) and cached, so every method and data set shares one compile."""
    k = (id(robot), cfg)
    if k not in _COMPILED:
        _COMPILED[k] = jax.jit(jax.vmap(lambda *a: pairs_from_motion(a[0], robot, cfg, *a[1:])))
    return _COMPILED[k](keys, h, stature, stature_mover, method)


def _gen_motions(cfg: CollectConfig, keys, frac):
    fn = jax.jit(jax.vmap(lambda k, f: motions.motion(k, cfg.traj_len, cfg.dt, f)))
    return fn(keys, frac)


def collect(key: jax.Array, robot: Robot, cfg: CollectConfig, method: str, n: int | None = None) -> Pairs:
    """``n`` trajectories (default: enough for ``cfg.n_vectors``) collected by ``method`` ("lfd", "lfdr",
    "clean"), computed in jitted, vmapped chunks of ``cfg.chunk`` trajectories."""
    cfg.validate()
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    n = n_traj(cfg) if n is None else int(n)
    if n < 1:
        raise ValueError(f"n must be positive, got {n}")
    k_dem, k_mov, k_pick, k_traj = jax.random.split(key, 4)
    dtype = jnp.result_type(float)
    statures = jnp.clip(cfg.stature_mean + cfg.stature_std * jax.random.normal(k_dem, (cfg.n_demonstrators,), dtype),
                        1.5, 1.95)
    movers = jnp.clip(cfg.stature_mean + cfg.stature_std * jax.random.normal(k_mov, (cfg.n_demonstrators,), dtype),
                      1.5, 1.95)
    who = jnp.arange(n) % cfg.n_demonstrators
    keys = jax.random.split(k_traj, 2 * n)
    m = jnp.full((n,), METHODS[method], jnp.int32)
    h = _gen_motions(cfg, keys[n:], jnp.full((n,), cfg.stroke_fraction[METHODS[method]], dtype))
    C = cfg.chunk
    outs = []
    for s in range(0, n, C):
        sl = slice(s, min(n, s + C))
        pad = C - (sl.stop - sl.start)
        args = [keys[sl], h[sl], statures[who[sl]], movers[who[sl]], m[sl]]
        if pad:  # keep one compiled shape
            args = [jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)], 0) for a in args]
        out = pairs_batch(robot, cfg, *args)
        outs.append(jax.tree_util.tree_map(lambda a: a[: C - pad] if pad else a, out))
    d = {k: jnp.concatenate([o[k] for o in outs], 0) for k in outs[0]}
    return Pairs(**d)


def concat(*sets: Pairs) -> Pairs:
    """Trajectories of several pair sets, in order."""
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a, 0), *sets)


def hybrid(key: jax.Array, lfd: Pairs, lfdr: Pairs) -> Pairs:
    """Half of each set's trajectories picked at random, merged and shuffled: as many as ``lfd`` has (Sec. 4.1)."""
    n = lfd.x.shape[0]
    n_a = n // 2
    n_b = n - n_a
    if lfdr.x.shape[0] < n_b:
        raise ValueError(f"lfdr has {lfdr.x.shape[0]} trajectories, needs at least {n_b}")
    k1, k2, k3 = jax.random.split(key, 3)
    ia = jax.random.permutation(k1, n)[:n_a]
    ib = jax.random.permutation(k2, lfdr.x.shape[0])[:n_b]
    take = lambda p, i: jax.tree_util.tree_map(lambda a: a[i], p)  # noqa: E731
    merged = concat(take(lfd, ia), take(lfdr, ib))
    return take(merged, jax.random.permutation(k3, n))
