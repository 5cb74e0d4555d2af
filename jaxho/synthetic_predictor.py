"""The shipped synthetic-data predictor: an absolute/relative (D_a, m = 84) LSTM as a pure streaming step.

A checkpoint directory (``checkpoints/synthetic_absrel_lstm``, written by
``experiments/train_synthetic_checkpoint.py``) holds what :func:`jaxho.checkpoint.save_model` writes
(``params.msgpack`` + ``config.json`` with the model config) plus, in ``config.json["extra"]``:

* ``stats``: ``input_mean``, ``input_std`` (12,) — the robot-frame landmark standardisation the network was
  trained with; ``target_mean``, ``target_std`` (m,) — the D_a target standardisation;
* ``target_config``: the :class:`~jaxho.data.targets.TargetConfig` fields the targets were built with
  (approach/distance offsets, DMP n_basis and gains), so the controller decodes with the same conventions.

Use (all pure; the caller owns ``jit``)::

    pred = load_synthetic_predictor("checkpoints/synthetic_absrel_lstm")
    carry = pred.init_carry()                      # PredictorCarry, unbatched
    carry, y = pred.step(carry, sample)            # sample (12,) robot frame → y (84,) un-standardised D_a
    target = jaxho.data.targets.decode_absolute(y) # AbsoluteTarget: dmp (start, goal, weights, tau), beta, s

``pred`` is a pytree (params and statistics are leaves, the module and configs static), so it can be passed
into ``jax.jit`` as an argument or closed over; ``jax.vmap(pred.step)`` streams a batch of handovers.
A sample with NaN points (tracker dropout) uses the last valid value of each point (the training data were
filled the same way, :func:`jaxho.data.sensor.hold_last_valid`); before any valid value, the training mean.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho._checks import as_real_array, tracked_ok
from jaxho import checkpoint, dmp, models
from jaxho.data import targets as targets_lib
from jaxho.shipped import CHECKPOINTS

__all__ = [
    "PredictorStats", "PredictorCarry", "SyntheticPredictor", "load_synthetic_predictor", "save_synthetic_predictor",
    "target_config_to_dict", "target_config_from_dict", "DEFAULT_PATH",
]

#: Where the shipped checkpoint lives (repository root / checkpoints / synthetic_absrel_lstm).
DEFAULT_PATH = CHECKPOINTS / "synthetic_absrel_lstm"

_N_IN = 12


@flax.struct.dataclass
class PredictorStats:
    """Standardisation statistics: input_mean, input_std (12,); target_mean, target_std (m,)."""

    input_mean: jax.Array
    input_std: jax.Array
    target_mean: jax.Array
    target_std: jax.Array


@flax.struct.dataclass
class PredictorCarry:
    """Streaming state: lstm (LSTMCarry, h and c (n_layers, hidden)); last (12,) last valid value of each
    landmark point; seen (4,) bool, whether each point has had a valid value yet; n () int32 samples taken."""

    lstm: models.LSTMCarry
    last: jax.Array
    seen: jax.Array
    n: jax.Array


def target_config_to_dict(cfg: targets_lib.TargetConfig) -> dict:
    """JSON-able dict of a TargetConfig (nested DMPConfig and RobotInit as dicts)."""
    import dataclasses

    d = dataclasses.asdict(cfg)
    d["robot"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["robot"].items()}
    return d


def target_config_from_dict(d: dict) -> targets_lib.TargetConfig:
    """Inverse of :func:`target_config_to_dict` (ValueError naming a bad key)."""
    if not isinstance(d, dict):
        raise ValueError(f"target_config must be a dict, got {type(d).__name__}")
    d = dict(d)
    for key in ("dmp", "robot"):
        if not isinstance(d.get(key, {}), dict):
            raise ValueError(f"target_config[{key!r}] must be a JSON object, got {type(d[key]).__name__}")
    try:
        d["dmp"] = dmp.DMPConfig(**d.get("dmp", {}))
        r = d.get("robot", {})
        d["robot"] = targets_lib.RobotInit(**{k: tuple(v) if isinstance(v, list) else v for k, v in r.items()})
        return targets_lib.TargetConfig(**d)
    except TypeError as e:
        raise ValueError(f"target_config has unknown or missing keys: {e}") from e


@flax.struct.dataclass
class SyntheticPredictor:
    """A loaded sequence model with its statistics; see the module docstring.

    model: the Flax :class:`~jaxho.models.LSTMNet` (static); params: its parameters; stats: PredictorStats;
    config_json: the whole checkpoint config.json as a string (static, hashable); ``.config`` parses it.
    """

    params: Any
    stats: PredictorStats
    model: Any = flax.struct.field(pytree_node=False)
    config_json: str = flax.struct.field(pytree_node=False)

    # ----- metadata -----
    @property
    def config(self) -> dict:
        """The checkpoint's config.json (``config["model"]`` is the model config)."""
        return json.loads(self.config_json)

    @property
    def n_out(self) -> int:
        return int(self.model.n_out)

    @property
    def target_config(self) -> targets_lib.TargetConfig:
        """The TargetConfig the training targets were built with."""
        return target_config_from_dict(self.config["extra"]["target_config"])

    @property
    def n_basis(self) -> int:
        return (self.n_out - 9) // 3

    # ----- streaming -----
    def init_carry(self, dtype=None) -> PredictorCarry:
        """Zero state of one stream (vmap or broadcast for several)."""
        dtype = dtype or self.stats.input_mean.dtype
        H, L = int(self.model.hidden), int(self.model.n_layers)
        z = jnp.zeros((L, H), self.model.dtype)
        return PredictorCarry(lstm=models.LSTMCarry(h=z, c=z), last=jnp.asarray(self.stats.input_mean, dtype),
                              seen=jnp.zeros((_N_IN // 3,), bool), n=jnp.zeros((), jnp.int32))

    def step(self, carry: PredictorCarry, sample: jax.Array) -> tuple[PredictorCarry, jax.Array]:
        """One 15 Hz sample: carry, sample (12,) robot-frame landmarks (may hold NaN) → (carry, y (m,)).

        y is the un-standardised D_a vector (decode with :func:`jaxho.data.targets.decode_absolute`); its
        dtype is the statistics' dtype. Pure and jittable; O(1) work per sample.
        """
        sample = as_real_array("sample", sample)
        if sample.shape != (_N_IN,):
            raise ValueError(f"sample must have shape ({_N_IN},) (use jax.vmap for batches), got {sample.shape}")
        dtype = carry.last.dtype
        pts = sample.astype(dtype).reshape(_N_IN // 3, 3)
        ok = tracked_ok(pts)  # (4,): finite and within MAX_COORD, the shared gate
        held = jnp.where(ok[:, None], pts, carry.last.reshape(_N_IN // 3, 3)).reshape(_N_IN)
        x = (held - self.stats.input_mean) / self.stats.input_std
        lstm = jax.tree.map(lambda a: a[:, None, :], carry.lstm)  # batch of one
        lstm, y = self.model.apply(self.params, lstm, x[None, :], method=models.LSTMNet.step)
        lstm = jax.tree.map(lambda a: a[:, 0, :], lstm)
        y = y[0].astype(dtype) * self.stats.target_std + self.stats.target_mean
        new = PredictorCarry(lstm=lstm, last=held, seen=carry.seen | ok, n=carry.n + 1)
        return new, y

    def streaming_model(self):
        """This predictor as the controller's model: ``control.Controller(robot, pred.streaming_model(), cfg)``
        (a :class:`jaxho.control.StreamingModel` stepping :meth:`step` from :meth:`init_carry`)."""
        from jaxho import control

        return control.StreamingModel(params=self, carry0=self.init_carry(), step_fn=_step)

    def predict_sequence(self, x: jax.Array) -> jax.Array:
        """Predictions after every sample of a whole sequence: x (T, 12) → (T, m) un-standardised.

        Equals scanning :meth:`step` (same NaN handling); one ``lax.scan``.
        """
        x = as_real_array("x", x)
        if x.ndim != 2 or x.shape[-1] != _N_IN:
            raise ValueError(f"x must have shape (T, {_N_IN}), got {x.shape}")
        _, ys = jax.lax.scan(self.step, self.init_carry(), x)
        return ys

    def decode(self, y: jax.Array) -> targets_lib.AbsoluteTarget:
        """y (..., m) un-standardised → AbsoluteTarget (τ clipped to ≥ 0.1 s so a rollout stays valid)."""
        t = targets_lib.decode_absolute(y, self.n_basis)
        return t.replace(dmp=t.dmp.replace(tau=jnp.maximum(t.dmp.tau, 0.1)))


def _step(pred: SyntheticPredictor, carry: PredictorCarry, x: jax.Array):
    """The StreamingModel step (one module-level function, so every model built from a predictor compiles alike)."""
    return pred.step(carry, x)


def _stats_from_json(d: dict, n_out: int) -> PredictorStats:
    if not isinstance(d, dict):
        raise checkpoint.CheckpointError(f"stats must be a JSON object, got {type(d).__name__}")
    out = {}
    for name, size in (("input_mean", _N_IN), ("input_std", _N_IN), ("target_mean", n_out), ("target_std", n_out)):
        if name not in d:
            raise checkpoint.CheckpointError(f"stats lack {name!r}")
        try:
            v = np.asarray(d[name], np.float64)
        except (TypeError, ValueError) as e:
            raise checkpoint.CheckpointError(f"stats[{name!r}] must be {size} numbers ({e})") from None
        if v.shape != (size,):
            raise checkpoint.CheckpointError(f"stats[{name!r}] must be {size} numbers, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise checkpoint.CheckpointError(f"stats[{name!r}] holds NaN or inf")
        if name.endswith("std") and not np.all(v > 0):
            raise checkpoint.CheckpointError(f"stats[{name!r}] must be positive")
        out[name] = jnp.asarray(v, jnp.result_type(float))
    return PredictorStats(**out)


def save_synthetic_predictor(path: str | os.PathLike, params: Any, model_config: dict, stats: PredictorStats,
                             target_config: targets_lib.TargetConfig, extra: dict | None = None) -> Path:
    """Write a predictor directory (see the module docstring); returns it. ``extra``: more JSON metadata."""
    mcfg = models.normalize_config(model_config)
    if mcfg["kind"] != "lstm":
        raise ValueError(f"model_config must be an LSTM (streaming), got kind {mcfg['kind']!r}")
    if not isinstance(target_config, targets_lib.TargetConfig):
        raise ValueError(f"target_config must be a TargetConfig, got {type(target_config).__name__}")
    s = {k: [float(v) for v in np.asarray(getattr(stats, k), np.float64)]
         for k in ("input_mean", "input_std", "target_mean", "target_std")}
    _stats_from_json(s, mcfg["n_out"])  # validate before writing
    meta = {"stats": s, "target_config": target_config_to_dict(target_config), "kind": "absolute", **(extra or {})}
    return checkpoint.save_model(path, params, mcfg, extra=meta)


def load_synthetic_predictor(path: str | os.PathLike = DEFAULT_PATH) -> SyntheticPredictor:
    """Load a predictor directory (CheckpointError, a ValueError, naming the file for anything wrong).

    Parameters and statistics come back in the default float dtype (float64 under ``jax_enable_x64`` for the
    statistics; the network computes in its config dtype, float32).
    """
    path = Path(path)
    if (path / "params.npz").is_file() and not (path / "params.msgpack").is_file():
        raise checkpoint.CheckpointError(
            f"{path} is a real-data handover-point predictor (jaxho.predict.load_predictor, for `jaxho score`), "
            "not a synthetic-scene predictor: `jaxho demo --model` takes one of those (`jaxho train --synthetic N` "
            "writes one); `jaxho demo --data PATH --motion K` replays a real motion with the shipped real-data LSTM")
    model, params, meta = checkpoint.load_model(path)
    if not isinstance(model, models.LSTMNet):
        raise checkpoint.CheckpointError(f"{path}: expected an LSTM checkpoint, got {type(model).__name__}")
    extra = meta.get("extra", {})
    if "stats" not in extra or "target_config" not in extra:
        raise checkpoint.CheckpointError(
            f"{path / 'config.json'}: extra lacks 'stats' or 'target_config', so this is not a synthetic-scene "
            "predictor (a network `jaxho train` fitted to prepared arrays has no input/target statistics; "
            "`jaxho train --synthetic N --out DIR` writes a predictor to DIR/predictor)")
    try:
        stats = _stats_from_json(extra["stats"], int(model.n_out))
        target_config_from_dict(extra["target_config"])
    except ValueError as e:
        raise checkpoint.CheckpointError(f"{path / 'config.json'}: {e}") from e
    if int(model.n_out) != 3 * ((int(model.n_out) - 9) // 3) + 9:
        raise checkpoint.CheckpointError(f"{path}: n_out {model.n_out} is not a D_a layout")
    params = jax.tree.map(jnp.asarray, params)
    return SyntheticPredictor(params=params, stats=stats, model=model, config_json=json.dumps(meta, sort_keys=True))
