"""LSTM receiver-trajectory predictor (handover paper, Sec. III-D, Fig. 2 top).

    p (B, T, n_in) ─► Dense(hidden) + act ─► LSTM₁ ─► LSTM₂ ─► LSTM₃ ─► (+ LSTM₁ input) ─► MLP ─► (B, T, n_out)

The network predicts after every sample, so one pass over a padded sequence yields the prediction for every
prefix. Padding must sit at the end of a sequence (the LSTM is causal, so padded steps never change the
predictions of the valid ones).

Speed (measured on XLA:CPU, see ``experiments/bench_train.py`` and BENCHMARKS.md): the four gates are one
fused matmul per step, ``[x_t, h_{t−1}] · [W_x; W_h]``, and the backward pass is hand-written
(:func:`lstm_layer`, a ``custom_vjp``): one reverse scan whose step does one matmul for ``∂[x_t, h_{t−1}]``
and accumulates ``∂W`` in the carry, with nothing recomputed. Hoisting the input projections of all steps
and the weight gradients into large matmuls outside the scans (the cuDNN schedule, ``hoist=True``) measured
1.4× slower on XLA:CPU, which runs the (B·T)-row contractions far less efficiently than per-step ones that
stay in cache, but it is the faster schedule on GPUs; ``hoist="auto"`` (the default) picks per backend.
``fused=True`` runs each layer's recurrence as one persistent Pallas kernel per direction
(:mod:`jaxho.models.lstm_fused`). ``wavefront=True`` runs the stacked layers as one skewed scan instead
(:func:`lstm_stack`: step s runs layer l at time s − l, T + L − 1 steps instead of L·T); ``"auto"`` (the
default) takes it on GPUs/TPUs for batches of up to :data:`WAVEFRONT_MAX_BATCH` sequences, where it is faster.
``matmul_dtype="bfloat16"`` (mixed precision) runs the matmuls on bf16 units (AMX / AVX512-BF16, GPU tensor
cores) with float32 accumulation.

Streaming: :meth:`LSTMNet.init_carry` and :meth:`LSTMNet.step` run the same network one sample at a time with
O(1) work per sample; ``step`` reproduces ``__call__`` row by row. :meth:`LSTMNet.prime` moves the recurrent
half of the next step's work (h W_h for every layer) off the sample-to-prediction path.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Sequence

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

__all__ = ["LSTMCarry", "LSTMNet", "lstm_layer", "lstm_stack", "ACTIVATIONS"]

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "relu": nn.relu,
    "tanh": jnp.tanh,
    "gelu": nn.gelu,
    "silu": nn.silu,
    "elu": nn.elu,
}


def _activation(name: str) -> Callable[[jax.Array], jax.Array]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {name!r}")
    return ACTIVATIONS[name]


@flax.struct.dataclass
class LSTMCarry:
    """Streaming state of :class:`LSTMNet`: hidden and cell state of every layer.

    h, c: (n_layers, B, hidden).
    zh:   None, or (n_layers, B, 4·hidden) — the recurrent half of the next step's gate pre-activations,
          h W_h + b, filled in ahead of the next sample by :meth:`LSTMNet.prime`.
    """

    h: jax.Array
    c: jax.Array
    zh: jax.Array | None = None


# ----------------------------------------------------------------------------------------------------------
# One LSTM layer over a whole sequence, with a hand-written backward pass.
# Gate order i, f, g, o (PyTorch's), fused: z = x W_x + h W_h + b, z: (B, 4H).
# ----------------------------------------------------------------------------------------------------------


def _gates(z: jax.Array, c: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """z: (..., B, 4H) pre-activations, c: (..., B, H) previous cell → (h, c_new, activated gates (..., 4H))."""
    H = c.shape[-1]
    i = jax.nn.sigmoid(z[..., :H])
    f = jax.nn.sigmoid(z[..., H : 2 * H])
    g = jnp.tanh(z[..., 2 * H : 3 * H])
    o = jax.nn.sigmoid(z[..., 3 * H :])
    c_new = f * c + i * g
    h = o * jnp.tanh(c_new)
    return h, c_new, jnp.concatenate([i, f, g, o], axis=-1)


def _ein(spec: str, a: jax.Array, b: jax.Array, mm: str | None) -> jax.Array:
    """einsum in the operands' dtype, or with ``mm`` (e.g. "bfloat16") operands and a float32 result."""
    if mm is None:
        return jnp.einsum(spec, a, b)
    return jnp.einsum(spec, a.astype(mm), b.astype(mm), preferred_element_type=jnp.float32)


def _recurrence(w, b, xs, h0, c0, unroll, mm=None, keep=False, hoist=False):
    """Forward scan. w: (d + H, 4H) = [W_x; W_h], xs: (T, B, d) → hs (T, B, H) [, cs (T, B, H), acts (T, B, 4H)].

    Per step (``hoist=False``) one fused matmul, z_t = [x_t, h_{t−1}] · [W_x; W_h] + b; with ``hoist=True`` the
    input projections of all steps are one (T·B, d) matmul before the scan and a step does only h_{t−1} · W_h.
    """
    d = xs.shape[-1]
    w_mm = w if mm is None else w.astype(mm)
    if hoist:
        zx = _ein("tbd,dk->tbk", xs, w_mm[:d], mm) + b  # (T, B, 4H)
        w_h = w_mm[d:]

        def body(carry, zx_t):
            h, c = carry
            h, c, act = _gates(zx_t + _ein("bh,hk->bk", h, w_h, mm), c)
            h, c = h.astype(h0.dtype), c.astype(c0.dtype)  # float32 gates of bf16 matmuls → the carry's dtype
            return (h, c), ((h, c, act) if keep else h)

        _, out = jax.lax.scan(body, (h0, c0), zx, unroll=unroll)
        return out

    def body(carry, x_t):
        h, c = carry
        z = _ein("bd,dk->bk", jnp.concatenate([x_t, h], axis=-1), w_mm, mm) + b
        h, c, act = _gates(z, c)
        h, c = h.astype(h0.dtype), c.astype(c0.dtype)
        return (h, c), ((h, c, act) if keep else h)

    _, out = jax.lax.scan(body, (h0, c0), xs, unroll=unroll)
    return out


#: Scan unroll that ``unroll="auto"`` takes on accelerators (on an H100 it made a B = 256 train step 1.2× faster;
#: on CPU unrolling did not help, so "auto" is 1 there). See BENCHMARKS.md, "Training step".
ACCEL_UNROLL = 5


def _resolve_unroll(unroll: int | str) -> int:
    if unroll == "auto":
        return 1 if jax.default_backend() == "cpu" else ACCEL_UNROLL
    return int(unroll)


def _per_backend(flag: bool | str) -> bool:
    """A schedule switch (``hoist``): ``"auto"`` → on for accelerators (GPU, TPU), off on CPU (per-step ∂W
    measured 1.4× faster there)."""
    if flag == "auto":
        return jax.default_backend() != "cpu"
    return bool(flag)


#: Largest batch for which ``wavefront="auto"`` takes the wavefront stack on accelerators. On an H200 (train
#: step, T = 45, hidden 256, 3 layers) it was 1.15-1.24× / 1.06× faster than layer after layer at B = 256 / 1024 and
#: 0.97× / 0.85× at 2048 / 4096, where the three layers' matmuls no longer gain from being one batched call;
#: on CPU layer after layer is faster at every size measured. See BENCHMARKS.md, "Wavefront stack".
WAVEFRONT_MAX_BATCH = 1024

#: Smallest batch for which ``fused="auto"`` takes the Pallas kernel on GPUs (bf16 matmuls); it comes before the
#: wavefront. Train step on an H100 (T 45, hidden 256, bf16 matmuls), kernel against the wavefront: 7.3 vs 4.0 ms
#: at B 256, 7.3 vs 5.2 at 512, 8.1 vs 7.7 at 768, 7.4 / 7.9 vs 8.1 / 8.2 at 1024 (two runs), 9.3 vs 15.1 at 2048:
#: the kernel's time hardly grows with the batch until its programs fill the GPU. See BENCHMARKS.md.
FUSED_MIN_BATCH = 1024


def _use_fused(flag: bool | str, batch: int, backend: str | None = None, matmul_dtype: str | None = "bfloat16",
               hidden: int = 256) -> bool:
    """``fused`` switch: ``"auto"`` → the Pallas LSTM kernel on GPUs for batches of :data:`FUSED_MIN_BATCH` or
    more with bf16 matmuls (in float32 the kernel is 5–6× slower than the XLA scan: 118 vs 20 ms per train step
    at B 4096 on an H200) and a hidden width its tiles take (:func:`jaxho.models.lstm_fused.supports`)."""
    if flag == "auto":
        from jaxho.models.lstm_fused import supports  # it builds on this module's helpers

        backend = jax.default_backend() if backend is None else backend
        return (backend == "gpu" and batch >= FUSED_MIN_BATCH and matmul_dtype == "bfloat16"
                and supports(hidden))
    return bool(flag)


def _use_wavefront(flag: bool | str, batch: int, backend: str | None = None) -> bool:
    """``wavefront`` switch: ``"auto"`` → on for accelerators at ``batch`` ≤ :data:`WAVEFRONT_MAX_BATCH`."""
    if flag == "auto":
        backend = jax.default_backend() if backend is None else backend
        return backend != "cpu" and batch <= WAVEFRONT_MAX_BATCH
    return bool(flag)


@functools.partial(jax.custom_vjp, nondiff_argnums=(6, 7, 8))
def lstm_layer(w_x, w_h, b, xs, h0, c0, unroll=1, mm=None, hoist="auto"):
    """One LSTM layer over a time-major sequence.

    w_x: (d, 4H), w_h: (H, 4H), b: (4H,), xs: (T, B, d), h0, c0: (B, H) → hs: (T, B, H).
    Gates i, f, g, o; c_t = σ(f)·c_{t−1} + σ(i)·tanh(g), h_t = σ(o)·tanh(c_t).
    unroll: scan unroll, or "auto" (1 on CPU, :data:`ACCEL_UNROLL` on GPU/TPU).
    mm: None (matmuls in the input dtype) or a dtype name such as "bfloat16" for mixed precision: matmul
    operands in ``mm``, float32 accumulation, gates and cell state in float32.
    hoist: True — input projections and all weight gradients as large (T·B)-row matmuls outside the scans
    (the cuDNN schedule; faster on GPUs); False — one fused matmul per step and ∂W accumulated in the reverse
    scan (faster on XLA:CPU); "auto" (default) picks by backend. Same values to rounding either way.
    """
    return _recurrence(jnp.concatenate([w_x, w_h], axis=0), b, xs, h0, c0, _resolve_unroll(unroll), mm,
                       hoist=_per_backend(hoist))


def _lstm_fwd(w_x, w_h, b, xs, h0, c0, unroll, mm, hoist):
    w = jnp.concatenate([w_x, w_h], axis=0)
    hs, cs, acts = _recurrence(w, b, xs, h0, c0, _resolve_unroll(unroll), mm, keep=True, hoist=_per_backend(hoist))
    return hs, (w, xs, h0, c0, hs, cs, acts)


def _dz(dh, dc_next, act, c, cp, H):
    """Gate-preactivation gradient of one step: ∂h_t (total), ∂c_{t+1} path, activated gates, c_t, c_{t−1}."""
    i, f, g, o = act[..., :H], act[..., H : 2 * H], act[..., 2 * H : 3 * H], act[..., 3 * H :]
    tc = jnp.tanh(c)
    dc = dc_next + dh * o * (1.0 - tc * tc)
    dz = jnp.concatenate(
        [
            dc * g * i * (1.0 - i),
            dc * cp * f * (1.0 - f),
            dc * i * (1.0 - g * g),
            dh * tc * o * (1.0 - o),
        ],
        axis=-1,
    )  # (..., B, 4H)
    return dz, dc * f


def _lstm_bwd(unroll, mm, hoist, res, d_hs):
    """Reverse scan. Per-step schedule: carry (∂h, ∂c, ∂W), one matmul for ∂[x_t, h_{t−1}] and one for ∂W per
    step. Hoisted schedule: carry (∂h, ∂c), one ∂h_{t−1} matmul per step, ∂z of all steps stacked, then ∂W_x,
    ∂W_h and ∂x as three large contractions over T·B rows."""
    w, xs, h0, c0, hs, cs, acts = res
    H, d = h0.shape[-1], xs.shape[-1]
    unroll = _resolve_unroll(unroll)
    c_prev = jnp.concatenate([c0[None], cs[:-1]], axis=0)  # (T, B, H)
    h_prev = jnp.concatenate([h0[None], hs[:-1]], axis=0)  # (T, B, H)
    w_t = w.T if mm is None else w.T.astype(mm)  # (4H, d + H)
    zeros = jnp.zeros_like(h0)

    if _per_backend(hoist):
        w_h_t = w_t[:, d:]  # (4H, H)

        def body_h(carry, inp):
            dh_next, dc_next = carry
            dh_out, act, c, cp = inp
            dz, dc = _dz(dh_out + dh_next, dc_next, act, c, cp, H)
            # stacked in the matmul dtype: the contractions below read it in that dtype anyway (half the bytes)
            return ((_ein("bk,kh->bh", dz, w_h_t, mm).astype(dh_next.dtype), dc.astype(dc_next.dtype)),
                    (dz if mm is None else dz.astype(mm)))

        (dh0, dc0), dzs = jax.lax.scan(body_h, (zeros, zeros), (d_hs, acts, cs, c_prev), reverse=True, unroll=unroll)
        dw_x = _ein("tbd,tbk->dk", xs, dzs, mm)
        dw_h = _ein("tbh,tbk->hk", h_prev, dzs, mm)
        d_xs = _ein("tbk,kd->tbd", dzs, w_t[:, :d], mm)
        db = jnp.sum(dzs, axis=(0, 1), dtype=jnp.promote_types(dzs.dtype, jnp.float32))  # f64 stays f64
        return dw_x.astype(w.dtype), dw_h.astype(w.dtype), db.astype(w.dtype), d_xs.astype(xs.dtype), dh0, dc0

    if mm is None:
        xh = (xs, h_prev)  # per step: ∂W += [x_t, h_{t−1}]ᵀ ∂z_t
        def dw_step(xh_t, dz):
            return _ein("bd,bk->dk", jnp.concatenate(xh_t, axis=-1), dz, None)
    else:
        # mixed precision: XLA:CPU runs the bf16 contraction over the batch (lhs contracted on its major axis)
        # ~7× slower than the same product with the lhs stored (d + H, B); one transpose of all steps before
        # the scan (T, d + H, B) makes every per-step ∂W product that fast form (measured: three layers forward +
        # backward 1.37× faster; float32 runs all forms at one speed, so it keeps the plain one)
        xh = jnp.swapaxes(jnp.concatenate([xs, h_prev], axis=-1).astype(mm), 1, 2)  # (T, d + H, B)
        def dw_step(xh_t, dz):
            return jnp.dot(xh_t, dz.astype(mm), preferred_element_type=jnp.float32)

    def body(carry, inp):
        dh_next, dc_next, dw = carry
        dh_out, act, c, cp, xh_t = inp
        dz, dc = _dz(dh_out + dh_next, dc_next, act, c, cp, H)
        dw = dw + dw_step(xh_t, dz)
        dxh = _ein("bk,kd->bd", dz, w_t, mm).astype(dh_next.dtype)  # (B, d + H)
        return (dxh[:, d:], dc.astype(dc_next.dtype), dw), (dxh[:, :d], jnp.sum(dz, axis=0))

    carry0 = (zeros, zeros, jnp.zeros(w.shape, jnp.result_type(w, jnp.float32)))
    (dh0, dc0, dw), (d_xs, d_bs) = jax.lax.scan(
        body, carry0, (d_hs, acts, cs, c_prev, xh), reverse=True, unroll=unroll
    )
    dw = dw.astype(w.dtype)
    return dw[:d], dw[d:], jnp.sum(d_bs, axis=0), d_xs.astype(xs.dtype), dh0, dc0


lstm_layer.defvjp(_lstm_fwd, _lstm_bwd)


# ----------------------------------------------------------------------------------------------------------
# A stack of L equal-width layers in one skewed ("wavefront") scan: step s runs layer l at time s − l, so the
# L layers' matmuls of a step are one batched matmul and the scans take T + L − 1 steps instead of L·T.
# ----------------------------------------------------------------------------------------------------------


def _stack_recurrence(w, b, xs, unroll, mm=None, keep=False):
    """Forward wavefront scan. w: (L, 2H, 4H) = [W_x; W_h] per layer, b: (L, 4H), xs: (T, B, H) →
    last layer's hs (T, B, H) [, per step s = 0..T+L−2 all layers' h, c (S, L, B, H) and acts (S, L, B, 4H)].
    Zero initial state; a layer's state stays zero until its first step (s = l)."""
    L = w.shape[0]
    T, B, H = xs.shape
    dt = jnp.result_type(xs, w, b)
    xs_p = jnp.concatenate([xs.astype(dt), jnp.zeros((L - 1, B, H), dt)], axis=0)  # (S, B, H)
    w_mm = w if mm is None else w.astype(mm)
    first = jnp.arange(L)[:, None, None]
    zero = jnp.zeros((L, B, H), dt)

    def body(carry, inp):
        h, c = carry  # (L, B, H): layer l after time s − 1 − l
        x0, s = inp
        xh = jnp.concatenate([jnp.concatenate([x0[None], h[:-1]], axis=0), h], axis=-1)  # (L, B, 2H)
        z = (_ein("lbk,lkn->lbn", xh, w_mm, mm) + b[:, None]).astype(dt)
        h_new, c_new, act = _gates(z, c)
        on = s >= first
        h_new, c_new = jnp.where(on, h_new, zero), jnp.where(on, c_new, zero)
        return (h_new, c_new), ((h_new, c_new, act) if keep else h_new[-1])

    _, out = jax.lax.scan(body, (zero, zero), (xs_p, jnp.arange(T + L - 1)), unroll=unroll)
    if keep:
        return (out[0][L - 1 :, L - 1],) + out
    return out[L - 1 :]


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5))
def lstm_stack(w, b, xs, unroll=1, mm=None, hoist="auto"):
    """L stacked LSTM layers of equal width (layer l + 1 reads layer l's h), zero initial state, one wavefront
    scan: step s runs layer l at time s − l, so a step's L matmuls are one batched matmul and the scan has
    T + L − 1 steps instead of the L·T of layer after layer — fewer, larger steps for accelerators, where a
    step's fixed cost dominates. Same values as :func:`lstm_layer` applied L times (to rounding).

    w: (L, 2H, 4H) = [W_x; W_h] of each layer, b: (L, 4H), xs: (T, B, H) → last layer's hs (T, B, H).
    unroll, mm: as in :func:`lstm_layer`. The backward pass is a reverse wavefront scan; ``hoist`` picks how it
    forms ∂W, as in :func:`lstm_layer`: True — ∂z of every step stacked, then one batched contraction over the
    steps and the batch; False — accumulated in the scan's carry, one batched product per step.
    """
    return _stack_recurrence(w, b, xs, _resolve_unroll(unroll), mm)


def _stack_fwd(w, b, xs, unroll, mm, hoist):
    hs, h_all, c_all, acts = _stack_recurrence(w, b, xs, _resolve_unroll(unroll), mm, keep=True)
    return hs, (w, b, xs, h_all, c_all, acts)


def _stack_bwd(unroll, mm, hoist, res, d_hs):
    w, b, xs, h_all, c_all, acts = res
    L, S = w.shape[0], h_all.shape[0]
    T, B, H = xs.shape
    dt = h_all.dtype
    zero1 = jnp.zeros((1, L, B, H), dt)
    h_prev = jnp.concatenate([zero1, h_all[:-1]], axis=0)  # (S, L, B, H): each layer's h_{t−1}
    c_prev = jnp.concatenate([zero1, c_all[:-1]], axis=0)
    d_last = jnp.concatenate([jnp.zeros((L - 1, B, H), dt), d_hs.astype(dt)], axis=0)  # (S, B, H)
    w_t = jnp.swapaxes(w, 1, 2)
    w_t = w_t if mm is None else w_t.astype(mm)  # (L, 4H, 2H)
    layer = jnp.arange(L)[:, None, None]
    op = dt if mm is None else mm  # the ∂W products read their operands in the matmul dtype: build them in it
    xs_p = jnp.concatenate([xs.astype(op), jnp.zeros((L - 1, B, H), op)], axis=0)
    hp = h_prev.astype(op)
    xh = jnp.concatenate([jnp.concatenate([xs_p[:, None], hp[:, :-1]], axis=1), hp], axis=-1)  # (S, L, B, 2H)
    hoisted = _per_backend(hoist)
    if not hoisted and mm is not None:  # per-step bf16 ∂W with the lhs stored (2H, B): XLA:CPU's fast form
        xh = jnp.swapaxes(xh, 2, 3)  # (S, L, 2H, B)

    def dz_step(dh, dc, d_last_s, act, c, cp, s):
        dz, dc = _dz(dh.at[-1].add(d_last_s), dc, act, c, cp, H)
        valid = (s - layer >= 0) & (s - layer < T)  # cells outside 0 ≤ t < T were masked in the forward
        dz, dc = jnp.where(valid, dz, 0.0), jnp.where(valid, dc, 0.0)
        dxh = _ein("lbn,lnk->lbk", dz, w_t, mm).astype(dt)  # (L, B, 2H)
        dx, dh_rec = dxh[..., :H], dxh[..., H:]
        # step s − 1 runs layer l at time t − 1: its h feeds layer l's recurrence at t and layer l + 1's input
        dh = dh_rec + jnp.concatenate([dx[1:], jnp.zeros((1, B, H), dt)], axis=0)
        return dz, dh, dc, dx[0]

    zeros = jnp.zeros((L, B, H), dt)
    scan_in = (d_last, acts, c_all, c_prev, jnp.arange(S))
    if hoisted:  # stack ∂z of every step, then one batched contraction for ∂W
        def body(carry, inp):
            dz, dh, dc, dx0 = dz_step(*carry, *inp)
            return (dh, dc), ((dz if mm is None else dz.astype(mm)), dx0)

        _, (dzs, dx0) = jax.lax.scan(body, (zeros, zeros), scan_in, reverse=True, unroll=_resolve_unroll(unroll))
        dw = _ein("slbk,slbn->lkn", xh, dzs, mm)
        db = jnp.sum(dzs, axis=(0, 2), dtype=jnp.promote_types(dzs.dtype, jnp.float32))  # f64 stays f64
    else:  # ∂W accumulated in the carry, one batched product per step
        def body(carry, inp):
            dh, dc, dw = carry
            dz, dh, dc, dx0 = dz_step(dh, dc, *inp[:-1])
            if mm is None:
                step_dw = jnp.einsum("lbk,lbn->lkn", inp[-1], dz)
            else:
                step_dw = jnp.matmul(inp[-1], dz.astype(mm), preferred_element_type=jnp.float32)
            dw = dw + step_dw.astype(dw.dtype)
            return (dh, dc, dw), (jnp.sum(dz, axis=1), dx0)

        carry0 = (zeros, zeros, jnp.zeros(w.shape, jnp.result_type(w, jnp.float32)))
        (_, _, dw), (dbs, dx0) = jax.lax.scan(body, carry0, scan_in + (xh,), reverse=True,
                                              unroll=_resolve_unroll(unroll))
        db = jnp.sum(dbs, axis=0)
    return dw.astype(w.dtype), db.astype(b.dtype), dx0[:T].astype(xs.dtype)


lstm_stack.defvjp(_stack_fwd, _stack_bwd)


# ----------------------------------------------------------------------------------------------------------
# Flax modules
# ----------------------------------------------------------------------------------------------------------


class _LSTMLayer(nn.Module):
    """Parameters of one fused LSTM layer (input width ``d_in``); called on a whole sequence."""

    hidden: int
    d_in: int
    dtype: Any = jnp.float32
    param_dtype: Any = jnp.float32
    unroll: int | str = "auto"
    matmul_dtype: str | None = None
    hoist: bool | str = "auto"

    def setup(self):
        H = self.hidden

        def bias_init(key, shape, dtype):  # forget-gate bias 1 (Jozefowicz et al. 2015)
            return jnp.zeros(shape, dtype).at[H : 2 * H].set(1.0)

        self.w_x = self.param("w_x", nn.initializers.lecun_normal(), (self.d_in, 4 * H), self.param_dtype)
        self.w_h = self.param("w_h", nn.initializers.orthogonal(column_axis=-1), (H, 4 * H), self.param_dtype)
        self.b = self.param("b", bias_init, (4 * H,), self.param_dtype)

    def weights(self) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(w_x (d_in, 4H), w_h (H, 4H), b (4H,)) in the compute dtype."""
        return (
            jnp.asarray(self.w_x, self.dtype),
            jnp.asarray(self.w_h, self.dtype),
            jnp.asarray(self.b, self.dtype),
        )

    def __call__(self, xs: jax.Array, h0: jax.Array, c0: jax.Array, fused: bool = False) -> jax.Array:
        """xs: (T, B, d_in) time-major, h0, c0: (B, H) → hs (T, B, H). ``fused``: the Pallas kernel
        (:func:`jaxho.models.lstm_fused.lstm_layer_fused`; in its interpreter off GPUs, for tests)."""
        w_x, w_h, b = self.weights()
        if fused:
            from jaxho.models.lstm_fused import lstm_layer_fused  # it builds on this module's helpers

            return lstm_layer_fused(w_x, w_h, b, xs, h0, c0, self.matmul_dtype,
                                    interpret=jax.default_backend() != "gpu")
        return lstm_layer(w_x, w_h, b, xs, h0, c0, self.unroll, self.matmul_dtype, self.hoist)

    def cell(self, h: jax.Array, c: jax.Array, x: jax.Array, zh: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
        """One step: h, c (B, H), x (B, d_in) → (h, c). ``zh`` (B, 4H): :meth:`recurrent` of ``h``, if known."""
        w_x, _, _ = self.weights()
        if zh is None:
            zh = self.recurrent(h)
        h2, c2, _ = _gates(_ein("bd,dk->bk", x, w_x, self.matmul_dtype) + zh, c)
        return h2.astype(h.dtype), c2.astype(c.dtype)  # the carry keeps its dtype (bf16 with bf16 matmuls too)

    def recurrent(self, h: jax.Array) -> jax.Array:
        """h W_h + b: (B, H) → (B, 4H), the part of a step's pre-activations that needs no new input."""
        _, w_h, b = self.weights()
        return _ein("bh,hk->bk", h, w_h, self.matmul_dtype) + b


class LSTMNet(nn.Module):
    """Fig. 2 (top): Dense + act → ``n_layers`` stacked LSTMs with a residual around them → MLP → n_out.

    Attributes:
      n_out: outputs m (84 for abs/rel DMP parameters + β, s; 164 for separate arms).
      hidden: width of the input layer and of every LSTM (the residual needs them equal).
      n_layers: stacked LSTM layers.
      mlp: hidden widths of the output MLP (each followed by ``activation``); the last layer is linear.
      activation: name in :data:`ACTIVATIONS`.
      dropout: rate on the LSTM output (before the residual) and between MLP layers; 0 disables it.
      unroll: ``lax.scan`` unroll of the recurrence (a compile-time/speed trade-off; same results), or "auto".
      matmul_dtype: None (matmuls in ``dtype``) or "bfloat16": mixed precision — LSTM matmul operands in
        bfloat16 with float32 accumulation, gates, cell state, parameters and everything else in float32
        (several times faster on CPUs with AMX/AVX512-BF16 and on GPUs; see BENCHMARKS.md).
      hoist: LSTM schedule (see :func:`lstm_layer`): "auto" (per backend), True (cuDNN-style, GPUs) or False.
      wavefront: run the stacked layers as one skewed scan (:func:`lstm_stack`; T + L − 1 steps instead of
        L·T, same values) instead of layer after layer; "auto" (default) picks it on accelerators for batches
        up to :data:`WAVEFRONT_MAX_BATCH`. With it ``hoist`` only picks how the backward pass forms ∂W (the
        layers' inputs are known only one step ahead).
      fused: run each layer's recurrence as one Pallas kernel per direction
        (:func:`jaxho.models.lstm_fused.lstm_layer_fused`; the layers' input projections and weight gradients
        stay XLA matmuls); "auto" (default) takes it on GPUs from :data:`FUSED_MIN_BATCH` on with bf16
        ``matmul_dtype`` and a hidden width its tiles take (the train step at B 4096 on an H100: 0.98–1.09×
        cuDNN's bf16 step over four runs, BENCHMARKS.md); True always — on GPUs it compiles through Triton, elsewhere it runs
        in the Pallas interpreter (slow: for tests); False never. Same values either way (tested; with bf16
        matmuls the kernel stores its gates and input projections in bf16, so there to bf16 rounding).
      dtype / param_dtype: compute and parameter dtypes (float32 by default, also with jax_enable_x64).

    ``__call__(x, mask=None, deterministic=True)``: x (B, T, n_in) → (B, T, n_out); row t depends on samples
    0..t only. ``mask`` (B, T) is accepted for interface parity with :class:`TransformerNet` and ignored
    (padding must be at the end).
    """

    n_out: int
    hidden: int = 256
    n_layers: int = 3
    mlp: Sequence[int] = (256,)
    activation: str = "relu"
    dropout: float = 0.0
    unroll: int | str = "auto"
    matmul_dtype: str | None = None
    hoist: bool | str = "auto"
    wavefront: bool | str = "auto"
    fused: bool | str = "auto"
    dtype: Any = jnp.float32
    param_dtype: Any = jnp.float32

    def setup(self):
        kw = dict(dtype=self.dtype, param_dtype=self.param_dtype)
        self.embed = nn.Dense(self.hidden, name="embed", **kw)
        self.layers = [
            _LSTMLayer(self.hidden, self.hidden, unroll=self.unroll, matmul_dtype=self.matmul_dtype,
                       hoist=self.hoist, name=f"lstm_{k}", **kw)
            for k in range(self.n_layers)
        ]
        self.head_hidden = [nn.Dense(w, name=f"mlp_{k}", **kw) for k, w in enumerate(self.mlp)]
        self.head_out = nn.Dense(self.n_out, name="out", **kw)
        self.drop = nn.Dropout(self.dropout)

    def _head(self, y: jax.Array, deterministic: bool) -> jax.Array:
        act = _activation(self.activation)
        for layer in self.head_hidden:
            y = act(layer(y))
            if self.dropout > 0:
                y = self.drop(y, deterministic=deterministic)
        return self.head_out(y)

    def __call__(self, x: jax.Array, mask: jax.Array | None = None, deterministic: bool = True) -> jax.Array:
        """x: (B, T, n_in) → (B, T, n_out)."""
        del mask
        x = jnp.asarray(x, self.dtype)
        B = x.shape[0]
        act = _activation(self.activation)
        # The scans run time-major. Without dropout the whole net does: only the (B, T, n_in) input and the
        # (T, B, n_out) output are transposed, not the (B, T, H) activations and their gradients (~7 % of a GPU
        # train step at B 4096). With dropout the masks are drawn batch-major as they always were, so a seed
        # still gives the same training run.
        time_major = deterministic or self.dropout == 0
        if time_major:
            u = act(self.embed(jnp.swapaxes(x, 0, 1)))  # (T, B, H)
            hs = u
        else:
            u = act(self.embed(x))  # (B, T, H)
            hs = jnp.swapaxes(u, 0, 1)  # (T, B, H) time-major for the scans
        fused = _use_fused(self.fused, B, matmul_dtype=self.matmul_dtype, hidden=self.hidden)
        if not fused and _use_wavefront(self.wavefront, B) and self.layers:
            wxs, whs, bs = zip(*(layer.weights() for layer in self.layers))
            w = jnp.stack([jnp.concatenate([wx, wh], axis=0) for wx, wh in zip(wxs, whs)])  # (L, 2H, 4H)
            hs = lstm_stack(w, jnp.stack(bs), hs, self.unroll, self.matmul_dtype, self.hoist)
        else:
            zero = jnp.zeros((B, self.hidden), self.dtype)
            for layer in self.layers:
                hs = layer(hs, zero, zero, fused)
        if time_major:  # residual: last LSTM output + first LSTM input
            return jnp.swapaxes(self._head(hs + u, deterministic), 0, 1)
        y = self.drop(jnp.swapaxes(hs, 0, 1), deterministic=deterministic)
        return self._head(y + u, deterministic)

    # ----- streaming -----

    def init_carry(self, batch_size: int) -> LSTMCarry:
        """Zero state for ``batch_size`` streams (no parameters needed)."""
        z = jnp.zeros((self.n_layers, batch_size, self.hidden), self.dtype)
        return LSTMCarry(h=z, c=z)

    def step(self, carry: LSTMCarry, x_t: jax.Array) -> tuple[LSTMCarry, jax.Array]:
        """One sample: x_t (B, n_in) → (new carry, y_t (B, n_out)); equals row t of ``__call__``.

        Call as ``model.apply(params, carry, x_t, method=LSTMNet.step)``. If ``carry.zh`` is set (by
        :meth:`prime`), the recurrent matmuls are already done and the step does only the input path — half the
        weights — so the prediction is ready sooner; the returned carry has ``zh=None``.
        """
        x_t = jnp.asarray(x_t, self.dtype)
        act = _activation(self.activation)
        u = act(self.embed(x_t))  # (B, H)
        h_in = u
        hs, cs = [], []
        for k, layer in enumerate(self.layers):
            h, c = layer.cell(carry.h[k], carry.c[k], h_in, None if carry.zh is None else carry.zh[k])
            hs.append(h)
            cs.append(c)
            h_in = h
        y = self._head(h_in + u, deterministic=True)
        return LSTMCarry(h=jnp.stack(hs), c=jnp.stack(cs)), y

    def prime(self, carry: LSTMCarry) -> LSTMCarry:
        """The carry with ``zh`` = h W_h + b of every layer: the work of the next :meth:`step` that does not
        depend on its sample. A real-time loop calls it right after publishing a prediction (JAX dispatches it
        asynchronously), so the next sample's latency covers only the input path. Same results as an unprimed
        step to float rounding. Call as ``model.apply(params, carry, method=LSTMNet.prime)``.
        """
        zh = jnp.stack([layer.recurrent(carry.h[k]) for k, layer in enumerate(self.layers)])
        return carry.replace(zh=zh)
