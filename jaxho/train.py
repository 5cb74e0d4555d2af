"""Training of the prediction networks: Eq. 14 loss, train state, one jitted data-parallel step, ``fit``.

    batch = {"x": (B, T, n_in), "y": (B, m), "mask": (B, T), "gamma": (B, T), ...}   (every leaf batch-leading)
    step(state, batch) -> (state, metrics)        jitted, state donated, batch sharded over a "data" mesh axis

The target ``y`` is constant over a sequence; the network predicts after every sample, and the prediction after
every prefix is compared to it (Eq. 14), weighted by the logistic frame weights γ and masked by ``mask``.

``fit`` adds the loop: minibatches drawn deterministically from the step number (so a resumed run sees the
same data as an uninterrupted one), a progress line, ``metrics.jsonl``, periodic orbax checkpoints under
``<run_dir>/checkpoints`` with resume after a kill, ``<run_dir>/config.json`` (model + train config) and the
final model as a small shipped checkpoint ``<run_dir>/model`` (``jaxho.checkpoint.save_model``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from jaxho import models
from jaxho._checks import check_field_types, finite_at_least, read_npz
from jaxho.checkpoint import CheckpointError, load_model, open_manager, restore_latest, save_model

__all__ = [
    "TrainConfig",
    "TrainState",
    "CheckpointError",
    "weighted_loss",
    "make_loss",
    "make_schedule",
    "make_optimizer",
    "data_mesh",
    "shard_batch",
    "init_state",
    "make_train_step",
    "make_eval_step",
    "dataset_eval",
    "sample_batch",
    "fit",
    "save_model",
    "load_model",
    "main",
]

Batch = Mapping[str, jax.Array]
LossFn = Callable[[jax.Array, Batch], "jax.Array | tuple[jax.Array, dict]"]


# ----------------------------------------------------------------------------------------------------------
# Config and state
# ----------------------------------------------------------------------------------------------------------

SCHEDULES = ("constant", "cosine", "warmup_cosine", "linear")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything ``fit`` needs besides model and data (JSON round trip: ``to_dict`` / ``from_dict``).

    lr: peak learning rate; schedule: one of SCHEDULES (cosine decays to ``lr * final_lr_factor``);
    warmup_steps: linear warm-up (used by warmup_cosine and linear); weight_decay: AdamW decay (0 = Adam);
    grad_clip: global-norm clip (None/0 = off); batch_size: sequences per step (divisible by the number of
    devices); steps: total optimiser steps; seed: init, data order and dropout; checkpoint_every: steps between
    orbax saves (0 = only at the end); keep_checkpoints: how many to keep; log_every: steps between metric
    lines; eval_every: steps between ``eval_fn`` calls (0 = only at the end).
    """

    lr: float = 1e-3
    schedule: str = "warmup_cosine"
    warmup_steps: int = 100
    final_lr_factor: float = 0.01
    weight_decay: float = 0.0
    grad_clip: float | None = 1.0
    batch_size: int = 256
    steps: int = 2000
    seed: int = 0
    checkpoint_every: int = 500
    keep_checkpoints: int = 3
    log_every: int = 10
    eval_every: int = 0

    def __post_init__(self):
        if self.grad_clip is not None:  # float | None: not a field check_field_types covers
            finite_at_least("grad_clip", self.grad_clip, 0.0)
        check_field_types(self)
        finite_at_least("lr", self.lr, 0.0, strict=True)
        for name in ("final_lr_factor", "weight_decay"):
            finite_at_least(name, getattr(self, name), 0.0)
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        for name in ("batch_size", "steps", "log_every", "keep_checkpoints"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("warmup_steps", "checkpoint_every", "eval_every", "seed"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if int(self.seed) >= 2**32:  # jax.random.key keeps only the low 32 bits without x64
            raise ValueError(f"seed must be < 2**32, got {self.seed}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrainConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown TrainConfig keys {unknown}; allowed: {sorted(names)}")
        return cls(**d)


@flax.struct.dataclass
class TrainState:
    """step: () int32 optimiser steps taken; params, opt_state: pytrees; rng: (2,) uint32 raw key data."""

    step: jax.Array
    params: Any
    opt_state: Any
    rng: jax.Array


# ----------------------------------------------------------------------------------------------------------
# Loss (Eq. 14)
# ----------------------------------------------------------------------------------------------------------


def weighted_loss(
    pred: jax.Array,
    target: jax.Array,
    mask: jax.Array | None = None,
    gamma: jax.Array | None = None,
    alpha: jax.Array | None = None,
) -> jax.Array:
    """Eq. 14, averaged over the sequences of a batch.

    L_j = (1/L_j) Σ_i mask_ji γ_ji Σ_k α_k (y_jk − ŷ_jik)²,  loss = mean of L_j over sequences with L_j ≥ 1.

    pred: (B, T, m) predictions after every sample; target: (B, m) (constant over the sequence) or (B, T, m);
    mask: (B, T) valid samples (None = all); gamma: (B, T) or (T,) frame weights (None = 1); alpha: (m,)
    per-output weights — the α_g, α_y, α_τ, α_s of Eq. 14 spread over their outputs, 1 on the basis weights,
    for either layout (84 abs/rel outputs or 164 separate-arm outputs). Returns a scalar in pred's dtype, at
    least float32: a bfloat16 model's predictions are scored in float32 (as mixed-precision training does).
    """
    if pred.ndim != 3:
        raise ValueError(f"pred must be (B, T, m), got shape {pred.shape}")
    B, T, m = pred.shape
    dt = jnp.promote_types(pred.dtype, jnp.float32)
    pred = pred.astype(dt)
    if target.shape == (B, m):
        target = target[:, None, :]
    elif target.shape != (B, T, m):
        raise ValueError(f"target must be (B, m) = {(B, m)} or (B, T, m), got shape {target.shape}")
    mask = jnp.ones((B, T), dt) if mask is None else jnp.asarray(mask).astype(dt)
    if mask.shape != (B, T):
        raise ValueError(f"mask must be (B, T) = {(B, T)}, got shape {mask.shape}")
    gamma = jnp.ones((B, T), dt) if gamma is None else jnp.asarray(gamma, dt)
    if gamma.shape not in ((B, T), (T,)):
        raise ValueError(f"gamma must be (B, T) = {(B, T)} or (T,), got shape {gamma.shape}")
    alpha = jnp.ones((m,), dt) if alpha is None else jnp.asarray(alpha, dt)
    if alpha.shape != (m,):
        raise ValueError(f"alpha must be (m,) = {(m,)}, got shape {alpha.shape}")
    err = jnp.sum(alpha * jnp.square(pred - jnp.asarray(target, dt)), axis=-1)  # (B, T)
    n_valid = jnp.sum(mask, axis=-1)  # (B,) = L_j
    per_seq = jnp.sum(mask * gamma * err, axis=-1) / jnp.maximum(n_valid, 1.0)
    has = (n_valid > 0).astype(dt)
    return jnp.sum(per_seq * has) / jnp.maximum(jnp.sum(has), 1.0)


def make_loss(alpha: jax.Array | np.ndarray | None = None, extra: LossFn | None = None, extra_weight: float = 1.0):
    """loss_fn(pred, batch) for ``make_train_step``: Eq. 14 with fixed ``alpha`` (m,), plus an optional
    ``extra(pred, batch)`` term (e.g. a loss through the DMP rollout) times ``extra_weight``.

    Uses batch["y"], batch.get("mask"), batch.get("gamma"). Returns (loss, {"loss_eq14", "loss_extra"}).
    """
    alpha = None if alpha is None else np.asarray(alpha, np.float32)
    if alpha is not None and (alpha.ndim != 1 or not np.all(np.isfinite(alpha)) or np.any(alpha < 0)):
        raise ValueError(f"alpha must be a finite non-negative (m,) vector, got shape {alpha.shape}")

    def loss_fn(pred, batch):
        base = weighted_loss(pred, batch["y"], batch.get("mask"), batch.get("gamma"), alpha)
        if extra is None:
            return base, {"loss_eq14": base}
        out = extra(pred, batch)
        ex, aux = out if isinstance(out, tuple) else (out, {})
        return base + extra_weight * ex, {"loss_eq14": base, "loss_extra": ex, **aux}

    return loss_fn


# ----------------------------------------------------------------------------------------------------------
# Optimiser
# ----------------------------------------------------------------------------------------------------------


def make_schedule(cfg: TrainConfig) -> optax.Schedule:
    """Learning-rate schedule of ``cfg`` (step → lr)."""
    end = cfg.lr * cfg.final_lr_factor
    if cfg.schedule == "constant":
        return optax.constant_schedule(cfg.lr)
    if cfg.schedule == "cosine":
        return optax.cosine_decay_schedule(cfg.lr, max(cfg.steps, 1), alpha=cfg.final_lr_factor)
    warm = min(cfg.warmup_steps, max(cfg.steps - 1, 0))
    if cfg.schedule == "linear":
        return optax.join_schedules(
            [optax.linear_schedule(0.0, cfg.lr, max(warm, 1)), optax.linear_schedule(cfg.lr, end, cfg.steps - warm)],
            [warm],
        )
    if warm == 0:  # no warm-up: the first step at the full rate (a 1-step ramp from 0 wasted it; steps=1 failed)
        return optax.cosine_decay_schedule(cfg.lr, max(cfg.steps, 1), alpha=cfg.final_lr_factor)
    return optax.warmup_cosine_decay_schedule(0.0, cfg.lr, warm, max(cfg.steps, warm + 1), end_value=end)


@functools.lru_cache(maxsize=16)
def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    """Global-norm clipping (optional) → Adam / AdamW with ``make_schedule(cfg)``.

    Cached: equal configs give the same object, so compiled steps and inits are reused.
    """
    sched = make_schedule(cfg)
    opt = optax.adamw(sched, weight_decay=cfg.weight_decay) if cfg.weight_decay > 0 else optax.adam(sched)
    if cfg.grad_clip:
        opt = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), opt)
    return opt


# ----------------------------------------------------------------------------------------------------------
# Devices
# ----------------------------------------------------------------------------------------------------------


def data_mesh(devices: Iterable[jax.Device] | None = None) -> Mesh:
    """1-D mesh over a "data" axis: all devices by default (all hosts' under jax.distributed)."""
    devs = np.asarray(list(jax.devices() if devices is None else devices))
    return Mesh(devs, ("data",))


def _shardings(mesh: Mesh) -> tuple[NamedSharding, NamedSharding]:
    return NamedSharding(mesh, P()), NamedSharding(mesh, P("data"))


def _check_batch(batch: Mapping[str, Any], n_dev: int) -> int:
    if "x" not in batch:
        raise ValueError(f"batch must contain 'x' (B, T, n_in); got keys {sorted(batch)}")
    x = batch["x"]
    if np.ndim(x) != 3:
        raise ValueError(f"batch['x'] must be (B, T, n_in), got shape {np.shape(x)}")
    B, T = np.shape(x)[:2]
    for k, v in batch.items():
        if np.shape(v)[:1] != (B,):
            raise ValueError(f"batch[{k!r}] must lead with the batch size {B}, got shape {np.shape(v)}")
        if k in ("mask", "gamma") and np.shape(v) != (B, T):
            raise ValueError(f"batch[{k!r}] must be (B, T) = {(B, T)}, got shape {np.shape(v)}")
    if B % n_dev:
        raise ValueError(f"batch size {B} must be divisible by the number of devices ({n_dev})")
    return B


def shard_batch(batch: Mapping[str, Any], mesh: Mesh) -> dict:
    """Put every leaf of ``batch`` on ``mesh``, split along its leading (batch) axis."""
    _, data = _shardings(mesh)
    if jax.process_count() > 1:  # each host passes its own slice of the global batch
        return {k: jax.make_array_from_process_local_data(data, np.asarray(v)) for k, v in batch.items()}
    return {k: jax.device_put(v, data) for k, v in batch.items()}


def init_state(model, optimizer: optax.GradientTransformation, key: jax.Array, n_in: int,
               mesh: Mesh | None = None, params: Any = None) -> TrainState:
    """Fresh TrainState (params from ``key`` unless given), replicated over ``mesh`` (default: all devices)."""
    mesh = mesh or data_mesh()
    repl, _ = _shardings(mesh)
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    state = _make_state(model, optimizer, int(n_in), key, params)
    return jax.device_put(state, repl)


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _make_state(model, optimizer, n_in, key_data, params):
    """Jitted (cached per model/optimiser): eager flax init would compile every op separately (seconds)."""
    k_init, k_rng = jax.random.split(jax.random.wrap_key_data(key_data))
    if params is None:
        params = model.init(k_init, jnp.zeros((1, 1, n_in), jnp.float32))
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=optimizer.init(params),
                      rng=jax.random.key_data(k_rng))


# ----------------------------------------------------------------------------------------------------------
# Steps
# ----------------------------------------------------------------------------------------------------------


def _apply_kwargs(model) -> set[str]:
    try:
        sig = inspect.signature(type(model).__call__)
    except (TypeError, ValueError):
        return set()
    return {n for n in ("mask", "deterministic") if n in sig.parameters}


def _forward(model, params, batch, rng, train: bool):
    kw = {}
    names = _apply_kwargs(model)
    if "mask" in names and "mask" in batch:
        kw["mask"] = batch["mask"]
    if "deterministic" in names:
        kw["deterministic"] = not train
    rngs = {"dropout": rng} if train else {}
    return model.apply(params, batch["x"], rngs=rngs, **kw)


def _mapped_forward(model, mesh: Mesh, train: bool):
    """``forward(params, batch, rng) -> pred (B, T, m)`` (``forward(params, batch)`` for ``train=False``): the
    model's forward pass, per device under ``shard_map`` when ``mesh`` has several devices. Each device runs its
    own shard of the batch (sequences are independent), so the model sees its local batch (and picks its LSTM
    schedule for that size), and kernels that have no SPMD partitioning rule — the fused Pallas LSTM — are never
    replicated onto the whole batch by the partitioner. Dropout keys are folded with the device's index
    (different masks per device). The loss stays a global mean outside."""
    several = mesh.devices.size > 1
    if train:
        def fwd(params, batch, rng):
            rng = jax.random.fold_in(rng, jax.lax.axis_index("data")) if several else rng
            return _forward(model, params, batch, rng, True)
    else:
        def fwd(params, batch):
            return _forward(model, params, batch, None, False)
    if not several:
        return fwd
    specs = (P(), P("data"), P()) if train else (P(), P("data"))
    # check_vma off: the models start their scans from constant (unvarying) states
    return jax.shard_map(fwd, mesh=mesh, in_specs=specs, out_specs=P("data"), check_vma=False)


def _split_loss(out):
    if isinstance(out, tuple):
        loss, aux = out
        return loss, dict(aux)
    return out, {}


def make_train_step(model, optimizer: optax.GradientTransformation, loss_fn: LossFn | None = None, *,
                    mesh: Mesh | None = None, donate: bool = True):
    """One jitted optimiser step: ``step(state, batch) -> (state, metrics)``.

    loss_fn(pred (B, T, m), batch) → scalar or (scalar, dict of scalars); default ``make_loss()`` (Eq. 14 with
    α = 1, γ and mask from the batch). The batch is sharded over the "data" axis of ``mesh`` (default: all
    devices) and each device runs the model on its shard (``shard_map``); parameters and optimiser state are
    replicated; gradients are averaged by XLA's collectives since
    the loss is a global mean. ``state`` is donated (do not reuse the argument). metrics: loss, grad_norm, lr
    and whatever loss_fn returns, as replicated scalars.
    """
    loss_fn = loss_fn or make_loss()
    mesh = mesh or data_mesh()
    repl, data = _shardings(mesh)
    n_dev = mesh.devices.size
    forward = _mapped_forward(model, mesh, train=True)

    def step(state: TrainState, batch: Batch):
        rng = jax.random.fold_in(jax.random.wrap_key_data(state.rng), state.step)

        def objective(params):
            pred = forward(params, batch, rng)
            return _split_loss(loss_fn(pred, batch))

        (loss, aux), grads = jax.value_and_grad(objective, has_aux=True)(state.params)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics = {"loss": loss, "grad_norm": optax.tree.norm(grads), **aux}
        return state.replace(step=state.step + 1, params=params, opt_state=opt_state), metrics

    jitted = jax.jit(step, in_shardings=(repl, data), out_shardings=(repl, repl),
                     donate_argnums=(0,) if donate else ())

    def train_step(state: TrainState, batch: Batch):
        _check_batch(batch, n_dev)
        return jitted(state, shard_batch(batch, mesh))

    train_step.jitted = jitted
    train_step.mesh = mesh
    return train_step


def make_eval_step(model, loss_fn: LossFn | None = None, *, mesh: Mesh | None = None):
    """Jitted ``eval_step(params, batch) -> (pred (B, T, m), metrics)`` without dropout, batch sharded."""
    loss_fn = loss_fn or make_loss()
    mesh = mesh or data_mesh()
    repl, data = _shardings(mesh)
    forward = _mapped_forward(model, mesh, train=False)

    def ev(params, batch):
        pred = forward(params, batch)
        loss, aux = _split_loss(loss_fn(pred, batch))
        return pred, {"loss": loss, **aux}

    jitted = jax.jit(ev, in_shardings=(repl, data), out_shardings=(data, repl))

    def eval_step(params, batch):
        _check_batch(batch, mesh.devices.size)
        return jitted(params, shard_batch(batch, mesh))

    return eval_step


# ----------------------------------------------------------------------------------------------------------
# Data
# ----------------------------------------------------------------------------------------------------------


def dataset_eval(model_config: dict, data: Mapping[str, Any], batch_size: int, loss_fn: LossFn | None = None, *,
                 mesh: Mesh | None = None, name: str = "data") -> Callable[[Any], dict]:
    """``eval_fn(params) -> {"loss": ..., ...}`` for :func:`fit`: the metrics of :func:`make_eval_step` over all
    of ``data`` (arrays as for ``fit``), in chunks of ``batch_size`` (the last one trimmed to a multiple of the
    device count), averaged with the chunk sizes as weights. ``name`` labels errors."""
    mcfg = models.normalize_config(model_config)
    try:
        arrays = _validate_data(data, mcfg["n_in"], mcfg["n_out"])
    except ValueError as e:
        raise ValueError(f"{name}: {e}") from e
    mesh = mesh or data_mesh()
    step = make_eval_step(models.build(mcfg), loss_fn, mesh=mesh)
    n, nd = len(arrays["x"]), mesh.devices.size
    chunks = [(i, min(i + batch_size, n)) for i in range(0, n, batch_size)]
    chunks = [(a, a + (b - a) // nd * nd) for a, b in chunks if (b - a) >= nd]
    if not chunks:
        raise ValueError(f"{name}: {n} sequences, fewer than the {nd} devices")

    def eval_fn(params) -> dict:
        total, out = 0, {}
        for a, b in chunks:
            _, m = step(params, {k: v[a:b] for k, v in arrays.items()})
            for k, v in jax.device_get(m).items():
                out[k] = out.get(k, 0.0) + float(v) * (b - a)
            total += b - a
        return {k: v / total for k, v in out.items()}

    return eval_fn


def sample_batch(data: Mapping[str, np.ndarray], batch_size: int, seed: int, step: int) -> dict:
    """Minibatch ``step`` of an epoch-wise shuffle of ``data`` (dict of (N, ...) arrays), a pure function
    of (seed, step): a resumed run draws exactly the batches an uninterrupted one would."""
    n = len(next(iter(data.values())))
    per_epoch = max(n // batch_size, 1)
    epoch, k = divmod(int(step), per_epoch)
    perm = np.random.default_rng([int(seed), int(epoch)]).permutation(n)
    if n >= batch_size:
        idx = perm[k * batch_size : (k + 1) * batch_size]
    else:  # fewer sequences than a batch: sample with replacement
        idx = np.random.default_rng([int(seed), int(epoch), 1]).choice(n, batch_size)
    return {key: np.asarray(v)[idx] for key, v in data.items()}


def _validate_data(data: Mapping[str, Any], n_in: int, n_out: int) -> dict:
    if not isinstance(data, Mapping):
        raise ValueError(f"data must be a dict of arrays or a callable step -> batch, got {type(data).__name__}")
    data = {k: np.asarray(v) for k, v in data.items()}
    for k in ("x", "y"):
        if k not in data:
            raise ValueError(f"data must contain {k!r}; got keys {sorted(data)}")
    N, T, d = data["x"].shape if data["x"].ndim == 3 else (None,) * 3
    if N is None or d != n_in:
        raise ValueError(f"data['x'] must be (N, T, n_in={n_in}), got shape {data['x'].shape}")
    if data["y"].shape != (N, n_out):
        raise ValueError(f"data['y'] must be (N, n_out) = {(N, n_out)}, got shape {data['y'].shape}")
    for k, v in data.items():
        if v.shape[:1] != (N,):
            raise ValueError(f"data[{k!r}] must lead with N = {N}, got shape {v.shape}")
    if not np.all(np.isfinite(data["y"])):
        raise ValueError("data['y'] contains non-finite targets")
    if not np.all(np.isfinite(data["x"])):
        raise ValueError("data['x'] contains NaN or inf: fill tracker dropouts first (jaxho.data.batching holds "
                         "the last good sample) and pad with finite values under the mask")
    return data


# ----------------------------------------------------------------------------------------------------------
# Loop
# ----------------------------------------------------------------------------------------------------------


class _Progress:
    """A tqdm-free progress line on stderr (\\r-updated on a terminal, a plain line per update otherwise)."""

    def __init__(self, total: int, start: int, enabled: bool):
        self.total, self.start, self.enabled = total, start, enabled
        self.t0 = time.perf_counter()
        self.tty = enabled and sys.stderr.isatty()

    def update(self, step: int, metrics: Mapping[str, float]) -> None:
        if not self.enabled:
            return
        done = step - self.start
        el = time.perf_counter() - self.t0
        rate = done / el if el > 0 else 0.0
        eta = (self.total - step) / rate if rate > 0 else float("nan")
        width = 24
        fill = int(width * step / max(self.total, 1))
        items = " ".join(f"{k}={v:.4g}" for k, v in metrics.items() if k in ("loss", "val_loss", "lr"))
        line = f"[{'#' * fill}{'.' * (width - fill)}] {step}/{self.total} {rate:.1f} it/s eta {eta:.0f}s {items}"
        sys.stderr.write(("\r" + line) if self.tty else (line + "\n"))
        sys.stderr.flush()

    def close(self):
        if self.tty:
            sys.stderr.write("\n")


def _metric_lines(path: Path) -> list[tuple[str, dict]]:
    """(line, record) of every metric line of ``path`` (none if absent): a line cut by a kill, or JSON that is
    not an object, is no metric line."""
    out = []
    for line in path.read_text().splitlines() if path.exists() else []:
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict):
            out.append((line, rec))
    return out


def _truncate_log(path: Path, after_step: int) -> None:
    """Drop metric lines logged after ``after_step`` (written after the last checkpoint of a killed run)."""
    if path.exists():
        keep = [line for line, rec in _metric_lines(path) if rec.get("step", 0) <= after_step]
        path.write_text("".join(l + "\n" for l in keep))


def _last_loss(path: Path) -> float | None:
    """The loss of the last metric line (a resumed run that had nothing left to train keeps its final loss)."""
    lines = _metric_lines(path)
    return lines[-1][1].get("loss") if lines else None


_STEP_CACHE: dict = {}  # the last compiled step, reused by a fit with identical model/optimiser (resume, tests)


def fit(
    model_config: dict,
    cfg: TrainConfig,
    data: Mapping[str, np.ndarray] | Callable[[int], Batch],
    run_dir: str | os.PathLike,
    *,
    loss_fn: LossFn | None = None,
    eval_fn: Callable[[Any], Mapping[str, float]] | None = None,
    resume: bool = True,
    mesh: Mesh | None = None,
    progress: bool = True,
    init_params: Any = None,
) -> tuple[TrainState, list[dict]]:
    """Train ``models.build(model_config)`` for ``cfg.steps`` steps; returns (final state, metric records).

    data: dict of (N, ...) arrays ("x" (N, T, n_in), "y" (N, m), optional "mask", "gamma" (N, T), anything
    else loss_fn needs), sampled by :func:`sample_batch`; or a callable ``step -> batch`` (must be a pure
    function of the step for exact resumption). eval_fn(params) → dict of floats, logged with a "val_" prefix.
    run_dir gets config.json, metrics.jsonl, checkpoints/ and, at the end, model/ (see ``save_model``).
    With ``resume`` and checkpoints present, training continues from the newest one; the stored model config
    must match (CheckpointError otherwise).
    """
    mcfg = models.normalize_config(model_config)
    if not isinstance(cfg, TrainConfig):
        raise ValueError(f"cfg must be a TrainConfig, got {type(cfg).__name__}")
    if callable(data):
        batch_fn = data
    else:
        arrays = _validate_data(data, mcfg["n_in"], mcfg["n_out"])
        batch_fn = lambda step: sample_batch(arrays, cfg.batch_size, cfg.seed, step)  # noqa: E731
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg_path, log_path = run_dir / "config.json", run_dir / "metrics.jsonl"
    meta = {"model": mcfg, "train": cfg.to_dict(), "jaxho_version": _version()}
    if cfg_path.exists() and resume:
        try:
            old = json.loads(cfg_path.read_text())
        except json.JSONDecodeError as e:
            raise CheckpointError(f"corrupt {cfg_path}: {e}") from e
        if not isinstance(old, dict):
            raise CheckpointError(f"corrupt {cfg_path}: expected a JSON object, got {type(old).__name__}")
        if old.get("model") != mcfg:
            raise CheckpointError(
                f"{run_dir} holds a run of another model: stored {old.get('model')}, requested {mcfg}; "
                "use another run_dir or resume=False"
            )
    manager = open_manager(run_dir / "checkpoints", cfg.keep_checkpoints)
    if not resume and manager.latest_step() is not None:  # before anything in run_dir changes
        manager.close()
        raise CheckpointError(f"{run_dir / 'checkpoints'} already holds checkpoints; pass resume=True or clear it")
    cfg_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")

    model = models.build(mcfg)
    optimizer = make_optimizer(cfg)
    schedule = make_schedule(cfg)
    mesh = mesh or data_mesh()
    state = init_state(model, optimizer, jax.random.key(cfg.seed), mcfg["n_in"], mesh, params=init_params)
    start = 0
    if resume:
        restored_step, state = restore_latest(manager, state)
        if restored_step is not None:
            start = int(state.step)
            print(f"jaxho.train: resuming {run_dir} from step {start}", file=sys.stderr)
            if start >= cfg.steps:
                print(f"jaxho.train: {run_dir} is already at step {start} (steps={cfg.steps}): nothing to train; "
                      "raise steps to go on", file=sys.stderr)
            _truncate_log(log_path, start)
    if start == 0 and log_path.exists():
        log_path.unlink()

    key = (json.dumps(mcfg, sort_keys=True), cfg.lr, cfg.schedule, cfg.warmup_steps, cfg.final_lr_factor,
           cfg.weight_decay, cfg.grad_clip, cfg.steps, id(loss_fn), mesh)
    train_step = _STEP_CACHE.get(key)
    if train_step is None or train_step.loss_fn is not loss_fn:
        train_step = make_train_step(model, optimizer, loss_fn, mesh=mesh)
        train_step.loss_fn = loss_fn
        _STEP_CACHE.clear()  # keep one: compiled steps hold memory
        _STEP_CACHE[key] = train_step
    bar = _Progress(cfg.steps, start, progress)
    history: list[dict] = []
    t_last = time.perf_counter()
    with open(log_path, "a") as log:

        def record(rec):
            history.append(rec)
            log.write(json.dumps(rec) + "\n")
            log.flush()

        import orbax.checkpoint as ocp

        saved, saving = start, None
        sigint = _DeferredSigint()  # Ctrl-C ends the loop between steps: never inside a step (its input state is
        try:  # donated) or a checkpoint write, which left deleted arrays or half-written folders behind
            for step in range(start, cfg.steps):
                state, metrics = train_step(state, batch_fn(step))
                done = step + 1
                last = done == cfg.steps
                if done % cfg.log_every == 0 or last or done == 1:  # a resumed run logs what an uninterrupted one did
                    m = {k: float(v) for k, v in jax.device_get(metrics).items()}
                    now = time.perf_counter()
                    rec = {"step": done, **m, "lr": float(schedule(step)), "time": time.time(),
                           "sec_per_step": (now - t_last) / (done - (history[-1]["step"] if history else start))}
                    t_last = now
                    if not math.isfinite(m["loss"]):
                        record(rec)
                        raise FloatingPointError(f"loss became {m['loss']} at step {done}; see {log_path}")
                    if eval_fn is not None and ((cfg.eval_every and done % cfg.eval_every == 0) or last):
                        rec.update({f"val_{k}": float(v) for k, v in eval_fn(state.params).items()})
                    record(rec)
                    bar.update(done, rec)
                if (cfg.checkpoint_every and done % cfg.checkpoint_every == 0) or last:
                    saving = done
                    manager.save(done, args=ocp.args.StandardSave(state), force=True)
                    saved, saving = done, None
                if sigint.pending:
                    raise KeyboardInterrupt
        except KeyboardInterrupt:  # Ctrl-C: keep what was trained since the last periodic checkpoint
            try:
                now = int(state.step)
            except RuntimeError:  # a second Ctrl-C inside a step: its donated input is gone
                now = None
            if now is not None and now > saved and now != saving:
                manager.save(now, args=ocp.args.StandardSave(state), force=True)  # written in finally
                saved = now
            print(f"\njaxho.train: interrupted at step {now if now is not None else '?'}; the newest checkpoint "
                  f"(step {max(saved, saving or 0)}) is in {run_dir / 'checkpoints'}, run the same command again to "
                  "resume", file=sys.stderr)
            raise
        finally:  # every way out of the loop: the progress line ends, pending saves are written
            sigint.restore()
            bar.close()
            manager.wait_until_finished()
            manager.close()
    save_model(run_dir / "model", state.params, mcfg,
               extra={"train": cfg.to_dict(), "steps": int(state.step),
                      "final_loss": history[-1]["loss"] if history else _last_loss(log_path)})
    return state, history


class _DeferredSigint:
    """While alive (main thread only), a first Ctrl-C sets ``pending`` instead of raising, so the training loop
    stops at the end of the step; the previous handler is back at once, so a second Ctrl-C interrupts at once.
    ``restore()`` puts the previous handler back (idempotent)."""

    def __init__(self):
        import signal
        import threading

        self.pending = False
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            try:
                self._previous = signal.signal(signal.SIGINT, self._on_sigint)
            except (ValueError, OSError):  # pragma: no cover - no signals here (embedded interpreters)
                self._previous = None

    def _on_sigint(self, signum, frame):
        self.pending = True
        self.restore()

    def restore(self) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def _version() -> str:
    try:
        import jaxho

        return jaxho.__version__
    except Exception:  # pragma: no cover
        return "unknown"


# ----------------------------------------------------------------------------------------------------------
# Command line: `jaxho train ...`
# ----------------------------------------------------------------------------------------------------------


def _json_arg(text: str | None) -> dict:
    if not text:
        return {}
    p = Path(text)
    raw = p.read_text() if p.is_file() else text
    try:
        out = json.loads(raw)
    except json.JSONDecodeError as e:
        raise ValueError(f"not a JSON object or JSON file: {text!r} ({e})") from e
    if not isinstance(out, dict):
        raise ValueError(f"expected a JSON object, got {type(out).__name__}")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxho train", description="Train a handover prediction network (Eq. 14) on prepared arrays. Given real "
        "handovers instead (--data handovers_dev.npz or a folder of motion pickles), it trains a handover-point "
        "predictor with the shipped recipe: see `jaxho train --data handovers_dev.npz --help`; with --synthetic N, "
        "the controller's predictor on N synthetic handovers: see `jaxho train --synthetic N --help`.")
    p.add_argument("--data", required=True,  # (--synthetic N: jaxho.synthetic_train)
                   help="npz with x (N, T, n_in), y (N, m), optional mask, gamma (N, T) and alpha (m,) — or real "
                        "handovers (a handover-point predictor, jaxho.real_train)")
    p.add_argument("--out", required=True, help="run directory (config.json, metrics.jsonl, checkpoints/, model/)")
    p.add_argument("--model", default="lstm", choices=sorted(models.KINDS), help="model kind")
    p.add_argument("--model-config", default=None, help="JSON object or file: model attributes (hidden, ...)")
    p.add_argument("--train-config", default=None, help="JSON object or file: TrainConfig fields")
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.name == "schedule":
            p.add_argument(flag, dest=f.name, default=None, choices=SCHEDULES, help="learning-rate schedule")
        else:
            typ = float if str(f.type).startswith("float") else int
            p.add_argument(flag, dest=f.name, default=None, type=typ, help=f"TrainConfig.{f.name} (default {f.default})")
    p.add_argument("--val-data", default=None,
                   help="npz like --data: its loss is logged as val_loss every --eval-every steps and at the end")
    p.add_argument("--no-resume", action="store_true", help="fail instead of resuming existing checkpoints")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    return p


def main(argv: list[str] | None = None) -> int:
    """``jaxho train``: train on an npz dataset and write a run directory; returns the exit code. Real handovers
    as ``--data`` go to :func:`jaxho.real_train.main` (a handover-point predictor), ``--synthetic N`` to
    :func:`jaxho.synthetic_train.main` (the controller's D_a predictor on N synthetic handovers)."""
    pre = argparse.ArgumentParser(prog="jaxho train", add_help=False, exit_on_error=False)
    pre.add_argument("--data")
    pre.add_argument("--synthetic")
    try:
        known = pre.parse_known_args(argv)[0]
    except argparse.ArgumentError:  # e.g. a bare --data: the full parser below says what is wrong
        known = argparse.Namespace(data=None, synthetic=None)
    data = known.data
    if known.synthetic is not None:
        if data is not None:
            print("jaxho train: error: give --data or --synthetic, not both", file=sys.stderr)
            return 2
        from jaxho import synthetic_train

        return synthetic_train.main(argv)
    if data is not None:
        from jaxho import real_train

        if real_train.is_real_dataset(data):
            return real_train.main(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if os.path.exists(args.out) and not os.path.isdir(args.out):
            raise ValueError(f"--out: {args.out} is a file; give a run directory")
        arrays = read_npz(args.data, "--data")
        for k in ("x", "y"):
            if k not in arrays:
                raise ValueError(f"--data: {args.data} has no array {k!r} (it has {sorted(arrays)})")
        alpha = arrays.pop("alpha", None)
        tcfg = _json_arg(args.train_config)
        for f in dataclasses.fields(TrainConfig):
            v = getattr(args, f.name, None)
            if v is not None:
                tcfg[f.name] = v
        cfg = TrainConfig.from_dict(tcfg)
        try:
            mcfg = {"kind": args.model, **_json_arg(args.model_config)}
            mcfg.setdefault("n_in", int(arrays["x"].shape[-1]))
            mcfg.setdefault("n_out", int(arrays["y"].shape[-1]))
            models.normalize_config(mcfg)
        except (ValueError, TypeError) as e:
            raise ValueError(f"--model-config: {e}") from None
        if cfg.schedule in ("warmup_cosine", "linear") and cfg.warmup_steps > cfg.steps // 2:
            print(f"jaxho train: note: the warm-up ({cfg.warmup_steps} steps) covers more than half of the "
                  f"{cfg.steps} steps, so the rate hardly decays; --warmup-steps sets it", file=sys.stderr)
        loss_fn = make_loss(alpha)
        if cfg.eval_every and args.val_data is None:
            raise ValueError("--eval-every needs --val-data (the sequences to evaluate on)")
        eval_fn = None
        if args.val_data is not None:
            val = read_npz(args.val_data, "--val-data")
            val.pop("alpha", None)
            eval_fn = dataset_eval(mcfg, val, cfg.batch_size, loss_fn, name="--val-data")
        state, hist = fit(mcfg, cfg, arrays, args.out, loss_fn=loss_fn, eval_fn=eval_fn,
                          resume=not args.no_resume, progress=not args.quiet)
    except (ValueError, OSError, KeyError) as e:  # fit's messages speak of its arguments; say the flags
        msg = str(e).replace("use another run_dir or resume=False", "use another --out or --no-resume")
        print(f"jaxho train: error: {msg}", file=sys.stderr)
        return 2
    except FloatingPointError as e:  # the loss diverged (lr too high?); the log and checkpoints stay
        print(f"jaxho train: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print(json.dumps({"run_dir": str(args.out), "step": int(state.step),
                      "loss": hist[-1]["loss"] if hist else None}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
