"""A fused LSTM layer for GPUs: the whole recurrence of a batch tile in one Pallas (Triton) kernel.

Same equations, gate order and mixed-precision contract as :func:`jaxho.models.lstm.lstm_layer` with
``hoist=True`` (the cuDNN schedule), but the per-step work that XLA runs as a scan of separate launches — the
recurrent matmul h_{t−1} W_h, the gate nonlinearities and the cell update, forward and backward — is one
*persistent* kernel per direction: a program owns ``block_b`` sequences for all T steps and keeps h and c in
registers, because sequences are independent in time. Everything that is not sequential stays in XLA as large
matmuls over T·B rows: the input projections before the forward kernel, ∂W = [∂W_x; ∂W_h] and ∂x after the
backward one (∂b, the sum of ∂z, comes out of the backward kernel).

    forward kernel:  zx (T, B, 4H) = x W_x + b, W_h (H, 4H), h0, c0 (B, H) → hs, cs (T, B, H), gates (T, B, 4H)
    backward kernel: ∂hs (T, B, H), gates, cs, W_hᵀ (4H, H), c0 → ∂z (T, B, 4H), ∂h0, ∂c0 (B, H), Σ ∂z (4H,)

Inside a program the hidden units are split into ``H / block_h`` column chunks, so the recurrent matmul is a
static grid of (block_b × block_h)·(block_h × block_h) tensor-core products whose operands are registers (h)
and W_h tiles read from L2 each step; no chunk needs another program's data and no barrier is needed.

With bf16 matmuls the (T, B, 4H) tensors that pass between the kernels and XLA — the input projections zx and
the activated gates kept for the backward pass — and the cell states kept for it are *stored* in bfloat16 (each
is rounded once when written; every sum, gate and cell update inside the kernels stays in the compute dtype), as
cuDNN under autocast stores them; that halves the layer's largest memory traffic. ``store`` overrides it
(``"float32"``: the full-precision storage of before).

Constraints (checked): ``block_b`` and ``block_h`` powers of two ≥ 16, ``block_h`` divides H. The batch is
padded to a multiple of ``block_b``. ``interpret=True`` runs the same kernels on any backend (slow; for tests).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from jaxho.models.lstm import _ein

__all__ = ["lstm_layer_fused"]


def _dot(a, b, mm):
    """In-kernel product with float32 accumulation always (lstm._ein keeps the operands' dtype when mm is None,
    which under x64 would turn the kernel's float32 h/c carries into float64)."""
    if mm is not None:
        a, b = a.astype(mm), b.astype(mm)
    return jnp.dot(a, b, preferred_element_type=jnp.float32)


def _pow2(n: int) -> bool:
    return n >= 16 and n & (n - 1) == 0


#: Default tiles (block_b, block_h, num_warps), picked by :func:`default_tiles`: with bf16 matmuls a 256-wide hidden
#: chunk with 8 warps where 256 divides the hidden width, else a 128-wide one with 4 warps. On an H100 at B 4096,
#: T 45, H 256 in bf16 (one layer forward + backward, bf16 storage): 16x256x8 4.35 / 4.55 ms, 16x128x4 4.89 / 5.00,
#: the XLA scan 6.97 / 7.13, cuDNN 6.58 / 6.82 (two runs); sweeps of other tiles on an H100 and an H200 were slower
#: (BENCHMARKS.md). With float32 matmuls a 256-wide chunk asks for 256 KiB of shared memory, over the H100's 227.
BLOCK_B = 16
TILES_256 = (BLOCK_B, 256, 8)
TILES_128 = (BLOCK_B, 128, 4)
#: Triton software-pipelining depth of both kernels, and how many time steps one iteration of their loops runs
#: (the steps are unrolled by hand: Pallas' Triton lowering takes no ``unroll``). Module constants read at trace
#: time; ``experiments/bench_lstm_fused.py`` sweeps them.
NUM_STAGES = 1
TIME_UNROLL = 1


def default_tiles(H: int, mm: str | None = None) -> tuple[int, int, int]:
    """(block_b, block_h, num_warps) the kernel uses for hidden width ``H`` and matmul dtype ``mm`` unless told
    otherwise."""
    return TILES_256 if mm is not None and H % 256 == 0 else TILES_128


def supports(H: int, block_h: int | None = None) -> bool:
    """Whether the kernel takes hidden width ``H`` with the hidden chunk ``block_h`` (None: the default tiles,
    which take the same widths with either matmul dtype)."""
    block_h = min(default_tiles(H)[1] if block_h is None else block_h, H)
    return _pow2(block_h) and H % block_h == 0


def _check(H: int, block_b: int, block_h: int) -> None:
    if not _pow2(block_b):
        raise ValueError(f"block_b must be a power of two >= 16, got {block_b}")
    if not supports(H, block_h):
        raise ValueError(f"block_h must be a power of two >= 16 that divides the hidden width {H}, got {block_h}")


def _time_loop(T: int, body, init):
    """``fori_loop(0, T, body, init)`` with :data:`TIME_UNROLL` steps per iteration (T need not divide)."""
    u = max(1, min(TIME_UNROLL, T))

    def block(k, carry):
        for r in range(u):
            carry = body(k * u + r, carry)
        return carry

    carry = jax.lax.fori_loop(0, T // u, block, init)
    for t in range(T - T % u, T):
        carry = body(t, carry)
    return carry


def _fwd_kernel(zx_ref, wh_ref, h0_ref, c0_ref, hs_ref, cs_ref, act_ref, *, nh, mm):
    """One batch tile, all steps. zx_ref (T, bb, 4H), wh_ref (H, 4H), h0/c0 (bb, H) → hs/cs (T, bb, H),
    act (T, bb, 4H): the activated gates i, f, g, o."""
    T, H = zx_ref.shape[0], h0_ref.shape[-1]
    n = H // nh
    cols = lambda k, j: pl.ds(k * H + j * nh, nh)  # gate k's columns for hidden chunk j
    f32 = jnp.float32
    h = tuple(h0_ref[:, pl.ds(m * nh, nh)].astype(f32) for m in range(n))
    c = tuple(c0_ref[:, pl.ds(m * nh, nh)].astype(f32) for m in range(n))

    def body(t, carry):
        h, c = carry
        h_op = [x if mm is None else x.astype(mm) for x in h]
        h_new, c_new = [], []
        for j in range(n):
            z = []
            for k in range(4):
                acc = zx_ref[t, :, cols(k, j)].astype(f32)
                for m in range(n):
                    acc = acc + _dot(h_op[m], wh_ref[pl.ds(m * nh, nh), cols(k, j)], mm)
                z.append(acc)
            # lstm._gates / lstm._dz per hidden chunk: Triton cannot slice or concatenate register tensors
            i, f, g, o = jax.nn.sigmoid(z[0]), jax.nn.sigmoid(z[1]), jnp.tanh(z[2]), jax.nn.sigmoid(z[3])
            cj = f * c[j] + i * g
            hj = o * jnp.tanh(cj)
            hs_ref[t, :, pl.ds(j * nh, nh)] = hj.astype(hs_ref.dtype)
            cs_ref[t, :, pl.ds(j * nh, nh)] = cj.astype(cs_ref.dtype)
            for k, a in enumerate((i, f, g, o)):
                act_ref[t, :, cols(k, j)] = a.astype(act_ref.dtype)
            h_new.append(hj)
            c_new.append(cj)
        return tuple(h_new), tuple(c_new)

    _time_loop(T, body, (h, c))


def _bwd_kernel(dhs_ref, act_ref, cs_ref, c0_ref, wt_ref, dz_ref, dh0_ref, dc0_ref, db_ref, *, nh, mm):
    """One batch tile, steps T−1 … 0. dhs_ref (T, bb, H) the loss gradient of every h_t, act_ref (T, bb, 4H),
    cs_ref (T, bb, H), c0_ref (bb, H), wt_ref (4H, H) = W_hᵀ → dz_ref (T, bb, 4H), dh0/dc0 (bb, H), db_ref
    (1, 4H): this tile's Σ_t Σ_b ∂z (the bias gradient's share, summed in float32 before ∂z is stored)."""
    T, H = dhs_ref.shape[0], c0_ref.shape[-1]
    n = H // nh
    cols = lambda k, j: pl.ds(k * H + j * nh, nh)
    f32 = jnp.float32
    zero = jnp.zeros((dhs_ref.shape[1], nh), f32)
    zero_row = jnp.zeros((1, nh), f32)

    def body(s, carry):
        dh_next, dc_next, db = carry
        t = T - 1 - s
        tp = jnp.maximum(t - 1, 0)
        dz_all, dc_new, db_new = [], [], []
        for j in range(n):
            hc = pl.ds(j * nh, nh)
            i, f, g, o = (act_ref[t, :, cols(k, j)].astype(f32) for k in range(4))
            c = cs_ref[t, :, hc].astype(f32)
            cp = jnp.where(t > 0, cs_ref[tp, :, hc].astype(f32), c0_ref[:, hc].astype(f32))
            dh = dhs_ref[t, :, hc].astype(f32) + dh_next[j]
            tc = jnp.tanh(c)
            dc = dc_next[j] + dh * o * (1.0 - tc * tc)
            dz = (dc * g * i * (1.0 - i), dc * cp * f * (1.0 - f), dc * i * (1.0 - g * g), dh * tc * o * (1.0 - o))
            for k in range(4):
                dz_ref[t, :, cols(k, j)] = dz[k].astype(dz_ref.dtype)
                db_new.append(db[4 * j + k] + jnp.sum(dz[k], axis=0, keepdims=True))
            dz_all.append([x if mm is None else x.astype(mm) for x in dz])
            dc_new.append(dc * f)
        dh_new = []
        for m in range(n):  # ∂h_{t−1}, chunk m = Σ_k Σ_j ∂z_{k,j} · (W_hᵀ)[gate k, chunk j rows; chunk m cols]
            acc = zero
            for j in range(n):
                for k in range(4):
                    acc = acc + _dot(dz_all[j][k], wt_ref[cols(k, j), pl.ds(m * nh, nh)], mm)
            dh_new.append(acc)
        return tuple(dh_new), tuple(dc_new), tuple(db_new)

    init = (tuple(zero for _ in range(n)), tuple(zero for _ in range(n)), tuple(zero_row for _ in range(4 * n)))
    dh, dc, db = _time_loop(T, body, init)
    for m in range(n):
        dh0_ref[:, pl.ds(m * nh, nh)] = dh[m].astype(dh0_ref.dtype)
        dc0_ref[:, pl.ds(m * nh, nh)] = dc[m].astype(dc0_ref.dtype)
    for j in range(n):
        for k in range(4):
            db_ref[:, cols(k, j)] = db[4 * j + k]


def _compiler_params(num_warps: int | None):
    """Always Triton's parameters: without any, Pallas picks its Mosaic GPU backend on GPUs (jax ≥ 0.10), which
    would stage the whole (T, block_b, 4H) blocks in shared memory (~7.9 MB at the benchmark's sizes; found by
    the cross-platform lowering test)."""
    from jax.experimental.pallas import triton as pltriton

    return pltriton.CompilerParams(num_warps=num_warps, num_stages=NUM_STAGES)


def _pad_b(x: jax.Array, axis: int, Bp: int) -> jax.Array:
    pad = [(0, 0)] * x.ndim
    pad[axis] = (0, Bp - x.shape[axis])
    return jnp.pad(x, pad) if Bp != x.shape[axis] else x


def _tiling(T: int, B: int, H: int, block_b: int):
    """(padded batch, BlockSpec of a (T, B, width) sequence, BlockSpec of a (B, H) state) for ``block_b`` tiles."""
    seq = lambda width: pl.BlockSpec((T, block_b, width), lambda b: (0, b, 0))
    return -(-B // block_b) * block_b, seq, pl.BlockSpec((block_b, H), lambda b: (b, 0))


def _fwd_call(zx, w_h, h0, c0, mm, st, block_b, block_h, num_warps, interpret):
    """hs in the compute dtype (h0's); cs and the activated gates in the storage dtype ``st``."""
    T, B, G = zx.shape
    H = h0.shape[-1]
    Bp, seq, state = _tiling(T, B, H, block_b)
    zx, h0, c0 = _pad_b(zx, 1, Bp), _pad_b(h0, 0, Bp), _pad_b(c0, 0, Bp)
    dt = h0.dtype
    hs, cs, acts = pl.pallas_call(
        functools.partial(_fwd_kernel, nh=block_h, mm=mm),
        grid=(Bp // block_b,),
        in_specs=[seq(G), pl.BlockSpec((H, G), lambda b: (0, 0)), state, state],
        out_specs=[seq(H), seq(H), seq(G)],
        out_shape=[jax.ShapeDtypeStruct((T, Bp, H), dt), jax.ShapeDtypeStruct((T, Bp, H), st),
                   jax.ShapeDtypeStruct((T, Bp, G), st)],
        compiler_params=_compiler_params(num_warps),
        interpret=interpret,
        name="lstm_fused_fwd",
    )(zx, w_h if mm is None else w_h.astype(mm), h0, c0)
    return hs[:, :B], cs[:, :B], acts[:, :B]


def _bwd_call(dhs, acts, cs, c0, w_h, mm, block_b, block_h, num_warps, interpret):
    """dhs, c0, w_h in the compute dtype; acts, cs as stored by the forward."""
    T, B, H = dhs.shape
    G = 4 * H
    Bp, seq, state = _tiling(T, B, H, block_b)
    dhs, acts, cs, c0 = _pad_b(dhs, 1, Bp), _pad_b(acts, 1, Bp), _pad_b(cs, 1, Bp), _pad_b(c0, 0, Bp)
    dt = dhs.dtype
    w_t = w_h.T if mm is None else w_h.T.astype(mm)
    n_tiles = Bp // block_b
    dzs, dh0, dc0, db = pl.pallas_call(
        functools.partial(_bwd_kernel, nh=block_h, mm=mm),
        grid=(n_tiles,),
        in_specs=[seq(H), seq(G), seq(H), state, pl.BlockSpec((G, H), lambda b: (0, 0))],
        out_specs=[seq(G), state, state, pl.BlockSpec((1, G), lambda b: (b, 0))],
        out_shape=[jax.ShapeDtypeStruct((T, Bp, G), dt if mm is None else jnp.dtype(mm)),
                   jax.ShapeDtypeStruct((Bp, H), dt), jax.ShapeDtypeStruct((Bp, H), dt),
                   jax.ShapeDtypeStruct((n_tiles, G), jnp.float32)],
        compiler_params=_compiler_params(num_warps),
        interpret=interpret,
        name="lstm_fused_bwd",
    )(dhs, acts, cs, c0, w_t)
    return dzs[:, :B], dh0[:B], dc0[:B], db.sum(0)  # padded sequences have ∂z = 0


@functools.partial(jax.custom_vjp, nondiff_argnums=(6, 7, 8, 9, 10, 11))
def lstm_layer_fused(w_x, w_h, b, xs, h0, c0, mm=None, block_b=None, block_h=None, num_warps=None,
                     interpret=False, store=None):
    """One LSTM layer over a time-major sequence, recurrence fused into one kernel per direction.

    w_x: (d, 4H), w_h: (H, 4H), b: (4H,), xs: (T, B, d), h0, c0: (B, H) → hs: (T, B, H).
    mm: None or "bfloat16" (matmul operands; float32 accumulation, gates and cell state in the compute dtype).
    block_b: sequences per program; block_h: hidden-unit chunk of the in-kernel matmuls (min(block_h, H) is used);
    num_warps: Triton warps per program (each of the three None: from :func:`default_tiles`); interpret: run the
    kernels in the Pallas interpreter (any backend); store: dtype name of the stored input projections, gates and
    cell states (None: ``mm`` if set, else the compute dtype). Same values as :func:`jaxho.models.lstm.lstm_layer`
    to rounding (with bf16 storage: to the bf16 rounding of what is stored). Inside the kernels h, c, the gates
    and the bias gradient are float32 whatever the compute dtype: with float64 inputs (x64) the layer's values
    are float32-accurate, returned as float64 (use the XLA schedules for a float64 model).
    """
    return _fwd(w_x, w_h, b, xs, h0, c0, mm, block_b, block_h, num_warps, interpret, store)[0]


def _store_dtype(store, mm, dt):
    """dtype of what the kernels store (``store`` of :func:`lstm_layer_fused`); dt is the compute dtype."""
    if store is None:
        return dt if mm is None else jnp.dtype(mm)
    st = jnp.dtype(store)
    if not jnp.issubdtype(st, jnp.floating):
        raise ValueError(f"store must name a floating dtype, got {store!r}")
    return st


def _tiles(H, mm, block_b, block_h, num_warps):
    """The tiles asked for, each None from :func:`default_tiles`; block_h capped at H."""
    bb, bh, nw = default_tiles(H, mm)
    return (bb if block_b is None else block_b), min(bh if block_h is None else block_h, H), (
        nw if num_warps is None else num_warps)


def _fwd(w_x, w_h, b, xs, h0, c0, mm, block_b, block_h, num_warps, interpret, store):
    H = h0.shape[-1]
    block_b, block_h, num_warps = _tiles(H, mm, block_b, block_h, num_warps)
    _check(H, block_b, block_h)
    dt = jnp.result_type(xs, w_x, w_h, b, h0, c0)
    st = _store_dtype(store, mm, dt)
    zx = (_ein("tbd,dk->tbk", xs, w_x, mm) + b).astype(st)  # input projections of all steps: one matmul
    hs, cs, acts = _fwd_call(zx, w_h.astype(dt), h0.astype(dt), c0.astype(dt), mm, st, block_b, block_h,
                             num_warps, interpret)
    return hs, (w_x, w_h, xs, h0, c0, hs, cs, acts)


def _bwd(mm, block_b, block_h, num_warps, interpret, store, res, d_hs):
    w_x, w_h, xs, h0, c0, hs, cs, acts = res
    block_b, block_h, num_warps = _tiles(h0.shape[-1], mm, block_b, block_h, num_warps)
    dt = hs.dtype
    dzs, dh0, dc0, db = _bwd_call(d_hs.astype(dt), acts, cs, c0.astype(dt), w_h.astype(dt), mm,
                                  block_b, block_h, num_warps, interpret)
    # ∂W_x and ∂W_h as one contraction over T·B rows, so the stored ∂z is read once for both
    xh = jnp.concatenate([xs.astype(dt), jnp.concatenate([h0[None].astype(dt), hs[:-1]], axis=0)], axis=-1)
    dw = _ein("tbd,tbk->dk", xh, dzs, mm)  # (d + H, 4H)
    dw_x, dw_h = dw[: xs.shape[-1]], dw[xs.shape[-1]:]
    d_xs = _ein("tbk,dk->tbd", dzs, w_x, mm)
    return (dw_x.astype(w_x.dtype), dw_h.astype(w_h.dtype), db.astype(w_x.dtype), d_xs.astype(xs.dtype),
            dh0.astype(h0.dtype), dc0.astype(c0.dtype))


lstm_layer_fused.defvjp(_fwd, _bwd)
