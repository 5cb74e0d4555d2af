"""Real-data handover-point predictors: feature pipeline, checkpoint format, batch and streaming inference.

A predictor maps the giver's observed landmarks (n, 12) — keypoints 7, 8, 14, 15 (left wrist, left hand, right
wrist, right hand; see :mod:`jaxho.data.real`), 15 Hz, world frame, metres — to the predicted handover point
(3,), the goal of the absolute receiving trajectory.

Pipeline (all of it stored in the checkpoint's ``config.json``, so :func:`load_predictor` needs nothing else):

1. **Dropouts** (NaN, inf, or a coordinate beyond ``MAX_COORD`` metres, which no body keypoint has): each keypoint continues at its last velocity for up to ``EXTRAPOLATE_FRAMES``
   frames, then holds (:func:`fill_dropouts`); a keypoint never seen yet takes its training-set mean at frame 0
   (``fill``). Causal, so batch and streaming agree; a sequence without dropouts is unchanged by it.
2. **Features** per frame t (:func:`frame_features`): positions relative to a scene centre; velocities over
   ``vel_lag`` frames; displacement since frame 0; the two forearm directions (hand − wrist); elapsed time;
   with ``feature_set`` 2 also the right hand's speed, distance to the scene centre, distance moved since
   frame 0 and its velocity over ``LONG_LAG_FACTOR · vel_lag`` frames (+ norm). Standardised with the training
   statistics ``feat_mean``/``feat_std``; ``feat_mask`` switches features off.
3. **Network**: an ensemble of ``jaxho.models`` sequence models (LSTM or causal transformer) predicting after
   every sample either the handover point relative to the current right hand (head "hand"), a gate between
   the prior point and the current right hand plus a residual (head "gated"), or a gate between the prior
   point and the right hand + the typical hand-to-handover-point offset plus a residual (head "anchor");
   see :func:`decode`.
4. **Output** = the mean over the ensemble of the decoded points.
5. **Correction** (optional, ``config.json`` key ``"correction"``, absent = off; :class:`Correction`): a
   calibrated shrinkage of that output toward the prior point ``center``, strongest early in the motion,
   output = c + w · (point − c) with w = σ(a + b · z) and z a causal quantity (the distance the right hand
   has moved since the first sample, or the elapsed time). Applied identically in batch and streaming.
6. **No handing hand yet**: until the right hand (keypoint 15) has had one finite sample, the output is the
   prior point ``center`` (the network would see only the ``fill`` pose there).

Checkpoint folder: ``config.json`` (``{"format": ..., "model": <jaxho.models config>, "n_members": K,
"features": {...}}``, optionally ``"correction": {...}``) and ``params.npz`` (every leaf of the stacked
ensemble parameters under its '/'-joined path). Parameters are small float32 arrays; no pickles are used anywhere.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import models as _models
from jaxho._checks import MAX_COORD as _MAX_COORD, is_number, read_npz, real_numpy, tracked_ok
from jaxho.models import transformer as _transformer

FORMAT = "jaxho-handover-predictor-v1"
INPUT_DIM = 12
RIGHT_HAND = slice(9, 12)  # keypoint 15 within the 12-vector
_HAND_KP = 3  # its index among the four keypoints
MAX_COORD = _MAX_COORD  # metres: a keypoint with a coordinate this far out is a tracker fault (dropout)
DT = 1.0 / 15.0
#: A keypoint lost by the tracker continues at its last velocity for this many frames, then holds (0.2 s at
#: 15 Hz). On the real handovers with injected dropouts, 1 and 3 tie, and both beat holding at once and 6
#: (BENCHMARKS.md, "Tracker faults"). A checkpoint's ``features.extrapolate_frames`` overrides it.
EXTRAPOLATE_FRAMES = 3


def _real_field(d: dict, key: str, default: float | None) -> float:
    v = d.get(key, default)
    if not is_number(v):
        raise ValueError(f"config features: {key} must be a number, got {v!r}")
    return float(v)


def _int_field(d: dict, key: str, default: int | None) -> int:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"config features: {key} must be an integer, got {v!r}")
    return v


# ----------------------------------------------------------------------------------------------- features


@flax.struct.dataclass
class FeatureConfig:
    """Static feature pipeline and its statistics (JSON round trip via :meth:`to_json` / :meth:`from_json`).

    center: (3,) scene centre; fill: (12,) value of a never-seen keypoint; feat_mean, feat_std: (F,);
    target_scale: metres per network output unit; vel_lag: frames of the velocity difference.
    extrapolate_frames: frames a lost keypoint continues at its last velocity before it holds
    (:func:`fill_dropouts`; 0 = hold at once).
    """

    center: Any
    fill: Any
    feat_mean: Any
    feat_std: Any
    target_scale: float = flax.struct.field(pytree_node=False, default=0.1)
    vel_lag: int = flax.struct.field(pytree_node=False, default=2)
    time_scale: float = flax.struct.field(pytree_node=False, default=1.0)
    feat_mask: Any = None  # (F,) 0/1: features switched off (set to 0 after standardising); None = all on
    head: str = flax.struct.field(pytree_node=False, default="hand")
    hand_offset: Any = None  # (3,) head "anchor": training mean of (handover point − right hand at the handover)
    feature_set: int = flax.struct.field(pytree_node=False, default=1)  # 1: 43 features; 2: + 7 right-hand ones
    extrapolate_frames: int = flax.struct.field(pytree_node=False, default=EXTRAPOLATE_FRAMES)

    @property
    def n_features(self) -> int:
        return n_features(self.feature_set)

    @property
    def max_lag(self) -> int:
        """Samples of history a feature row needs (streaming keeps this many)."""
        return self.vel_lag * (LONG_LAG_FACTOR if self.feature_set >= 2 else 1)

    def to_json(self) -> dict:
        return {
            "center": np.asarray(self.center, np.float64).tolist(),
            "fill": np.asarray(self.fill, np.float64).tolist(),
            "feat_mean": np.asarray(self.feat_mean, np.float64).tolist(),
            "feat_std": np.asarray(self.feat_std, np.float64).tolist(),
            "target_scale": float(self.target_scale),
            "vel_lag": int(self.vel_lag),
            "time_scale": float(self.time_scale),
            "feat_mask": None if self.feat_mask is None else np.asarray(self.feat_mask, np.float64).tolist(),
            "head": self.head,
            "hand_offset": None if self.hand_offset is None else np.asarray(self.hand_offset, np.float64).tolist(),
            "feature_set": int(self.feature_set),
            "extrapolate_frames": int(self.extrapolate_frames),
        }

    @staticmethod
    def from_json(d: dict) -> "FeatureConfig":
        if not isinstance(d, dict):
            raise ValueError(f"config features: expected a JSON object, got {type(d).__name__}")
        missing = [k for k in ("center", "fill", "feat_mean", "feat_std", "target_scale", "vel_lag") if k not in d]
        if missing:
            raise ValueError(f"config features: missing keys {missing}")

        def arr(k, n=None):
            try:
                a = np.asarray(d[k], np.float32).reshape(-1)
            except (TypeError, ValueError) as e:
                raise ValueError(f"config features: {k} must be a list of numbers ({e})") from e
            if n is not None and a.shape != (n,):
                raise ValueError(f"config features: {k} must hold {n} numbers, got {a.shape[0]}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"config features: {k} contains NaN or inf")
            return a

        fc = FeatureConfig(
            center=arr("center", 3),
            fill=arr("fill", INPUT_DIM),
            feat_mean=arr("feat_mean"),
            feat_std=arr("feat_std"),
            target_scale=_real_field(d, "target_scale", None),
            vel_lag=_int_field(d, "vel_lag", None),
            time_scale=_real_field(d, "time_scale", 1.0),
            feat_mask=None if d.get("feat_mask") is None else arr("feat_mask"),
            head=str(d.get("head", "hand")),
            hand_offset=None if d.get("hand_offset") is None else arr("hand_offset", 3),
            feature_set=_int_field(d, "feature_set", 1),
            extrapolate_frames=_int_field(d, "extrapolate_frames", EXTRAPOLATE_FRAMES),
        )
        if fc.feature_set not in (1, 2):
            raise ValueError(f"config features: feature_set must be 1 or 2, got {fc.feature_set}")
        if fc.head not in HEADS:
            raise ValueError(f"config features: head must be one of {sorted(HEADS)}, got {fc.head!r}")
        if fc.head == "anchor" and fc.hand_offset is None:
            raise ValueError("config features: head 'anchor' needs hand_offset (3,)")
        nf = fc.n_features
        if fc.feat_mean.shape != fc.feat_std.shape or fc.feat_mean.shape[0] != nf:
            raise ValueError(f"config features: feat_mean/feat_std must be ({nf},)")
        if fc.feat_mask is not None and fc.feat_mask.shape != fc.feat_mean.shape:
            raise ValueError(f"config features: feat_mask must be ({nf},)")
        if not np.all(np.asarray(fc.feat_std) > 0):
            raise ValueError("config features: feat_std must be positive")
        if not (math.isfinite(fc.target_scale) and fc.target_scale > 0):
            raise ValueError(f"config features: target_scale must be a finite number > 0, got {fc.target_scale}")
        if fc.vel_lag < 1:
            raise ValueError(f"config features: vel_lag must be an integer >= 1, got {fc.vel_lag}")
        if not (math.isfinite(fc.time_scale) and fc.time_scale > 0):
            raise ValueError(f"config features: time_scale must be a finite number > 0, got {fc.time_scale}")
        if fc.extrapolate_frames < 0:
            raise ValueError(
                f"config features: extrapolate_frames must be an integer >= 0, got {fc.extrapolate_frames}")
        return fc


#: Output heads: network outputs per member and how they decode to a point (see :func:`decode`).
HEADS = {"hand": 3, "gated": 4, "anchor": 4}
GATE_SHIFT = 3.0  # the gate starts near 0 (σ(−3) ≈ 0.05): an untrained or unsure network gives the prior


def decode(fc: FeatureConfig, hand: jax.Array, out: jax.Array) -> jax.Array:
    """Network outputs → handover point. hand: (..., 3) current right hand; out: (..., HEADS[head]) → (..., 3).

    "hand":  point = hand + target_scale · out
    "gated": point = c + σ(out₀ − 3) · (hand − c) + target_scale · out₁..₃, c = ``center`` (the training mean
             handover point): a learned blend between the prior and the current hand, plus a residual.
    "anchor": as "gated" with the anchor hand + o in place of the hand, o = ``hand_offset`` (the training mean of
             handover point − hand at the handover frame), so that a closed gate (≈ 0) gives the prior mean
             point and an open gate (1) gives "the handing hand + the typical hand-to-midpoint offset".
    Outputs beyond the head's HEADS[head] are auxiliary (trained, never decoded) and ignored.
    """
    out = out[..., : HEADS[fc.head]]
    if fc.head == "hand":
        return hand + fc.target_scale * out
    c = jnp.asarray(fc.center, hand.dtype)
    g = jax.nn.sigmoid(out[..., :1] - GATE_SHIFT)
    anchor = hand
    if fc.head == "anchor":
        anchor = hand + jnp.asarray(fc.hand_offset, hand.dtype)
    return c + g * (anchor - c) + fc.target_scale * out[..., 1:4]


LONG_LAG_FACTOR = 3  # feature set 2: the slow velocity is taken over LONG_LAG_FACTOR · vel_lag frames


def n_features(feature_set: int = 1) -> int:
    """Width F of :func:`frame_features`.

    Set 1: 12 positions + 12 velocities + 12 displacements + 6 forearms + 1 time = 43.
    Set 2: set 1 + 7 of the right hand: speed, distance to the scene centre, distance moved since frame 0,
    velocity over LONG_LAG_FACTOR · vel_lag frames (3) and its norm = 50.
    """
    return 43 if feature_set == 1 else 50


def keypoints_ok(kp, xp=jnp):
    """Keypoints (..., 3) → (...) bool: a sample of the keypoint, i.e. every coordinate finite and within
    :data:`MAX_COORD` (a farther one is a tracker fault); ``xp`` is ``jnp`` or ``np`` (the streaming path)."""
    return tracked_ok(kp, xp)


def fill_dropouts(x: jax.Array, fill: jax.Array, extrapolate_frames: int = EXTRAPOLATE_FRAMES) -> jax.Array:
    """Fill lost keypoints: each continues from its last finite sample at its last velocity for up to
    ``extrapolate_frames`` frames (default :data:`EXTRAPOLATE_FRAMES`; 0 = hold at once), then holds; ``fill``
    before its first finite sample.

    x: (T, 12) possibly with NaN/inf; fill: (12,) → (T, 12) finite (when fill is). A keypoint is lost when any
    of its 3 values is not finite. Its velocity is the difference of its last two finite samples over the frames
    between them (zero after only one). Finite samples pass unchanged.
    """
    kp = x.reshape(x.shape[0], 4, 3)
    ok = keypoints_ok(kp)  # (T, 4)
    kp = jnp.where(ok[..., None], kp, 0.0)
    dt = kp.dtype

    def body(carry, inp):
        last, vel, k, seen = carry  # k: frames since the last finite sample (1 = the previous frame)
        v, good = inp
        lost = last + vel * jnp.minimum(k, extrapolate_frames)[:, None]
        out = jnp.where(good[:, None], v, lost)
        vel = jnp.where((good & seen)[:, None], (v - last) / k[:, None], vel)
        carry = (jnp.where(good[:, None], v, last), vel, jnp.where(good, 1.0, k + 1.0).astype(dt), seen | good)
        return carry, out

    carry0 = (jnp.asarray(fill, dt).reshape(4, 3), jnp.zeros((4, 3), dt), jnp.ones(4, dt), jnp.zeros(4, bool))
    _, out = jax.lax.scan(body, carry0, (kp, ok))
    return out.reshape(x.shape)


def frame_features(x: jax.Array, fc: FeatureConfig, t0: jax.Array | int = 0) -> jax.Array:
    """Features of a finite (dropout-filled) sequence, causal in t.

    x: (T, 12) → (T, F) standardised. Row t uses samples max(0, t − vel_lag)..t and sample 0 only; ``t0`` is
    the absolute index of row 0 (streaming windows), which must then be preceded by ``first`` — see
    :func:`_features_from_parts`.
    """
    T = x.shape[0]
    lag = fc.vel_lag
    idx = jnp.arange(T)
    prev = x[jnp.maximum(idx - lag, 0)]
    steps = jnp.minimum(idx, lag)
    llag = fc.max_lag
    prev_long = x[jnp.maximum(idx - llag, 0)]
    steps_long = jnp.minimum(idx, llag)
    return _features_from_parts(x, prev, steps, x[0], idx + t0, fc, prev_long, steps_long)


def _features_from_parts(x, prev, steps, first, t_index, fc: FeatureConfig, prev_long, steps_long):
    """x, prev, prev_long: (..., 12); steps, steps_long, t_index: (...,) ints; first: (12,) → (..., F)."""
    dtype = x.dtype
    center = jnp.tile(jnp.asarray(fc.center, dtype), 4)
    denom = jnp.maximum(steps, 1).astype(dtype)[..., None] * DT
    vel = jnp.where((steps > 0)[..., None], (x - prev) / denom, 0.0)
    disp = x - first
    fore = jnp.concatenate([x[..., 3:6] - x[..., 0:3], x[..., 9:12] - x[..., 6:9]], axis=-1) * 5.0
    t = (t_index.astype(dtype) * DT / fc.time_scale)[..., None]
    parts = [x - center, vel, disp, fore, t]
    if fc.feature_set >= 2:
        rh, c = x[..., RIGHT_HAND], center[:3]
        dl = jnp.maximum(steps_long, 1).astype(dtype)[..., None] * DT
        vlong = jnp.where((steps_long > 0)[..., None], (rh - prev_long[..., RIGHT_HAND]) / dl, 0.0)
        parts += [_norm(vel[..., RIGHT_HAND]), _norm(rh - c), _norm(disp[..., RIGHT_HAND]), vlong, _norm(vlong)]
    f = jnp.concatenate(parts, axis=-1)
    f = (f - jnp.asarray(fc.feat_mean, dtype)) / jnp.asarray(fc.feat_std, dtype)
    if fc.feat_mask is not None:
        f = f * jnp.asarray(fc.feat_mask, dtype)
    return f


def _norm(v):
    """Euclidean norm over the last axis, keeping it (…, 1); smooth at 0."""
    return jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True) + 1e-8)


# ----------------------------------------------------------------------------------------------- correction


#: Causal quantities a :class:`Correction` may depend on (z of w = σ(a + b · z)).
CORRECTION_BY = {"moved": "distance the right hand moved since the first sample (m)",
                 "time": "time since the first sample (s)"}


@flax.struct.dataclass
class Correction:
    """Post-hoc shrinkage of the predicted point toward the prior point ``center`` of the features.

    output = c + w · (point − c), w = σ(a + b · z), z = ``by`` (see :data:`CORRECTION_BY`), computed from the
    dropout-filled samples only (causal). With b > 0 the output starts near the prior (w ≈ σ(a) at the first
    sample) and follows the network as the motion unfolds. Fitted post hoc on out-of-sample predictions
    (``experiments/real_correction.py``); ``config.json``: ``"correction": {"by": "moved", "a": .., "b": ..}``.
    """

    by: str = flax.struct.field(pytree_node=False, default="moved")
    a: float = flax.struct.field(pytree_node=False, default=0.0)
    b: float = flax.struct.field(pytree_node=False, default=0.0)

    def to_json(self) -> dict:
        return {"by": self.by, "a": float(self.a), "b": float(self.b)}

    @staticmethod
    def from_json(d: dict | None) -> "Correction | None":
        if d is None:
            return None
        if not isinstance(d, dict) or set(d) - {"by", "a", "b", "note"}:
            raise ValueError(f"config correction: expected {{'by', 'a', 'b'}}, got {d!r}")
        if "a" not in d or "b" not in d:
            raise ValueError(f"config correction: needs a and b, got {d!r}")
        by = str(d.get("by", "moved"))
        if by not in CORRECTION_BY:
            raise ValueError(f"config correction: by must be one of {sorted(CORRECTION_BY)}, got {by!r}")
        a, b = float(d["a"]), float(d["b"])
        if not (np.isfinite(a) and np.isfinite(b)):
            raise ValueError("config correction: a and b must be finite")
        return Correction(by=by, a=a, b=b)


def apply_correction(corr: Correction | None, fc: FeatureConfig, point, hand, first_hand, t_index):
    """point, hand (current right hand), first_hand (right hand at sample 0): (..., 3); t_index: (...,) sample
    index → corrected point (..., 3). ``corr`` None: point unchanged. Inputs must be dropout-filled (finite)."""
    if corr is None:
        return point
    dtype = point.dtype
    if corr.by == "moved":
        z = jnp.linalg.norm(hand - first_hand, axis=-1)
    else:
        z = jnp.asarray(t_index).astype(dtype) * DT
    w = jax.nn.sigmoid(corr.a + corr.b * z)[..., None].astype(dtype)
    c = jnp.asarray(fc.center, dtype)
    return c + w * (point - c)


def raw_features_np(x: np.ndarray, vel_lag: int, center=None, feature_set: int = 1) -> np.ndarray:
    """Unstandardised features of finite sequences (for computing statistics), x: (*B, T, 12) → (*B, T, F).

    center: (3,) scene centre (default 0, then the positions are absolute).
    """
    nf = n_features(feature_set)
    fc = FeatureConfig(
        center=np.zeros(3, np.float32) if center is None else np.asarray(center, np.float32),
        fill=np.zeros(12, np.float32),
        feat_mean=np.zeros(nf, np.float32), feat_std=np.ones(nf, np.float32),
        vel_lag=vel_lag, feature_set=feature_set,
    )
    x = jnp.asarray(x, jnp.float32)
    fn = lambda s: frame_features(s, fc)  # noqa: E731
    for _ in range(x.ndim - 2):
        fn = jax.vmap(fn)
    return np.asarray(jax.jit(fn)(x))


# ----------------------------------------------------------------------------------------------- checkpoints


def _flatten(tree, prefix=""):
    out = {}
    for k, v in tree.items():
        key = f"{prefix}/{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = np.asarray(v, np.float32)
    return out


def _flatten_shapes(tree, prefix=""):
    """(path, shape) pairs of a nested dict whose leaves are shape tuples."""
    for k, v in tree.items():
        key = f"{prefix}/{k}" if prefix else str(k)
        if isinstance(v, dict):
            yield from _flatten_shapes(v, key)
        else:
            yield key, v


def _unflatten(flat: dict) -> dict:
    tree: dict = {}
    for key, v in flat.items():
        node = tree
        parts = key.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return tree


def _portable(model_config: dict) -> dict:
    """The model config without keys whose value is None (defaults that older/newer jaxho.models may lack)."""
    if not isinstance(model_config, dict):
        raise ValueError(f"model_config must be a dict, got {type(model_config).__name__}")
    return {k: v for k, v in model_config.items() if v is not None}


def save_predictor(path: str | Path, model_config: dict, params, features: FeatureConfig, extra: dict | None = None,
                   correction: Correction | None = None):
    """Write a predictor checkpoint folder: ``config.json`` + ``params.npz``.

    params: ensemble parameters, every leaf stacked along a leading member axis (K, ...). correction: optional
    post-hoc output correction (:class:`Correction`; None = off, no ``"correction"`` key).
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    model_config = _portable(model_config)
    _models.normalize_config(model_config)  # validate
    flat = _flatten(jax.tree_util.tree_map(np.asarray, flax.core.unfreeze(params)))
    k = {v.shape[0] for v in flat.values()}
    if len(k) != 1:
        raise ValueError("params: every leaf must carry the same leading ensemble axis")
    cfg = {"format": FORMAT, "model": model_config, "n_members": int(k.pop()), "features": features.to_json()}
    if correction is not None:
        cfg["correction"] = correction.to_json()
    if extra:
        cfg["info"] = extra
    (path / "config.json").write_text(json.dumps(cfg, indent=1))
    np.savez(path / "params.npz", **flat)


# ----------------------------------------------------------------------------------------------- predictor


@dataclass(frozen=True)
class HandoverPredictor:
    """Predicts the handover point from the giver's landmarks; see the module docstring.

    Call ``predictor(prefix)`` with prefix (n, 12) → (3,) numpy float64; ``predictor.predict_all(x)`` → (n, 3)
    (the prediction after every sample); ``predictor.stream()`` → a :class:`PredictorStream`.
    """

    model_config: dict
    params: Any  # stacked over members (K, ...)
    features: FeatureConfig
    n_members: int
    info: dict
    correction: Correction | None = None  # post-hoc output correction (config.json "correction"), None = off

    @property
    def kind(self) -> str:
        return self.model_config["kind"]

    def _module(self):
        return _models.build(self.model_config)

    def predict_all(self, prefix) -> np.ndarray:
        """Predictions after every sample: prefix (n, 12) → (n, 3).

        The prefix is padded at the end to a bucket length (:func:`_bucket`; both networks are causal, so padding
        never changes the rows that are returned) to bound the number of compilations.
        """
        x = _check_prefix(prefix)
        n = len(x)
        xp = np.concatenate([x, np.repeat(x[-1:], _bucket(n) - n, 0)])
        out = _predict_all(self._module(), self.params, self.features, self.correction, jnp.asarray(xp))
        return np.asarray(out, np.float64)[:n]

    def __call__(self, prefix) -> np.ndarray:
        """prefix (n, 12), n ≥ 1, NaN allowed (dropouts) → predicted handover point (3,)."""
        return self.predict_all(prefix)[-1]

    def stream(self, max_len: int | None = None) -> "PredictorStream":
        """A fresh per-sample stepper (carried state) for the real-time loop. ``max_len``: how many samples the
        stream is expected to see; the transformer sizes its key/value cache for that many up front (default
        :attr:`PredictorStream.CACHE_LEN`), see :class:`PredictorStream`. The LSTM ignores it."""
        return PredictorStream(self, max_len)


def _bucket(n: int) -> int:
    """Padded length of an n-sample prefix: a power of two up to 512, then a multiple of 256 (the transformer's
    attention costs n², so doubling 4,097 samples to 8,192 took 4× the time and memory of 4,096)."""
    n = int(n)
    return max(16, 1 << (n - 1).bit_length()) if n <= 512 else -(-n // 256) * 256


def _as_float32(name: str, a) -> np.ndarray:
    """float32 array of real numbers (:func:`~jaxho._checks.real_numpy` names ``name`` otherwise); a finite float64
    beyond float32's range becomes inf without a RuntimeWarning (it then counts as a dropout, like any coordinate
    beyond ``MAX_COORD``)."""
    a = real_numpy(name, a)
    with np.errstate(over="ignore"):
        return a.astype(np.float32)


def _check_prefix(prefix) -> np.ndarray:
    x = _as_float32("prefix", prefix)
    if x.ndim != 2 or x.shape[1] != INPUT_DIM or x.shape[0] < 1:
        raise ValueError(f"prefix must be (n, {INPUT_DIM}) with n >= 1, got {np.shape(prefix)}")
    return x


def _member_apply(module, params, feats):
    """feats: (T, F) → (T, 3) for one member."""
    return module.apply(params, feats[None])[0]


@partial(jax.jit, static_argnums=(0,))
def _predict_all(module, params, fc: FeatureConfig, corr: Correction | None, x):
    x = x.astype(jnp.float32)
    xf = fill_dropouts(x, jnp.asarray(fc.fill, jnp.float32), fc.extrapolate_frames)
    feats = frame_features(xf, fc)
    res = jax.vmap(lambda p: _member_apply(module, p, feats))(params)  # (K, T, n_out)
    hand = xf[:, RIGHT_HAND]
    point = decode(fc, hand, res).mean(0)
    out = apply_correction(corr, fc, point, hand, hand[0], jnp.arange(x.shape[0]))
    seen = jnp.cumsum(keypoints_ok(x[:, RIGHT_HAND])) > 0  # the handing hand seen so far
    return jnp.where(seen[:, None], out, jnp.asarray(fc.center, out.dtype))


class PredictorStream:
    """Per-sample stepper: ``update(sample (12,))`` → (3,) handover point after that sample.

    Carries the dropout-filled last sample, frame 0, the last ``max_lag`` samples, the sample count and the
    network state. LSTM: its carry, O(1) per sample; after each prediction the recurrent half of the next step
    is dispatched ahead (:meth:`jaxho.models.LSTMNet.prime`, asynchronous), so the next ``update`` runs only the
    input path. Transformer: a key/value attention cache (:func:`jaxho.models.transformer.stream_step`), one
    sample per call with fixed shapes; a stream longer than the cache (``max_len`` or ``CACHE_LEN`` samples, then
    doubling) moves into a longer one that keeps its keys and values (:func:`jaxho.models.transformer.grow_cache`).
    The first stream of a process to reach a new cache length compiles the step for it (seconds on a CPU), so a
    loop that streams for longer than ``CACHE_LEN`` samples should pass ``max_len``; a step costs more the longer
    the cache. ``update`` after samples s_0..s_t equals ``predictor(s_0..s_t)``.
    """

    CACHE_LEN = 256  # first transformer cache length (samples; 17 s at 15 Hz)

    def __init__(self, predictor: HandoverPredictor, max_len: int | None = None):
        if max_len is not None and not (is_number(max_len, integer=True) and max_len >= 1):
            raise ValueError(f"max_len must be a positive integer or None, got {max_len!r}")
        self._first_len = self.CACHE_LEN if max_len is None else int(max_len)
        self._p = predictor
        self._module = predictor._module()
        self._lag = predictor.features.vel_lag
        self._llag = predictor.features.max_lag
        self._last = np.asarray(predictor.features.fill, np.float32).reshape(4, 3).copy()
        self._vel = np.zeros((4, 3), np.float32)  # as fill_dropouts: last velocity, frames since, seen
        self._since = np.ones(4, np.float32)
        self._seen = np.zeros(4, bool)
        self._hist: list[np.ndarray] = []  # last max_lag + 1 filled samples
        self._first: np.ndarray | None = None
        self._t = 0
        self._cache, self._cache_len = None, 0
        if predictor.kind == "lstm":
            carry = jax.vmap(lambda _: self._module.init_carry(1))(jnp.arange(predictor.n_members))
            self._carry = _lstm_prime(self._module, predictor.params, carry)
        else:
            self._carry = None

    def update(self, sample) -> np.ndarray:
        s = _as_float32("sample", sample).reshape(-1)
        if s.shape != (INPUT_DIM,):
            raise ValueError(f"sample must be ({INPUT_DIM},), got {np.shape(sample)}")
        kp = s.reshape(4, 3)
        good = keypoints_ok(kp, np)  # as fill_dropouts
        kp = np.where(good[:, None], kp, np.float32(0.0))
        ahead = np.minimum(self._since, np.float32(self._p.features.extrapolate_frames))
        lost = self._last + self._vel * ahead[:, None]
        x = np.where(good[:, None], kp, lost).astype(np.float32).reshape(-1)
        self._vel = np.where((good & self._seen)[:, None], (kp - self._last) / self._since[:, None],
                             self._vel).astype(np.float32)
        self._last = np.where(good[:, None], kp, self._last).astype(np.float32)
        self._since = np.where(good, np.float32(1.0), self._since + np.float32(1.0)).astype(np.float32)
        self._seen |= good
        if self._first is None:
            self._first = x
        self._hist = (self._hist + [x])[-(self._llag + 1) :]
        steps = min(self._t, self._lag)
        prev = self._hist[-1 - steps]
        steps_long = min(self._t, self._llag)
        prev_long = self._hist[-1 - steps_long]
        fc = self._p.features
        feat = _stream_feature(fc, jnp.asarray(x), jnp.asarray(prev), steps, jnp.asarray(self._first), self._t,
                               jnp.asarray(prev_long), steps_long)
        self._t += 1
        if self._carry is not None:
            self._carry, res = _lstm_step(self._module, self._p.params, self._carry, feat)
        else:
            if self._t > self._cache_len:  # full (or none yet): a longer cache that keeps the keys and values so far
                self._cache_len = 2 * self._cache_len if self._cache_len else self._first_len
                if self._cache is None:
                    one = _transformer.init_cache(self._module, fc.n_features, 1, self._cache_len)
                    k = self._p.n_members
                    self._cache = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (k,) + a.shape), one)
                else:
                    self._cache = _grow_cache(self._cache, self._cache_len)
            self._cache, res = _tf_step(self._module, self._p.params, self._cache, feat)
        out = np.asarray(_decode_mean(fc, self._p.correction, jnp.asarray(x[RIGHT_HAND]), res,
                                      jnp.asarray(self._first[RIGHT_HAND]), self._t - 1), np.float64)
        if not self._seen[_HAND_KP]:  # as _predict_all: the prior point until the handing hand has been seen
            out = np.asarray(fc.center, np.float32).astype(np.float64)
        if self._carry is not None:  # the next step's recurrent half, dispatched now, done before the next sample
            self._carry = _lstm_prime(self._module, self._p.params, self._carry)
        return out


@jax.jit
def _decode_mean(fc, corr, hand, res, first_hand, t):
    return apply_correction(corr, fc, decode(fc, hand, res).mean(0), hand, first_hand, jnp.asarray(t))


@jax.jit
def _stream_feature(fc, x, prev, steps, first, t, prev_long, steps_long):
    return _features_from_parts(x, prev, jnp.asarray(steps), first, jnp.asarray(t), fc, prev_long,
                                jnp.asarray(steps_long))


@partial(jax.jit, static_argnums=(0,))
def _lstm_step(module, params, carry, feat):
    def one(p, c):
        c, y = module.apply(p, c, feat[None], method=type(module).step)
        return c, y[0]

    carry, ys = jax.vmap(one)(params, carry)
    return carry, ys  # (K, n_out)


@partial(jax.jit, static_argnums=(0,))
def _lstm_prime(module, params, carry):
    return jax.vmap(lambda p, c: module.apply(p, c, method=type(module).prime))(params, carry)


@partial(jax.jit, static_argnums=(1,))
def _grow_cache(cache, max_len):
    return _transformer.grow_cache(cache, max_len)


@partial(jax.jit, static_argnums=(0,))
def _tf_step(module, params, cache, feat):
    def one(p, c):
        c, y = _transformer.stream_step(module, p, c, feat[None])
        return c, y[0]

    return jax.vmap(one)(params, cache)  # (cache, (K, n_out))


def _text(path: Path) -> str:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError):
        return ""


def load_predictor(path: str | Path) -> HandoverPredictor:
    """Load a predictor checkpoint folder written by :func:`save_predictor`."""
    path = Path(path)
    cfg_path, par_path = path / "config.json", path / "params.npz"
    if not cfg_path.is_file() or not par_path.is_file():
        hint = ""
        if (path / "mapping.json").is_file():
            hint = (" (this is a pose mapping of jaxho.mimic, for `jaxho mimic-demo --mapping`, loaded with "
                    "jaxho.mimic.train.load_mapping; not a handover-point predictor)")
        elif (path / "predictor" / "config.json").is_file():
            hint = f" (a `jaxho train` output folder: the predictor is {path / 'predictor'})"
        elif (path / "params.msgpack").is_file() and '"target_config"' in _text(path / "config.json"):
            hint = (" (this is a synthetic-scene predictor, the controller's (jaxho.synthetic_predictor, for "
                    "`jaxho demo --model`); `jaxho train --data handovers_dev.npz --out DIR` trains a "
                    "handover-point predictor into DIR/predictor)")
        elif (path / "params.msgpack").is_file() or (path / "model" / "params.msgpack").is_file():
            hint = (" (this is a jaxho.checkpoint model or run directory, as `jaxho train` writes for prepared arrays: "
                    "a network with its own outputs, loaded with jaxho.checkpoint.load_model; `jaxho train --data "
                    "handovers_dev.npz --out DIR` trains a handover-point predictor into DIR/predictor)")
        raise ValueError(f"path: {path} must be a folder with config.json and params.npz{hint}")
    try:
        cfg = json.loads(cfg_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"path: {cfg_path} is not valid JSON ({e})") from e
    if not isinstance(cfg, dict) or cfg.get("format") != FORMAT:
        got = cfg.get("format") if isinstance(cfg, dict) else type(cfg).__name__
        raise ValueError(f"path: {cfg_path} is not a {FORMAT} checkpoint (format={got!r})")
    missing = [k for k in ("model", "features", "n_members") if k not in cfg]
    if missing:
        raise ValueError(f"path: {cfg_path} lacks keys {missing}")
    try:
        model_config = _models.normalize_config(_portable(cfg["model"]))
    except ValueError as e:
        raise ValueError(f"path: {cfg_path}: model: {e}") from e
    if not isinstance(cfg.get("info", {}), dict):
        raise ValueError(f"path: {cfg_path}: info must be a JSON object, got {type(cfg['info']).__name__}")
    try:
        features = FeatureConfig.from_json(cfg["features"])
    except ValueError as e:
        raise ValueError(f"path: {cfg_path}: {e}") from e
    nf = features.n_features
    if model_config["n_in"] != nf or model_config["n_out"] < HEADS[features.head]:
        raise ValueError(f"path: model config must have n_in={nf} and n_out >= {HEADS[features.head]} "
                         f"(head {features.head!r}), got n_in={model_config['n_in']}, n_out={model_config['n_out']}")
    flat = {k: np.asarray(v, np.float32) for k, v in read_npz(par_path, "path").items()}
    bad = [k for k, v in flat.items() if not np.all(np.isfinite(v))]
    if bad:
        raise ValueError(f"path: {par_path} holds NaN or inf parameters: {bad[:5]}")
    params = jax.tree_util.tree_map(jnp.asarray, _unflatten(flat))
    k = cfg["n_members"]
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"path: {cfg_path}: n_members must be an integer >= 1, got {k!r}")
    # check the tree against a freshly initialised member
    module = _models.build(model_config)
    ref = jax.eval_shape(module.init, jax.random.PRNGKey(0), jnp.zeros((1, 2, nf), jnp.float32))
    ref_shapes = jax.tree_util.tree_map(lambda a: (k,) + tuple(a.shape), flax.core.unfreeze(ref))
    got_shapes = jax.tree_util.tree_map(lambda a: tuple(a.shape), params)
    if ref_shapes != got_shapes:
        want, got = (dict(_flatten_shapes(t)) for t in (ref_shapes, got_shapes))
        diff = [f"{n}: {got.get(n, 'missing')} (config wants {want.get(n, 'none')})"
                for n in sorted(set(want) | set(got)) if want.get(n) != got.get(n)]
        raise ValueError(f"path: {par_path} parameters do not match the model config; first differences: "
                         + "; ".join(diff[:3]))
    return HandoverPredictor(
        model_config=model_config,
        params=params,
        features=features,
        n_members=k,
        info=cfg.get("info", {}),
        correction=Correction.from_json(cfg.get("correction")),
    )
