"""Synthetic bimanual handover recordings (a stand-in for the handover paper's private 1,151 motions).

A giver holds a box with both hands and carries it from a random start 1–2.5 m from the robot to a random
handover location within the robot's reach (Section IV-A). Frames and conventions:

* **Robot frame**: Nextage base (WAIST) at floor level, x forward (toward the giver), y to the robot's left,
  z up; metres. The giver faces the robot, so the giver's *right* hand is on the robot's left (+y).
* **Camera frame**: OpenCV convention (x right, y down, z along the optical axis), metres, camera at the
  origin. Robot-frame points c and camera-frame measurements l are related by Section III-A,
  ``c = Rᵀ l − Rᵀ t``, i.e. ``l = R c + t`` (:func:`to_robot_frame`, :func:`to_camera_frame`).
* **Landmarks** per frame (12-d, Eq. 1): :data:`LANDMARK_ORDER` = left wrist, left hand, right wrist, right
  hand (the giver's left/right). The hand point is the tracker's ``wrist + 0.2 (wrist − elbow)``.

Motion model: the box midpoint follows a minimum-jerk profile (Flash & Hogan) from start to goal, bent by a
smooth via-point bump (zero velocity and acceleration at both ends), plus a gait bounce; the box yaws from its
start yaw to the final yaw β (optionally tilts, ``tilt_max``); the hands sit ± w/2 along the box's lateral axis
with individual wobble that fades out at both ends. Forearms point from the giver toward the box, converging
for narrow boxes and diverging for wide ones. Duration = path length / a random mean speed, clipped to 1–3 s.

Recording: the tracker (:mod:`jaxho.data.sensor`) runs at 30 Hz; capture keeps every 2nd frame (15 Hz) from
the start signal (a short random delay before motion onset) until the hands stop (both hands' true speed below
``stop_speed`` after mid-motion). Sequences are padded with 0 to ``max_len`` frames; ``lengths`` counts the
captured frames.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import flax.struct
import jax
import jax.numpy as jnp

from jaxho import trajectory
from jaxho.data import sensor as sensor_lib
from jaxho._checks import check_field_types, is_number, tuple_fields
from jaxho.data.sensor import LANDMARK_ORDER, SensorConfig, _check_range

#: Default number of motions, as in the handover paper's database (Section IV-A).
N_MOTIONS = 1151

__all__ = [
    "LANDMARK_ORDER", "N_MOTIONS", "SceneConfig", "HandoverDataset", "ScenePaths",
    "generate", "scene_paths", "camera_pose", "to_robot_frame", "to_camera_frame",
]


#: Upper bounds of SceneConfig's ± angle ranges (radians) and why.
ANGLE_LIMITS = (
    ("start_bearing", math.pi, "a bearing"),
    ("beta_max", math.pi / 2, "beyond ±π/2 the giver's hands swap sides"),
    ("beta_start_spread", math.pi, "a yaw"),
    ("tilt_max", math.pi / 2, "beyond ±π/2 the box turns over"),
    ("forearm_spread", math.pi / 2, "a forearm yaw"),
    ("camera_roll", math.pi, "a roll"),
)


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Scene, motion and recording parameters (static, hashable). Ranges are uniform (low, high).

    Metres, seconds, radians, robot frame unless stated.
    """

    capture_hz: float = 15.0  #: capture rate (the paper's 15 Hz); must divide the tracker rate
    max_len: int = 56  #: padded sequence length, in capture frames
    start_distance: tuple[float, float] = (1.0, 2.5)  #: horizontal distance of the box start from the robot
    start_bearing: float = 0.6  #: start bearing uniform in ±this, around +x
    start_height: tuple[float, float] = (0.85, 1.25)  #: box midpoint height at the start
    goal_x: tuple[float, float] = (0.35, 0.55)  #: handover location (box midpoint), within the Nextage's reach
    goal_y: tuple[float, float] = (-0.25, 0.25)
    goal_z: tuple[float, float] = (0.95, 1.15)  #: table top ≈ 0.75 m + 0.2–0.4 m (chest height of the robot)
    mean_speed: tuple[float, float] = (0.4, 0.75)  #: path length / duration
    duration: tuple[float, float] = (1.0, 3.0)  #: clip range of the motion duration
    onset_delay: tuple[float, float] = (0.0, 0.3)  #: start signal to motion onset
    via_time: tuple[float, float] = (0.35, 0.65)  #: normalised time of the via-point bump's peak
    via_lateral: float = 0.15  #: lateral bump amplitude uniform in ±this × path length
    via_vertical: tuple[float, float] = (-0.03, 0.12)  #: vertical bump amplitude
    bounce_amp: tuple[float, float] = (0.0, 0.015)  #: vertical gait bounce of the box
    bounce_hz: tuple[float, float] = (1.6, 2.2)
    beta_max: float = 0.5  #: final box yaw β uniform in ±this
    beta_start_spread: float = 0.3  #: start yaw = start bearing + uniform ±this
    tilt_max: float = 0.0  #: final box roll uniform in ±this (the paper assumes 0: hands aligned with the table)
    box_width: tuple[float, float] = (0.2, 0.6)  #: distance between the two hand points
    forearm_length: tuple[float, float] = (0.24, 0.29)  #: same for both arms (trackers fit symmetric skeletons)
    shoulder_half_width: float = 0.2  #: sets how much the forearms converge (narrow box) or diverge (wide box)
    forearm_spread: float = 0.1  #: extra forearm yaw uniform in ±this
    forearm_elevation: tuple[float, float] = (-0.2, 0.35)  #: forearm pitch above horizontal
    wobble_amp: tuple[float, float] = (0.002, 0.01)  #: per-hand, per-axis wobble amplitude
    wobble_hz: tuple[float, float] = (0.6, 2.0)
    stop_speed: float = 0.02  #: capture stops once both hands are slower than this (m/s)
    camera_x: tuple[float, float] = (-0.5, 0.0)  #: camera position ranges
    camera_y: tuple[float, float] = (-0.6, 0.6)
    camera_z: tuple[float, float] = (1.3, 1.9)
    camera_aim: tuple[float, float, float] = (1.2, 0.0, 1.0)  #: the optical axis points near here
    camera_aim_spread: float = 0.3  #: aim point uniform in ±this per axis
    camera_roll: float = 0.08  #: roll about the optical axis uniform in ±this
    sensor: SensorConfig = SensorConfig()

    def __post_init__(self):
        if not isinstance(self.sensor, SensorConfig):
            raise ValueError(f"sensor must be a SensorConfig, got {type(self.sensor).__name__}")
        tuple_fields(self)
        check_field_types(self)
        if not (math.isfinite(self.capture_hz) and self.capture_hz > 0):
            raise ValueError(f"capture_hz must be positive, got {self.capture_hz!r}")
        ratio = self.sensor.rate_hz / self.capture_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"capture_hz ({self.capture_hz}) must divide sensor.rate_hz ({self.sensor.rate_hz}) evenly")
        pos = dict(low=0.0)
        for name in ("start_distance", "mean_speed", "duration", "box_width", "forearm_length", "bounce_hz",
                     "wobble_hz"):
            _check_range(name, getattr(self, name), **pos)
            if getattr(self, name)[0] <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("start_height", "goal_x", "goal_y", "goal_z", "via_vertical", "camera_x", "camera_y",
                     "camera_z"):
            _check_range(name, getattr(self, name))
        _check_range("forearm_elevation", self.forearm_elevation, -math.pi / 2, math.pi / 2)
        for name in ("onset_delay", "bounce_amp", "wobble_amp"):
            _check_range(name, getattr(self, name), **pos)
        _check_range("via_time", self.via_time, 0.05, 0.95)
        for name in ("start_bearing", "via_lateral", "beta_max", "beta_start_spread", "tilt_max",
                     "shoulder_half_width", "forearm_spread", "camera_aim_spread", "camera_roll"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {v!r}")
        for name, high, why in ANGLE_LIMITS:  # radians: a value in degrees lands here
            if getattr(self, name) > high:
                raise ValueError(f"{name} is an angle in radians and must be <= {high:.4f} ({why}), "
                                 f"got {getattr(self, name)!r}")
        if not (math.isfinite(self.stop_speed) and self.stop_speed > 0):
            raise ValueError(f"stop_speed must be positive, got {self.stop_speed!r}")
        if (not isinstance(self.camera_aim, (tuple, list)) or len(self.camera_aim) != 3
                or not all(is_number(v) and math.isfinite(v) for v in self.camera_aim)):
            raise ValueError(f"camera_aim must be 3 finite numbers, got {self.camera_aim!r}")
        # the camera must never sit on its aim point (no optical axis): the two boxes may not touch
        s = self.camera_aim_spread
        if all(lo <= c + s and c - s <= hi
               for (lo, hi), c in zip((self.camera_x, self.camera_y, self.camera_z), self.camera_aim)):
            raise ValueError(f"camera_aim {self.camera_aim} ± camera_aim_spread {s} overlaps the camera position "
                             f"ranges (camera_x, camera_y, camera_z): the camera could sit on its aim point")
        need = math.ceil((self.onset_delay[1] + self.duration[1]) * self.capture_hz) + 2
        if self.max_len < need:
            raise ValueError(
                f"max_len must be an integer >= {need} (longest onset + duration at capture_hz), got {self.max_len!r}")

    @property
    def decimation(self) -> int:
        """Tracker frames per capture frame (2 by default)."""
        return int(round(self.sensor.rate_hz / self.capture_hz))

    @property
    def n_tracker_frames(self) -> int:
        return self.max_len * self.decimation


@flax.struct.dataclass
class HandoverDataset:
    """A batch of synthetic recordings (leading dim n), padded to ``max_len`` capture frames.

    landmarks:   (n, max_len, 12) noisy tracker output, **camera frame**, :data:`LANDMARK_ORDER`; NaN where the
                 tracker lost an arm (see :mod:`jaxho.data.sensor`); 0 after ``lengths``.
    lengths:     (n,) int32, captured frames (start signal until the hands stop).
    R, t:        (n, 3, 3), (n, 3) camera extrinsics: robot-frame c = Rᵀ l − Rᵀ t (Section III-A).
    clean:       (n, max_len, 12) noise-free landmarks, **robot frame**; 0 after ``lengths``.
    lost:        (n, max_len, 2) bool, (left, right) arm missing (NaN) in ``landmarks``.
    glitch:      (n, max_len, 2) bool, arm displaced by a tracker glitch.
    final_hands: (n, 2, 3) noise-free (left, right) hand points at the last captured frame, robot frame.
    beta:        (n,) final box yaw: z-rotation of the hand difference vector (right − left), 0 when it
                 points along +y (Section III-E).
    box_width:   (n,) distance between the hand points at the end (the box's width).
    duration:    (n,) motion duration (s), onset: (n,) start signal to motion onset (s).
    rate_hz:     capture rate (static).
    """

    landmarks: jax.Array
    lengths: jax.Array
    R: jax.Array
    t: jax.Array
    clean: jax.Array
    lost: jax.Array
    glitch: jax.Array
    final_hands: jax.Array
    beta: jax.Array
    box_width: jax.Array
    duration: jax.Array
    onset: jax.Array
    rate_hz: float = flax.struct.field(pytree_node=False, default=15.0)

    @property
    def n(self) -> int:
        return self.lengths.shape[0]

    def robot_landmarks(self) -> jax.Array:
        """Noisy landmarks in the robot frame: (n, max_len, 12) (NaN kept, padding transformed too)."""
        return to_robot_frame(self.landmarks, self.R, self.t)


@flax.struct.dataclass
class ScenePaths:
    """Noise-free paths of one motion at the tracker rate, robot frame (T = ``cfg.n_tracker_frames``).

    wrists, elbows, hands: (T, 2, 3), arm order (left, right); R (3, 3), t (3,) camera pose;
    beta, box_width, duration, onset: ().
    """

    wrists: jax.Array
    elbows: jax.Array
    hands: jax.Array
    R: jax.Array
    t: jax.Array
    beta: jax.Array
    box_width: jax.Array
    duration: jax.Array
    onset: jax.Array


# ----------------------------------------------------------------------------------------------------------
# Frames (Section III-A)
# ----------------------------------------------------------------------------------------------------------
def _expand_pose(R: jax.Array, t: jax.Array, x: jax.Array):
    """Insert singleton axes so R (*b, 3, 3), t (*b, 3) broadcast against points x (*b, *extra, k, 3)."""
    extra = x.ndim - 2 - (R.ndim - 2)
    if extra < 0 or R.shape[:-2] != x.shape[: R.ndim - 2]:
        raise ValueError(f"landmarks {x.shape[:-1] + (x.shape[-2] * 3,)} do not match R batch shape {R.shape[:-2]}")
    R = R.reshape(R.shape[:-2] + (1,) * extra + (1, 3, 3))
    t = t.reshape(t.shape[:-1] + (1,) * extra + (1, 3))
    return R, t


def _points(landmarks: jax.Array, name: str = "landmarks") -> jax.Array:
    if landmarks.shape[-1] % 3 != 0:
        raise ValueError(f"{name} last dimension must be a multiple of 3, got shape {landmarks.shape}")
    return landmarks.reshape(landmarks.shape[:-1] + (landmarks.shape[-1] // 3, 3))


def _check_pose(R, t):
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R must have shape (*batch, 3, 3), got {R.shape}")
    if t.shape != R.shape[:-2] + (3,):
        raise ValueError(f"t must have shape {R.shape[:-2] + (3,)}, got {t.shape}")


def to_robot_frame(landmarks: jax.Array, R: jax.Array, t: jax.Array) -> jax.Array:
    """Camera-frame landmarks l to robot-frame c = Rᵀ l − Rᵀ t (Section III-A).

    Args:
      landmarks: (*batch, *extra, 3k), e.g. (n, T, 12) or (T, 12) or (12,).
      R: (*batch, 3, 3), t: (*batch, 3); broadcast over the ``extra`` axes (e.g. time).

    Returns:
      Same shape as ``landmarks``. NaN stays NaN.
    """
    landmarks, R, t = jnp.asarray(landmarks), jnp.asarray(R), jnp.asarray(t)
    _check_pose(R, t)
    pts = _points(landmarks)
    Re, te = _expand_pose(R, t, pts)
    c = jnp.einsum("...ji,...j->...i", Re, pts - te)
    return c.reshape(landmarks.shape)


def to_camera_frame(points: jax.Array, R: jax.Array, t: jax.Array) -> jax.Array:
    """Inverse of :func:`to_robot_frame`: l = R c + t; shapes as there."""
    points, R, t = jnp.asarray(points), jnp.asarray(R), jnp.asarray(t)
    _check_pose(R, t)
    pts = _points(points, "points")
    Re, te = _expand_pose(R, t, pts)
    l = jnp.einsum("...ij,...j->...i", Re, pts) + te
    return l.reshape(points.shape)


def camera_pose(position: jax.Array, aim: jax.Array, roll: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Extrinsics (R, t) of a camera at robot-frame ``position`` (3,) looking at ``aim`` (3,), rolled by ``roll``.

    Rows of R are the camera axes (x right, y down, z optical axis) in the robot frame; t = −R position. A camera
    looking straight up or down (no horizon to level x on) takes x along the robot's −y, then the roll.
    """
    z = aim - position
    z = z / jnp.linalg.norm(z)
    up = jnp.array([0.0, 0.0, 1.0], z.dtype)
    x = jnp.cross(z, up)
    n = jnp.linalg.norm(x)
    vertical = n < 1e-6
    x = jnp.where(vertical, jnp.array([0.0, -1.0, 0.0], z.dtype), x / jnp.where(vertical, 1.0, n))
    y = jnp.cross(z, x)
    c, s = jnp.cos(roll), jnp.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    R = jnp.stack([x, y, z])
    return R, -R @ position


# ----------------------------------------------------------------------------------------------------------
# Motion model
# ----------------------------------------------------------------------------------------------------------
class _Sampler:
    """Uniform draws from one flat PRNG call (one call compiles far faster than dozens of small ones)."""

    def __init__(self, key: jax.Array, size: int, dtype):
        # drawn in float32 whatever the dtype: one seed gives one scene with jax_enable_x64 on or off
        self.u, self.pos = jax.random.uniform(key, (size,), jnp.float32).astype(dtype), 0

    def unit(self, shape: tuple[int, ...] = ()) -> jax.Array:
        size = math.prod(shape)
        if self.pos + size > self.u.shape[0]:
            raise RuntimeError("_Sampler exhausted: raise its size")
        out = self.u[self.pos:self.pos + size].reshape(shape)
        self.pos += size
        return out

    def uniform(self, rng, shape: tuple[int, ...] = ()) -> jax.Array:
        return rng[0] + (rng[1] - rng[0]) * self.unit(shape)

    def sym(self, half, shape: tuple[int, ...] = ()) -> jax.Array:
        return half * (2.0 * self.unit(shape) - 1.0)


def _bump(s: jax.Array, peak: jax.Array) -> jax.Array:
    """s^a (1 − s)^b normalised to 1 at s = peak, a, b ≥ 3 (zero velocity and acceleration at s = 0, 1)."""
    a = jnp.where(peak <= 0.5, 3.0, 3.0 * peak / (1.0 - peak))
    b = jnp.where(peak <= 0.5, 3.0 * (1.0 - peak) / peak, 3.0)
    s = jnp.clip(s, 0.0, 1.0)
    return (s**a * (1.0 - s) ** b) / (peak**a * (1.0 - peak) ** b)


def _lateral(yaw: jax.Array) -> jax.Array:
    """Unit vector from the giver's left hand toward the right hand for box yaw β: (−sin β, cos β, 0)."""
    return jnp.stack([-jnp.sin(yaw), jnp.cos(yaw), jnp.zeros_like(yaw)], -1)


def _forward(yaw: jax.Array) -> jax.Array:
    """The giver's facing direction (toward the robot at β = 0): (−cos β, −sin β, 0)."""
    return jnp.stack([-jnp.cos(yaw), -jnp.sin(yaw), jnp.zeros_like(yaw)], -1)


def scene_paths(key: jax.Array, cfg: SceneConfig) -> ScenePaths:
    """Sample one motion's scene and noise-free paths at the tracker rate (``cfg.n_tracker_frames`` frames).

    Pure and jittable (``cfg`` static); :func:`generate` vmaps it and adds the tracker.
    """
    dtype = jnp.result_type(float)
    r = _Sampler(key, 48, dtype)

    # Start and goal of the box midpoint.
    dist = r.uniform(cfg.start_distance)
    bearing = r.sym(cfg.start_bearing)
    p0 = jnp.stack([dist * jnp.cos(bearing), dist * jnp.sin(bearing), r.uniform(cfg.start_height)])
    p1 = jnp.stack([r.uniform(cfg.goal_x), r.uniform(cfg.goal_y), r.uniform(cfg.goal_z)])
    delta = p1 - p0
    length = jnp.linalg.norm(delta)
    T = jnp.clip(length / r.uniform(cfg.mean_speed), cfg.duration[0], cfg.duration[1])
    onset = r.uniform(cfg.onset_delay)

    # Via-point bump: lateral (horizontal, perpendicular to the path) and vertical.
    horiz = jnp.stack([-delta[1], delta[0], 0.0 * delta[2]])
    horiz = horiz / jnp.maximum(jnp.linalg.norm(horiz), 1e-9)
    via = r.sym(cfg.via_lateral) * length * horiz + r.uniform(cfg.via_vertical) * jnp.array([0.0, 0.0, 1.0], dtype)
    peak = r.uniform(cfg.via_time)

    # Orientation of the box and the giver.
    beta1 = r.sym(cfg.beta_max)
    beta0 = bearing + r.sym(cfg.beta_start_spread)
    tilt1 = r.sym(cfg.tilt_max)
    width = r.uniform(cfg.box_width)
    forearm = r.uniform(cfg.forearm_length)
    conv = jnp.arctan2(0.7 * (cfg.shoulder_half_width - 0.5 * width), forearm) + r.sym(cfg.forearm_spread)
    elev = r.uniform(cfg.forearm_elevation)

    bounce_a = r.uniform(cfg.bounce_amp)
    bounce_f = r.uniform(cfg.bounce_hz)
    bounce_ph = r.uniform((0.0, 2 * math.pi))
    wob_a = r.uniform(cfg.wobble_amp, (2, 3))
    wob_f = r.uniform(cfg.wobble_hz, (2, 3))
    wob_ph = r.uniform((0.0, 2 * math.pi), (2, 3))

    # Time grid at the tracker rate; s: normalised motion time.
    n_frames = cfg.n_tracker_frames
    time = jnp.arange(n_frames, dtype=dtype) / cfg.sensor.rate_hz
    tm = time - onset
    s = jnp.clip(tm / T, 0.0, 1.0)
    m = trajectory.minimum_jerk_profile(s)[:, None]  # (T, 1)
    envelope = jnp.sin(math.pi * s) ** 2  # fades in and out: zero value and velocity at both ends
    mid = p0 + delta * m + via * _bump(s, peak)[:, None]
    mid = mid.at[:, 2].add(bounce_a * envelope * jnp.sin(2 * math.pi * bounce_f * tm + bounce_ph))

    yaw = beta0 + (beta1 - beta0) * m[:, 0]
    tilt = tilt1 * m[:, 0]
    lat = _lateral(yaw)
    zhat = jnp.array([0.0, 0.0, 1.0], dtype)
    axis = jnp.cos(tilt)[:, None] * lat + jnp.sin(tilt)[:, None] * zhat  # left → right hand
    sign = jnp.array([-1.0, 1.0], dtype)  # left, right
    hands = mid[:, None, :] + sign[None, :, None] * (0.5 * width) * axis[:, None, :]
    wobble = wob_a * jnp.sin(2 * math.pi * wob_f * tm[:, None, None] + wob_ph)
    hands = hands + envelope[:, None, None] * wobble

    # Forearms: from the elbow toward the box, converging by ``conv`` (left arm turns toward +lat).
    fwd = _forward(yaw)
    dirs = (jnp.cos(elev) * (jnp.cos(conv) * fwd[:, None, :] - sign[None, :, None] * jnp.sin(conv) * lat[:, None, :])
            + jnp.sin(elev) * zhat)  # (T, 2, 3), elbow → wrist
    wrists = hands - sensor_lib.HAND_RATIO * forearm * dirs
    elbows = wrists - forearm * dirs

    cam_pos = jnp.stack([r.uniform(cfg.camera_x), r.uniform(cfg.camera_y), r.uniform(cfg.camera_z)])
    aim = jnp.asarray(cfg.camera_aim, dtype) + r.sym(cfg.camera_aim_spread, (3,))
    R, t = camera_pose(cam_pos, aim, r.sym(cfg.camera_roll))
    return ScenePaths(wrists=wrists, elbows=elbows, hands=hands, R=R, t=t, beta=beta1, box_width=width,
                      duration=T, onset=onset)


def _record(key: jax.Array, cfg: SceneConfig) -> dict:
    """One recording: scene paths → tracker (camera frame) → 15 Hz capture until the hands stop."""
    k_scene, k_sensor = jax.random.split(key)
    sp = scene_paths(k_scene, cfg)
    dec, L_max = cfg.decimation, cfg.max_len

    cam = lambda x: to_camera_frame(x.reshape(x.shape[0], 6), sp.R, sp.t).reshape(x.shape)
    obs = sensor_lib._observe(k_sensor, cfg.sensor, cam(sp.wrists), cam(sp.elbows))

    # Stop: first capture frame after mid-motion where both hands are slower than stop_speed.
    speed = sensor_lib.keypoint_speed(sp.hands, cfg.sensor.rate_hz)[::dec]  # (L_max, 2)
    time = jnp.arange(L_max) / cfg.capture_hz
    stopped = (jnp.max(speed, -1) < cfg.stop_speed) & (time > sp.onset + 0.5 * sp.duration)
    length = (jnp.argmax(stopped) + 1).astype(jnp.int32)
    valid = jnp.arange(L_max) < length

    clean = jnp.stack([sp.wrists, sp.hands], axis=2)[::dec].reshape(L_max, 12)  # LANDMARK_ORDER
    final = sp.hands[::dec][length - 1]  # (2, 3)
    diff = final[1] - final[0]
    return dict(
        landmarks=jnp.where(valid[:, None], obs.landmarks[::dec], 0.0),
        lengths=length,
        R=sp.R,
        t=sp.t,
        clean=jnp.where(valid[:, None], clean, 0.0),
        lost=obs.lost[::dec] & valid[:, None],
        glitch=obs.glitch[::dec] & valid[:, None],
        final_hands=final,
        beta=jnp.arctan2(-diff[0], diff[1]),
        box_width=jnp.linalg.norm(diff),
        duration=sp.duration,
        onset=sp.onset,
    )


def _check_key(key) -> None:
    key = jnp.asarray(key) if not hasattr(key, "dtype") else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        if key.shape != ():
            raise ValueError(f"key must be a single PRNG key, got shape {key.shape}")
    elif key.dtype != jnp.uint32 or key.shape != (2,):
        raise ValueError(f"key must be a PRNG key (jax.random.key or PRNGKey), got dtype {key.dtype} shape {key.shape}")


def generate(key: jax.Array, cfg: SceneConfig = SceneConfig(), n: int = N_MOTIONS) -> HandoverDataset:
    """Generate ``n`` synthetic handover recordings. Pure; one compiled call per (cfg, n), which are static.

    The arguments are checked here, then one jitted function runs (~3 s for n = 1 on a 2-core CPU, compile
    included; op-by-op dispatch took ~11 s). Inside a caller's ``jit`` it inlines.

    Deterministic by ``key``: the i-th motion depends only on (key, i, cfg).

    Args:
      key: PRNG key.
      cfg: scene configuration.
      n: number of motions (default 1,151, the size of the paper's database).

    Returns:
      :class:`HandoverDataset` with leading dimension n.
    """
    if not isinstance(cfg, SceneConfig):
        raise ValueError(f"cfg must be a SceneConfig, got {type(cfg).__name__}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a positive int, got {n!r}")
    _check_key(key)
    return _generate(key, cfg, n)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _generate(key: jax.Array, cfg: SceneConfig, n: int) -> HandoverDataset:
    keys = jax.vmap(jax.random.fold_in, (None, 0))(key, jnp.arange(n, dtype=jnp.uint32))
    out = jax.vmap(lambda k: _record(k, cfg))(keys)
    return HandoverDataset(**out, rate_hz=float(cfg.capture_hz))
