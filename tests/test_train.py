"""Tests of jaxho.train and jaxho.checkpoint: Eq. 14, the jitted step (also sharded over 4 CPU devices),
fit/resume (in-process and by killing a training process), shipped-model round trip and clear errors."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxho import models, train
from jaxho.checkpoint import CheckpointError, load_model, open_manager, restore_latest, save_model

N, T, D_IN, N_OUT = 16, 8, 12, 7
MCFG = {"kind": "lstm", "n_in": D_IN, "n_out": N_OUT, "hidden": 8, "n_layers": 1, "mlp": [8]}
REPO = Path(__file__).resolve().parents[1]
# a failed orbax restore leaves an asyncio coroutine that complains when garbage-collected later
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


def _data(seed=0, n=N):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(3, T + 1, n)
    mask = np.arange(T)[None] < lengths[:, None]
    x = rng.normal(size=(n, T, D_IN)).astype(np.float32) * mask[..., None]
    y = (x[:, :3, :N_OUT].mean(1) + 0.5).astype(np.float32)  # learnable from the first samples
    gamma = (1.0 / (1.0 + np.exp(-(np.arange(T) - 3.0)))).astype(np.float32)[None].repeat(n, 0)
    return {"x": x, "y": y, "mask": mask, "gamma": gamma}


def _numpy_eq14(pred, target, mask, gamma, alpha):
    out = []
    for j in range(pred.shape[0]):
        L = mask[j].sum()
        if L == 0:
            continue
        err = ((pred[j] - target[j]) ** 2 * alpha).sum(-1)
        out.append((gamma[j] * err * mask[j]).sum() / L)
    return np.mean(out)


# ---------------------------------------------------------------------------------------------- loss


@pytest.mark.parametrize("m", [84, 164])
def test_weighted_loss_matches_eq14(m):
    rng = np.random.default_rng(m)
    B = 5
    pred = rng.normal(size=(B, T, m)).astype(np.float32)
    target = rng.normal(size=(B, m)).astype(np.float32)
    mask = np.arange(T)[None] < rng.integers(1, T + 1, B)[:, None]
    mask[2] = False  # an all-padding sequence must not count
    gamma = rng.uniform(0.1, 1.0, size=(B, T)).astype(np.float32)
    alpha = rng.uniform(0.5, 3.0, size=m).astype(np.float32)
    got = train.weighted_loss(jnp.asarray(pred), target, mask, gamma, alpha)
    np.testing.assert_allclose(got, _numpy_eq14(pred, target, mask, gamma, alpha), rtol=1e-5)
    # alpha weights outputs: doubling the weight of output 0 changes the loss by its own share only
    a2 = alpha.copy()
    a2[0] *= 2
    share = _numpy_eq14(pred[..., :1], target[:, :1], mask, gamma, alpha[:1])
    np.testing.assert_allclose(train.weighted_loss(pred, target, mask, gamma, a2), got + share, rtol=1e-5)
    # defaults: no mask, gamma, alpha = plain MSE summed over outputs
    np.testing.assert_allclose(train.weighted_loss(pred, target), ((pred - target[:, None]) ** 2).sum(-1).mean(),
                               rtol=1e-5)


def test_weighted_loss_of_bfloat16_predictions_in_float32():
    """A bf16 model's predictions are scored in float32: the bf16 values exactly, not a bf16 sum of bf16
    squares (which rounded the loss to 3 significant digits)."""
    rng = np.random.default_rng(3)
    pred = jnp.asarray(rng.normal(size=(64, T, 84)), jnp.bfloat16)
    target = rng.normal(size=(64, 84)).astype(np.float32)
    got = train.weighted_loss(pred, target)
    assert got.dtype == jnp.float32
    want = _numpy_eq14(np.asarray(pred, np.float64), target, np.ones((64, T), bool), np.ones((64, T)), np.ones(84))
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_weighted_loss_validates_shapes():
    pred = jnp.zeros((2, T, 4))
    with pytest.raises(ValueError, match="target"):
        train.weighted_loss(pred, jnp.zeros((2, 5)))
    with pytest.raises(ValueError, match="mask"):
        train.weighted_loss(pred, jnp.zeros((2, 4)), mask=jnp.ones((2, T + 1)))
    with pytest.raises(ValueError, match="gamma"):
        train.weighted_loss(pred, jnp.zeros((2, 4)), gamma=jnp.ones((3,)))
    with pytest.raises(ValueError, match="alpha"):
        train.weighted_loss(pred, jnp.zeros((2, 4)), alpha=jnp.ones((5,)))
    with pytest.raises(ValueError, match="pred"):
        train.weighted_loss(jnp.zeros((2, 4)), jnp.zeros((2, 4)))


def test_train_config_validation_and_round_trip():
    cfg = train.TrainConfig(lr=3e-4, steps=10, schedule="cosine")
    assert train.TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    for bad in ({"lr": -1.0}, {"schedule": "step"}, {"batch_size": 0}, {"checkpoint_every": -1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            train.TrainConfig(**bad)
    for bad in ({"lr": "0.1"}, {"grad_clip": float("nan")}, {"grad_clip": "1"}, {"final_lr_factor": float("nan")},
                {"final_lr_factor": -0.1}, {"weight_decay": float("inf")}, {"seed": 2**70}, {"steps": 2.5},
                {"log_every": True}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            train.TrainConfig(**bad)
    assert train.TrainConfig(grad_clip=None).grad_clip is None
    with pytest.raises(ValueError, match="unknown"):
        train.TrainConfig.from_dict({"learning_rate": 1.0})
    sched = train.make_schedule(train.TrainConfig(lr=1.0, steps=100, warmup_steps=10))
    assert float(sched(0)) == 0.0 and abs(float(sched(10)) - 1.0) < 1e-6 and float(sched(100)) < 0.02
    # no warm-up: the first step at the full rate in every schedule, and a 1-step run is valid (warmup_cosine
    # started at 0 and failed in optax for steps=1); a seed JAX would cut to 32 bits is refused
    for name in ("constant", "cosine", "warmup_cosine", "linear"):
        for steps in (1, 5):
            sched = train.make_schedule(train.TrainConfig(lr=1.0, steps=steps, warmup_steps=0, schedule=name))
            assert abs(float(sched(0)) - 1.0) < 1e-6, (name, steps)
    with pytest.raises(ValueError, match="seed"):
        train.TrainConfig(seed=2**32)


# ---------------------------------------------------------------------------------------------- step


@pytest.fixture(scope="module")
def step_setup():
    model = models.build(MCFG)
    cfg = train.TrainConfig(lr=1e-2, steps=50, warmup_steps=0, schedule="constant")
    opt = train.make_optimizer(cfg)
    calls = []

    def extra(pred, batch):  # user loss: pull the last prediction of every sequence to 0 (traced once)
        calls.append(1)
        return jnp.mean(pred[:, -1] ** 2), {"last_sq": jnp.mean(pred[:, -1] ** 2)}

    step = train.make_train_step(model, opt, train.make_loss(np.ones(N_OUT), extra=extra, extra_weight=0.1))
    return model, opt, step, calls


def test_train_step_learns_and_reports_metrics(step_setup):
    model, opt, step, calls = step_setup
    data = _data()
    state = train.init_state(model, opt, jax.random.key(0), D_IN)
    losses = []
    for _ in range(30):
        state, metrics = step(state, data)
        losses.append(float(metrics["loss"]))
    assert int(state.step) == 30
    assert set(metrics) >= {"loss", "grad_norm", "loss_eq14", "loss_extra", "last_sq"}
    assert losses[-1] < 0.5 * losses[0]
    np.testing.assert_allclose(metrics["loss"], metrics["loss_eq14"] + 0.1 * metrics["loss_extra"], rtol=1e-5)
    assert len(calls) == 1  # traced once, no retracing per step
    with pytest.raises(ValueError, match="gamma"):
        step(state, dict(data, gamma=data["gamma"][:, :3]))


def test_train_step_donates_state(step_setup):
    model, opt, step, _ = step_setup
    state = train.init_state(model, opt, jax.random.key(1), D_IN)
    leaf = jax.tree.leaves(state.params)[0]
    new, _ = step(state, _data())
    assert leaf.is_deleted()  # the old buffers were donated to the new state
    assert not jax.tree.leaves(new.params)[0].is_deleted()


_SHARDED = textwrap.dedent(
    """
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    from jaxho import models, train
    sys.path.insert(0, {tests!r})
    from test_train import MCFG, D_IN, _data
    assert jax.device_count() == 4, jax.devices()
    model = models.build(MCFG)
    opt = train.make_optimizer(train.TrainConfig(lr=1e-2, warmup_steps=0, schedule="constant"))
    data = _data(n=8)
    out = {{}}
    runs = (("one", model, jax.devices()[:1]), ("four", model, jax.devices()),
            ("h16", models.build(dict(MCFG, hidden=16, fused=False)), jax.devices()[:1]),
            ("fused", models.build(dict(MCFG, hidden=16, fused=True)), jax.devices()),  # the Pallas kernel per device
            ("dropout", models.build(dict(MCFG, dropout=0.5)), jax.devices()))
    for name, net, devs in runs:
        mesh = train.data_mesh(devs)
        state = train.init_state(net, opt, jax.random.key(0), D_IN, mesh)
        step = train.make_train_step(net, opt, mesh=mesh)
        losses, norms = [], []
        for _ in range(3 if name in ("one", "four") else 1):
            state, m = step(state, data)
            losses.append(float(m["loss"]))
            norms.append(float(m["grad_norm"]))
        pred, _ = train.make_eval_step(net, mesh=mesh)(state.params, data)
        leaf = jax.tree.leaves(state.params)[0]
        out[name] = {{"loss": losses, "grad_norm": norms, "param": np.asarray(leaf).ravel()[:8].tolist(),
                      "pred": np.asarray(pred)[:, -1].ravel()[:8].tolist(),
                      "n_shards": len(leaf.sharding.device_set), "x64": bool(jax.config.jax_enable_x64)}}
    try:
        train.make_train_step(model, opt, mesh=train.data_mesh())(state, _data(n=6))
    except ValueError as e:
        out["error"] = str(e)
    print("RESULT" + json.dumps(out))
    """
)


def test_data_parallel_on_4_cpu_devices_matches_single_device():
    """Data parallelism (each device's forward under shard_map, global loss): the same losses, gradient norms
    (Adam would hide a gradient scaled by the device count), parameters and predictions as one device; the fused
    Pallas LSTM (interpreted) runs per device; dropout (keys folded per device) trains."""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_ENABLE_X64="1",
               JAX_PLATFORMS="cpu")
    code = _SHARDED.format(tests=str(REPO / "tests"))
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.split("RESULT")[1])
    assert out["four"]["n_shards"] == 4 and out["one"]["n_shards"] == 1 and out["four"]["x64"]
    np.testing.assert_allclose(out["four"]["loss"], out["one"]["loss"], rtol=1e-5)
    np.testing.assert_allclose(out["four"]["param"], out["one"]["param"], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(out["four"]["grad_norm"], out["one"]["grad_norm"], rtol=1e-5)
    np.testing.assert_allclose(out["four"]["pred"], out["one"]["pred"], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(out["fused"]["loss"] + out["fused"]["grad_norm"] + out["fused"]["pred"],
                               out["h16"]["loss"] + out["h16"]["grad_norm"] + out["h16"]["pred"], rtol=1e-5, atol=1e-7)
    assert np.isfinite(out["dropout"]["loss"]).all() and out["dropout"]["loss"] != out["one"]["loss"][:1]
    assert out["four"]["loss"][-1] < out["four"]["loss"][0]
    assert "divisible" in out["error"]


# ---------------------------------------------------------------------------------------------- fit / resume


def test_fit_resume_is_exact_and_logs(tmp_path):
    data = _data()
    cfg = train.TrainConfig(lr=1e-2, steps=12, batch_size=8, checkpoint_every=6, log_every=3, warmup_steps=2)
    full, hist = train.fit(MCFG, cfg, data, tmp_path / "full", progress=False)
    # the same run, "killed" after step 6: keep only the step-6 checkpoint and the log up to step 9
    part = tmp_path / "part"
    train.fit(MCFG, cfg, data, part, progress=False)
    mngr = open_manager(part / "checkpoints")
    for s in mngr.all_steps():
        if s != 6:
            mngr.delete(s)
    mngr.close()
    resumed, _ = train.fit(MCFG, cfg, data, part, progress=False)
    assert int(resumed.step) == 12
    for a, b in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params)):
        np.testing.assert_array_equal(a, b)
    steps = [json.loads(l)["step"] for l in (part / "metrics.jsonl").read_text().splitlines()]
    assert steps == [h["step"] for h in hist] == [1, 3, 6, 9, 12]  # the lines of an uninterrupted run: those
    # after the checkpoint were replaced by the resumed run's
    saved = json.loads((part / "config.json").read_text())
    assert saved["model"] == models.normalize_config(MCFG) and saved["train"] == cfg.to_dict()
    module, params, meta = load_model(part / "model")
    np.testing.assert_allclose(module.apply(params, data["x"][:2]), module.apply(resumed.params, data["x"][:2]),
                               atol=1e-6)
    # a run directory of another model is refused with a clear message
    with pytest.raises(CheckpointError, match="another model"):
        train.fit(dict(MCFG, hidden=16), cfg, data, part, progress=False)
    with pytest.raises(ValueError, match="data\\['y'\\]"):
        train.fit(MCFG, cfg, dict(data, y=data["y"][:, :3]), tmp_path / "bad", progress=False)


def test_a_real_ctrl_c_stops_between_steps(tmp_path, capsys):
    """A SIGINT during a step (here: while its batch is drawn) lets the step finish, saves it and then stops, so
    nothing is lost and no donated state is touched; a second Ctrl-C would interrupt at once (the handler is
    back); resuming gives the uninterrupted run."""
    import os
    import signal
    import threading

    assert threading.current_thread() is threading.main_thread()  # pytest (and xdist workers) run tests there
    data = _data()
    cfg = train.TrainConfig(lr=1e-2, steps=8, batch_size=8, checkpoint_every=100, log_every=1, warmup_steps=2)
    full, _ = train.fit(MCFG, cfg, data, tmp_path / "full", progress=False)
    before = signal.getsignal(signal.SIGINT)

    def batches(step):
        if step == 4 and not (tmp_path / "hit").exists():
            (tmp_path / "hit").touch()
            os.kill(os.getpid(), signal.SIGINT)
            assert signal.getsignal(signal.SIGINT) is before  # a second Ctrl-C interrupts at once
        return train.sample_batch(data, cfg.batch_size, cfg.seed, step)

    with pytest.raises(KeyboardInterrupt):
        train.fit(MCFG, cfg, batches, tmp_path / "run", progress=False)
    assert "interrupted at step 5" in capsys.readouterr().err  # step 5 (index 4) finished first
    assert signal.getsignal(signal.SIGINT) is before
    mngr = open_manager(tmp_path / "run" / "checkpoints")
    assert mngr.latest_step() == 5
    mngr.close()
    resumed, _ = train.fit(MCFG, cfg, batches, tmp_path / "run", progress=False)
    for a, b in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params)):
        np.testing.assert_array_equal(a, b)


def test_ctrl_c_saves_a_checkpoint_and_a_finished_run_keeps_its_result(tmp_path, capsys):
    """Ctrl-C (a KeyboardInterrupt in the loop) saves the state of the last finished step before it propagates,
    so nothing since the last periodic checkpoint is lost; resuming gives the uninterrupted run. Re-running a
    finished run trains nothing and keeps the recorded final loss."""
    data = _data()
    cfg = train.TrainConfig(lr=1e-2, steps=10, batch_size=8, checkpoint_every=100, log_every=1, warmup_steps=2)
    full, hist = train.fit(MCFG, cfg, data, tmp_path / "full", progress=False)

    def interrupted(step):
        if step == 7 and not (tmp_path / "hit").exists():
            (tmp_path / "hit").touch()
            raise KeyboardInterrupt
        return train.sample_batch(data, cfg.batch_size, cfg.seed, step)

    with pytest.raises(KeyboardInterrupt):
        train.fit(MCFG, cfg, interrupted, tmp_path / "run", progress=False)
    assert "interrupted at step 7" in capsys.readouterr().err
    mngr = open_manager(tmp_path / "run" / "checkpoints")
    assert mngr.latest_step() == 7  # no periodic save had happened (checkpoint_every=100)
    mngr.close()
    resumed, _ = train.fit(MCFG, cfg, interrupted, tmp_path / "run", progress=False)
    for a, b in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params)):
        np.testing.assert_array_equal(a, b)
    again, hist2 = train.fit(MCFG, cfg, data, tmp_path / "full", progress=False)
    assert hist2 == [] and int(again.step) == cfg.steps
    assert "nothing to train" in capsys.readouterr().err
    assert load_model(tmp_path / "full" / "model")[2]["extra"]["final_loss"] == hist[-1]["loss"]
    with pytest.raises(ValueError, match="data\\['x'\\] contains NaN"):
        train.fit(MCFG, cfg, dict(data, x=np.where(data["mask"][..., None], data["x"], np.nan)), tmp_path / "nan",
                  progress=False)
    raw = tmp_path / "d.npz"
    np.savez(raw, **data)
    (tmp_path / "trunc.npz").write_bytes(raw.read_bytes()[:300])
    for bad, msg in ((tmp_path / "trunc.npz", "--data: cannot read"),  # a damaged file
                     (tmp_path, "--data: path: no *.pkl files")):  # a folder: real handovers are read from one
        assert train.main(["--data", str(bad), "--out", str(tmp_path / "cli"), "--quiet"]) == 2
        assert msg in capsys.readouterr().err
    np.savez(raw, x=data["x"])
    assert train.main(["--data", str(raw), "--out", str(tmp_path / "cli"), "--quiet"]) == 2
    assert "has no array 'y'" in capsys.readouterr().err


def test_refused_or_damaged_run_directories(tmp_path, capsys):
    """A refused run (resume=False over checkpoints) leaves the run directory as it was, so the first run still
    resumes; a config.json or metric line that is not a JSON object gives a CheckpointError naming the file or
    is skipped; the CLI answers bad values with one message (exit 2), a diverging loss with exit 1."""
    data = _data()
    cfg = train.TrainConfig(lr=1e-2, steps=4, batch_size=8, checkpoint_every=2, log_every=2, warmup_steps=1)
    run = tmp_path / "run"
    train.fit(MCFG, cfg, data, run, progress=False)
    before = (run / "config.json").read_text()
    with pytest.raises(CheckpointError, match="already holds checkpoints"):
        train.fit(dict(MCFG, hidden=16), cfg, data, run, resume=False, progress=False)
    assert (run / "config.json").read_text() == before
    longer = train.TrainConfig(**dict(cfg.to_dict(), steps=6))
    with open(run / "metrics.jsonl", "a") as f:
        f.write("7\n[1]\n")  # not metric lines: dropped on resume
    state, hist = train.fit(MCFG, longer, data, run, progress=False)
    assert int(state.step) == 6 and [h["step"] for h in hist] == [6]
    lines = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [1, 2, 4, 6]
    (run / "config.json").write_text("[1, 2]")
    with pytest.raises(CheckpointError, match="config.json.*JSON object"):
        train.fit(MCFG, longer, data, run, progress=False)
    # a saved model whose config is not a valid model config
    meta = json.loads((run / "model" / "config.json").read_text())
    for key, bad in (("hidden", "abc"), ("mlp", 5), ("n_layers", "2")):
        (run / "model" / "config.json").write_text(json.dumps(dict(meta, model=dict(meta["model"], **{key: bad}))))
        with pytest.raises(CheckpointError, match=f"invalid model config.*{key}"):
            load_model(run / "model")
    # the CLI
    raw = tmp_path / "d.npz"
    np.savez(raw, **data)
    (tmp_path / "file").write_text("")
    base = ["--data", str(raw), "--quiet", "--steps", "2", "--batch-size", "8"]
    for extra, msg in ((["--out", str(tmp_path / "file")], "file"),
                       (["--out", str(tmp_path / "c1"), "--train-config", '{"lr": "0.1"}'], "lr"),
                       (["--out", str(tmp_path / "c2"), "--grad-clip", "nan"], "grad_clip"),
                       (["--out", str(tmp_path / "c3"), "--model-config", '{"hidden": -3}'], "--model-config: "),
                       (["--out", str(tmp_path / "c6"), "--model-config", '{"hiden": 8}'], "--model-config: "),
                       (["--out", str(tmp_path / "c4"), "--eval-every", "1"], "--val-data")):
        assert train.main(base + extra) == 2, extra
        assert msg in capsys.readouterr().err
    assert train.main(base + ["--out", str(tmp_path / "c5"), "--lr", "1e30", "--warmup-steps", "0", "--steps", "3"]) == 1
    assert "loss became" in capsys.readouterr().err


def test_cli_val_data_is_evaluated(tmp_path, capsys):
    """--val-data: its loss over all its sequences is logged as val_loss every --eval-every steps and at the
    end, and equals the eval step's loss on the whole set under the final parameters."""
    data, val = _data(), _data(seed=1, n=12)
    np.savez(tmp_path / "d.npz", **data)
    np.savez(tmp_path / "v.npz", **val)
    run = tmp_path / "run"
    assert train.main(["--data", str(tmp_path / "d.npz"), "--val-data", str(tmp_path / "v.npz"), "--out", str(run),
                       "--quiet", "--steps", "4", "--batch-size", "8", "--log-every", "1", "--eval-every", "2",
                       "--model-config", json.dumps({"hidden": 8, "n_layers": 1, "mlp": [8]})]) == 0
    assert "warm-up (100 steps) covers" in capsys.readouterr().err  # the default warm-up outlasts 4 steps
    recs = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs if "val_loss" in r] == [2, 4]
    module, params, _ = load_model(run / "model")
    _, m = train.make_eval_step(module, train.make_loss())(params, {k: jnp.asarray(v) for k, v in val.items()})
    np.testing.assert_allclose(recs[-1]["val_loss"], float(m["loss"]), rtol=2e-3)
    step = train.make_eval_step(module, train.make_loss())
    halves = [float(step(params, {k: jnp.asarray(v[a:a + 6]) for k, v in val.items()})[1]["loss"]) for a in (0, 6)]
    np.testing.assert_allclose(train.dataset_eval(MCFG, val, 6, train.make_loss())(params)["loss"],
                               np.mean(halves), rtol=1e-5)  # two chunks of 6, weighted by size
    with pytest.raises(ValueError, match="--val-data"):
        train.dataset_eval(MCFG, dict(val, y=val["y"][:, :3]), 4, name="--val-data")


def test_corrupt_and_mismatched_training_checkpoint(tmp_path):
    model = models.build(MCFG)
    opt = train.make_optimizer(train.TrainConfig())
    state = train.init_state(model, opt, jax.random.key(0), D_IN)
    mngr = open_manager(tmp_path / "ck")
    import orbax.checkpoint as ocp

    mngr.save(5, args=ocp.args.StandardSave(state))
    mngr.wait_until_finished()
    step, restored = restore_latest(mngr, state)
    assert step == 5
    other = state.replace(params=jax.tree.map(lambda a: jnp.zeros(a.shape[:-1] + (2 * a.shape[-1],)), state.params))
    with pytest.raises(CheckpointError, match="step 5"):
        restore_latest(mngr, other)
    for f in (tmp_path / "ck" / "5").rglob("*"):  # damage every data file
        if f.is_file() and "METADATA" not in f.name and f.stat().st_size > 0:
            f.write_bytes(b"\x00garbage" * 4)
    with pytest.raises(CheckpointError, match="corrupt"):
        restore_latest(open_manager(tmp_path / "ck"), state)


def test_save_load_model_round_trip_and_errors(tmp_path):
    cfg = {"kind": "transformer", "n_in": D_IN, "n_out": N_OUT, "d_model": 8, "n_heads": 2, "ff_dim": 8,
           "n_layers": 1, "mlp": [8]}
    model, params = models.init(cfg, jax.random.key(3))
    path = save_model(tmp_path / "m", params, cfg, extra={"note": "test"})
    module, loaded, meta = load_model(path)
    assert isinstance(module, models.TransformerNet) and meta["extra"]["note"] == "test"
    x = _data()["x"][:2]
    np.testing.assert_array_equal(jax.jit(module.apply)(loaded, x), jax.jit(model.apply)(params, x))
    # corrupt parameters (checksum), unreadable config, parameters of another model
    blob = bytearray((path / "params.msgpack").read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (path / "params.msgpack").write_bytes(bytes(blob))
    with pytest.raises(CheckpointError, match="SHA-256"):
        load_model(path)
    (path / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_model(path)
    _, p16 = models.init(dict(MCFG, hidden=16), jax.random.key(0))
    save_model(tmp_path / "w", p16, MCFG)  # params of hidden 16 stored under a hidden-8 config
    with pytest.raises(CheckpointError, match="shape"):
        load_model(tmp_path / "w")
    with pytest.raises(CheckpointError, match="no config.json"):
        load_model(tmp_path / "nothing")


def test_kill_and_resume_training_process(tmp_path):
    """Start `python -m jaxho.train`, SIGKILL it once it has saved, restart: it resumes and finishes."""
    data = _data(n=32)
    np.savez(tmp_path / "d.npz", alpha=np.ones(N_OUT, np.float32), **data)
    run = tmp_path / "run"
    steps = 1500
    cmd = [sys.executable, "-m", "jaxho.train", "--data", str(tmp_path / "d.npz"), "--out", str(run),
           "--model-config", json.dumps({k: v for k, v in MCFG.items() if k not in ("kind", "n_in", "n_out")}),
           "--steps", str(steps), "--batch-size", "8", "--checkpoint-every", "100", "--log-every", "50", "--quiet"]
    env = dict(os.environ, JAX_ENABLE_X64="1", JAX_PLATFORMS="cpu")  # the whole loop also under x64
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ck = run / "checkpoints"
    deadline = time.time() + 240
    try:
        while time.time() < deadline and proc.poll() is None:
            done = [int(p.name) for p in ck.glob("*") if p.name.isdigit() and (p / "commit_success.txt").exists()] \
                if ck.exists() else []
            if done and max(done) >= 100:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "training ended before it could be killed: " + proc.stderr.read()[-2000:]
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (run / "model").exists()
    mngr = open_manager(ck)
    saved = mngr.latest_step()
    mngr.close()
    assert 100 <= saved < steps
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"resuming {run} from step {saved}" in res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1])["step"] == steps
    logged = [json.loads(l)["step"] for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert logged == [1] + list(range(50, steps + 1, 50))  # what an uninterrupted run logs
    assert load_model(run / "model")[2]["extra"]["steps"] == steps
