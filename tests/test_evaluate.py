"""Fig. 3 metrics: perfect predictions, known offsets, separate → absolute consistency, share gathering."""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxho import evaluate as ev
from jaxho.data import batching
from jaxho.data import targets as T

CFG = T.TargetConfig(n_fit=40)
ECFG = ev.EvalConfig(dt=0.05, n_steps=50)
_EV = jax.jit(ev.evaluate, static_argnums=(0, 1, 4))  # one compile per shape


def _hands(n, seed=0):
    """Random final (left, right) hands (n, 2, 3) in the handover region, and durations (n,)."""
    r = np.random.default_rng(seed)
    mid = np.stack([r.uniform(0.4, 0.7, n), r.uniform(-0.25, 0.25, n), r.uniform(0.85, 1.05, n)], -1)
    yaw = r.uniform(-0.5, 0.5, n)
    w = r.uniform(0.2, 0.6, n)
    d = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros(n)], -1) * w[:, None] / 2  # right − left = 2d
    hands = np.stack([mid - d, mid + d], 1)
    return jnp.asarray(hands, jnp.float32), jnp.asarray(r.uniform(1.0, 2.4, n), jnp.float32)


@pytest.fixture(scope="module")
def data():
    hands, tau = _hands(3)
    va, vs = jax.jit(lambda h, t: (T.absolute_targets(CFG, h, t), T.separate_targets(CFG, h, t)))(hands, tau)
    return hands, tau, va, vs


def test_perfect_absolute_predictions(data):
    _, _, va, _ = data
    e = _EV(CFG, ECFG, va, va, "absolute")
    for k in ("goal", "angle", "distance"):
        np.testing.assert_allclose(e[k], 0.0, atol=1e-6)
    # the DMP fitted to the minimum-jerk path reproduces it (the truth is the exact path)
    assert float(e["trajectory"].max()) < 5e-3


def test_perfect_separate_predictions_match_absolute(data):
    """D_s targets of the same hands convert to the D_a goal, β and s (separate → absolute consistency)."""
    _, _, va, vs = data
    e = _EV(CFG, ECFG, vs, va, "separate")
    for k in ("goal", "angle", "distance"):
        np.testing.assert_allclose(e[k], 0.0, atol=1e-5)
    assert float(e["trajectory"].max()) < 5e-3
    sa = jax.jit(lambda v: ev.summarize_absolute(CFG, ECFG, v))(va)
    ss = jax.jit(lambda v: ev.summarize_separate(CFG, ECFG, v))(vs)
    np.testing.assert_allclose(ss.traj, sa.traj, atol=5e-3)


def test_known_offsets_exact():
    r = np.random.default_rng(1)
    K = 7
    truth = ev.Summary(traj=jnp.asarray(r.normal(size=(4, K, 3))), goal=jnp.asarray(r.normal(size=(4, 3))),
                       beta=jnp.asarray(r.uniform(-3, 3, 4)), s=jnp.asarray(r.uniform(0.2, 0.6, 4)))
    delta = np.array([0.03, -0.04, 0.0])
    pred = ev.Summary(traj=truth.traj + delta, goal=truth.goal - delta, beta=truth.beta + 2 * math.pi - 0.1,
                      s=truth.s - 0.05)
    mask = jnp.ones((4, K), bool).at[:, -2:].set(False)
    # masked samples must not count: make them wildly wrong
    pred = pred.replace(traj=jnp.where(mask[..., None], pred.traj, 100.0))
    e = ev.errors(pred, truth, mask)
    np.testing.assert_allclose(e["trajectory"], 0.05, rtol=1e-6)
    np.testing.assert_allclose(e["goal"], 0.05, rtol=1e-6)
    np.testing.assert_allclose(e["angle"], 0.1, rtol=1e-5)
    np.testing.assert_allclose(e["distance"], 0.05, rtol=1e-6)


def test_translated_dmp_gives_translation_error(data):
    """Shifting a D_a DMP's start and goal by δ translates its rollout: errors |δ| (up to the fit error)."""
    _, _, va, _ = data
    delta = jnp.array([0.02, 0.05, -0.04], va.dtype)
    p = va.at[:, 0:3].add(delta).at[:, 3:6].add(delta)
    e = _EV(CFG, ECFG, p, va, "absolute")
    n = float(jnp.linalg.norm(delta))
    np.testing.assert_allclose(e["goal"], n, rtol=1e-5)
    np.testing.assert_allclose(e["trajectory"], n, atol=5e-3)
    np.testing.assert_allclose(e["distance"], 0.0, atol=1e-6)


def test_separate_arm_goal_swap_changes_angle_by_pi(data):
    """Swapping the two arms' goals keeps the midpoint and distance but turns β by π."""
    _, _, va, vs = data
    a, b = vs[:, :82], vs[:, 82:]
    sw = jnp.concatenate([a.at[:, 3:6].set(b[:, 3:6]), b.at[:, 3:6].set(a[:, 3:6])], -1)
    e = _EV(CFG, ECFG, sw, va, "separate")
    np.testing.assert_allclose(e["goal"], 0.0, atol=1e-5)
    np.testing.assert_allclose(e["distance"], 0.0, atol=1e-5)
    np.testing.assert_allclose(e["angle"], math.pi, atol=1e-4)


def test_batch_shapes_and_broadcast(data):
    _, _, va, _ = data
    pred = jnp.stack([va, va.at[:, 3].add(0.1)], 1)  # (N, S=2, 84)
    e = _EV(CFG, ECFG, pred, va[:, None, :], "absolute")
    assert all(v.shape == (3, 2) for v in e.values())
    np.testing.assert_allclose(e["goal"][:, 1], 0.1, rtol=1e-5)
    m = ev.mean_by_share(e)
    assert m["goal"].shape == (2,) and m["goal"][1] == pytest.approx(0.1, rel=1e-5)
    m2 = ev.mean_by_share(e, valid=np.array([1, 0, 0]))
    assert m2["goal"][1] == pytest.approx(float(e["goal"][0, 1]))
    g = np.array(e["goal"], np.float64)
    g[1] = np.nan  # a NaN row masked out does not leak into the mean
    m3 = ev.mean_by_share({"goal": g}, valid=np.array([1, 0, 1]))
    np.testing.assert_allclose(m3["goal"], g[[0, 2]].mean(0))


def test_prefix_outputs_pick_share_rows():
    lengths = jnp.array([5, 10, 1, 7])
    Tm = 10
    out = jnp.broadcast_to(jnp.arange(Tm, dtype=jnp.float32)[None, :, None], (4, Tm, 2))
    got = ev.prefix_outputs(out, lengths)
    expect = batching.share_lengths(lengths) - 1
    np.testing.assert_array_equal(got[..., 0], expect)
    np.testing.assert_array_equal(got[:, -1, 0], lengths - 1)  # 100 % = the last frame
    assert got.shape == (4, 5, 2)


def test_float64():
    with jax.enable_x64(True):
        hands, tau = _hands(2, seed=3)
        hands, tau = hands.astype(jnp.float64), tau.astype(jnp.float64)
        va = jax.jit(lambda h, t: T.absolute_targets(CFG, h, t))(hands, tau)
        e = jax.jit(lambda p: ev.evaluate(CFG, ECFG, p, p, "absolute"))(va)
        assert e["trajectory"].dtype == jnp.float64
        assert float(e["goal"].max()) == 0.0 and float(e["trajectory"].max()) < 5e-3


def _with_tau(va, tau):
    """D_a vectors va (N, 84) with their τ (the entry before β and s) replaced."""
    return va.at[:, -3].set(tau)


def test_true_tau_must_be_positive_and_finite(data):
    _, tau, va, _ = data
    np.testing.assert_allclose(T.decode_absolute(va, CFG.dmp.n_basis).dmp.tau, tau, rtol=1e-6)  # τ's slot
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="truth_abs"):
            ev.evaluate(CFG, ECFG, va, _with_tau(va, bad), "absolute")
        with pytest.raises(ValueError, match="v_abs"):
            ev.truth_summary(CFG, ECFG, _with_tau(va, bad))
    jax.jit(lambda v: ev.truth_summary(CFG, ECFG, v))(_with_tau(va, 0.0))  # traced: not checked


def test_tau_beyond_the_horizon_warns(data):
    _, _, va, _ = data
    long = _with_tau(va, ECFG.n_steps * ECFG.dt + 0.1)  # 2.6 s against a 2.5 s horizon
    with pytest.warns(UserWarning, match=r"2\.600 s.*n_steps") as rec:
        s_warn, m_warn = ev.truth_summary(CFG, ECFG, long)
    assert rec[0].filename == __file__  # points at the caller
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s_ok, m_ok = ev.truth_summary(CFG, ECFG, va)  # within the horizon: silent
    assert m_warn.shape == m_ok.shape


def test_bad_input(data):
    _, _, va, vs = data
    with pytest.raises(ValueError, match="kind"):
        ev.evaluate(CFG, ECFG, va, va, "both")
    with pytest.raises(ValueError, match="pred must"):
        ev.evaluate(CFG, ECFG, vs, va, "absolute")
    with pytest.raises(ValueError, match="truth_abs"):
        ev.evaluate(CFG, ECFG, vs, vs, "separate")
    with pytest.raises(ValueError, match="outputs"):
        ev.prefix_outputs(jnp.zeros((3, 4)), jnp.array([1, 2, 3]))
    with pytest.raises(ValueError, match="lengths"):
        ev.prefix_outputs(jnp.zeros((3, 4, 2)), jnp.array([1, 2, 5]))
    with pytest.raises(ValueError, match="dt"):
        ev.EvalConfig(dt=0.0)
    with pytest.raises(ValueError, match="dt"):
        ev.EvalConfig(dt="0.1")
    with pytest.raises(ValueError, match="n_steps"):
        ev.EvalConfig(n_steps=float("nan"))
    with pytest.raises(ValueError, match="errs"):
        ev.mean_by_share({"goal": np.zeros(3)})
