"""Streaming synthetic predictor: save/load round trip, step == full-sequence apply, NaN holding, jit/vmap,
bad input, and the shipped checkpoint (when present)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxho import checkpoint, models
from jaxho.data import targets as targets_lib
from jaxho.synthetic_predictor import (DEFAULT_PATH, PredictorStats, load_synthetic_predictor,
                                       save_synthetic_predictor, target_config_from_dict, target_config_to_dict)

CFG = {"kind": "lstm", "n_in": 12, "n_out": 84, "hidden": 8, "n_layers": 2, "mlp": [8]}


def _stats(seed=0, m=84):
    r = np.random.default_rng(seed)
    return PredictorStats(input_mean=jnp.asarray(r.normal(size=12)), input_std=jnp.asarray(r.uniform(0.5, 2, 12)),
                          target_mean=jnp.asarray(r.normal(size=m)), target_std=jnp.asarray(r.uniform(0.1, 3, m)))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("pred") / "ck"
    model, params = models.init(CFG, jax.random.key(1))
    tcfg = targets_lib.TargetConfig(approach_offset=0.07)
    stats = _stats()
    save_synthetic_predictor(path, params, CFG, stats, tcfg, extra={"note": "test"})
    return path, model, params, stats, tcfg


def test_round_trip_metadata(saved):
    path, _, _, stats, tcfg = saved
    p = load_synthetic_predictor(path)
    assert p.config["extra"]["note"] == "test"
    assert p.target_config == tcfg
    assert p.n_out == 84 and p.n_basis == 25
    np.testing.assert_allclose(p.stats.target_std, stats.target_std, rtol=1e-12)


def test_target_config_dict_round_trip():
    c = targets_lib.TargetConfig(distance_offset=0.13, robot=targets_lib.RobotInit(distance=0.25))
    assert target_config_from_dict(json.loads(json.dumps(target_config_to_dict(c)))) == c
    with pytest.raises(ValueError, match="target_config"):
        target_config_from_dict({"bogus": 1})


def test_step_matches_full_sequence(saved):
    path, model, params, stats, _ = saved
    p = load_synthetic_predictor(path)
    x = jax.random.normal(jax.random.key(2), (7, 12)) * 0.3 + 1.0
    full = model.apply(params, ((x - stats.input_mean) / stats.input_std)[None])[0]  # (T, 84) standardised
    expect = np.asarray(full) * np.asarray(stats.target_std) + np.asarray(stats.target_mean)
    ys = jax.jit(p.predict_sequence)(x)
    assert ys.shape == (7, 84)
    np.testing.assert_allclose(ys, expect, rtol=2e-4, atol=2e-4 * np.abs(expect).max())
    # step by step under jit, predictor passed as a pytree argument
    step = jax.jit(lambda pred, c, s: pred.step(c, s))
    c = p.init_carry()
    for k in range(7):
        c, y = step(p, c, x[k])
        np.testing.assert_allclose(y, ys[k], rtol=1e-5, atol=1e-5 * np.abs(expect).max())
    assert int(c.n) == 7 and bool(c.seen.all())


def test_nan_points_hold_last_valid(saved):
    p = load_synthetic_predictor(saved[0])
    x = np.asarray(jax.random.normal(jax.random.key(3), (5, 12)))
    x_nan = x.copy()
    x_nan[2, 0:3] = np.nan  # left wrist lost in frame 2
    x_nan[3, 6:12] = np.nan  # right arm lost in frame 3
    x_held = x.copy()
    x_held[2, 0:3] = x[1, 0:3]
    x_held[3, 6:12] = x[2, 6:12]
    x_nan[4, 3:6] = 3e38  # a finite coordinate beyond MAX_COORD is a tracker fault too (the shared gate)
    x_held[4, 3:6] = x[3, 3:6]
    a, b = p.predict_sequence(jnp.asarray(x_nan)), p.predict_sequence(jnp.asarray(x_held))
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    # nothing seen yet: the training mean stands in, still finite
    y = p.step(p.init_carry(), jnp.full((12,), jnp.nan))[1]
    assert np.all(np.isfinite(y))


def test_vmap_over_streams(saved):
    p = load_synthetic_predictor(saved[0])
    xs = jax.random.normal(jax.random.key(4), (3, 4, 12))
    batched = jax.vmap(p.predict_sequence)(xs)
    for i in range(3):
        np.testing.assert_allclose(batched[i], p.predict_sequence(xs[i]), rtol=1e-5, atol=1e-5)


def test_decode_gives_positive_tau(saved):
    p = load_synthetic_predictor(saved[0])
    y = jnp.zeros(84).at[81].set(-3.0)
    t = p.decode(y)
    assert t.dmp.goal.shape == (3,) and float(t.dmp.tau) > 0


def test_bad_input(saved, tmp_path):
    p = load_synthetic_predictor(saved[0])
    with pytest.raises(ValueError, match="sample"):
        p.step(p.init_carry(), jnp.zeros(11))
    with pytest.raises(ValueError, match="x must"):
        p.predict_sequence(jnp.zeros((3, 4, 12)))
    with pytest.raises(checkpoint.CheckpointError):
        load_synthetic_predictor(tmp_path / "missing")
    # a plain save_model without statistics is refused
    model, params = models.init(CFG, jax.random.key(0))
    checkpoint.save_model(tmp_path / "plain", params, CFG)
    with pytest.raises(checkpoint.CheckpointError, match="stats"):
        load_synthetic_predictor(tmp_path / "plain")
    bad = _stats().replace(target_std=-jnp.ones(84))
    with pytest.raises(checkpoint.CheckpointError, match="target_std"):
        save_synthetic_predictor(tmp_path / "bad", params, CFG, bad, targets_lib.TargetConfig())
    # edited config.json: every error names the file and the key
    import json
    import shutil

    cfg = json.loads((saved[0] / "config.json").read_text())
    for name, edit, match in (("str", lambda e: e["stats"].update(input_mean=["a"] * 12), "input_mean"),
                              ("dict", lambda e: e["stats"].update(input_mean={"a": 1}), "input_mean"),
                              ("robot", lambda e: e["target_config"].update(robot=[1]), "robot")):
        d = tmp_path / f"edit_{name}"
        shutil.copytree(saved[0], d)
        c = json.loads(json.dumps(cfg))
        edit(c["extra"])
        (d / "config.json").write_text(json.dumps(c))
        with pytest.raises(checkpoint.CheckpointError, match=f"config.json.*{match}"):
            load_synthetic_predictor(d)
    # NaN weights (checksum made to match) are refused at load, naming the parameter
    nan_params = jax.tree.map(lambda a: a, params)
    first = jax.tree_util.tree_flatten_with_path(nan_params)[0][0][0]
    nan_params = jax.tree_util.tree_map_with_path(lambda k, a: a * jnp.nan if k == first else a, nan_params)
    checkpoint.save_model(tmp_path / "nanw", nan_params, CFG)
    with pytest.raises(checkpoint.CheckpointError, match="NaN or inf parameters"):
        checkpoint.load_model(tmp_path / "nanw")


@pytest.mark.skipif(not (DEFAULT_PATH / "config.json").is_file(), reason="shipped checkpoint not present")
def test_shipped_checkpoint_predicts_plausible_goals():
    """The shipped model on a few synthetic motions: finite output, goals near the training goal range."""
    from jaxho.data import synthetic

    p = load_synthetic_predictor()
    assert p.config["model"]["kind"] == "lstm" and p.n_out == 84
    ds = synthetic.generate(jax.random.key(123), synthetic.SceneConfig(), 4)
    x = ds.robot_landmarks()
    ys = jax.jit(jax.vmap(p.predict_sequence))(x)
    last = ys[jnp.arange(4), ds.lengths - 1]
    assert np.all(np.isfinite(last))
    goal = np.asarray(p.decode(last).dmp.goal)
    truth = np.asarray(jax.jit(lambda h, t: targets_lib.absolute_targets(p.target_config, h, t))(
        ds.final_hands, (ds.lengths - 1) / ds.rate_hz))[:, 3:6]
    # much closer to the truth than the spread of the training goals (x, y ranges 0.3 and 0.5 m)
    assert np.median(np.linalg.norm(goal - truth, axis=-1)) < 0.1


def test_x64_mode(saved):
    """Under jax_enable_x64 the statistics and output are float64, the network stays float32; same values."""
    x = np.asarray(jax.random.normal(jax.random.key(5), (3, 12)))
    y32 = np.asarray(load_synthetic_predictor(saved[0]).predict_sequence(jnp.asarray(x, jnp.float32)))
    with jax.enable_x64(True):
        p = load_synthetic_predictor(saved[0])
        y64 = p.predict_sequence(jnp.asarray(x, jnp.float64))
        assert y64.dtype == jnp.float64 and p.init_carry().lstm.h.dtype == jnp.float32
    np.testing.assert_allclose(y64, y32, rtol=1e-4, atol=1e-4 * np.abs(y32).max())


def test_train_command_on_synthetic_handovers(tmp_path, capsys):
    """``jaxho train --synthetic N`` writes OUT/predictor, a SyntheticPredictor the controller can use."""
    from jaxho import control, robots, train

    out = tmp_path / "syn"
    small = ["--hidden", "8", "--steps", "2", "--batch", "4", "--val-fraction", "0.34", "--quiet"]
    assert train.main(["--synthetic", "6", "--out", str(out), *small]) == 0
    assert json.loads(capsys.readouterr().out)["out"] == str(out / "predictor")
    pred = load_synthetic_predictor(out / "predictor")
    rec = pred.config["extra"]["training"]
    assert rec["n_motions"] == 6 and rec["n_val"] == 2 and rec["recipe"]["hidden"] == 8
    assert set(rec["val_errors_by_share"]) >= {"shares", "goal"}
    from jaxho import predict

    with pytest.raises(ValueError, match="synthetic-scene predictor"):  # `jaxho score --checkpoint` says so
        predict.load_predictor(out / "predictor")
    ctrl = control.Controller(robots.load("nextage"), pred.streaming_model(), control.ControllerConfig())
    assert ctrl.model.params is pred
    assert train.main(["--synthetic", "6", "--out", str(out), *small]) == 2  # never overwrites
    assert "exists" in capsys.readouterr().err
    import shutil

    shutil.rmtree(out / "predictor")  # as if interrupted after the run: the same command resumes and finishes
    assert train.main(["--synthetic", "6", "--out", str(out), *small]) == 0
    again = load_synthetic_predictor(out / "predictor")
    for a, b in zip(jax.tree_util.tree_leaves(again.params), jax.tree_util.tree_leaves(pred.params)):
        np.testing.assert_array_equal(a, b)
    shutil.rmtree(out / "predictor")  # another recipe never continues this run
    assert train.main(["--synthetic", "6", "--out", str(out), *small, "--steps", "3"]) == 2
    assert "another training (recipe.steps 2 -> 3)" in capsys.readouterr().err
    for extra, flag in ((["--hidden", "0"], "--hidden"), (["--scene", '{"nope": 1}'], "--scene"),
                        (["--scene", "[1]"], "--scene"), (["--scene", '{"sensor": {"nope": 1}}'], "--scene"),
                        (["--data", str(tmp_path / "x.npz")], "--synthetic")):
        assert train.main(["--synthetic", "6", "--out", str(tmp_path / "bad"), *small, *extra]) == 2
        assert flag in capsys.readouterr().err
