"""Transformer-encoder receiver-trajectory predictor (handover paper, Sec. III-D, Fig. 2 bottom).

    p (B, T, n_in) ─► Dense(d_model) ─► + positional encoding ─► n_layers × encoder (causal) ─► MLP ─► (B, T, n_out)

The paper feeds "the last row of the output matrix" to the MLP. With a causal mask, row t of one pass is exactly
that last row for the prefix 0..t, so one pass yields the prediction for every prefix.

Streaming (:func:`init_cache`, :func:`stream_step`): the same network one sample at a time with cached keys and
values (flax's ``decode`` attention cache), O(t) work for sample t instead of a whole causal pass over the prefix,
fixed shapes (no recompilation as the prefix grows) up to the cache length; row t equals row t of ``__call__``.
"""

from __future__ import annotations

from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxho.models.lstm import _activation

__all__ = ["TransformerNet", "sinusoidal_encoding", "init_cache", "grow_cache", "stream_step"]


def sinusoidal_encoding(T: int, d: int) -> np.ndarray:
    """Vaswani et al. positional encoding, (T, d) float32 (computed in numpy: static, x64-independent)."""
    pos = np.arange(T, dtype=np.float64)[:, None]
    k = np.arange(0, d, 2, dtype=np.float64)
    angle = pos / np.power(10000.0, k / d)
    pe = np.zeros((T, d), np.float64)
    pe[:, 0::2] = np.sin(angle)
    pe[:, 1::2] = np.cos(angle)[:, : d // 2]
    return pe.astype(np.float32)


class _EncoderLayer(nn.Module):
    """Pre-LayerNorm encoder block: x + MHA(LN(x)), then x + FFN(LN(x))."""

    d_model: int
    n_heads: int
    ff_dim: int
    activation: str
    dropout: float
    dtype: Any
    param_dtype: Any
    decode: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, attn_mask: jax.Array | None, deterministic: bool) -> jax.Array:
        """x: (B, T, d_model), attn_mask: (B, 1, T, T) bool (None when decoding) → (B, T, d_model)."""
        kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
        h = nn.LayerNorm(**kw)(x)
        h = nn.MultiHeadDotProductAttention(
            num_heads=self.n_heads, dropout_rate=self.dropout, deterministic=deterministic, decode=self.decode, **kw
        )(h, h, mask=attn_mask)
        x = x + nn.Dropout(self.dropout)(h, deterministic=deterministic)
        h = nn.LayerNorm(**kw)(x)
        h = _activation(self.activation)(nn.Dense(self.ff_dim, **kw)(h))
        h = nn.Dense(self.d_model, **kw)(h)
        return x + nn.Dropout(self.dropout)(h, deterministic=deterministic)


class TransformerNet(nn.Module):
    """Fig. 2 (bottom): Dense → + positional encoding → causal encoder stack → MLP → n_out, for every prefix.

    Attributes:
      n_out: outputs m.
      d_model, n_layers, n_heads, ff_dim: encoder sizes (d_model divisible by n_heads).
      mlp: hidden widths of the output MLP (each followed by ``activation``).
      activation: name in ``jaxho.models.lstm.ACTIVATIONS``; also after the input Dense.
      dropout: rate in attention, residual branches and MLP; 0 disables it.
      dtype / param_dtype: compute and parameter dtypes.
      decode: streaming mode with a key/value cache (use :func:`init_cache` and :func:`stream_step`, which set
        it); the parameters are the same as without it.

    ``__call__(x, mask=None, deterministic=True)``: x (B, T, n_in), mask (B, T) bool/0-1 valid samples
    → (B, T, n_out), row t computed from samples 0..t only (and, with ``mask``, only from valid ones).
    """

    n_out: int
    d_model: int = 256
    n_layers: int = 4
    n_heads: int = 4
    ff_dim: int = 512
    mlp: Sequence[int] = (256,)
    activation: str = "relu"
    dropout: float = 0.0
    dtype: Any = jnp.float32
    param_dtype: Any = jnp.float32
    decode: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, mask: jax.Array | None = None, deterministic: bool = True) -> jax.Array:
        """x: (B, T, n_in), mask: (B, T) or None → (B, T, n_out)."""
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model ({self.d_model}) must be divisible by n_heads ({self.n_heads})")
        kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
        act = _activation(self.activation)
        x = jnp.asarray(x, self.dtype)
        B, T, _ = x.shape
        h = act(nn.Dense(self.d_model, name="embed", **kw)(x))
        if self.decode:
            # the cache holds the positional table of its length and the next position; at initialisation
            # (x of the cache length) this is an ordinary full pass
            streaming = self.has_variable("cache", "pos")
            table = self.variable("cache", "pe", lambda: jnp.asarray(sinusoidal_encoding(T, self.d_model)))
            pos = self.variable("cache", "pos", lambda: jnp.array(0, jnp.int32))
            if streaming:
                if T != 1:
                    raise ValueError(f"x: decoding takes one sample at a time, (B, 1, n_in); got T = {T}")
                h = h + jax.lax.dynamic_slice_in_dim(table.value, pos.value, 1).astype(self.dtype)
                pos.value = pos.value + 1
                attn = None  # the attention cache masks the keys not yet written
            else:
                h = h + table.value.astype(self.dtype)
                attn = jnp.broadcast_to(jnp.tril(jnp.ones((T, T), bool))[None, None], (B, 1, T, T))
        else:
            h = h + jnp.asarray(sinusoidal_encoding(T, self.d_model), self.dtype)
            attn = jnp.tril(jnp.ones((T, T), bool))[None, None]  # (1, 1, T, T): query t sees keys 0..t
            if mask is not None:
                valid = jnp.asarray(mask).astype(bool)  # (B, T)
                # keys must be valid; a query with no valid key (left padding) keeps key 0..t so it stays finite
                attn = attn & valid[:, None, None, :]
                attn = attn | ~jnp.any(attn, axis=-1, keepdims=True) & jnp.tril(jnp.ones((T, T), bool))
            attn = jnp.broadcast_to(attn, (B, 1, T, T))
        for k in range(self.n_layers):
            h = _EncoderLayer(
                self.d_model, self.n_heads, self.ff_dim, self.activation, self.dropout, decode=self.decode,
                name=f"layer_{k}", **kw
            )(h, attn, deterministic)
        h = nn.LayerNorm(name="ln_out", **kw)(h)
        for k, w in enumerate(self.mlp):
            h = act(nn.Dense(w, name=f"mlp_{k}", **kw)(h))
            h = nn.Dropout(self.dropout)(h, deterministic=deterministic)
        return nn.Dense(self.n_out, name="out", **kw)(h)


def init_cache(model: TransformerNet, n_in: int, batch_size: int, max_len: int) -> dict:
    """Empty streaming cache for ``batch_size`` streams of up to ``max_len`` samples (a pytree of arrays: keys and
    values of every layer ``(batch_size, max_len, n_heads, d_model / n_heads)``, the positional table, the next
    position). No parameters are needed; ``n_in`` is the input width."""
    if int(max_len) < 1 or int(batch_size) < 1:
        raise ValueError(f"batch_size and max_len must be >= 1, got {batch_size}, {max_len}")
    dec = model.clone(decode=True, dropout=0.0)
    x = jax.ShapeDtypeStruct((int(batch_size), int(max_len), int(n_in)), model.dtype)
    shapes = jax.eval_shape(dec.init, jax.random.key(0), x)["cache"]  # no parameters are made
    table = sinusoidal_encoding(int(max_len), model.d_model)

    def fill(path, leaf):
        return jnp.asarray(table, leaf.dtype) if path[-1].key == "pe" else jnp.zeros(leaf.shape, leaf.dtype)

    return jax.tree_util.tree_map_with_path(fill, shapes)


def grow_cache(cache: dict, max_len: int) -> dict:
    """The same streams in a cache of ``max_len`` samples: the cached keys and values copied into the first slots
    (the rest zero, masked as in a fresh cache), the positional table recomputed, the positions kept. Same results
    as replaying every sample into an empty cache of that length, without the replay. Works on caches with any
    leading axes (e.g. one per ensemble member); ``max_len`` must not be below the current length."""
    def grow(path, leaf):
        name = path[-1].key
        if name in ("cached_key", "cached_value"):  # (..., L, heads, d_head)
            extra = int(max_len) - leaf.shape[-3]
            if extra < 0:
                raise ValueError(f"max_len {max_len} is below the cache's length {leaf.shape[-3]}")
            return jnp.pad(leaf, [(0, 0)] * (leaf.ndim - 3) + [(0, extra), (0, 0), (0, 0)])
        if name == "pe":  # (..., L, d_model)
            table = jnp.asarray(sinusoidal_encoding(int(max_len), leaf.shape[-1]), leaf.dtype)
            return jnp.broadcast_to(table, leaf.shape[:-2] + table.shape)
        return leaf

    return jax.tree_util.tree_map_with_path(grow, cache)


def stream_step(model: TransformerNet, params: dict, cache: dict, x_t: jax.Array) -> tuple[dict, jax.Array]:
    """One sample per stream: x_t (B, n_in) → (new cache, y_t (B, n_out)), y_t = row t of ``model.apply(params,
    x)`` for the samples so far. ``params``: the variables ``model.init`` returned ({"params": ...}). Pure and
    jittable; the caller keeps t below the cache's ``max_len`` (:func:`init_cache`)."""
    dec = model.clone(decode=True, dropout=0.0)
    y, mut = dec.apply({**params, "cache": cache}, jnp.asarray(x_t)[:, None, :], mutable=["cache"])
    return mut["cache"], y[:, 0]
