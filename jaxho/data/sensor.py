"""Body-tracker measurement model: what a NuiTrack/ZED-like skeleton tracker reports for wrists and hands.

Calibrated to the measurements in ``shared/data/sensor_noise.md`` (real ZED2i and NuiTrack skeletons).
The model works at the tracker's native rate (30 Hz); the synthetic recorder then keeps every 2nd frame
(15 Hz, the handover paper's capture rate).

Structure of the model (all sizes in metres, rates per tracker frame):

* **Skeleton, not hand.** The tracker measures wrist and elbow; the hand point is computed from them as
  ``hand = wrist + HAND_RATIO · (wrist − elbow)`` (0.2: exact for both trackers), so the hand's noise is the
  wrist's (residual correlation 0.98–0.998). Elbow noise = ``elbow_coupling`` × wrist noise + an independent
  part of relative size ``elbow_extra``.
* **Smooth noise.** Each coordinate's noise is a unit-variance AR(2) process
  ``z_t = 2ρ cos(ω) z_{t−1} − ρ² z_{t−2} + e_t`` (complex poles: low-pass with a slight overshoot). With
  ρ = 0.76, ω = 0.5 rad/frame its frame differences correlate ≈ +0.5 at lag 1 and its Savitzky–Golay
  residual autocorrelation at lags 1–5 is ≈ +0.5, −0.2, −0.6, −0.5, −0.2 (measured: +0.4…+0.8 and
  +0.3…+0.5, −0.2, −0.5, −0.4, −0.1).
* **Size grows with speed.** 3-D standard deviation of the process
  ``σ(v) = min(sigma_still + sigma_knee · min(v / knee_speed, 1) + sigma_gain · v, sigma_max)`` with v the
  keypoint's true speed. The knee reproduces NuiTrack's behaviour (the handover paper's tracker): nearly frozen
  when still, 0.3 cm as soon as the hand moves. Only part of this low-frequency error shows up in the
  Savitzky–Golay residual ("jitter"; 13 frames, quadratic, as in sensor_noise.md): on the synthetic handovers
  the defaults measure ≈ 0.04 cm still, 0.30 slow, 0.63 mid, 1.3 fast (3-D; measured on real trackers
  0.03–0.26, 0.30–0.35, 0.57–0.90, 0.87–1.54; ``tests/test_sensor.py`` checks it). At rest the tracked 15 Hz
  speed is ≈ 0.01 m/s (median), under the paper's 0.02 m/s motion gate. For ZED-like still noise (0.22 cm)
  move ≈ 0.004 from ``sigma_knee`` to ``sigma_still``.
* **Anisotropic.** The component along the camera's line of sight is ``depth_ratio`` times the other two.
* **White floor.** A small independent per-frame noise (``white_sigma``, 3-D).
* **Glitches** (ZED-like): per arm, events start with probability ``glitch_rate`` per frame and last
  ``glitch_frames`` frames; the whole arm (wrist, elbow, hence hand) is displaced by a random vector of length
  ``glitch_jump``. Glitches are *finite* jumps.
* **Dropouts** (NuiTrack confidence 0): per arm, probability ``dropout_rate`` per frame, ``dropout_frames``
  long. With ``dropout_nan=True`` (default) the arm's wrist and hand are reported as **NaN**: consumers must
  hold the last good sample (see :func:`hold_last_valid`). With ``dropout_nan=False`` the tracker's own
  behaviour is simulated instead: the arm jumps by ``lost_jump`` and the hand point moves to
  ``lost_hand_ratio`` × forearm beyond the wrist.
* **Empty start.** The first 0…``empty_start_max`` frames of a recording are NaN (both arms).

Event rates against sensor_noise.md (its figures in brackets): dropouts 0.002 starts per frame and arm of 1–7
frames, about 0.6–1.0 % of frames per arm (NuiTrack's active arm: 0.4–1.2 %; its passive arm's 49–59 % are not
modelled: both of the giver's arms are active here). Glitches 0.001 starts per frame and arm of 1–4 frames, about
0.25–0.4 % of frames per arm, the same for both arms: between the ZED's handing hand (0.1 %, 0.7 events per
1,000 frames) and its other hand (0.6 %). These defaults are a blend of the two trackers (NuiTrack's nearly frozen
still hand, the ZED's line-of-sight anisotropy and glitches) and have generated every synthetic dataset and
checkpoint of the project, so they stay as they are. Per-tracker presets, :meth:`SensorConfig.zed` and
:meth:`SensorConfig.nuitrack`, match one tracker's rows each, including per-arm rates (``glitch_rate`` and
``dropout_rate`` also take a (left arm, right arm) pair) and the ZED's 1–6-frame glitches of mean length 1.4
(``glitch_decay``: P(length = k) ∝ decay^(k − low), 1 = uniform). ``experiments/calibrate_sensor.py`` measures
all three against sensor_noise.md; :mod:`jaxho.data.tracker_stats` measures a tracker the same way.

Landmark order of a frame (12-d, Eq. 1): see :data:`LANDMARK_ORDER`.
"""

from __future__ import annotations

import dataclasses
import math

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho._checks import check_field_types, is_concrete, is_number, tuple_fields

__all__ = ["LANDMARK_ORDER", "HAND_RATIO", "PRESETS", "SensorConfig", "preset", "Observation", "observe",
           "ar2_noise", "noise_scale", "keypoint_speed", "hold_last_valid"]

#: The 12-d landmark vector of one frame (Eq. 1): four 3-D points in this order.
LANDMARK_ORDER = ("left_wrist", "left_hand", "right_wrist", "right_hand")
#: Trackers place the hand point at wrist + HAND_RATIO · (wrist − elbow).
HAND_RATIO = 0.2
#: Upper bound on glitch and dropout jumps (m; the largest measured is 0.88 m).
MAX_JUMP = 2.0
#: Upper bound on the noise sizes (m, or m per m/s; measured trackers stay under 0.02).
MAX_SIGMA = 0.5
# Noise sizes of the presets (3-D std, m; gain per m/s), calibrated by experiments/calibrate_sensor.py.
ZED_STILL, ZED_KNEE, ZED_GAIN = 0.0052, 0.0026, 0.018
NUITRACK_KNEE, NUITRACK_MAX = 0.0065, 0.020


def _check_range(name: str, rng: tuple[float, float], low: float = -math.inf, high: float = math.inf) -> None:
    if (not isinstance(rng, (tuple, list)) or len(rng) != 2 or not all(is_number(v) and math.isfinite(v) for v in rng)
            or rng[0] > rng[1]):
        raise ValueError(f"{name} must be a finite (low, high) pair with low <= high, got {rng!r}")
    if rng[0] < low or rng[1] > high:
        raise ValueError(f"{name} must lie within [{low}, {high}], got {rng!r}")


def _check_rate(cfg, name: str) -> None:
    """A probability per frame, or a (left arm, right arm) pair of them (a list or array is already a tuple:
    :func:`jaxho._checks.tuple_fields`)."""
    v = getattr(cfg, name)
    values = v if isinstance(v, tuple) and len(v) == 2 else (v,)
    if (isinstance(v, tuple) and len(v) != 2) or not all(is_number(r) and 0 <= r <= 1 for r in values):
        raise ValueError(f"{name} must be a probability in [0, 1] or a (left arm, right arm) pair of them, got {v!r}")


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """Tracker noise model parameters (static, hashable). Lengths in metres; rates per tracker frame.

    Defaults are calibrated to ``shared/data/sensor_noise.md``; ``tests/test_sensor.py`` measures them.
    """

    rate_hz: float = 30.0  #: tracker frame rate; the AR(2) filter is defined per tracker frame
    sigma_still: float = 0.0006  #: 3-D std of the smooth noise at zero speed
    sigma_knee: float = 0.0062  #: extra 3-D std reached (linearly) at ``knee_speed``: still → slow step
    knee_speed: float = 0.02  #: m/s
    sigma_gain: float = 0.022  #: growth of the 3-D std per m/s of keypoint speed
    sigma_max: float = 0.035  #: cap on the 3-D std
    ar_radius: float = 0.76  #: ρ, pole radius of the AR(2) noise (0 ≤ ρ < 1)
    ar_angle: float = 0.5  #: ω, pole angle of the AR(2) noise in rad/frame
    depth_ratio: float = 2.3  #: std along the camera line of sight / std across it
    white_sigma: float = 0.0002  #: 3-D std of the white per-frame floor
    elbow_coupling: float = 0.75  #: elbow noise = coupling · wrist noise + ...
    elbow_extra: float = 0.3  #: ... + independent noise of this relative size
    glitch_rate: float | tuple[float, float] = 0.001  #: glitch starts per frame: one rate, or (left arm, right arm)
    glitch_frames: tuple[int, int] = (1, 4)  #: glitch length in frames (inclusive range)
    glitch_decay: float = 1.0  #: P(glitch length = k) ∝ decay^(k − low) over glitch_frames; 1 = uniform
    glitch_jump: tuple[float, float] = (0.10, 0.34)  #: glitch displacement length
    dropout_rate: float | tuple[float, float] = 0.002  #: dropout starts per frame: one rate, or (left, right arm)
    dropout_frames: tuple[int, int] = (1, 7)  #: dropout length in frames (uniform, inclusive)
    dropout_nan: bool = True  #: report lost arms as NaN (else simulate the tracker's jump)
    lost_jump: tuple[float, float] = (0.14, 0.80)  #: displacement while lost (dropout_nan=False)
    lost_hand_ratio: float = 0.41  #: hand point beyond the wrist, in forearms, while lost
    empty_start_max: int = 2  #: the first 0..empty_start_max frames are empty (NaN)

    def __post_init__(self):
        tuple_fields(self)
        check_field_types(self)
        for name in ("rate_hz", "sigma_max", "knee_speed"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be a positive finite number, got {getattr(self, name)!r}")
        for name in ("sigma_still", "sigma_knee", "sigma_gain", "white_sigma", "elbow_extra", "lost_hand_ratio"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {getattr(self, name)!r}")
        for name in ("sigma_still", "sigma_knee", "sigma_gain", "sigma_max", "white_sigma"):
            if getattr(self, name) > MAX_SIGMA:  # metres: a size in cm lands here
                raise ValueError(f"{name} is a noise size in metres and must be <= {MAX_SIGMA}, "
                                 f"got {getattr(self, name)!r}")
        if not 0 <= self.ar_radius <= 0.999:  # closer to 1 the burn-in (ρ^burn < 1e-6) outgrows any recording
            raise ValueError(f"ar_radius must be in [0, 0.999], got {self.ar_radius!r}")
        if not 0 <= self.ar_angle <= math.pi:
            raise ValueError(f"ar_angle must be in [0, pi], got {self.ar_angle!r}")
        if not (math.isfinite(self.depth_ratio) and self.depth_ratio > 0):
            raise ValueError(f"depth_ratio must be positive, got {self.depth_ratio!r}")
        if not math.isfinite(self.elbow_coupling):
            raise ValueError(f"elbow_coupling must be finite, got {self.elbow_coupling!r}")
        for name in ("glitch_rate", "dropout_rate"):
            _check_rate(self, name)
        if not (is_number(self.glitch_decay) and math.isfinite(self.glitch_decay) and self.glitch_decay > 0):
            raise ValueError(f"glitch_decay must be a positive finite number, got {self.glitch_decay!r}")
        for name in ("glitch_frames", "dropout_frames"):
            rng = getattr(self, name)
            if (not isinstance(rng, (tuple, list)) or len(rng) != 2 or not all(is_number(v, integer=True) for v in rng)
                    or not 1 <= rng[0] <= rng[1]):
                raise ValueError(f"{name} must be integers (low, high) with 1 <= low <= high, got {rng!r}")
        for name in ("glitch_jump", "lost_jump"):  # metres: a jump in cm lands above the bound
            _check_range(f"{name} (metres)", getattr(self, name), 0.0, MAX_JUMP)
        if self.empty_start_max < 0:
            raise ValueError(f"empty_start_max must be a non-negative integer, got {self.empty_start_max!r}")

    @classmethod
    def zed(cls, **changes) -> SensorConfig:
        """The ZED2i body tracking of the dynamic-handover data (sensor_noise.md's ZED rows); ``changes`` override
        fields. Still noise ≈ 0.25 cm (not NuiTrack's frozen hand), line-of-sight anisotropy, no NaN and no empty
        frames, glitches of 1–6 frames (mean 1.4) on 0.1 % of the right (handing) hand's frames and 0.6 % of the
        left's. Its still noise moves resting hands at about 0.03 m/s (p99.9 0.07) as the controller's gate
        measures them: with a ZED, set ``ControllerConfig.speed_reopen`` to about 0.08 m/s
        (:func:`jaxho.data.tracker_stats.suggest_speed_gate`), or the gate keeps re-opening on resting hands."""
        zed = dict(sigma_still=ZED_STILL, sigma_knee=ZED_KNEE, sigma_gain=ZED_GAIN, depth_ratio=2.3,
                   glitch_rate=(0.0042, 0.0007), glitch_frames=(1, 6), glitch_decay=0.3, dropout_rate=0.0,
                   empty_start_max=0)
        return cls(**{**zed, **changes})

    @classmethod
    def nuitrack(cls, **changes) -> SensorConfig:
        """NuiTrack, the handover paper's tracker (sensor_noise.md's NuiTrack rows); ``changes`` override fields.
        A nearly frozen still hand, noise about equal on all axes, no glitches; dropouts (confidence 0) on
        0.4–1.2 % of an active arm's frames, reported as NaN (``dropout_nan=False``: the tracker's own jump)."""
        nui = dict(sigma_knee=NUITRACK_KNEE, sigma_max=NUITRACK_MAX, depth_ratio=1.0, glitch_rate=0.0)
        return cls(**{**nui, **changes})

    @property
    def ar_coefficients(self) -> tuple[float, float]:
        """(a1, a2) of z_t = a1 z_{t−1} + a2 z_{t−2} + e_t."""
        return 2 * self.ar_radius * math.cos(self.ar_angle), -self.ar_radius**2

    @property
    def ar_innovation_std(self) -> float:
        """Innovation std that gives the AR(2) process unit stationary variance."""
        a1, a2 = self.ar_coefficients
        gamma0 = (1 - a2) / ((1 + a2) * ((1 - a2) ** 2 - a1**2))
        return 1.0 / math.sqrt(gamma0)


#: Named tracker models: the defaults (the project's synthetic data) and the per-tracker presets.
PRESETS = ("default", "zed", "nuitrack")


def preset(name: str, **changes) -> SensorConfig:
    """The :data:`PRESETS` entry ``name`` as a :class:`SensorConfig`, with ``changes`` applied."""
    if name not in PRESETS:
        raise ValueError(f"name must be one of {PRESETS}, got {name!r}")
    return SensorConfig(**changes) if name == "default" else getattr(SensorConfig, name)(**changes)


@flax.struct.dataclass
class Observation:
    """Tracker output for one recording at the tracker rate.

    landmarks: (T, 12) camera frame, :data:`LANDMARK_ORDER`; NaN where empty or (dropout_nan) lost.
    lost:      (T, 2) bool, arm (left, right) lost (dropout) or empty.
    glitch:    (T, 2) bool, arm displaced by a glitch.
    """

    landmarks: jax.Array
    lost: jax.Array
    glitch: jax.Array


class _Draws:
    """Slices of one flat random draw (one PRNG call compiles far faster than dozens of small ones)."""

    def __init__(self, flat: jax.Array):
        self.flat, self.pos = flat, 0

    def take(self, shape: tuple[int, ...]) -> jax.Array:
        size = math.prod(shape)
        out = self.flat[self.pos:self.pos + size].reshape(shape)
        self.pos += size
        return out


def _burn_in(cfg: SensorConfig) -> int:
    """AR(2) burn-in length: ρ^burn < 1e-6."""
    return 1 if cfg.ar_radius == 0 else max(1, int(math.ceil(math.log(1e-6) / math.log(cfg.ar_radius))))


def _ar2_filter(cfg: SensorConfig, e: jax.Array) -> jax.Array:
    """Run z_t = a1 z_{t−1} + a2 z_{t−2} + s·e_t over axis 0 of unit innovations e (burn + T, ...) → (T, ...)."""
    a1, a2 = cfg.ar_coefficients
    e = cfg.ar_innovation_std * e

    def step(carry, e_t):
        z1, z2 = carry
        z = a1 * z1 + a2 * z2 + e_t
        return (z, z1), z

    zero = jnp.zeros(e.shape[1:], e.dtype)
    _, z = jax.lax.scan(step, (zero, zero), e)
    return z[_burn_in(cfg):]


def ar2_noise(key: jax.Array, cfg: SensorConfig, shape: tuple[int, ...], n_steps: int) -> jax.Array:
    """Unit-variance stationary AR(2) noise, (n_steps, *shape), independent over ``shape``.

    Started from a burn-in long enough (ρ^burn < 1e-6) to forget the zero initial state.
    """
    e = jax.random.normal(key, (n_steps + _burn_in(cfg), *shape), jnp.float32).astype(jnp.result_type(float))
    return _ar2_filter(cfg, e)


def noise_scale(cfg: SensorConfig, speed: jax.Array) -> jax.Array:
    """3-D standard deviation of the smooth noise at keypoint speed ``speed`` (m/s), same shape."""
    knee = cfg.sigma_knee * jnp.minimum(speed / cfg.knee_speed, 1.0)
    return jnp.minimum(cfg.sigma_still + knee + cfg.sigma_gain * speed, cfg.sigma_max)


def _anisotropic(z: jax.Array, sight: jax.Array, ratio: float) -> jax.Array:
    """Scale the line-of-sight component of z (..., 3) by ratio; sight: unit vectors (..., 3)."""
    return z + (ratio - 1.0) * jnp.sum(z * sight, -1, keepdims=True) * sight


def _events(u_start: jax.Array, u_len: jax.Array, rate, frames: tuple[int, int], decay: float = 1.0):
    """Random on/off events along axis 0 from uniforms u_start, u_len (T, ..., 2 arms).

    An event starts with probability ``rate`` (one, or one per arm: a pair broadcast over the last axis) at a
    frame where none is running and lasts k frames, k in ``frames`` with P(k) ∝ decay^(k − low) (1: uniform).
    Returns (active (T, ..., 2) bool, event id (T, ..., 2) int32; 0 before the first).
    """
    starts = u_start < jnp.asarray(rate, u_start.dtype)
    if decay == 1.0:
        lengths = jnp.floor(frames[0] + u_len * (frames[1] - frames[0] + 1)).astype(jnp.int32)
        lengths = jnp.minimum(lengths, frames[1])
    else:
        p = decay ** np.arange(frames[1] - frames[0] + 1, dtype=np.float64)
        cdf = jnp.asarray(np.cumsum(p)[:-1] / p.sum(), u_len.dtype)  # inverse-CDF draw of the length
        lengths = frames[0] + jnp.sum(u_len[..., None] >= cdf, axis=-1).astype(jnp.int32)

    def step(carry, inp):
        remaining, event = carry
        start, length = inp
        begin = (remaining == 0) & start
        remaining = jnp.where(begin, length, remaining)
        event = event + begin.astype(event.dtype)
        active = remaining > 0
        return (jnp.maximum(remaining - 1, 0), event), (active, event)

    zero = jnp.zeros(starts.shape[1:], jnp.int32)
    _, (active, event) = jax.lax.scan(step, (zero, zero), (starts, lengths))
    return active, event


def _jumps(direction: jax.Array, u: jax.Array, length: tuple[float, float]) -> jax.Array:
    """Vectors along normal draws ``direction`` (..., 3) with lengths uniform in ``length`` from u (...)."""
    d = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    return d * (length[0] + (length[1] - length[0]) * u)[..., None]


def keypoint_speed(x: jax.Array, rate_hz: float) -> jax.Array:
    """Speed (m/s) of a clean keypoint path x (T >= 2, ..., 3) by central differences, (T, ...)."""
    if jnp.ndim(x) < 2 or jnp.shape(x)[0] < 2:
        raise ValueError(f"x must have shape (T >= 2, ..., 3), got {jnp.shape(x)}")
    if is_concrete(rate_hz) and not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
    v = jnp.gradient(x, 1.0 / rate_hz, axis=0)
    return jnp.linalg.norm(v, axis=-1)


def observe(key: jax.Array, cfg: SensorConfig, wrists: jax.Array, elbows: jax.Array) -> Observation:
    """Simulate the tracker on clean camera-frame wrists and elbows sampled at ``cfg.rate_hz``.

    Args:
      key: PRNG key.
      cfg: sensor configuration.
      wrists: (T, 2, 3) clean wrist positions (left, right arm), camera frame (camera at the origin), metres;
        T >= 2 (the noise size depends on the speed, a difference of frames: :func:`keypoint_speed`).
      elbows: (T, 2, 3) clean elbow positions, same frame.

    Returns:
      :class:`Observation` with landmarks (T, 12) in :data:`LANDMARK_ORDER`.
    """
    wrists, elbows = jnp.asarray(wrists), jnp.asarray(elbows)
    if wrists.ndim != 3 or wrists.shape[1:] != (2, 3):
        raise ValueError(f"wrists must have shape (T, 2, 3), got {wrists.shape}")
    if wrists.shape[0] < 2:
        raise ValueError(f"wrists must have at least T = 2 frames (speed is a frame difference), got {wrists.shape}")
    if elbows.shape != wrists.shape:
        raise ValueError(f"elbows must have the shape of wrists {wrists.shape}, got {elbows.shape}")
    return _observe(key, cfg, wrists, elbows)


def _observe(key, cfg: SensorConfig, wrists, elbows) -> Observation:
    n_steps = wrists.shape[0]
    dtype = wrists.dtype
    burn = _burn_in(cfg)
    k_normal, k_uniform = jax.random.split(key)
    # drawn in float32 whatever the dtype: one key gives one noise path with jax_enable_x64 on or off
    n_gauss, n_unif = 2 * (n_steps + burn) * 6 + 3 * n_steps * 6, 6 * n_steps * 2 + 1
    gauss = _Draws(jax.random.normal(k_normal, (n_gauss,), jnp.float32).astype(dtype))
    unif = _Draws(jax.random.uniform(k_uniform, (n_unif,), jnp.float32).astype(dtype))

    # Smooth, speed-dependent, anisotropic noise; elbow partly coupled to the wrist.
    speed = keypoint_speed(wrists, cfg.rate_hz)[..., None]  # (T, 2, 1)
    sight = wrists / jnp.linalg.norm(wrists, axis=-1, keepdims=True)  # (T, 2, 3)
    per_axis = noise_scale(cfg, speed) / math.sqrt(cfg.depth_ratio**2 + 2.0)
    z = _ar2_filter(cfg, gauss.take((n_steps + burn, 2, 2, 3)))  # (T, wrist/elbow, arm, 3)
    n_w = per_axis * _anisotropic(z[:, 0], sight, cfg.depth_ratio)
    n_e = cfg.elbow_coupling * n_w + cfg.elbow_extra * per_axis * _anisotropic(z[:, 1], sight, cfg.depth_ratio)
    white = cfg.white_sigma / math.sqrt(3.0) * gauss.take((n_steps, 2, 3))
    w = wrists + n_w + white
    e = elbows + n_e + white

    # Glitches: the whole arm displaced for a few frames (event ids index one jump per event).
    glitch, g_id = _events(unif.take((n_steps, 2)), unif.take((n_steps, 2)), cfg.glitch_rate, cfg.glitch_frames,
                          cfg.glitch_decay)
    g_jump = _jumps(gauss.take((n_steps, 2, 3)), unif.take((n_steps, 2)), cfg.glitch_jump)
    g_off = jnp.take_along_axis(g_jump, jnp.minimum(g_id, n_steps - 1)[..., None], axis=0)
    g_off = jnp.where(glitch[..., None], g_off, 0.0)  # (T, 2, 3)
    w = w + g_off
    e = e + g_off

    # Dropouts: NaN, or the tracker's own jump + shifted hand point.
    lost, d_id = _events(unif.take((n_steps, 2)), unif.take((n_steps, 2)), cfg.dropout_rate, cfg.dropout_frames)
    d_jump = _jumps(gauss.take((n_steps, 2, 3)), unif.take((n_steps, 2)), cfg.lost_jump)
    if not cfg.dropout_nan:
        d_off = jnp.take_along_axis(d_jump, jnp.minimum(d_id, n_steps - 1)[..., None], axis=0)
        d_off = jnp.where(lost[..., None], d_off, 0.0)
        w = w + d_off
        e = e + d_off
    ratio = jnp.where(lost, cfg.lost_hand_ratio, HAND_RATIO)[..., None]
    h = w + ratio * (w - e)

    n_empty = jnp.floor(unif.take((1,))[0] * (cfg.empty_start_max + 1))
    empty = (jnp.arange(n_steps) < n_empty)[:, None]
    missing = (empty | lost) if cfg.dropout_nan else jnp.broadcast_to(empty, lost.shape)
    points = jnp.stack([w, h], axis=2)  # (T, 2 arms, 2 points, 3)
    points = jnp.where(missing[:, :, None, None], jnp.nan, points)
    return Observation(landmarks=points.reshape(n_steps, 12), lost=lost | empty, glitch=glitch)


def hold_last_valid(x: jax.Array, valid: jax.Array | None = None) -> jax.Array:
    """Replace invalid frames by the last valid one (the controller's gate does the same online).

    Frames before the first valid frame take the first valid frame (the only non-causal step; online, the
    gate simply waits). A point (3 coordinates) counts as invalid when any coordinate is NaN.

    Args:
      x: (T, 12) landmarks (or (T, k·3)), may contain NaN.
      valid: optional (T,) bool mask of frames that may be used (e.g. ``arange(T) < length``); frames
        outside it are left as they are.

    Returns:
      (T, 12) with no NaN inside ``valid`` (unless a point is never observed: then it stays NaN).
    """
    x = jnp.asarray(x)
    if x.ndim != 2 or x.shape[1] % 3:
        raise ValueError(f"x must have shape (T, k·3), got {x.shape}")
    n_steps, dim = x.shape
    if valid is not None:
        valid = jnp.asarray(valid)
        if valid.shape != (n_steps,):
            raise ValueError(f"valid must have shape ({n_steps},), got {valid.shape}")
    pts = x.reshape(n_steps, dim // 3, 3)
    ok = jnp.all(jnp.isfinite(pts), axis=-1)  # (T, k)
    if valid is not None:
        ok = ok & valid[:, None]
    idx = jnp.where(ok, jnp.arange(n_steps)[:, None], -1)
    last = jax.lax.cummax(idx, axis=0)  # index of the last good frame, -1 if none yet
    first = jnp.argmax(ok, axis=0)  # first good frame (0 if none)
    src = jnp.where(last >= 0, last, first[None, :])
    filled = jnp.take_along_axis(pts, src[..., None], axis=0)
    if valid is not None:
        filled = jnp.where(valid[:, None, None], filled, pts)
    return filled.reshape(n_steps, dim)
