"""Simulated HTC Vive tracking: headset, two controllers and a right-wrist tracker → the 28-value inputs.

The paper (Sec. 3.2, 4.1) records the position and quaternion of the head (headset), both hands
(controllers) and the right wrist (a Vive tracker strapped on it). One input vector (Eqs. 8-11) is laid out

    x = (P_R, P_L, P_H, P_T, Q_R, Q_L, Q_H, Q_T)      (28,)

with P the positions (3 each) and Q the quaternions (w, x, y, z) (4 each) of the right hand, left hand, head
and tracker; :data:`SLICES` names the pieces. Positions are in the calibrated tracking frame, which coincides
with the robot base frame (see :mod:`jaxho.mimic.human`).

Device mounting (fixed rigid offsets in the body segment frames of :mod:`jaxho.mimic.human`):

* headset: 4 cm in front of the eyes, oriented as the head;
* controllers: the tracked origin 4 cm beyond the grip on the thumb side; the controller frame is the hand
  frame turned by R_y(π/2 + tilt), so its z axis points out of the fist along the wand (tilt −0.35 rad:
  about 20° above the thumb direction);
* wrist tracker: on the back of the distal forearm (lateral side at zero pose), 2 cm proximal, its z axis
  normal to the skin; it turns with forearm pronation but not with wrist flexion.

Noise, per device and trajectory (:class:`NoiseConfig`): a constant calibration offset, a slowly drifting
AR(1) error (correlation time ``tau``) and white jitter, in position (m) and orientation (rad, applied as a
body-frame rotation vector). Defaults are of the size reported for the Vive in motion: sub-millimetre
jitter, millimetres of drift and offset, fractions of a degree in orientation.

Quaternion sign: each device's quaternion is reported in the hemisphere of a fixed reference orientation
(its orientation in the ready pose, :func:`q_ref`), so the input is a function of the current pose only and
jumps only for rotations near 180° away from the ready pose.
"""

from __future__ import annotations

import dataclasses
import functools

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import quat
from jaxho._checks import finite_at_least
from jaxho.mimic import human

__all__ = [
    "SLICES", "N_INPUT", "DEVICES", "NoiseConfig", "Devices", "device_poses", "to_input", "add_noise",
    "track", "split_input", "controller_offset", "q_ref", "reference_hemisphere",
]

N_INPUT = 28
#: Slices of the 28-vector (Eqs. 8-11): positions first, then quaternions, each in the order R, L, H, T.
SLICES = {
    "P_R": slice(0, 3), "P_L": slice(3, 6), "P_H": slice(6, 9), "P_T": slice(9, 12),
    "Q_R": slice(12, 16), "Q_L": slice(16, 20), "Q_H": slice(20, 24), "Q_T": slice(24, 28),
}
DEVICES = ("R", "L", "H", "T")  # right controller, left controller, headset, wrist tracker

_CTRL_TILT = -0.35
_CTRL_FWD = 0.04
_HMD_FWD = 0.04
_TRACKER_OUT = 0.035
_TRACKER_UP = 0.02


@flax.struct.dataclass
class Devices:
    """Device poses, world frame: pos (*batch, 4, 3), quat (*batch, 4, 4), devices in :data:`DEVICES` order."""

    pos: jax.Array
    quat: jax.Array


@flax.struct.dataclass
class NoiseConfig:
    """Tracking-error magnitudes (static floats). Positions in m, orientations in rad, tau in s."""

    offset_pos: float = flax.struct.field(pytree_node=False, default=0.002)
    drift_pos: float = flax.struct.field(pytree_node=False, default=0.002)
    white_pos: float = flax.struct.field(pytree_node=False, default=0.0007)
    offset_rot: float = flax.struct.field(pytree_node=False, default=0.004)
    drift_rot: float = flax.struct.field(pytree_node=False, default=0.006)
    white_rot: float = flax.struct.field(pytree_node=False, default=0.003)
    tau: float = flax.struct.field(pytree_node=False, default=1.5)

    def __post_init__(self):
        for f in dataclasses.fields(self):  # magnitudes >= 0, the time constant tau > 0
            finite_at_least(f.name, getattr(self, f.name), 0.0, strict=f.name == "tau")

    def scaled(self, k: float) -> "NoiseConfig":
        """All magnitudes times ``k`` (``tau`` unchanged); ``k = 0`` gives perfect tracking."""
        if not np.isfinite(k) or k < 0:
            raise ValueError(f"k must be a finite non-negative scale, got {k!r}")
        return NoiseConfig(self.offset_pos * k, self.drift_pos * k, self.white_pos * k,
                           self.offset_rot * k, self.drift_rot * k, self.white_rot * k, self.tau)


def controller_offset(dtype=None) -> jax.Array:
    """Rotation (3, 3) from the hand frame to the controller frame: R_y(π/2 + tilt)."""
    return human.rot_y(jnp.asarray(np.pi / 2 + _CTRL_TILT, dtype or jnp.result_type(float)))


def _device_poses_raw(frames: human.Frames) -> tuple[jax.Array, jax.Array]:
    """One pose's frames → (pos (4, 3), rotation matrices (4, 3, 3)); unbatched."""
    dt = frames.r_hand_pos.dtype
    R_rh = quat.to_matrix(frames.r_hand_quat)
    R_lh = quat.to_matrix(frames.l_hand_quat)
    R_h = quat.to_matrix(frames.head_quat)
    R_rf = quat.to_matrix(frames.r_wrist_quat)
    C = controller_offset(dt)
    p_r = frames.r_hand_pos + R_rh[:, 0] * _CTRL_FWD
    p_l = frames.l_hand_pos + R_lh[:, 0] * _CTRL_FWD
    p_h = frames.head_pos + R_h[:, 0] * _HMD_FWD
    p_t = frames.r_wrist_pos + R_rf[:, 1] * (-_TRACKER_OUT) + R_rf[:, 2] * _TRACKER_UP
    R_t = R_rf @ human.rot_x(jnp.asarray(np.pi / 2, dt))
    return jnp.stack([p_r, p_l, p_h, p_t]), jnp.stack([R_rh @ C, R_lh @ C, R_h, R_t])


def _ready_quats() -> jax.Array:
    body = human.make_body(human.NOMINAL_STATURE, dtype=jnp.float32)
    pose = jnp.zeros(human.N_POSE, jnp.float32)
    for side in ("r", "l"):
        pose = pose.at[human.IDX[f"{side}_sh_flex"]].set(0.5).at[human.IDX[f"{side}_el_flex"]].set(1.3)
    _, R = _device_poses_raw(human.forward(body, pose))
    return quat.from_matrix(R)


@functools.lru_cache(maxsize=None)
def q_ref() -> np.ndarray:
    """(4, 4) reference quaternions: each device in the ready pose of the nominal body (numpy, cached)."""
    with jax.ensure_compile_time_eval():
        return np.asarray(jax.jit(_ready_quats)(), np.float64)


def device_poses(frames: human.Frames) -> Devices:
    """Noise-free device poses of one pose's :class:`~jaxho.mimic.human.Frames` (vmap for batches).

    Returns :class:`Devices` with pos (4, 3) and quat (4, 4), each quaternion in the hemisphere of
    :func:`q_ref`.
    """
    pos, R = _device_poses_raw(frames)
    return Devices(pos=pos, quat=_ref_hemisphere(quat.from_matrix(R)))


def _ref_hemisphere(q: jax.Array) -> jax.Array:
    """Device quaternions (*batch, 4, 4), each flipped into the hemisphere of its :func:`q_ref`."""
    return jnp.where(jnp.sum(q * jnp.asarray(q_ref(), q.dtype), -1, keepdims=True) < 0, -q, q)


def to_input(dev: Devices) -> jax.Array:
    """Devices (*batch, 4, 3|4) → 28-vectors (*batch, 28) in the layout of :data:`SLICES`."""
    batch = dev.pos.shape[:-2]
    return jnp.concatenate([dev.pos.reshape(batch + (12,)), dev.quat.reshape(batch + (16,))], -1)


def reference_hemisphere(x: jax.Array) -> jax.Array:
    """28-vectors (*batch, 28) with each device quaternion flipped into the hemisphere of :func:`q_ref` (the
    convention of :func:`device_poses`): q and −q are one orientation, and raw tracker quaternions may come
    with either sign. Unchanged for inputs already in the convention."""
    k = SLICES["Q_R"].start  # the four quaternions follow the four positions
    q = _ref_hemisphere(x[..., k:].reshape(x.shape[:-1] + (4, 4)))
    return jnp.concatenate([x[..., :k], q.reshape(x.shape[:-1] + (16,))], -1)


def split_input(x: jax.Array) -> dict[str, jax.Array]:
    """28-vectors (*batch, 28) → dict of the named pieces of :data:`SLICES`."""
    if x.shape[-1] != N_INPUT:
        raise ValueError(f"x must end in {N_INPUT} values, got shape {x.shape}")
    return {k: x[..., s] for k, s in SLICES.items()}


def _ar1(key, n_steps: int, shape, sigma: float, a: float, dtype):
    """Stationary AR(1) noise of std ``sigma``: (n_steps, *shape)."""
    k0, k1 = jax.random.split(key)
    x0 = sigma * jax.random.normal(k0, shape, dtype)
    eps = jax.random.normal(k1, (n_steps,) + tuple(shape), dtype) * float(sigma * np.sqrt(1.0 - a * a))

    def body(x, e):
        x = a * x + e
        return x, x

    _, xs = jax.lax.scan(body, x0, eps[1:])
    return jnp.concatenate([x0[None], xs], 0)


def add_noise(key: jax.Array, dev: Devices, noise: NoiseConfig, dt: float) -> Devices:
    """Tracking errors on a trajectory of device poses: dev pos (T, 4, 3), quat (T, 4, 4) → same shapes.

    Position: p + offset + drift(t) + jitter(t); orientation: q ⊗ exp(½ (offset + drift(t) + jitter(t))).
    """
    T = dev.pos.shape[0]
    dtype = dev.pos.dtype
    a = float(np.exp(-dt / noise.tau))
    ks = jax.random.split(key, 6)
    dp = (noise.offset_pos * jax.random.normal(ks[0], (1, 4, 3), dtype)
          + _ar1(ks[1], T, (4, 3), noise.drift_pos, a, dtype)
          + noise.white_pos * jax.random.normal(ks[2], (T, 4, 3), dtype))
    dr = (noise.offset_rot * jax.random.normal(ks[3], (1, 4, 3), dtype)
          + _ar1(ks[4], T, (4, 3), noise.drift_rot, a, dtype)
          + noise.white_rot * jax.random.normal(ks[5], (T, 4, 3), dtype))
    q = quat.normalize(quat.mul(dev.quat, quat.from_rotvec(dr)))
    ref = jnp.asarray(q_ref(), dtype)
    q = jnp.where(jnp.sum(q * ref, -1, keepdims=True) < 0, -q, q)
    return Devices(pos=dev.pos + dp, quat=q)


def track(key: jax.Array, body: human.Body, poses: jax.Array, noise: NoiseConfig, dt: float):
    """Simulated Vive recording of one trajectory: poses (T, 20) → (inputs (T, 28), clean Devices (T, ...)).

    The clean devices are returned too: the right controller's clean pose is the ground truth the robot's
    end-effector should follow.
    """
    poses = jnp.asarray(poses)
    if poses.ndim != 2 or poses.shape[-1] != human.N_POSE:
        raise ValueError(f"poses must have shape (T, {human.N_POSE}), got {poses.shape}")
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    frames = jax.vmap(human.forward, in_axes=(None, 0))(body, poses)
    clean = jax.vmap(device_poses)(frames)
    noisy = add_noise(key, clean, noise, dt)
    return to_input(noisy), clean
