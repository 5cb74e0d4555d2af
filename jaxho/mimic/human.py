"""Kinematic human for the pose-mapping paper: torso, head, two 7-DOF arms, link lengths from stature.

Frames (all right-handed, metres, radians):

* **world** is the robot model's world frame (z up, x forward, floor at z = 0; Baxter's base sits 0.93 m up).
  The tracked person stands *virtually* in the robot's workspace, on its floor, facing +x like the robot
  (the VR scene of the paper shows the operator the robot's workspace, so the calibrated Vive frame is taken
  to coincide with the robot's world frame);
* the **torso** frame sits at the hip centre; at zero pose it is the body frame: x forward, y left, z up;
* every **arm segment** frame equals the torso frame when all arm angles are zero (arm hanging, palm facing
  the thigh, thumb forward); a segment extends along its own −z.

Pose vector (``N_POSE = 20`` angles, named by :data:`POSE_NAMES`):

    torso_yaw, torso_pitch (lean forward > 0), torso_roll,
    head_yaw, head_pitch (look down > 0), head_roll,
    right arm: sh_flex, sh_abd, sh_rot, el_flex, pro (forearm pronation), wr_flex, wr_dev,
    left arm:  the same seven, mirrored so equal angles give mirror-image postures.

Arm chain (right arm; ``R_x``, ``R_y``, ``R_z`` are elementary rotations in the parent segment's frame):

    R_upper   = R_torso · R_y(−sh_flex) · R_x(−sh_abd) · R_z(sh_rot)
    R_forearm = R_upper · R_y(−el_flex) · R_z(pro)
    R_hand    = R_forearm · R_y(−wr_flex) · R_x(wr_dev)

Segment lengths follow Drillis & Contini's ratios of stature H (Winter, *Biomechanics and Motor Control of
Human Movement*, Fig. 4.1): hip 0.530 H, shoulder 0.818 H, chin (neck pivot) 0.870 H, eyes 0.936 H,
biacromial width 0.259 H, upper arm 0.186 H, forearm 0.146 H, hand 0.108 H.

Everything is a pure jnp function of one pose; ``jax.vmap`` batches it (over time, demonstrators, or both).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import quat
from jaxho._checks import is_number

__all__ = [
    "POSE_NAMES", "N_POSE", "IDX", "RIGHT_ARM", "LEFT_ARM", "POSE_LOW", "POSE_HIGH", "RATIOS",
    "Body", "Frames", "make_body", "scaled_body", "forward", "clip_pose", "rot_x", "rot_y", "rot_z",
]

_ARM = ("sh_flex", "sh_abd", "sh_rot", "el_flex", "pro", "wr_flex", "wr_dev")
POSE_NAMES: tuple[str, ...] = (
    "torso_yaw", "torso_pitch", "torso_roll", "head_yaw", "head_pitch", "head_roll",
    *(f"r_{n}" for n in _ARM), *(f"l_{n}" for n in _ARM),
)
N_POSE = len(POSE_NAMES)  # 20
IDX = {n: i for i, n in enumerate(POSE_NAMES)}
RIGHT_ARM = tuple(range(6, 13))
LEFT_ARM = tuple(range(13, 20))

# Joint ranges (rad) of an adult's active range of motion, slightly inside the textbook limits.
_ARM_LOW = (-0.9, -0.3, -1.3, 0.0, -1.4, -1.1, -0.4)
_ARM_HIGH = (2.9, 2.4, 1.3, 2.5, 1.4, 1.1, 0.5)
POSE_LOW = np.array((-0.9, -0.3, -0.3, -1.2, -0.6, -0.5, *_ARM_LOW, *_ARM_LOW), np.float64)
POSE_HIGH = np.array((0.9, 0.6, 0.3, 1.2, 0.9, 0.5, *_ARM_HIGH, *_ARM_HIGH), np.float64)

#: Anthropometric ratios of stature (Drillis & Contini, via Winter).
RATIOS = dict(hip=0.530, shoulder=0.818, neck=0.870, eye=0.936, shoulder_width=0.259,
              upper_arm=0.186, forearm=0.146, hand=0.108)
_EYE_FORWARD = 0.055  # × H: eyes in front of the neck pivot
_GRIP = 0.45  # grip centre at this fraction of the hand length from the wrist


@flax.struct.dataclass
class Body:
    """One person's dimensions and virtual placement (a pytree; stack for several demonstrators).

    All fields are scalars (or share one leading batch axis):
      stature, hip_h, shoulder_h, neck_h, half_width, upper_arm, forearm, hand, eye_up, eye_fwd: metres;
      base: (3,) world position of the point between the feet (on the floor); base_yaw: heading (rad).
    """

    stature: jax.Array
    hip_h: jax.Array
    shoulder_h: jax.Array
    neck_h: jax.Array
    half_width: jax.Array
    upper_arm: jax.Array
    forearm: jax.Array
    hand: jax.Array
    eye_up: jax.Array
    eye_fwd: jax.Array
    base: jax.Array
    base_yaw: jax.Array


@flax.struct.dataclass
class Frames:
    """World-frame output of :func:`forward` for one pose (a leading batch axis under vmap).

    head_pos (3,), head_quat (4,): eyes centre and head orientation;
    r_shoulder, r_elbow (3,); r_wrist_pos (3,), r_wrist_quat (4,): distal forearm (rotates with pronation,
    not with wrist flexion); r_hand_pos (3,), r_hand_quat (4,): grip centre and hand orientation;
    l_hand_pos, l_hand_quat: the same for the left hand; torso_quat (4,).
    Quaternions are (w, x, y, z) with w ≥ 0 (``quat.from_matrix``'s representative).
    """

    head_pos: jax.Array
    head_quat: jax.Array
    r_shoulder: jax.Array
    r_elbow: jax.Array
    r_wrist_pos: jax.Array
    r_wrist_quat: jax.Array
    r_hand_pos: jax.Array
    r_hand_quat: jax.Array
    l_hand_pos: jax.Array
    l_hand_quat: jax.Array
    torso_quat: jax.Array


#: Where a person stands virtually: on the robot's floor (world z = 0, Baxter's base is 0.93 m up), the right
#: shoulder of the nominal 1.72 m person at x = 0.22, y = -0.31 (1.41 m high), i.e. 11 cm in front of and
#: 8 cm above Baxter's right shoulder joint s1 (0.11, -0.31, 1.33).
NOMINAL_STATURE = 1.72
NOMINAL_SHOULDER_XY = (0.22, -0.31)


def scaled_body(stature, base=None, base_yaw=0.0) -> Body:
    """Pure (traceable, vmappable) :class:`Body` of height ``stature`` (m); no validation (see :func:`make_body`).

    base: (3,) feet position in the world; default: on the floor (z = 0) with the right shoulder of a
    1.72 m person above :data:`NOMINAL_SHOULDER_XY` (taller people's shoulders sit slightly further out).
    """
    H = jnp.asarray(stature)
    if not jnp.issubdtype(H.dtype, jnp.floating):
        H = H.astype(jnp.result_type(float))
    if base is None:
        hw = RATIOS["shoulder_width"] * NOMINAL_STATURE / 2
        x, y = NOMINAL_SHOULDER_XY
        base = (x, y + hw, 0.0)
    base = jnp.asarray(base, H.dtype)
    r = RATIOS
    return Body(
        stature=H, hip_h=r["hip"] * H, shoulder_h=r["shoulder"] * H, neck_h=r["neck"] * H,
        half_width=r["shoulder_width"] * H / 2, upper_arm=r["upper_arm"] * H, forearm=r["forearm"] * H,
        hand=r["hand"] * H, eye_up=(r["eye"] - r["neck"]) * H, eye_fwd=_EYE_FORWARD * H,
        base=base, base_yaw=jnp.asarray(base_yaw, H.dtype),
    )


def make_body(stature, base=None, base_yaw=0.0, dtype=None) -> Body:
    """Validated :func:`scaled_body`: stature a finite scalar in [1.0, 2.3] m, base a finite (3,) or None.

    Raises ValueError naming the argument.
    """
    if not (is_number(stature) and 1.0 <= float(stature) <= 2.3):  # NaN fails the comparison too
        raise ValueError(f"stature must be a finite scalar in [1.0, 2.3] m, got {stature!r}")
    if base is not None:
        b = np.asarray(base, np.float64)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise ValueError(f"base must be a finite (3,) position, got shape {b.shape}")
    if not (is_number(base_yaw) and np.isfinite(base_yaw)):
        raise ValueError(f"base_yaw must be a finite number (rad), got {base_yaw!r}")
    dtype = dtype or jnp.result_type(float)
    return scaled_body(jnp.asarray(float(stature), dtype), base, base_yaw)


def rot_x(a: jax.Array) -> jax.Array:
    """Elementary rotation about x; a: (*batch,) → (*batch, 3, 3)."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([o, z, z], -1), jnp.stack([z, c, -s], -1), jnp.stack([z, s, c], -1)], -2)


def rot_y(a: jax.Array) -> jax.Array:
    """Elementary rotation about y; a: (*batch,) → (*batch, 3, 3)."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1), jnp.stack([-s, z, c], -1)], -2)


def rot_z(a: jax.Array) -> jax.Array:
    """Elementary rotation about z; a: (*batch,) → (*batch, 3, 3)."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2)


def _arm(R_torso, shoulder, arm, upper, fore, hand, side):
    """One arm; arm: (7,) angles, side = +1 right / −1 left → (elbow, R_fore, wrist, R_hand, grip)."""
    sh_flex, sh_abd, sh_rot, el_flex, pro, wr_flex, wr_dev = (arm[i] for i in range(7))
    R_up = R_torso @ rot_y(-sh_flex) @ rot_x(-side * sh_abd) @ rot_z(side * sh_rot)
    elbow = shoulder + R_up[:, 2] * (-upper)
    R_fore = R_up @ rot_y(-el_flex) @ rot_z(side * pro)
    wrist = elbow + R_fore[:, 2] * (-fore)
    R_hand = R_fore @ rot_y(-wr_flex) @ rot_x(side * wr_dev)
    grip = wrist + R_hand[:, 2] * (-_GRIP * hand)
    return elbow, R_fore, wrist, R_hand, grip


def forward(body: Body, pose: jax.Array) -> Frames:
    """Forward kinematics of one pose: pose (20,) (see :data:`POSE_NAMES`) → :class:`Frames` (world frame).

    Pure and jittable; vmap over poses and/or bodies. Angles are used as given (see :func:`clip_pose`).
    """
    pose = jnp.asarray(pose)
    dt = jnp.result_type(pose, body.stature)
    pose = pose.astype(dt)
    R_torso = rot_z(body.base_yaw + pose[0]) @ rot_y(pose[1]) @ rot_x(pose[2])
    hip = body.base + jnp.asarray([0.0, 0.0, 1.0], dt) * body.hip_h
    up = body.shoulder_h - body.hip_h
    zero = jnp.zeros_like(up)
    r_shoulder = hip + R_torso @ jnp.stack([zero, -body.half_width, up])
    l_shoulder = hip + R_torso @ jnp.stack([zero, body.half_width, up])
    neck = hip + R_torso @ jnp.stack([zero, zero, body.neck_h - body.hip_h])
    R_head = R_torso @ rot_z(pose[3]) @ rot_y(pose[4]) @ rot_x(pose[5])
    head = neck + R_head @ jnp.stack([body.eye_fwd, zero, body.eye_up])
    r_elbow, R_rf, r_wrist, R_rh, r_grip = _arm(
        R_torso, r_shoulder, pose[6:13], body.upper_arm, body.forearm, body.hand, 1.0)
    _, _, _, R_lh, l_grip = _arm(R_torso, l_shoulder, pose[13:20], body.upper_arm, body.forearm, body.hand, -1.0)
    q = quat.from_matrix
    return Frames(
        head_pos=head, head_quat=q(R_head), r_shoulder=r_shoulder, r_elbow=r_elbow,
        r_wrist_pos=r_wrist, r_wrist_quat=q(R_rf), r_hand_pos=r_grip, r_hand_quat=q(R_rh),
        l_hand_pos=l_grip, l_hand_quat=q(R_lh), torso_quat=q(R_torso),
    )


def clip_pose(pose: jax.Array) -> jax.Array:
    """Clip angles to the human range of motion :data:`POSE_LOW`..:data:`POSE_HIGH`; (..., 20)."""
    pose = jnp.asarray(pose)
    return jnp.clip(pose, jnp.asarray(POSE_LOW, pose.dtype), jnp.asarray(POSE_HIGH, pose.dtype))
