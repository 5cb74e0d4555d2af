"""Sequence models of the handover paper (Sec. III-D, Fig. 2), built from JSON-able configs.

A config is a plain dict, e.g. ``{"kind": "lstm", "n_in": 12, "n_out": 84, "hidden": 256}``; every other key is
an attribute of the model class (see :data:`DEFAULTS`). :func:`build` turns it into a Flax module and
:func:`init` also creates its parameters, so a checkpoint that stores the config rebuilds its model.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxho._checks import is_number
from jaxho.models.lstm import ACTIVATIONS, LSTMCarry, LSTMNet, lstm_layer, lstm_stack
from jaxho.models.transformer import TransformerNet, sinusoidal_encoding

__all__ = [
    "ACTIVATIONS",
    "DEFAULTS",
    "LSTMCarry",
    "LSTMNet",
    "TransformerNet",
    "build",
    "init",
    "lstm_layer",
    "lstm_stack",
    "normalize_config",
    "sinusoidal_encoding",
]

KINDS = {"lstm": LSTMNet, "transformer": TransformerNet}

#: Every accepted key per kind with its default (``kind``, ``n_in`` and ``n_out`` are required).
DEFAULTS: dict[str, dict[str, Any]] = {
    "lstm": dict(hidden=256, n_layers=3, mlp=[256], activation="relu", dropout=0.0, unroll="auto",
                 dtype="float32", matmul_dtype=None, hoist="auto", wavefront="auto",
                 fused="auto"),
    "transformer": dict(
        d_model=256, n_layers=4, n_heads=4, ff_dim=512, mlp=[256], activation="relu", dropout=0.0, dtype="float32"
    ),
}
_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16, "float64": jnp.float64}


def normalize_config(config: dict) -> dict:
    """Validated copy of ``config`` with every default filled in (JSON-able: lists, str, int, float)."""
    if not isinstance(config, dict):
        raise ValueError(f"config must be a dict, got {type(config).__name__}")
    kind = config.get("kind")
    if kind not in KINDS:
        raise ValueError(f"config['kind'] must be one of {sorted(KINDS)}, got {kind!r}")
    for key in ("n_in", "n_out"):
        v = config.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"config[{key!r}] must be a positive int, got {v!r}")
    allowed = {"kind", "n_in", "n_out", *DEFAULTS[kind]}
    unknown = sorted(set(config) - allowed)
    if unknown:
        raise ValueError(f"config has unknown keys for kind {kind!r}: {unknown}; allowed: {sorted(allowed)}")
    out = {"kind": kind, "n_in": config["n_in"], "n_out": config["n_out"], **DEFAULTS[kind]}
    out.update({k: v for k, v in config.items() if k in DEFAULTS[kind]})
    positive = ("hidden", "n_layers") if kind == "lstm" else ("d_model", "n_layers", "n_heads", "ff_dim")
    pos_int = lambda v: is_number(v, integer=True) and int(v) >= 1  # noqa: E731
    for key in positive:
        if not pos_int(out[key]):
            raise ValueError(f"config[{key!r}] must be a positive int, got {out[key]!r}")
        out[key] = int(out[key])
    mlp = out["mlp"]
    if not isinstance(mlp, (list, tuple)) or not all(pos_int(w) for w in mlp):
        raise ValueError(f"config['mlp'] must be a list of positive ints (hidden widths), got {mlp!r}")
    out["mlp"] = [int(w) for w in mlp]
    if not is_number(out["dropout"]):
        raise ValueError(f"config['dropout'] must be a number in [0, 1), got {out['dropout']!r}")
    if out["activation"] not in ACTIVATIONS:
        raise ValueError(f"config['activation'] must be one of {sorted(ACTIVATIONS)}, got {out['activation']!r}")
    if out["dtype"] not in _DTYPES:
        raise ValueError(f"config['dtype'] must be one of {sorted(_DTYPES)}, got {out['dtype']!r}")
    if out.get("matmul_dtype") not in (None, "float32", "bfloat16"):
        raise ValueError(f"config['matmul_dtype'] must be None, 'float32' or 'bfloat16', got {out['matmul_dtype']!r}")
    if out.get("matmul_dtype") == "float32":
        out["matmul_dtype"] = None
    if kind == "lstm":
        u = out["unroll"]
        if u != "auto" and (isinstance(u, bool) or not isinstance(u, int) or u < 1):
            raise ValueError(f"config['unroll'] must be 'auto' or an int >= 1, got {u!r}")
        if out["hoist"] not in ("auto", True, False):
            raise ValueError(f"config['hoist'] must be 'auto', true or false, got {out['hoist']!r}")
        if out["wavefront"] not in ("auto", True, False):
            raise ValueError(f"config['wavefront'] must be 'auto', true or false, got {out['wavefront']!r}")
        if out["fused"] not in ("auto", True, False):
            raise ValueError(f"config['fused'] must be 'auto', true or false, got {out['fused']!r}")
        from jaxho.models import lstm_fused

        if out["fused"] is True and not lstm_fused.supports(out["hidden"]):
            raise ValueError(f"config['fused'] = true needs a hidden width the fused kernel takes (a power of two "
                             f">= 16, or a multiple of 128: lstm_fused.supports), got hidden={out['hidden']}")
    if not 0.0 <= float(out["dropout"]) < 1.0:
        raise ValueError(f"config['dropout'] must be in [0, 1), got {out['dropout']!r}")
    if kind == "transformer" and out["d_model"] % out["n_heads"]:
        raise ValueError(f"config['d_model'] ({out['d_model']}) must be divisible by n_heads ({out['n_heads']})")
    return out


def build(config: dict) -> LSTMNet | TransformerNet:
    """Flax module for a (JSON-able) model config; see :func:`normalize_config`."""
    cfg = normalize_config(config)
    kwargs = {k: v for k, v in cfg.items() if k not in ("kind", "n_in")}
    kwargs["mlp"] = tuple(kwargs["mlp"])
    kwargs["dtype"] = _DTYPES[cfg["dtype"]]
    return KINDS[cfg["kind"]](**kwargs)


def init(config: dict, key: jax.Array) -> tuple[LSTMNet | TransformerNet, Any]:
    """(module, params) for ``config``; params initialised from ``key`` for inputs of width ``n_in``."""
    model = build(config)
    x = jnp.zeros((1, 1, config["n_in"]), jnp.float32)
    params = jax.jit(model.init)(key, x)  # jitted: eager init compiles every op separately
    return model, params
