"""Tests of jaxho.models: shapes, causality, streaming = full sequence, hand-written LSTM gradient, configs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxho import models
from jaxho.models import LSTMNet, TransformerNet, transformer
from jaxho.models.lstm import _recurrence

B, T, D_IN, N_OUT = 3, 8, 12, 7
LSTM_CFG = {"kind": "lstm", "n_in": D_IN, "n_out": N_OUT, "hidden": 16, "mlp": [16]}
TF_CFG = {"kind": "transformer", "n_in": D_IN, "n_out": N_OUT, "d_model": 16, "n_heads": 2, "ff_dim": 32,
          "n_layers": 2, "mlp": [16]}


@pytest.fixture(scope="module")
def lstm():
    model, params = models.init(LSTM_CFG, jax.random.key(0))
    return model, params, jax.jit(model.apply), jax.jit(lambda p, c, x: model.apply(p, c, x, method=LSTMNet.step))


@pytest.fixture(scope="module")
def tf():
    model, params = models.init(TF_CFG, jax.random.key(1))
    return model, params, jax.jit(model.apply)


@pytest.fixture(scope="module")
def x():
    return jax.random.normal(jax.random.key(2), (B, T, D_IN), jnp.float32)


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def _numpy_lstm_net(params, x):
    """Independent float64 reference of Fig. 2 (top): Dense+relu → 3 LSTMs (+ residual) → MLP."""
    p = jax.tree.map(lambda a: np.asarray(a, np.float64), params["params"])
    u = np.maximum(x @ p["embed"]["kernel"] + p["embed"]["bias"], 0.0)  # (B, T, H)
    hs = u
    for k in range(3):
        lp = p[f"lstm_{k}"]
        H = lp["w_h"].shape[0]
        h = np.zeros((x.shape[0], H))
        c = np.zeros((x.shape[0], H))
        out = []
        for t in range(x.shape[1]):
            z = hs[:, t] @ lp["w_x"] + h @ lp["w_h"] + lp["b"]
            i, f, g, o = _sigmoid(z[:, :H]), _sigmoid(z[:, H:2 * H]), np.tanh(z[:, 2 * H:3 * H]), _sigmoid(z[:, 3 * H:])
            c = f * c + i * g
            h = o * np.tanh(c)
            out.append(h)
        hs = np.stack(out, 1)
    y = np.maximum((hs + u) @ p["mlp_0"]["kernel"] + p["mlp_0"]["bias"], 0.0)
    return y @ p["out"]["kernel"] + p["out"]["bias"]


def test_lstm_matches_numpy_reference(lstm, x):
    model, params, apply, _ = lstm
    y = apply(params, x)
    assert y.shape == (B, T, N_OUT) and y.dtype == jnp.float32
    y_np = _numpy_lstm_net(params, np.asarray(x, np.float64))
    np.testing.assert_allclose(y, y_np, atol=2e-5, rtol=1e-4)
    wave = models.build(dict(LSTM_CFG, wavefront=True))  # the skewed scan against the independent reference too
    np.testing.assert_allclose(jax.jit(wave.apply)(params, x), y_np, atol=2e-5, rtol=1e-4)


def test_lstm_streaming_equals_full_sequence(lstm, x):
    model, params, apply, step = lstm
    y_full = apply(params, x)
    carry = model.init_carry(B)
    assert carry.h.shape == (3, B, 16)
    ys = []
    for t in range(T):
        carry, y_t = step(params, carry, x[:, t])
        ys.append(y_t)
    np.testing.assert_allclose(np.stack(ys, 1), y_full, atol=1e-5, rtol=1e-5)


def test_primed_streaming_equals_full_sequence(lstm, x):
    """prime() after each step, then a step on the primed carry (input path only): same rows as __call__."""
    model, params, apply, step = lstm
    prime = jax.jit(lambda p, c: model.apply(p, c, method=LSTMNet.prime))
    y_full = apply(params, x)
    carry = model.init_carry(B)
    ys = []
    for t in range(T):
        carry = prime(params, carry)
        assert carry.zh.shape == (3, B, 4 * 16)
        carry, y_t = step(params, carry, x[:, t])
        assert carry.zh is None
        ys.append(y_t)
    np.testing.assert_allclose(np.stack(ys, 1), y_full, atol=1e-5, rtol=1e-5)
    # the step really uses zh: a wrong precomputed recurrent term changes the prediction
    c0 = prime(params, model.init_carry(B))
    _, y_ok = step(params, c0, x[:, 0])
    _, y_bad = step(params, c0.replace(zh=c0.zh + 1.0), x[:, 0])
    assert np.abs(np.asarray(y_ok) - np.asarray(y_bad)).max() > 1e-3


def test_transformer_streaming_equals_full_sequence(tf, x):
    """Cached keys/values, one sample per call: the rows of one causal pass, with fixed shapes."""
    model, params, apply = tf
    y_full = np.asarray(apply(params, x))
    cache = transformer.init_cache(model, D_IN, B, max_len=T + 3)
    step = jax.jit(lambda p, c, x_t: transformer.stream_step(model, p, c, x_t))
    ys = []
    for t in range(T):
        cache, y_t = step(params, cache, x[:, t])
        ys.append(np.asarray(y_t))
    np.testing.assert_allclose(np.stack(ys, 1), y_full, atol=1e-5, rtol=1e-5)
    assert int(cache["pos"]) == T
    with pytest.raises(ValueError, match="one sample at a time"):
        model.clone(decode=True).apply({**params, "cache": cache}, x[:, :2], mutable=["cache"])
    with pytest.raises(ValueError, match="max_len"):
        transformer.init_cache(model, D_IN, B, max_len=0)


def test_transformer_cache_grows_without_replay(tf, x):
    """grow_cache: a stream moved from a 3-sample cache into a (T + 3)-sample one mid-sequence gives the rows
    of one causal pass (keys and values copied, not recomputed); a cache cannot shrink."""
    model, params, apply = tf
    y_full = np.asarray(apply(params, x))
    step = jax.jit(lambda p, c, x_t: transformer.stream_step(model, p, c, x_t))
    cache = transformer.init_cache(model, D_IN, B, max_len=3)
    ys = []
    for t in range(T):
        if t == 3:
            cache = transformer.grow_cache(cache, T + 3)
        cache, y_t = step(params, cache, x[:, t])
        ys.append(np.asarray(y_t))
    np.testing.assert_allclose(np.stack(ys, 1), y_full, atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="max_len"):
        transformer.grow_cache(cache, 2)


@pytest.mark.parametrize("which", ["lstm", "tf"])
def test_causal_prefix_predictions(which, lstm, tf, x):
    params, apply = (lstm[1], lstm[2]) if which == "lstm" else (tf[1], tf[2])
    y = apply(params, x)
    t0 = 5
    x2 = x.at[:, t0:].set(x[:, t0:] + 3.0)
    y2 = apply(params, x2)
    np.testing.assert_allclose(y2[:, :t0], y[:, :t0], atol=1e-5)
    assert np.abs(np.asarray(y2[:, t0:] - y[:, t0:])).max() > 1e-3  # the future does matter once seen
    if which == "tf":  # row t is the prediction for the prefix 0..t, as a shorter input would give
        np.testing.assert_allclose(apply(params, x[:, :t0]), y[:, :t0], atol=1e-5)


def test_transformer_key_mask(tf, x):
    _, params, apply = tf
    mask = jnp.ones((B, T), bool).at[:, :2].set(False)  # left padding
    y = apply(params, x, mask)
    y2 = apply(params, x.at[:, :2].set(100.0), mask)
    np.testing.assert_allclose(y2[:, 2:], y[:, 2:], atol=1e-5)
    assert np.all(np.isfinite(y2))
    assert np.abs(np.asarray(apply(params, x.at[:, :2].set(100.0)) - y)).max() > 1e-3  # unmasked: it matters


@pytest.mark.parametrize("hoist", [False, True])
def test_lstm_layer_custom_vjp_matches_autodiff(hoist):
    k = jax.random.split(jax.random.key(3), 7)
    H, d = 6, 5
    args = (jax.random.normal(k[0], (d, 4 * H)) * 0.5, jax.random.normal(k[1], (H, 4 * H)) * 0.5,
            jax.random.normal(k[2], (4 * H,)) * 0.5, jax.random.normal(k[3], (T, 2, d)),
            jax.random.normal(k[4], (2, H)), jax.random.normal(k[5], (2, H)))
    ct = jax.random.normal(k[6], (T, 2, H))

    def ref(w_x, w_h, b, xs, h0, c0):  # plain autodiff through the same forward scan
        return _recurrence(jnp.concatenate([w_x, w_h], 0), b, xs, h0, c0, 1)

    argnums = tuple(range(6))
    layer = lambda *a: models.lstm_layer(*a, 3 if hoist else 1, None, hoist)  # unroll 3 of T: same values
    np.testing.assert_allclose(layer(*args), ref(*args), atol=1e-5)  # both schedules, same forward values
    g = jax.grad(lambda *a: jnp.sum(layer(*a) * ct), argnums)(*args)
    g_ref = jax.grad(lambda *a: jnp.sum(ref(*a) * ct), argnums)(*args)
    for a, b_ in zip(g, g_ref):
        np.testing.assert_allclose(a, b_, atol=1e-5, rtol=1e-4)
    # mixed precision (its per-step ∂W product has its own, pre-transposed form): the hand-written backward
    # against autodiff through the same bf16-operand forward, to bf16 rounding
    layer16 = lambda *a: models.lstm_layer(*a, 1, "bfloat16", hoist)
    ref16 = lambda w_x, w_h, b, xs, h0, c0: _recurrence(jnp.concatenate([w_x, w_h], 0), b, xs, h0, c0, 1, "bfloat16")
    g16 = jax.grad(lambda *a: jnp.sum(layer16(*a) * ct), argnums)(*args)
    g16_ref = jax.grad(lambda *a: jnp.sum(ref16(*a) * ct), argnums)(*args)
    for a, b_ in zip(g16, g16_ref):
        np.testing.assert_allclose(a, b_, atol=3e-2 * float(jnp.abs(b_).max()) + 1e-6)
    assert float(jnp.max(jnp.abs(g16[0] - g[0]))) > 0  # really the bf16 path


def test_wavefront_auto_picks_by_backend_and_batch():
    """The default schedule: the wavefront stack on accelerators for small batches, layer after layer else."""
    from jaxho.models.lstm import WAVEFRONT_MAX_BATCH, _use_wavefront
    assert models.normalize_config({"kind": "lstm", "n_in": 12, "n_out": 84})["wavefront"] == "auto"
    assert _use_wavefront("auto", 256, "gpu") and _use_wavefront("auto", WAVEFRONT_MAX_BATCH, "tpu")
    assert not _use_wavefront("auto", WAVEFRONT_MAX_BATCH + 1, "gpu")
    assert not _use_wavefront("auto", 1, "cpu")
    assert _use_wavefront(True, 10**6, "cpu") and not _use_wavefront(False, 1, "gpu")
    from jaxho.models.lstm import FUSED_MIN_BATCH, _use_fused  # the fused kernel's switch: GPUs, large batches
    assert models.normalize_config({"kind": "lstm", "n_in": 12, "n_out": 84})["fused"] == "auto"
    assert _use_fused("auto", FUSED_MIN_BATCH, "gpu") and not _use_fused("auto", FUSED_MIN_BATCH - 1, "gpu")
    assert not _use_fused("auto", 10**6, "cpu") and not _use_fused("auto", 10**6, "tpu")
    assert not _use_fused("auto", 10**6, "gpu", matmul_dtype=None)  # float32 matmuls: the XLA scan is faster
    assert not any(_use_fused("auto", 10**6, "gpu", hidden=h) for h in (8, 96, 192))  # widths the tiles don't take
    assert all(_use_fused("auto", 10**6, "gpu", hidden=h) for h in (16, 64, 128, 512))
    assert _use_fused(True, 1, "cpu") and not _use_fused(False, 10**6, "gpu")


@pytest.mark.parametrize("mm", [None, "bfloat16"])
def test_wavefront_stack_matches_layer_after_layer(mm, lstm, x):
    """The skewed scan of all layers gives the layer-after-layer values and, through its own backward pass,
    the same gradients (both against autodiff-free and autodiff references)."""
    model, params, apply, _ = lstm
    wave = models.build(dict(LSTM_CFG, wavefront=True, matmul_dtype=mm, unroll=3,  # unroll 3 of T + 2 steps
                             hoist=mm is None))  # both ∂W forms (per backend by default)
    ref = model if mm is None else models.build(dict(LSTM_CFG, matmul_dtype=mm))
    y_ref = jax.jit(ref.apply)(params, x)
    tol = 1e-5 if mm is None else 1e-3 * float(jnp.abs(y_ref).max())
    np.testing.assert_allclose(jax.jit(wave.apply)(params, x), y_ref, atol=tol)
    ct = jax.random.normal(jax.random.key(9), y_ref.shape)
    grad = lambda m: jax.jit(jax.grad(lambda p: jnp.sum(m.apply(p, x) * ct)))(params)
    g_wave, g_ref = grad(wave), grad(ref)
    for a, b_ in zip(jax.tree.leaves(g_wave), jax.tree.leaves(g_ref)):
        scale = float(jnp.abs(b_).max())
        np.testing.assert_allclose(a, b_, atol=(1e-5 if mm is None else 2e-2) * scale + 1e-7)
    # the stack's custom VJP against plain autodiff through its own forward scan (∂xs included)
    from jaxho.models.lstm import _stack_recurrence
    k = jax.random.split(jax.random.key(4), 4)
    H = 5
    w = jax.random.normal(k[0], (3, 2 * H, 4 * H)) * 0.5
    b = jax.random.normal(k[1], (3, 4 * H)) * 0.5
    xs = jax.random.normal(k[2], (T, 2, H))
    ct2 = jax.random.normal(k[3], (T, 2, H))
    f_ref = lambda *a: jnp.sum(_stack_recurrence(*a, 1, mm) * ct2)
    g_ref = jax.grad(f_ref, (0, 1, 2))(w, b, xs)
    for hoist in (False, True):  # ∂W accumulated per step / stacked ∂z and one contraction
        f = lambda *a: jnp.sum(models.lstm_stack(*a, 1, mm, hoist) * ct2)
        for a, b_ in zip(jax.grad(f, (0, 1, 2))(w, b, xs), g_ref):
            np.testing.assert_allclose(a, b_, atol=(1e-5 if mm is None else 3e-2) * float(jnp.abs(b_).max()) + 1e-6)


@pytest.mark.parametrize("mm,store", [(None, None), ("bfloat16", "float32"), ("bfloat16", None)],
                         ids=["f32", "bf16-mm", "bf16-mm-bf16-store"])
def test_fused_kernel_matches_lstm_layer(mm, store, lstm, x):
    """The Pallas kernel (run in the Pallas interpreter here) against the XLA scan of lstm_layer: values and all
    six gradients, a batch that needs padding, two hidden chunks (the in-kernel matmul crosses chunks), nonzero
    initial state; and LSTMNet(fused=True) against the default model. With full-precision storage the two agree to
    float rounding; with the bf16 storage that bf16 matmuls default to, to the bf16 rounding of what is stored."""
    from jaxho.models.lstm import lstm_layer
    from jaxho.models.lstm_fused import lstm_layer_fused

    k = jax.random.split(jax.random.key(11), 7)
    Tn, Bn, d, H = 3, 18, 8, 32
    args = (jax.random.normal(k[0], (d, 4 * H)) * 0.3, jax.random.normal(k[1], (H, 4 * H)) * 0.3,
            jax.random.normal(k[2], (4 * H,)) * 0.3, jax.random.normal(k[3], (Tn, Bn, d)),
            jax.random.normal(k[4], (Bn, H)) * 0.5, jax.random.normal(k[5], (Bn, H)) * 0.5)
    ct = jax.random.normal(k[6], (Tn, Bn, H))
    f_ref = lambda *a: jnp.sum(lstm_layer(*a, 1, mm, False) * ct)  # per step: ∂b from the unrounded ∂z, as here
    f_fused = lambda *a: jnp.sum(lstm_layer_fused(*a, mm, 16, 16, None, True, store) * ct)
    l_ref, g_ref = jax.value_and_grad(f_ref, range(6))(*args)
    l_fused, g_fused = jax.value_and_grad(f_fused, range(6))(*args)
    bf16_store = mm is not None and store is None
    from jaxho.models import lstm_fused

    res = jax.eval_shape(lambda *a: lstm_fused._fwd(*a, mm, 16, 16, None, True, store)[1], *args)
    dt = jnp.result_type(*args)  # the compute dtype: float64 under x64
    assert res[5].dtype == dt  # h, the layer's output, stays in the compute dtype
    stored = jnp.bfloat16 if bf16_store else (dt if store is None else jnp.dtype(store))
    assert res[6].dtype == res[7].dtype == stored  # cell states, gates
    tol = 1e-2 if bf16_store else 1e-5  # bf16 keeps 8 significant bits: 2^-8 = 4e-3 relative per rounding
    np.testing.assert_allclose(l_fused, l_ref, rtol=tol, atol=1e-4)
    for a, b_ in zip(g_fused, g_ref):
        np.testing.assert_allclose(a, b_, atol=tol * float(jnp.abs(b_).max()) + 1e-7)
    with pytest.raises(ValueError, match="block_h"):
        lstm_layer_fused(*args, mm, 16, 24, None, True)
    with pytest.raises(ValueError, match="block_b"):
        lstm_layer_fused(*args, mm, 8, 16, None, True)
    with pytest.raises(ValueError, match="store"):
        lstm_layer_fused(*args, mm, 16, 16, None, True, "int32")
    if store is not None:
        return  # LSTMNet(fused=True) takes the default storage
    model, params, apply, _ = lstm
    ref = model if mm is None else models.build(dict(LSTM_CFG, matmul_dtype=mm))
    fused = models.build(dict(LSTM_CFG, fused=True, matmul_dtype=mm))
    xs = x[:, :3]
    y_ref = jax.jit(ref.apply)(params, xs)
    np.testing.assert_allclose(jax.jit(fused.apply)(params, xs), y_ref,
                               atol=(1e-2 * float(jnp.abs(y_ref).max())) if bf16_store else 1e-5)


def test_step_keeps_a_bf16_carry_and_fused_widths_are_checked():
    """LSTMNet.step with bf16 activations and bf16 matmuls returns a bf16 carry (a lax.scan over steps needs the
    carry's type kept); fused=True with a width the kernel cannot take is refused by normalize_config by name."""
    cfg = dict(kind="lstm", n_in=4, n_out=3, hidden=16, n_layers=2, mlp=[8], dtype="bfloat16",
               matmul_dtype="bfloat16", fused=False)
    m, p = models.init(cfg, jax.random.key(0))
    c0 = m.init_carry(2)
    xs = jax.random.normal(jax.random.key(1), (5, 2, 4))
    cT, ys = jax.lax.scan(lambda c, xt: m.apply(p, c, xt, method=models.LSTMNet.step), c0, xs)
    assert jax.tree.map(lambda a: a.dtype, cT) == jax.tree.map(lambda a: a.dtype, c0)
    for h in (8, 24, 48):
        with pytest.raises(ValueError, match="fused"):
            models.normalize_config(dict(kind="lstm", n_in=4, n_out=3, hidden=h, fused=True))
    assert models.normalize_config(dict(kind="lstm", n_in=4, n_out=3, hidden=16, fused=True))["fused"] is True


def test_hoisted_bias_gradient_keeps_float64():
    """Under x64 the hoisted backward sums ∂b in float64 (it summed in float32: 1e-7 relative error)."""
    from jaxho.models.lstm import lstm_layer

    with jax.enable_x64(True):
        k = jax.random.split(jax.random.key(5), 5)
        H, d, T, B = 8, 4, 6, 3
        args = (jax.random.normal(k[0], (d, 4 * H), jnp.float64) * 0.5,
                jax.random.normal(k[1], (H, 4 * H), jnp.float64) * 0.5,
                jax.random.normal(k[2], (4 * H,), jnp.float64), jax.random.normal(k[3], (T, B, d), jnp.float64),
                jnp.zeros((B, H), jnp.float64), jnp.zeros((B, H), jnp.float64))
        ct = jax.random.normal(k[4], (T, B, H), jnp.float64)
        g = [jax.grad(lambda b, hoist=hoist: jnp.sum(lstm_layer(args[0], args[1], b, *args[3:], 1, None, hoist) * ct))(
            args[2]) for hoist in (False, True)]
        assert g[1].dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(g[1]), np.asarray(g[0]), rtol=1e-12, atol=1e-12)


def test_fused_kernel_time_unroll(monkeypatch):
    """Steps unrolled by hand (lstm_fused.TIME_UNROLL, a benchmark knob): 2 steps per iteration over 5 steps (two
    iterations and a remainder step) give the one-step loop's values and gradients."""
    from jaxho.models import lstm_fused

    k = jax.random.split(jax.random.key(12), 7)
    Tn, Bn, H = 5, 16, 16
    args = (jax.random.normal(k[0], (H, 4 * H)) * 0.3, jax.random.normal(k[1], (H, 4 * H)) * 0.3,
            jax.random.normal(k[2], (4 * H,)) * 0.3, jax.random.normal(k[3], (Tn, Bn, H)),
            jax.random.normal(k[4], (Bn, H)) * 0.5, jax.random.normal(k[5], (Bn, H)) * 0.5)
    ct = jax.random.normal(k[6], (Tn, Bn, H))
    f = lambda *a: jnp.sum(lstm_fused.lstm_layer_fused(*a, None, 16, 16, None, True) * ct)
    l1, g1 = jax.value_and_grad(f, range(6))(*args)
    monkeypatch.setattr(lstm_fused, "TIME_UNROLL", 2)
    l2, g2 = jax.value_and_grad(f, range(6))(*args)
    np.testing.assert_allclose(l2, l1, rtol=1e-6)
    for a, b_ in zip(g2, g1):
        np.testing.assert_allclose(a, b_, atol=1e-6 * float(jnp.abs(b_).max()) + 1e-7)


@pytest.mark.parametrize("x64", [False, True], ids=["float32", "x64"])
def test_fused_kernel_lowers_to_triton_for_cuda(x64):
    """The Pallas kernels, not interpreted, lower to Triton IR for a CUDA GPU on any machine (cross-platform
    lowering, nothing compiled or run): Pallas' checks on shapes and primitives pass at the benchmark's sizes
    (T 45, H 256) and tiles (the default ones included), forward and backward, f32 and bf16 matmuls. What this
    cannot see: Triton's own compilation to PTX (registers, shared memory) happens on the GPU."""
    from jaxho.models.lstm_fused import lstm_layer_fused

    Tn, Bn, H = 45, 64, 256
    args = tuple(jax.ShapeDtypeStruct(shape, jnp.float32)  # shapes only: nothing is computed
                 for shape in ((H, 4 * H), (H, 4 * H), (4 * H,), (Tn, Bn, H), (Bn, H), (Bn, H)))
    with jax.enable_x64(x64):
        for mm, (bb, bh, nw) in ((None, (32, 64, 8)), (None, (None, None, None)), ("bfloat16", (16, 128, 4)),
                                 ("bfloat16", (None, None, None))):
            loss = lambda *a: jnp.sum(lstm_layer_fused(*a, mm, bb, bh, nw, False) ** 2)
            text = jax.jit(jax.grad(loss, range(6))).trace(*args).lower(lowering_platforms=("cuda",)).as_text()
            assert text.count("xla.gpu.triton") == 2, (mm, bb, bh, nw)  # one forward, one backward kernel
            assert "lstm_fused_fwd" in text and "lstm_fused_bwd" in text


def test_bf16_matmul_lstm_close_to_float32(x):
    cfg = dict(LSTM_CFG, n_layers=1)
    m32, params = models.init(cfg, jax.random.key(0))
    m16 = models.build(dict(cfg, matmul_dtype="bfloat16"))
    y32, y16 = jax.jit(m32.apply)(params, x), jax.jit(m16.apply)(params, x)
    assert y16.dtype == jnp.float32
    np.testing.assert_allclose(y16, y32, atol=3e-2 * float(jnp.abs(y32).max()))
    assert float(jnp.abs(y16 - y32).max()) > 0  # really a different (bf16) path
    loss = lambda m: jax.jit(jax.grad(lambda p: jnp.sum(m.apply(p, x) ** 2)))
    g32, g16 = loss(m32)(params), loss(m16)(params)
    for a, b in zip(jax.tree.leaves(g16), jax.tree.leaves(g32)):
        np.testing.assert_allclose(a, b, atol=5e-2 * float(jnp.abs(b).max()) + 1e-6)
    carry, ys = m16.init_carry(B), []
    step = jax.jit(lambda p, c, x_t: m16.apply(p, c, x_t, method=LSTMNet.step))
    for t in range(T):
        carry, y_t = step(params, carry, x[:, t])
        ys.append(y_t)
    np.testing.assert_allclose(np.stack(ys, 1), y16, atol=1e-4 * float(jnp.abs(y32).max()) + 1e-5)


@pytest.mark.parametrize("hoist", [False, True])
def test_bfloat16_model_with_bf16_matmuls(x, hoist):
    """dtype "bfloat16" with bf16 matmuls (the autocast-like setting): the scans' float32 gates must go back
    into the bf16 carries (this raised a scan carry-type TypeError, forward and backward); values near float32."""
    cfg = dict(LSTM_CFG, n_layers=2, wavefront=False, hoist=hoist)
    m32, params = models.init(cfg, jax.random.key(0))
    m16 = models.build(dict(cfg, dtype="bfloat16", matmul_dtype="bfloat16"))
    y32, y16 = m32.apply(params, x), m16.apply(params, x)
    assert y16.dtype == jnp.bfloat16
    np.testing.assert_allclose(np.asarray(y16, np.float32), y32, atol=5e-2 * float(jnp.abs(y32).max()))
    grad = lambda m: jax.grad(lambda p: jnp.sum(m.apply(p, x).astype(jnp.float32) ** 2))(params)
    for a, b in zip(jax.tree.leaves(grad(m16)), jax.tree.leaves(grad(m32))):
        assert a.dtype == b.dtype == jnp.float32  # parameters (and their gradients) stay float32
        np.testing.assert_allclose(a, b, atol=1e-1 * float(jnp.abs(b).max()) + 1e-6)


def test_dropout_only_when_training(x):
    cfg = dict(LSTM_CFG, dropout=0.5, n_layers=1)
    model, params = models.init(cfg, jax.random.key(0))
    apply = jax.jit(model.apply, static_argnames="deterministic")
    y0 = apply(params, x)
    np.testing.assert_allclose(apply(params, x, deterministic=True), y0)
    y1 = apply(params, x, deterministic=False, rngs={"dropout": jax.random.key(5)})
    assert np.abs(np.asarray(y1 - y0)).max() > 1e-3


def test_x64_mode_keeps_float32():
    with jax.enable_x64(True):
        for cfg in (dict(LSTM_CFG, n_layers=1), dict(TF_CFG, n_layers=1)):
            model, params = models.init(cfg, jax.random.key(0))
            x64 = np.random.default_rng(0).normal(size=(2, 4, D_IN))  # float64 input
            y = jax.jit(model.apply)(params, x64)
            assert y.dtype == jnp.float32 and np.all(np.isfinite(y))
            assert all(a.dtype == jnp.float32 for a in jax.tree.leaves(params))
        # the wavefront stack's hand-written backward (both ∂W forms) with float32 weights and float64 inputs
        w, b = jnp.zeros((2, 8, 16), jnp.float32) + 0.1, jnp.zeros((2, 16), jnp.float32)
        for hoist in (False, True):
            g = jax.grad(lambda w, b, xs: jnp.sum(models.lstm_stack(w, b, xs, 1, None, hoist)), (0, 1, 2))(
                w, b, x64[:, :, :4].transpose(1, 0, 2))
            assert [a.dtype for a in g] == [jnp.float32, jnp.float32, jnp.float64] and all(
                np.all(np.isfinite(a)) for a in g)
        # the fused kernel (interpreted) with float32 weights and float64 inputs
        from jaxho.models.lstm_fused import lstm_layer_fused
        wx, wh, bb = jnp.full((4, 64), 0.1, jnp.float32), jnp.full((16, 64), 0.1, jnp.float32), jnp.zeros(64, jnp.float32)
        h0 = jnp.zeros((2, 16), jnp.float32)
        g = jax.grad(lambda wx, xs: jnp.sum(lstm_layer_fused(wx, wh, bb, xs, h0, h0, None, 16, 16, None, True)),
                     (0, 1))(wx, x64[:, :2, :4].transpose(1, 0, 2))
        assert g[0].dtype == jnp.float32 and all(np.all(np.isfinite(a)) for a in g)
        model, params = models.init(dict(LSTM_CFG, n_layers=1), jax.random.key(0))
        step = jax.jit(lambda p, c, x: model.apply(p, c, x, method=LSTMNet.step))
        carry, y_t = step(params, model.init_carry(2), x64[:, 0])
        assert y_t.dtype == jnp.float32 and carry.h.dtype == jnp.float32


def test_build_and_config_validation():
    cfg = models.normalize_config({"kind": "lstm", "n_in": 12, "n_out": 84})
    assert cfg["hidden"] == 256 and cfg["n_layers"] == 3
    m = models.build(cfg)
    assert isinstance(m, LSTMNet) and m.n_out == 84 and m.hidden == 256
    t = models.build({"kind": "transformer", "n_in": 12, "n_out": 164})
    assert isinstance(t, TransformerNet) and (t.d_model, t.n_layers, t.n_heads) == (256, 4, 4)
    with pytest.raises(ValueError, match="kind"):
        models.build({"kind": "gru", "n_in": 12, "n_out": 84})
    with pytest.raises(ValueError, match="n_out"):
        models.build({"kind": "lstm", "n_in": 12})
    with pytest.raises(ValueError, match="unknown keys.*hiden"):
        models.build({"kind": "lstm", "n_in": 12, "n_out": 84, "hiden": 3})
    with pytest.raises(ValueError, match="n_heads"):
        models.build({"kind": "transformer", "n_in": 12, "n_out": 84, "d_model": 10, "n_heads": 4})
    with pytest.raises(ValueError, match="activation"):
        models.build({"kind": "lstm", "n_in": 12, "n_out": 84, "activation": "nope"})
    with pytest.raises(ValueError, match="hoist"):
        models.build({"kind": "lstm", "n_in": 12, "n_out": 84, "hoist": "yes"})
    with pytest.raises(ValueError, match="wavefront"):
        models.build({"kind": "lstm", "n_in": 12, "n_out": 84, "wavefront": "yes"})
    with pytest.raises(ValueError, match="fused"):
        models.build({"kind": "lstm", "n_in": 12, "n_out": 84, "fused": 1.5})
    with pytest.raises(ValueError, match="unroll"):
        models.build({"kind": "lstm", "n_in": 12, "n_out": 84, "unroll": 0})
