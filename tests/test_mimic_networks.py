"""Pose-mapping networks and their training (jaxho.mimic.networks, jaxho.mimic.train)."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxho  # noqa: F401
from jaxho.mimic import networks as N
from jaxho.mimic import train as TR

SMALL = dict(hidden=8, n_layers=2, n_steps=4)
PRED = jax.jit(N.predict)  # one compile per architecture, shared by the tests
X = jax.random.normal(jax.random.PRNGKey(1), (12, 28))


STEP = jax.jit(N.stream_step)


def _stream(m, x):
    """θ (T, 7) of x (T, 28) streamed one sample at a time, and the final stream state."""
    st, t0 = N.stream_init(m, x[0])
    out = [t0]
    for t in range(1, len(x)):
        st, tt = STEP(m, st, x[t])
        out.append(tt)
    return np.stack(out), st


def _mapping(arch, key=jax.random.PRNGKey(0), dtype="float32"):
    names = N.ARCHS[arch]
    cfgs = tuple((n, N.component_config(n, dtype=dtype, **SMALL)) for n in names)
    nets = {n: N.init(jax.random.fold_in(key, i), c) for i, (n, c) in enumerate(cfgs)}
    return N.Mapping(nets=nets, arch=arch, cfgs=cfgs)


def test_paper_sizes():
    for name, (n_in, n_out) in N.COMPONENTS.items():
        c = N.component_config(name)
        assert (c.n_in, c.n_out, c.hidden, c.n_layers, c.n_steps) == (n_in, n_out, 101, 5, 15)
    assert N.component_config("single_ann").kind == "ann"
    assert N.COMPONENTS["wv"] == (12, 3) and N.COMPONENTS["arm"] == (3, 4) and N.COMPONENTS["wrist1"] == (7, 3)


@pytest.mark.parametrize("arch", ["A", "single_ann"])
def test_predict_is_causal_and_streaming_matches(arch):
    m = _mapping(arch)
    x = X
    pred = PRED
    th = pred(m, x)
    assert th.shape == (12, 7) and bool(jnp.all(jnp.isfinite(th)))
    # changing the future never changes the past
    th2 = pred(m, x.at[8:].set(5.0))
    np.testing.assert_allclose(th2[:8], th[:8], atol=1e-6)
    assert not np.allclose(th2[8:], th[8:])
    np.testing.assert_allclose(_stream(m, x)[0], th, atol=1e-5)


def test_dropouts_are_held_not_sent_to_the_joints():
    """A tracker dropout (NaN or inf anywhere in a sample) used to propagate NaN joint targets for a whole window
    (about a second at 40 Hz); the gate holds the last good sample, in predict and in the stream alike."""
    m = _mapping("A")
    bad = X.at[3].set(jnp.nan).at[7, 12].set(jnp.inf).at[8, 0].set(jnp.nan)
    held = X.at[3].set(X[2]).at[7].set(X[6]).at[8].set(X[6])
    th = PRED(m, bad)
    assert bool(jnp.all(jnp.isfinite(th)))
    np.testing.assert_allclose(th, PRED(m, held), atol=1e-6)
    np.testing.assert_allclose(PRED(m, X.at[:2].set(jnp.nan)), PRED(m, X.at[:2].set(X[2])), atol=1e-6)
    streamed, st = _stream(m, bad)
    np.testing.assert_allclose(streamed, th, atol=1e-5)
    with pytest.raises(ValueError, match="x0 must be finite"):
        N.stream_init(m, bad[3])
    # a finite coordinate beyond MAX_COORD (3e38 overflowed inside the LSTM: ~29 rows of NaN joint targets) is
    # a dropout too; an empty trajectory is refused by name
    far = X.at[10, 0:3].set(3e38).at[12, 5].set(1e5)
    np.testing.assert_allclose(PRED(m, far), PRED(m, X.at[10].set(X[9]).at[12].set(X[11])), atol=1e-6)
    np.testing.assert_allclose(_stream(m, far)[0], PRED(m, far), atol=1e-5)
    with pytest.raises(ValueError, match="x0 must be finite"):
        N.stream_init(m, far[10])
    with pytest.raises(ValueError, match="x must have shape"):
        N.predict(m, np.zeros((0, 28), np.float32))
    # q and −q are one orientation: any device quaternion's sign gives the same joints (it gave 3.3 rad apart)
    flipped = X.at[:, 12:16].multiply(-1.0).at[5:, 20:24].multiply(-1.0)
    np.testing.assert_allclose(PRED(m, flipped), PRED(m, X), atol=1e-6)
    for fn, arg, name in ((PRED, X[:, :27], "x"), (PRED, X[0], "x"), (STEP, X[0, :27], "x_t")):
        with pytest.raises(ValueError, match=f"{name} must have shape"):
            fn(m, arg) if fn is PRED else fn(m, st, arg)


def test_architecture_A_wires_eq6():
    """arm-RNN sees J = P_R - wv: shifting P_R and wv's output bias together leaves θ1..θ4 unchanged."""
    m = _mapping("A")
    x = X
    shift = jnp.array([0.3, -0.2, 0.1])
    wv = m.nets["wv"]
    m2 = m.replace(nets={**m.nets, "wv": wv.replace(y_scale=wv.y_scale.replace(mean=wv.y_scale.mean + shift))})
    x2 = x.at[:, 0:3].add(shift)
    a, b = PRED(m, x), PRED(m2, x2)
    np.testing.assert_allclose(a[:, :4], b[:, :4], atol=1e-5)  # arm joints: same J
    assert not np.allclose(a[:, 4:], b[:, 4:])  # wrist-RNN1 sees the shifted wv


def test_windows_pad_with_first_sample():
    x = jnp.arange(5.0)[:, None]
    w = N.windows(x, 3)
    np.testing.assert_array_equal(w[:, :, 0], [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4]])


def test_config_validation():
    with pytest.raises(ValueError, match="kind"):
        N.NetConfig(kind="gru").validate()
    with pytest.raises(ValueError, match="hidden"):
        N.component_config("wv", hidden=0)
    with pytest.raises(ValueError, match="name"):
        N.component_config("elbow")
    with pytest.raises(ValueError, match="arch"):
        N.predict(_mapping("A").replace(arch="C"), jnp.zeros((3, 28)))


def test_float64_networks():
    with jax.enable_x64(True):
        m = _mapping("single_ann", dtype="float64")
        th = N.predict(m, jnp.zeros((5, 28), jnp.float64))
        assert th.dtype == jnp.float64


def _toy(key, n=6, T=30, d=3):
    x = jax.random.normal(key, (n, T, d))
    y = jnp.concatenate([jnp.cumsum(x[..., :1], 1) * 0.1, x[..., 1:2] ** 2], -1)  # needs memory, nonlinear
    return x, y


def test_stacked_training_learns_and_lanes_are_independent():
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    ca = N.NetConfig(n_in=3, n_out=2, **SMALL)
    cb = N.NetConfig(n_in=5, n_out=1, **SMALL)
    da = _toy(k1)
    xb = jax.random.normal(k2, (6, 30, 5))
    db = (xb, xb[..., :1] * 2.0)
    tcfg = TR.TrainConfig(n_steps=60, batch=16, log_every=20, lr=1e-2, n_eval=64)
    (pa, pb), info = TR.train_stack(jax.random.PRNGKey(4), [ca, cb], [da, db], tcfg)
    loss = info["loss"]  # (3, 2)
    assert np.all(loss[-1] < loss[0])
    assert pa.lstm[0][0].shape == (3, 32) and pb.lstm[0][0].shape == (5, 32) and pb.w_out.shape == (8, 1)
    # lane 0 trained alone (same key) ends where it ended inside the stack
    (pa_alone,), _ = TR.train_stack(jax.random.PRNGKey(4), [ca], [da], tcfg)
    for u, v in zip(jax.tree_util.tree_leaves(pa), jax.tree_util.tree_leaves(pa_alone)):
        np.testing.assert_allclose(u, v, atol=2e-4)


def test_training_validates():
    c = N.NetConfig(n_in=3, n_out=2, **SMALL)
    x, y = _toy(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="match"):
        TR.train_stack(jax.random.PRNGKey(0), [c], [(x, y[..., :1])])
    with pytest.raises(ValueError, match="non-finite"):
        TR.train_stack(jax.random.PRNGKey(0), [c], [(x.at[0, 0, 0].set(jnp.nan), y)])
    with pytest.raises(ValueError, match="n_steps"):
        TR.TrainConfig(n_steps=0).validate()


@pytest.mark.parametrize("portable", [False, True], ids=["orbax", "msgpack"])
def test_checkpoint_round_trip(tmp_path, portable):
    m = _mapping("A")
    TR.save_mapping(tmp_path / "a", m, extra={"note": "test"}, portable=portable)
    assert (tmp_path / "a" / "params.msgpack").exists() == portable
    m2 = TR.load_mapping(tmp_path / "a")
    assert m2.arch == "A" and dict(m2.cfgs)["arm"] == dict(m.cfgs)["arm"]
    # device arrays, not numpy (which a jitted stream_step would copy in on every sample)
    assert all(isinstance(a, jax.Array) for a in jax.tree_util.tree_leaves(m2.nets))
    for a, b in zip(jax.tree_util.tree_leaves(m2.nets), jax.tree_util.tree_leaves(m.nets)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="path"):
        TR.load_mapping(tmp_path / "missing")


def test_portable_checkpoint_errors(tmp_path):
    m = _mapping("A")
    d = TR.save_mapping(tmp_path / "a", m, portable=True)
    blob = (d / "params.msgpack").read_bytes()
    (d / "params.msgpack").write_bytes(blob[:-7] + bytes(7))
    with pytest.raises(ValueError, match="checksum"):
        TR.load_mapping(d)
    # a mapping.json whose configs do not match the stored parameters (another width)
    e = TR.save_mapping(tmp_path / "b", m, portable=True)
    meta = json.loads((e / "mapping.json").read_text())
    meta["cfgs"]["arm"]["hidden"] += 1
    (e / "mapping.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="params.msgpack"):
        TR.load_mapping(e)
    # edited or incomplete mapping.json, no parameters: a ValueError naming the file, never a raw traceback
    meta["cfgs"]["arm"]["hidden"] -= 1
    for text, match in (("{bad", "not valid JSON"), ("[1]", "not a jaxho-mimic-v1"),
                        (json.dumps({k: v for k, v in meta.items() if k != "cfgs"}), "cfgs must hold"),
                        (json.dumps(dict(meta, cfgs={k: v for k, v in meta["cfgs"].items() if k != "wrist1"})),
                         "cfgs must hold"),
                        (json.dumps(dict(meta, cfgs={k: dict(v, foo=1) for k, v in meta["cfgs"].items()})),
                         "invalid component config")):
        (e / "mapping.json").write_text(text)
        with pytest.raises(ValueError, match=match):
            TR.load_mapping(e)
    (e / "mapping.json").write_text(json.dumps(meta))
    (e / "params.msgpack").unlink()
    with pytest.raises(ValueError, match="neither params.msgpack nor params"):
        TR.load_mapping(e)
