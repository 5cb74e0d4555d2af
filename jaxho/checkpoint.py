"""Checkpoints: small shipped models (parameters + config JSON) and orbax training-state managers.

Shipped model directory (what ``save_model`` writes, loadable anywhere without the training run)::

    <path>/config.json      {"format": "jaxho-model-v1", "model": {...model config...}, "params_sha256": ..., ...}
    <path>/params.msgpack   flax.serialization of the parameter pytree

``load_model`` rebuilds the module from the config (``jaxho.models.build``), checks the checksum, the tree
structure and every shape against a freshly traced parameter tree, and raises :class:`CheckpointError` (a
``ValueError``) naming the file and what is wrong.

Training checkpoints (periodic, resumable) are an orbax ``CheckpointManager`` under ``<run_dir>/checkpoints``;
see :func:`open_manager`, :func:`restore_latest`.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

from jaxho import models

__all__ = ["CheckpointError", "FORMAT", "save_model", "load_model", "open_manager", "restore_latest"]

FORMAT = "jaxho-model-v1"
_CONFIG = "config.json"
_PARAMS = "params.msgpack"


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, or does not match the model/config it is loaded for."""


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_params(f: Path, params: Any) -> str:
    """Write a parameter pytree to file ``f`` as one flax msgpack blob (atomically); returns its SHA-256 (hex)."""
    host = jax.tree.map(lambda a: np.asarray(jax.device_get(a)), params)
    blob = flax.serialization.to_bytes(host)
    _atomic_write(f, blob)
    return hashlib.sha256(blob).hexdigest()


def read_params(f: Path, expected: Any, sha256: str | None, described_by: Path) -> Any:
    """The parameter pytree in msgpack file ``f``, checked against ``sha256`` (skipped when None) and against the
    tree structure and shapes of ``expected`` (ShapeDtypeStructs), cast to its dtypes (NumPy arrays). Raises
    CheckpointError naming ``f`` (and ``described_by``, the JSON holding the checksum) and what is wrong."""
    blob = f.read_bytes()
    if sha256 is not None and hashlib.sha256(blob).hexdigest() != sha256:
        raise CheckpointError(f"corrupt {f}: SHA-256 does not match the checksum in {described_by}")
    try:
        state = flax.serialization.msgpack_restore(blob)
    except Exception as e:  # msgpack raises several types
        raise CheckpointError(f"corrupt {f}: cannot decode msgpack ({type(e).__name__}: {e})") from e
    try:
        params = flax.serialization.from_state_dict(expected, state)
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{f}: parameter tree does not match the model config ({e})") from e
    check_params_match(params, expected, str(f))
    out = jax.tree.map(lambda a, e: np.asarray(a, e.dtype), params, expected)
    check_params_finite(out, str(f))
    return out


def check_params_finite(params: Any, where: str) -> None:
    """CheckpointError naming ``where`` and the first parameter paths when a leaf holds NaN or inf: a model that
    would answer NaN is refused at load, not at its first prediction."""
    bad = [jax.tree_util.keystr(k) for k, a in jax.tree_util.tree_flatten_with_path(params)[0]
           if np.issubdtype(np.asarray(a).dtype, np.inexact) and not np.all(np.isfinite(np.asarray(a)))]
    if bad:
        raise CheckpointError(f"{where}: NaN or inf parameters at {bad[:3]}")


def save_model(path: str | os.PathLike, params: Any, config: dict, extra: dict | None = None) -> Path:
    """Write ``params`` and the model ``config`` (see ``jaxho.models.normalize_config``) to directory ``path``.

    ``extra``: optional JSON-able metadata stored in config.json (training summary, data description, ...).
    Returns the directory.
    """
    cfg = models.normalize_config(config)
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    sha = write_params(path / _PARAMS, params)  # params first: a config.json always describes complete params
    meta = {
        "format": FORMAT,
        "model": cfg,
        "params_sha256": sha,
        "n_params": int(sum(np.size(a) for a in jax.tree.leaves(params))),
        "extra": extra or {},
    }
    _atomic_write(path / _CONFIG, (json.dumps(meta, indent=2, sort_keys=True) + "\n").encode())
    return path


def read_config(path: str | os.PathLike) -> dict:
    """The config.json of a saved model (validated format)."""
    f = Path(path) / _CONFIG
    if not f.is_file():
        raise CheckpointError(f"no {_CONFIG} in model directory {str(path)!r}")
    try:
        meta = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"corrupt {f}: not valid JSON ({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or "model" not in meta:
        raise CheckpointError(f"{f} is not a {FORMAT} model config")
    return meta


def abstract_params(config: dict) -> Any:
    """ShapeDtypeStruct tree of the parameters of ``config`` (no computation)."""
    model = models.build(config)
    n_in = config["n_in"]
    return jax.eval_shape(lambda k: model.init(k, jax.numpy.zeros((1, 2, n_in), np.float32)), jax.random.key(0))


def check_params_match(params: Any, expected: Any, where: str) -> None:
    """Raise CheckpointError when ``params`` differs from ``expected`` in tree structure or any shape."""
    p_flat, p_tree = jax.tree_util.tree_flatten_with_path(params)
    e_flat, e_tree = jax.tree_util.tree_flatten_with_path(expected)
    if p_tree != e_tree:
        p_keys = {jax.tree_util.keystr(k) for k, _ in p_flat}
        e_keys = {jax.tree_util.keystr(k) for k, _ in e_flat}
        raise CheckpointError(
            f"{where}: parameter tree does not match the model config "
            f"(missing {sorted(e_keys - p_keys)[:5]}, unexpected {sorted(p_keys - e_keys)[:5]})"
        )
    for (k, a), (_, e) in zip(p_flat, e_flat):
        if tuple(np.shape(a)) != tuple(e.shape):
            raise CheckpointError(
                f"{where}: parameter {jax.tree_util.keystr(k)} has shape {tuple(np.shape(a))}, "
                f"the model config needs {tuple(e.shape)}"
            )


def load_model(path: str | os.PathLike) -> tuple[Any, Any, dict]:
    """(module, params, config) of a directory written by :func:`save_model`.

    config is the whole config.json (``config["model"]`` is the model config). Raises CheckpointError for a
    missing/corrupt file, a checksum mismatch or parameters that do not fit the model config.
    """
    path = Path(path)
    meta = read_config(path)
    try:
        cfg = models.normalize_config(meta["model"])
        abstract = abstract_params(cfg)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path / _CONFIG}: invalid model config: {type(e).__name__}: {e}") from e
    f = path / _PARAMS
    if not f.is_file():
        raise CheckpointError(f"no {_PARAMS} in model directory {str(path)!r}")
    params = read_params(f, abstract, meta.get("params_sha256") or None, path / _CONFIG)
    return models.build(cfg), params, meta


# ----------------------------------------------------------------------------------------------------------
# Orbax training checkpoints
# ----------------------------------------------------------------------------------------------------------


def open_manager(directory: str | os.PathLike, max_to_keep: int = 3):
    """An orbax CheckpointManager for training states under ``directory`` (synchronous, atomic saves)."""
    import orbax.checkpoint as ocp

    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False)
    return ocp.CheckpointManager(Path(directory).absolute(), options=options)


def restore_latest(manager, target: Any) -> tuple[int | None, Any]:
    """(step, state) of the newest checkpoint of ``manager``, restored onto ``target``'s structure/sharding.

    ``(None, target)`` when there is none. CheckpointError when the newest one is corrupt or was written for
    another model or optimiser (its tree or shapes differ from ``target``).
    """
    import orbax.checkpoint as ocp

    manager.reload()
    step = manager.latest_step()
    if step is None:
        return None, target
    where = f"checkpoint step {step} in {manager.directory}"
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, target)
    try:
        state = manager.restore(step, args=ocp.args.StandardRestore(abstract))
    except Exception as e:
        raise CheckpointError(
            f"{where} cannot be restored: corrupt, or written for another model/optimiser "
            f"({type(e).__name__}: {str(e)[:300]}); delete that step directory to fall back to an older one"
        ) from e
    check_params_match(state, target, where)
    return int(step), state
