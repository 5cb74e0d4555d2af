"""Prefix batching: Eq. 14 frame weights, all prefixes as masked arrays, splits by share of observed motion."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from jaxho.data import batching as B
from jaxho.data import targets as T

T_MAX = 9
D = 12


def _seqs(seed, n=4):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, T_MAX + 1, n).astype(np.int32)
    x = rng.normal(size=(n, T_MAX, D)).astype(np.float32)
    x[np.arange(T_MAX)[None] >= lengths[:, None]] = 0.0
    return x, lengths


@given(st.lists(st.integers(1, 200), min_size=16, max_size=16))  # one shape: one compile
def test_share_lengths_match_task_definition(lengths):
    got = np.asarray(B.share_lengths(np.asarray(lengths, np.int32)))
    want = np.array([[max(1, int(np.ceil(f * n))) for f in (0.2, 0.4, 0.6, 0.8, 1.0)] for n in lengths])
    np.testing.assert_array_equal(got, want)
    assert np.all(got[:, -1] == np.asarray(lengths))


def test_share_split_and_mask():
    x, lengths = _seqs(0)
    xs, ls = B.share_split(jnp.asarray(x), jnp.asarray(lengths), 40)
    np.testing.assert_array_equal(np.asarray(ls), [max(1, math.ceil(0.4 * n)) for n in lengths])
    for j in range(len(lengths)):
        np.testing.assert_array_equal(np.asarray(xs[j, : ls[j]]), x[j, : ls[j]])
        assert np.all(np.asarray(xs[j, ls[j]:]) == 0)
    m = np.asarray(B.share_mask(jnp.asarray(lengths), T_MAX))
    assert m.shape == (5, len(lengths), T_MAX)
    np.testing.assert_array_equal(m[1].sum(-1), np.asarray(ls))
    np.testing.assert_array_equal(m[-1].sum(-1), lengths)
    with pytest.raises(ValueError, match="shares"):
        B.share_lengths(jnp.asarray(lengths), (0, 50))
    # narrow integer lengths do not overflow (int8 100 · 100 did), lengths longer than the arrays are refused
    np.testing.assert_array_equal(np.asarray(B.share_lengths(np.array([100, 127], np.int8), (20, 100))),
                                  [[20, 100], [26, 127]])
    np.testing.assert_array_equal(np.asarray(B.share_lengths(np.array([200], np.uint8), (60,))), [[120]])
    with pytest.raises(ValueError, match="lengths must be <="):
        B.share_split(jnp.asarray(x)[:, :3], jnp.asarray(lengths), 100)
    with pytest.raises(ValueError, match="lengths must be <="):
        B.share_mask(jnp.asarray(lengths), 2)


@given(st.integers(1, 40), st.floats(0.0, 20.0), st.floats(0.0, 1.0))
def test_frame_weights_logistic(L, k, c):
    cfg = B.FrameWeightConfig(midpoint=c, steepness=k, normalize=True)
    w = np.asarray(B.frame_weights(np.array([L], np.int32), 40, cfg, jnp.float32))[0]
    i = np.arange(1, L + 1)
    gamma = 1.0 / (1.0 + np.exp(-k * (i / L - c)))
    np.testing.assert_allclose(w[:L], gamma / L, rtol=1e-5, atol=1e-7)
    assert np.all(w[L:] == 0)
    assert np.all(np.diff(w[:L]) >= 0)  # later frames count more
    if k >= 0.5 and L > 1:
        assert w[L - 1] > w[0]


def test_default_frame_weights_with_the_loss_are_eq14():
    """The default weights (raw γ) in train.weighted_loss give Eq. 14, (1/M) Σ_j (1/L_j) Σ_i γ_i e_ji: the loss
    applies the 1/L_j (normalised weights as well counted every sequence 1/L_j²)."""
    from jaxho import train

    lengths, T = np.array([2, 8], np.int32), 8
    mask = np.arange(T)[None] < lengths[:, None]
    w = B.frame_weights(lengths, T)
    pred, y = jnp.ones((2, T, 3)), jnp.zeros((2, 3))  # unit error per output
    i = np.arange(1, T + 1)
    eq14 = np.mean([np.sum(3.0 / (1 + np.exp(-10 * (i[:L] / L - 0.5)))) / L for L in lengths])
    np.testing.assert_allclose(float(train.weighted_loss(pred, y, jnp.asarray(mask), w)), eq14, rtol=1e-5)


def test_frame_weights_unnormalised():
    w = np.asarray(B.frame_weights(np.array([4, 2], np.int32), 5, B.FrameWeightConfig(normalize=False)))
    assert w[0, 3] == pytest.approx(1 / (1 + math.exp(-10 * 0.5)), rel=1e-6)
    assert w[1, 2] == 0


_prefixes = jax.jit(B.prefixes)


def test_all_prefixes_as_masked_arrays():
    x, lengths = _seqs(1)
    p = jax.tree_util.tree_map(np.asarray, _prefixes(jnp.asarray(x), jnp.asarray(lengths)))
    n = len(lengths)
    assert p.inputs.shape == (n, T_MAX, T_MAX, D) and p.mask.shape == (n, T_MAX, T_MAX)
    for j in range(n):
        for i in range(T_MAX):
            ok = i < lengths[j]
            assert bool(p.valid[j, i]) == ok
            assert int(p.length[j, i]) == i + 1
            if ok:
                np.testing.assert_array_equal(np.asarray(p.inputs[j, i, : i + 1]), x[j, : i + 1])
                assert np.asarray(p.mask[j, i]).sum() == i + 1
            else:
                assert not np.asarray(p.mask[j, i]).any() and float(p.weights[j, i]) == 0
            assert np.all(np.asarray(p.inputs[j, i, i + 1:]) == 0)
    np.testing.assert_allclose(np.asarray(p.weights), np.asarray(B.frame_weights(jnp.asarray(lengths), T_MAX)),
                               rtol=1e-6)
    flat = B.flatten_prefixes(p)
    assert flat.inputs.shape == (n * T_MAX, T_MAX, D) and flat.seq.shape == (n * T_MAX,)
    np.testing.assert_array_equal(np.asarray(flat.seq), np.repeat(np.arange(n), T_MAX))
    # the last valid prefix is the whole sequence
    last = np.asarray(p.inputs[np.arange(n), lengths - 1])
    np.testing.assert_array_equal(last, x)
    # unfilled dropouts inside the lengths are refused (eagerly); padding beyond them may hold anything
    bad = x.copy()
    bad[0, lengths[0] - 1, 0] = np.nan
    with pytest.raises(ValueError, match="fill dropouts first"):
        B.prefixes(bad, lengths)
    pad = x.copy()
    pad[0, lengths[0]:] = np.nan
    assert np.all(np.isfinite(np.asarray(B.prefixes(pad, lengths).inputs)))


def _targets(n, m=84, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, m)).astype(np.float32)
    return T.make_targets(T.TargetConfig(), jnp.asarray(v), "absolute")


def test_training_set_fills_dropouts_and_standardises():
    x, lengths = _seqs(2, n=5)
    lengths = np.maximum(lengths, 3)
    x[0, 1, 3:6] = np.nan  # left hand lost at frame 1
    x[1, 0, :] = np.nan  # empty first frame
    tg = _targets(5)
    ts = jax.jit(lambda a, b, c: B.training_set(a, b, c))(jnp.asarray(x), jnp.asarray(lengths), tg)
    xi = np.asarray(ts.inputs)
    assert np.all(np.isfinite(xi))
    np.testing.assert_array_equal(xi[0, 1, 3:6], x[0, 0, 3:6])  # held
    np.testing.assert_array_equal(xi[1, 0], x[1, 1])  # first valid frame
    assert np.all(xi[np.arange(T_MAX)[None] >= lengths[:, None]] == 0)
    np.testing.assert_allclose(np.asarray(ts.targets), np.asarray(tg.standardized()))
    np.testing.assert_allclose(np.asarray(ts.target_mean), np.asarray(tg.mean))
    valid = np.arange(T_MAX)[None] < lengths[:, None]
    np.testing.assert_allclose(np.asarray(ts.input_mean), xi[valid].mean(0), atol=1e-5)
    z = np.asarray(ts.normalized_inputs())[valid]
    np.testing.assert_allclose(z.std(0), 1.0, atol=1e-3)
    b = ts.rows(jnp.array([3, 1]))
    assert b.inputs.shape == (2, T_MAX, D) and b.targets.shape == (2, 84)
    np.testing.assert_array_equal(np.asarray(b.lengths), lengths[[3, 1]])
    np.testing.assert_array_equal(np.asarray(b.target_mean), np.asarray(ts.target_mean))


def test_training_set_validation():
    x, lengths = _seqs(3)
    with pytest.raises(ValueError, match="inputs"):
        B.training_set(jnp.zeros((4, 9)), jnp.asarray(lengths), _targets(4))
    with pytest.raises(ValueError, match="lengths"):
        B.training_set(jnp.asarray(x), jnp.asarray(lengths[:3]), _targets(4))
    with pytest.raises(ValueError, match="lengths"):
        B.training_set(jnp.asarray(x), jnp.asarray(lengths) + T_MAX, _targets(4))
    with pytest.raises(ValueError, match="targets"):
        B.training_set(jnp.asarray(x), jnp.asarray(lengths), _targets(3))
    with pytest.raises(ValueError, match="steepness"):
        B.FrameWeightConfig(steepness=-1.0)


def test_epoch_batches_is_a_permutation():
    idx = np.asarray(B.epoch_batches(jax.random.key(0), 10, 3))
    assert idx.shape == (3, 3) and len(set(idx.ravel())) == 9 and idx.max() < 10
    other = np.asarray(B.epoch_batches(jax.random.key(1), 10, 3))
    assert not np.array_equal(idx, other)
    with pytest.raises(ValueError, match="batch_size"):
        B.epoch_batches(jax.random.key(0), 10, 11)
    for n, bs, match in ((float("nan"), 2, "n must"), (10, True, "batch_size"), (10, 2.5, "batch_size")):
        with pytest.raises(ValueError, match=match):
            B.epoch_batches(jax.random.key(0), n, bs)
    with pytest.raises(ValueError, match="shares"):
        B.share_lengths(np.array([5]), (float("nan"),))
    with pytest.raises(ValueError, match="shares"):  # a bare int was a TypeError
        B.share_lengths(np.array([5]), 20)
    with pytest.raises(ValueError, match="midpoint"):
        B.FrameWeightConfig(midpoint="a")


def test_weighted_loss_over_prefixes_equals_eq14():
    """A causal model's per-step outputs weighted by normalised frame_weights, summed, give Eq. 14's
    (1/L) Σ γ_i ‖d − o_i‖² (the default raw γ are for train.weighted_loss, which divides by L itself)."""
    x, lengths = _seqs(4)
    rng = np.random.default_rng(4)
    d = rng.normal(size=(len(lengths), 5))
    o = rng.normal(size=(len(lengths), T_MAX, 5))  # one output per prefix
    w = np.asarray(B.frame_weights(jnp.asarray(lengths), T_MAX, B.FrameWeightConfig(normalize=True)), np.float64)
    got = np.sum(w * np.sum((d[:, None] - o) ** 2, -1), -1)
    for j, L in enumerate(lengths):
        i = np.arange(1, L + 1)
        gamma = 1 / (1 + np.exp(-10 * (i / L - 0.5)))
        want = np.sum(gamma * np.sum((d[j] - o[j, :L]) ** 2, -1)) / L
        assert got[j] == pytest.approx(want, rel=1e-5)
