"""Training targets of the handover networks (Section III-E, Eqs. 10–14) and the generic receiving motions.

Robot frame as in :mod:`jaxho.data.synthetic` (x toward the giver, y to the robot's left, z up). Arm 0 is the
robot's left arm (+y side), arm 1 its right; arm 0 takes the giver's *right* hand, arm 1 the giver's left.

**D_a (Eqs. 10–11), m = 84** — the absolute position DMP of a minimum-jerk path from the robot's fixed initial
absolute position (:data:`ROBOT_INIT`) to the final absolute position (final midpoint of the giver's hands plus
``approach_offset`` toward the robot, along the giver's facing direction), the final object yaw β and the
final end-effector distance s::

    [ start (3) | goal (3) | weights (25 × 3, row-major: w[k, xyz] at 6 + 3k + xyz) | τ | β | s ]

β is the z-rotation of the hand difference vector d = right hand − left hand (β = atan2(−d_x, d_y): 0 when d
points along +y); s = |d| + ``distance_offset``. τ = duration of the recorded motion, (L − 1)/15 s.

**D_s (Eqs. 12–13), m = 164** — one minimum-jerk position DMP per robot arm, from its fixed initial position to
its hand's final position plus the same approach offset and ``distance_offset / 2`` outward (so the two goals'
midpoint and distance equal D_a's goal and s)::

    [ arm 0: start (3) | goal (3) | weights (75) | τ ]  [ arm 1: same ]     (82 + 82)

**Generic motions for the controller** (constructed, not predicted): the absolute orientation (minimum-jerk-timed
SLERP from the initial absolute orientation to ``yaw(β) ∗ q_init``, encoded as a quaternion DMP), the relative
position (minimum jerk of the signed y coordinate from −d₀ to −s, x = z = 0, expressed in the yaw frame of the
object: world frame ``R_z(β) y_r``) and a constant identity relative orientation.

Standardisation statistics travel with the targets (:class:`Targets`); Eq. 14's α weights become a per-output
weight vector (:func:`loss_weights`).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import dmp, quat, trajectory
from jaxho._checks import check_field_types, check_finite, check_last, is_concrete, tuple_fields

__all__ = [
    "RobotInit", "ROBOT_INIT", "TargetConfig", "Layout", "absolute_layout", "separate_layout",
    "AbsoluteTarget", "Targets", "absolute_targets", "separate_targets", "make_targets", "from_dataset",
    "encode_absolute", "decode_absolute", "encode_separate", "decode_separate", "separate_to_absolute",
    "final_yaw_distance", "handover_goal", "arm_goals", "loss_weights", "standardize", "unstandardize", "statistics",
    "absolute_goal_quat", "absolute_orientation_dmp", "relative_position_dmp", "relative_position_world",
    "relative_orientation", "minimum_jerk_dmp",
]


# ----------------------------------------------------------------------------------------------------------
# The robot's fixed initial pose (the one place; the controller uses it too)
# ----------------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RobotInit:
    """Fixed initial pose of the receiving robot's hands, robot frame (Nextage WAIST at floor level).

    abs_pos: initial absolute position y_a = (y₁ + y₂)/2 (m). distance: initial end-effector distance (m):
    arm 0 (left) starts at abs_pos + (0, d/2, 0), arm 1 (right) at abs_pos − (0, d/2, 0).
    abs_quat: initial absolute orientation (w, x, y, z) in the controller's gripper convention; the generic
    absolute orientation goal is ``yaw(β) ∗ abs_quat``.
    """

    abs_pos: tuple[float, float, float] = (0.3, 0.0, 1.0)
    distance: float = 0.3
    abs_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        tuple_fields(self)  # lists become tuples: the config stays hashable (a jit static argument)
        check_field_types(self)  # abs_pos, abs_quat too: tuples of real numbers
        if len(self.abs_pos) != 3 or not all(math.isfinite(v) for v in self.abs_pos):
            raise ValueError(f"abs_pos must be 3 finite numbers, got {self.abs_pos!r}")
        if not (math.isfinite(self.distance) and self.distance > 0):
            raise ValueError(f"distance must be positive, got {self.distance!r}")
        if len(self.abs_quat) != 4 or abs(math.sqrt(sum(v * v for v in self.abs_quat)) - 1) > 1e-6:
            raise ValueError(f"abs_quat must be a unit quaternion (w, x, y, z), got {self.abs_quat!r}")

    @property
    def arm_positions(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Initial positions of arm 0 (left, +y) and arm 1 (right, −y)."""
        x, y, z = self.abs_pos
        h = 0.5 * self.distance
        return (x, y + h, z), (x, y - h, z)

    @property
    def rel_pos(self) -> tuple[float, float, float]:
        """Initial relative position y_r = y₂ − y₁ (arm 1 − arm 0) = (0, −distance, 0)."""
        return (0.0, -self.distance, 0.0)


#: The robot's initial hand pose used by the targets and the controller.
ROBOT_INIT = RobotInit()


@dataclasses.dataclass(frozen=True)
class TargetConfig:
    """How targets are built (static, hashable).

    dmp: DMP configuration (n_basis = 25 gives m = 84 / 164). approach_offset: goal offset toward the robot along
    the giver's facing direction (m, collision margin). height_offset: added to goal z. distance_offset: added
    to the final hand distance for s (m). n_fit: samples of the minimum-jerk path used for fitting.
    alpha_g, alpha_y, alpha_tau, alpha_s: Eq. 14 weights of goal, start, τ and (β, s); weights have weight 1.
    """

    dmp: dmp.DMPConfig = dmp.DMPConfig()
    robot: RobotInit = ROBOT_INIT
    approach_offset: float = 0.10
    height_offset: float = 0.0
    distance_offset: float = 0.10
    n_fit: int = 100
    alpha_g: float = 1.0
    alpha_y: float = 1.0
    alpha_tau: float = 1.0
    alpha_s: float = 1.0

    def __post_init__(self):
        if not isinstance(self.dmp, dmp.DMPConfig):
            raise ValueError(f"dmp must be a DMPConfig, got {type(self.dmp).__name__}")
        if not isinstance(self.robot, RobotInit):
            raise ValueError(f"robot must be a RobotInit, got {type(self.robot).__name__}")
        check_field_types(self)  # a string or bool where a number belongs is refused by name
        for name in ("approach_offset", "height_offset", "distance_offset"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        if self.n_fit < 10:
            raise ValueError(f"n_fit must be an integer >= 10, got {self.n_fit!r}")
        for name in ("alpha_g", "alpha_y", "alpha_tau", "alpha_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive (Eq. 14), got {v!r}")


# ----------------------------------------------------------------------------------------------------------
# Layouts of the flat output vectors
# ----------------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Layout:
    """Named contiguous blocks of a flat output vector: ``blocks`` = ((name, start, stop), ...)."""

    blocks: tuple[tuple[str, int, int], ...]

    @property
    def size(self) -> int:
        return self.blocks[-1][2]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(b[0] for b in self.blocks)

    def slice(self, name: str) -> slice:
        for n, a, b in self.blocks:
            if n == name:
                return slice(a, b)
        raise KeyError(f"no block {name!r} in layout {self.names}")


def _dmp_blocks(n_basis: int, offset: int = 0, suffix: str = "") -> list[tuple[str, int, int]]:
    sizes = (("start", 3), ("goal", 3), ("weights", 3 * n_basis), ("tau", 1))
    out, pos = [], offset
    for name, size in sizes:
        out.append((name + suffix, pos, pos + size))
        pos += size
    return out


def absolute_layout(n_basis: int = 25) -> Layout:
    """D_a layout: start, goal, weights, tau, beta, s (m = 3n_basis + 9 = 84)."""
    blocks = _dmp_blocks(n_basis)
    m = blocks[-1][2]
    return Layout(tuple(blocks) + (("beta", m, m + 1), ("s", m + 1, m + 2)))


def separate_layout(n_basis: int = 25) -> Layout:
    """D_s layout: start_0, goal_0, weights_0, tau_0, start_1, ... (m = 2(3n_basis + 7) = 164)."""
    a = _dmp_blocks(n_basis, 0, "_0")
    return Layout(tuple(a + _dmp_blocks(n_basis, a[-1][2], "_1")))


# ----------------------------------------------------------------------------------------------------------
# Encode / decode between flat vectors and DMP parameter pytrees (batch dims lead)
# ----------------------------------------------------------------------------------------------------------
@flax.struct.dataclass
class AbsoluteTarget:
    """Decoded D_a vector: dmp (PositionDMP, batch dims lead), beta (*batch,), s (*batch,)."""

    dmp: dmp.PositionDMP
    beta: jax.Array
    s: jax.Array


def _check_n_basis(n) -> int:
    if isinstance(n, bool) or int(n) != n or n < 2:
        raise ValueError(f"n_basis must be an integer >= 2, got {n!r}")
    return int(n)


def _n_basis_from(m: int, per: int, extra: int, name: str) -> int:
    n = (m - extra) // per
    if n < 2 or n * per + extra != m:
        raise ValueError(f"{name} has a last dimension {m} that no layout matches")
    return n


def _encode_dmp(p: dmp.PositionDMP) -> jax.Array:
    w = p.weights.reshape(p.weights.shape[:-2] + (-1,))
    return jnp.concatenate([p.start, p.goal, w, jnp.asarray(p.tau)[..., None]], axis=-1)


def _decode_dmp(v: jax.Array, n_basis: int) -> dmp.PositionDMP:
    nw = 3 * n_basis
    return dmp.PositionDMP(start=v[..., 0:3], goal=v[..., 3:6],
                           weights=v[..., 6:6 + nw].reshape(v.shape[:-1] + (n_basis, 3)), tau=v[..., 6 + nw])


def encode_absolute(t: AbsoluteTarget) -> jax.Array:
    """AbsoluteTarget → flat D_a vector (*batch, 3N + 9) in :func:`absolute_layout` order."""
    v = _encode_dmp(t.dmp)
    return jnp.concatenate([v, jnp.asarray(t.beta)[..., None], jnp.asarray(t.s)[..., None]], axis=-1)


def decode_absolute(v: jax.Array, n_basis: int | None = None) -> AbsoluteTarget:
    """Flat D_a vector (*batch, 84) (unstandardised) → :class:`AbsoluteTarget`.

    ``n_basis`` defaults to the value implied by the length. τ is decoded as is: clip it (> 0) before rolling
    out a network's raw output.
    """
    v = jnp.asarray(v)
    if v.ndim < 1:
        raise ValueError(f"v must have shape (..., 3 n_basis + 9), got {v.shape}")
    n = _n_basis_from(v.shape[-1], 3, 9, "v") if n_basis is None else _check_n_basis(n_basis)
    v = check_last("v", v, 3 * n + 9)
    return AbsoluteTarget(dmp=_decode_dmp(v[..., :-2], n), beta=v[..., -2], s=v[..., -1])


def encode_separate(p: dmp.PositionDMP) -> jax.Array:
    """Two-arm PositionDMP (fields with an arm axis before the DMP dims: start (*batch, 2, 3), tau (*batch, 2))
    → flat D_s vector (*batch, 2(3N + 7))."""
    v = _encode_dmp(p)  # (*batch, 2, 3N + 7)
    return v.reshape(v.shape[:-2] + (-1,))


def decode_separate(v: jax.Array, n_basis: int | None = None) -> dmp.PositionDMP:
    """Flat D_s vector (*batch, 164) → PositionDMP with an arm axis: start (*batch, 2, 3), weights (*batch, 2, N, 3),
    tau (*batch, 2); arm 0 = the robot's left arm."""
    v = jnp.asarray(v)
    if v.ndim < 1:
        raise ValueError(f"v must have shape (..., 2 (3 n_basis + 7)), got {v.shape}")
    n = _n_basis_from(v.shape[-1], 6, 14, "v") if n_basis is None else _check_n_basis(n_basis)
    v = check_last("v", v, 2 * (3 * n + 7))
    return _decode_dmp(v.reshape(v.shape[:-1] + (2, 3 * n + 7)), n)


def separate_to_absolute(p: dmp.PositionDMP) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Two-arm goals → (absolute goal (*batch, 3), β (*batch,), s (*batch,)), for comparing D_s with D_a (Fig. 3).

    Arm 0 (robot left) holds the giver's right hand, so d = goal₀ − goal₁ plays the role of right − left.
    """
    g0, g1 = p.goal[..., 0, :], p.goal[..., 1, :]
    d = g0 - g1
    return 0.5 * (g0 + g1), jnp.arctan2(-d[..., 0], d[..., 1]), jnp.linalg.norm(d, axis=-1)


# ----------------------------------------------------------------------------------------------------------
# Building targets (vmapped over the dataset)
# ----------------------------------------------------------------------------------------------------------
def final_yaw_distance(final_hands: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(β, |d|) from final (left, right) hands (*batch, 2, 3): z-rotation and length of d = right − left."""
    d = final_hands[..., 1, :] - final_hands[..., 0, :]
    return jnp.arctan2(-d[..., 0], d[..., 1]), jnp.linalg.norm(d, axis=-1)


def _facing(beta: jax.Array) -> jax.Array:
    """The giver's facing direction (toward the robot at β = 0): (−cos β, −sin β, 0)."""
    return jnp.stack([-jnp.cos(beta), -jnp.sin(beta), jnp.zeros_like(beta)], -1)


def minimum_jerk_dmp(cfg: TargetConfig, y0: jax.Array, y1: jax.Array, tau: jax.Array) -> dmp.PositionDMP:
    """Position DMP fitted to the minimum-jerk path y0 → y1 (3,) of duration tau (), ``cfg.n_fit`` samples.

    Vmappable (tau may be traced).
    """
    tau = jnp.asarray(tau, jnp.result_type(y0, y1, tau, float))
    dt = tau / (cfg.n_fit - 1)
    y = trajectory.minimum_jerk_at(y0, y1, tau, jnp.arange(cfg.n_fit, dtype=dt.dtype) * dt)
    return dmp.fit_position(cfg.dmp, y, dt)


def handover_goal(cfg: TargetConfig, final_hands: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The D_a end point of final (left, right) giver hands (*batch, 2, 3): (goal (*batch, 3), β (*batch,),
    s (*batch,)) — the hands' midpoint moved ``approach_offset`` toward the robot and ``height_offset`` up, the
    yaw of d = right − left, and |d| + ``distance_offset``. Pure; what :func:`absolute_targets` fits its DMP to."""
    beta, dist = final_yaw_distance(final_hands)
    up = jnp.array([0.0, 0.0, cfg.height_offset], final_hands.dtype)
    goal = final_hands.mean(-2) + cfg.approach_offset * _facing(beta) + up
    return goal, beta, dist + cfg.distance_offset


def arm_goals(cfg: TargetConfig, final_hands: jax.Array) -> jax.Array:
    """The D_s end points of final (left, right) giver hands (2, 3): (2, 3) goals of arm 0 (at the giver's right
    hand) and arm 1, each moved like :func:`handover_goal`'s and ``distance_offset / 2`` outward along d."""
    beta, n = final_yaw_distance(final_hands)
    d = final_hands[1] - final_hands[0]
    along = jnp.stack([-jnp.sin(beta), jnp.cos(beta), jnp.zeros_like(beta)])  # d's horizontal direction at yaw β
    d = jnp.where(n > 1e-9, d / jnp.where(n > 1e-9, n, 1.0), along)  # coincident hands: the yaw's direction
    shift = cfg.approach_offset * _facing(beta) + jnp.array([0.0, 0.0, cfg.height_offset], final_hands.dtype)
    half = 0.5 * cfg.distance_offset
    return jnp.stack([final_hands[1] + shift + half * d, final_hands[0] + shift - half * d])  # arm 0, arm 1


def _absolute_one(cfg: TargetConfig, final_hands, tau):
    goal, beta, s = handover_goal(cfg, final_hands)
    start = jnp.asarray(cfg.robot.abs_pos, goal.dtype)
    p = minimum_jerk_dmp(cfg, start, goal, tau)
    return encode_absolute(AbsoluteTarget(dmp=p, beta=beta, s=s))


def _separate_one(cfg: TargetConfig, final_hands, tau):
    goals = arm_goals(cfg, final_hands)
    starts = jnp.asarray(cfg.robot.arm_positions, goals.dtype)
    p = jax.vmap(lambda a, b: minimum_jerk_dmp(cfg, a, b, tau))(starts, goals)
    return encode_separate(p)


def _check_inputs(final_hands, tau):
    final_hands, tau = jnp.asarray(final_hands), jnp.asarray(tau)
    if final_hands.ndim != 3 or final_hands.shape[1:] != (2, 3):
        raise ValueError(f"final_hands must have shape (n, 2, 3), got {final_hands.shape}")
    if tau.shape != final_hands.shape[:1]:
        raise ValueError(f"tau must have shape ({final_hands.shape[0]},), got {tau.shape}")
    if is_concrete(tau):
        t = np.asarray(tau)
        if not (np.all(np.isfinite(t)) and np.all(t > 0)):
            raise ValueError("tau must be finite and > 0")
    check_finite("final_hands", final_hands)
    if not jnp.issubdtype(final_hands.dtype, jnp.floating):
        final_hands = final_hands.astype(jnp.result_type(float))
    return final_hands, tau.astype(final_hands.dtype)


def absolute_targets(cfg: TargetConfig, final_hands: jax.Array, tau: jax.Array) -> jax.Array:
    """D_a vectors (Eq. 11) for final (left, right) giver hands (n, 2, 3) and durations tau (n,): (n, 3N + 9)."""
    final_hands, tau = _check_inputs(final_hands, tau)
    return _absolute_all(cfg, final_hands, tau)


def separate_targets(cfg: TargetConfig, final_hands: jax.Array, tau: jax.Array) -> jax.Array:
    """D_s vectors (Eq. 13) for final giver hands (n, 2, 3) and durations tau (n,): (n, 2(3N + 7))."""
    final_hands, tau = _check_inputs(final_hands, tau)
    return _separate_all(cfg, final_hands, tau)


# One compiled call per (configuration, shape, dtype), checked above at the boundary: eager op-by-op dispatch of
# the DMP fits takes ~10x longer on a CPU. Nested under a caller's jit they simply inline.
@functools.partial(jax.jit, static_argnums=0)
def _absolute_all(cfg: TargetConfig, final_hands: jax.Array, tau: jax.Array) -> jax.Array:
    return jax.vmap(lambda h, t: _absolute_one(cfg, h, t))(final_hands, tau)


@functools.partial(jax.jit, static_argnums=0)
def _separate_all(cfg: TargetConfig, final_hands: jax.Array, tau: jax.Array) -> jax.Array:
    return jax.vmap(lambda h, t: _separate_one(cfg, h, t))(final_hands, tau)


# ----------------------------------------------------------------------------------------------------------
# Standardisation and Eq. 14 weights
# ----------------------------------------------------------------------------------------------------------
def statistics(values: jax.Array, mask: jax.Array | None = None, min_std: float = 1e-6) -> tuple[jax.Array, jax.Array]:
    """Per-output mean and std (m,) of values (n, m), over rows where ``mask`` (n,) is true.

    Outputs that do not vary (e.g. the fixed start) get std 1 so they standardise to 0.
    """
    values = jnp.asarray(values)
    if values.ndim != 2:
        raise ValueError(f"values must have shape (n, m), got {values.shape}")
    if mask is not None and jnp.shape(mask) != values.shape[:1]:
        raise ValueError(f"mask must have shape ({values.shape[0]},), got {jnp.shape(mask)}")
    w = jnp.ones(values.shape[:1], values.dtype) if mask is None else jnp.asarray(mask, values.dtype)
    n = jnp.maximum(w.sum(), 1.0)
    values = jnp.where(w[:, None] > 0, values, 0.0)  # a masked-out row may hold NaN (0 · NaN is NaN)
    mean = (w[:, None] * values).sum(0) / n
    std = jnp.sqrt((w[:, None] * (values - mean) ** 2).sum(0) / n)
    return mean, jnp.where(std < min_std * (1.0 + jnp.abs(mean)), 1.0, std)


def standardize(v: jax.Array, mean: jax.Array, std: jax.Array) -> jax.Array:
    return (v - mean) / std


def unstandardize(v: jax.Array, mean: jax.Array, std: jax.Array) -> jax.Array:
    return v * std + mean


def loss_weights(cfg: TargetConfig, layout: Layout) -> np.ndarray:
    """Per-output weights (m,) of Eq. 14: weights 1, goal α_g, start α_y, τ α_τ, β and s α_s."""
    by_kind = {"weights": 1.0, "goal": cfg.alpha_g, "start": cfg.alpha_y, "tau": cfg.alpha_tau,
               "beta": cfg.alpha_s, "s": cfg.alpha_s}
    w = np.zeros(layout.size, np.float32)
    for name, a, b in layout.blocks:
        w[a:b] = by_kind[name.split("_")[0]]
    return w


@flax.struct.dataclass
class Targets:
    """Targets of a dataset with their standardisation statistics.

    values: (n, m) raw target vectors; mean, std: (m,) statistics; weights: (m,) Eq. 14 α weights;
    layout: static :class:`Layout`; kind: "absolute" (D_a) or "separate" (D_s).
    """

    values: jax.Array
    mean: jax.Array
    std: jax.Array
    weights: jax.Array
    layout: Layout = flax.struct.field(pytree_node=False)
    kind: str = flax.struct.field(pytree_node=False)

    def standardized(self) -> jax.Array:
        """(n, m) standardised targets (what a network is trained to output)."""
        return standardize(self.values, self.mean, self.std)

    def unstandardize(self, y: jax.Array) -> jax.Array:
        """Network outputs (..., m) in standardised units → raw target vectors."""
        return unstandardize(y, self.mean, self.std)

    def decode(self, y: jax.Array, standardized: bool = True):
        """Network outputs (..., m) → AbsoluteTarget (D_a) or two-arm PositionDMP (D_s)."""
        v = self.unstandardize(y) if standardized else y
        w = self.layout.slice("weights" if self.kind == "absolute" else "weights_0")
        n_basis = (w.stop - w.start) // 3
        return decode_absolute(v, n_basis) if self.kind == "absolute" else decode_separate(v, n_basis)


def make_targets(cfg: TargetConfig, values: jax.Array, kind: str, mask: jax.Array | None = None) -> Targets:
    """Wrap raw target vectors (n, m) of ``kind`` ("absolute" or "separate") with statistics over rows where
    ``mask`` (n,) is true (e.g. the training split) and the Eq. 14 weights of ``cfg``."""
    if kind not in ("absolute", "separate"):
        raise ValueError(f"kind must be 'absolute' or 'separate', got {kind!r}")
    layout = absolute_layout(cfg.dmp.n_basis) if kind == "absolute" else separate_layout(cfg.dmp.n_basis)
    values = check_last("values", values, layout.size)
    mean, std = statistics(values, mask)
    return Targets(values=values, mean=mean, std=std, weights=jnp.asarray(loss_weights(cfg, layout), values.dtype),
                   layout=layout, kind=kind)


def from_dataset(cfg: TargetConfig, ds, kind: str = "absolute", mask: jax.Array | None = None) -> Targets:
    """Targets for a :class:`~jaxho.data.synthetic.HandoverDataset` (uses ``final_hands``, ``lengths``, ``rate_hz``).

    τ = (L − 1)/rate_hz, the duration of the recorded motion. Statistics over rows where ``mask`` (n,) is true.
    """
    if kind not in ("absolute", "separate"):
        raise ValueError(f"kind must be 'absolute' or 'separate', got {kind!r}")
    tau = (jnp.asarray(ds.lengths) - 1).astype(jnp.asarray(ds.final_hands).dtype) / ds.rate_hz
    build = absolute_targets if kind == "absolute" else separate_targets
    return make_targets(cfg, build(cfg, ds.final_hands, tau), kind, mask)


# ----------------------------------------------------------------------------------------------------------
# Generic constructed motions (absolute orientation, relative position, relative orientation)
# ----------------------------------------------------------------------------------------------------------
def absolute_goal_quat(beta: jax.Array, q_init: jax.Array | None = None) -> jax.Array:
    """Final absolute orientation yaw(β) ∗ q_init (grippers aligned with the table): (*batch,) → (*batch, 4)."""
    beta = jnp.asarray(beta)
    q0 = jnp.asarray(ROBOT_INIT.abs_quat if q_init is None else q_init, jnp.result_type(beta.dtype, float))
    return quat.normalize(quat.mul(quat.from_yaw(beta), q0))


def absolute_orientation_dmp(cfg: TargetConfig, beta: jax.Array, tau: jax.Array) -> dmp.QuaternionDMP:
    """Quaternion DMP of the minimum-jerk-timed SLERP from ``cfg.robot.abs_quat`` to yaw(β) ∗ abs_quat.

    beta, tau: scalars (vmap for batches). The controller later replaces the goal with the predicted β's.
    """
    dtype = jnp.result_type(jnp.asarray(tau).dtype, float)
    tau = jnp.asarray(tau, dtype)
    q0 = jnp.asarray(cfg.robot.abs_quat, dtype)
    q1 = absolute_goal_quat(jnp.asarray(beta, dtype), q0)
    dt = tau / (cfg.n_fit - 1)
    q = trajectory.slerp_minimum_jerk_at(q0, q1, tau, jnp.arange(cfg.n_fit, dtype=dtype) * dt)
    return dmp.fit_quaternion(cfg.dmp, q, dt)


def relative_position_dmp(cfg: TargetConfig, s: jax.Array, tau: jax.Array) -> dmp.PositionDMP:
    """Position DMP of the relative position (object yaw frame) from (0, −d₀, 0) to (0, −s, 0), minimum jerk.

    Only y changes (the paper's relative coordinate y); d₀ = ``cfg.robot.distance``. For the generic motion pass the
    dataset's mean s; the controller updates the goal with each predicted s. World frame: see
    :func:`relative_position_world`.
    """
    dtype = jnp.result_type(jnp.asarray(tau).dtype, float)
    s = jnp.asarray(s, dtype)
    start = jnp.asarray(cfg.robot.rel_pos, dtype)
    goal = jnp.stack([jnp.zeros_like(s), -s, jnp.zeros_like(s)])
    return minimum_jerk_dmp(cfg, start, goal, jnp.asarray(tau, dtype))


def relative_position_world(y_r: jax.Array, beta: jax.Array) -> jax.Array:
    """Relative position from the object yaw frame to the robot frame, R_z(β) y_r: (*batch, 3), (*batch,)."""
    return quat.rotate(quat.from_yaw(beta), y_r)


def relative_orientation(dtype=None) -> jax.Array:
    """Constant relative orientation q̄₁ ∗ q₂ = identity (Section III-E): (4,)."""
    return quat.identity((), dtype)
