"""Train the absolute/relative (D_a, m = 84) LSTM on synthetic handovers and ship it as a small checkpoint.

    python experiments/train_synthetic_checkpoint.py                  # default: hidden 128, 1151 motions
    python experiments/train_synthetic_checkpoint.py --quick --out /tmp/ck   # seconds-scale smoke run

Writes ``checkpoints/synthetic_absrel_lstm/`` (params.msgpack + config.json with the model config, the input and
target standardisation statistics and the TargetConfig; see :mod:`jaxho.synthetic_predictor`), loadable with
``jaxho.synthetic_predictor.load_synthetic_predictor(path)`` without the training run. The run directory
(orbax checkpoints, metrics.jsonl) goes to ``experiments/results/tmp_train_synthetic/`` (git-ignored).

The helpers :func:`synthetic_data` and :func:`training_arrays` are shared with ``fig3_prediction_errors.py``.
Generated datasets are cached as ``experiments/results/tmp_synth_<n>_<seed>.npz`` (git-ignored).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_info  # noqa: E402

from jaxho import train  # noqa: E402
from jaxho.data import batching, synthetic  # noqa: E402
from jaxho.data import targets as targets_lib  # noqa: E402
from jaxho.synthetic_predictor import (  # noqa: E402
    DEFAULT_PATH, PredictorStats, load_synthetic_predictor, save_synthetic_predictor)

RESULTS = Path(__file__).resolve().parent / "results"
_FIELDS = ("landmarks", "lengths", "R", "t", "clean", "lost", "glitch", "final_hands", "beta", "box_width",
           "duration", "onset")


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def synthetic_data(n: int, seed: int, cache: bool = True) -> synthetic.HandoverDataset:
    """``synthetic.generate(key(seed), SceneConfig(), n)``, cached on disk (numpy arrays, float32)."""
    f = RESULTS / f"tmp_synth_{n}_{seed}.npz"
    if cache and f.is_file():
        z = np.load(f)
        return synthetic.HandoverDataset(**{k: jnp.asarray(z[k]) for k in _FIELDS}, rate_hz=float(z["rate_hz"]))
    t0 = time.perf_counter()
    log(f"generating {n} synthetic motions (seed {seed}) ...")
    ds = synthetic.generate(jax.random.key(seed), synthetic.SceneConfig(), n)
    jax.block_until_ready(ds.landmarks)
    log(f"  generated in {time.perf_counter() - t0:.1f} s")
    if cache:
        RESULTS.mkdir(parents=True, exist_ok=True)
        np.savez(f, **{k: np.asarray(getattr(ds, k)) for k in _FIELDS}, rate_hz=ds.rate_hz)
    return ds


def split_masks(n: int, seed: int, val_frac: float) -> tuple[np.ndarray, np.ndarray]:
    """Disjoint (train, val) boolean masks (n,) from a seeded permutation."""
    perm = np.random.default_rng(seed).permutation(n)
    n_val = max(1, int(round(val_frac * n)))
    val = np.zeros(n, bool)
    val[perm[:n_val]] = True
    return ~val, val


def training_arrays(ds, tcfg: targets_lib.TargetConfig, kind: str, train_mask: np.ndarray):
    """(TrainingSet over all rows with statistics from ``train_mask``, Targets).

    Frame weights γ without the 1/L factor: ``train.weighted_loss`` divides by L_j itself (Eq. 14).
    """
    tg = targets_lib.from_dataset(tcfg, ds, kind, mask=jnp.asarray(train_mask))
    ts = batching.from_dataset(ds, tg, batching.FrameWeightConfig(normalize=False), mask=jnp.asarray(train_mask))
    return ts, tg


def fit_arrays(ts, rows: np.ndarray) -> dict:
    """The dict ``train.fit`` samples from: x (standardised inputs), y (standardised targets), mask, gamma."""
    return {"x": np.asarray(ts.normalized_inputs())[rows], "y": np.asarray(ts.targets)[rows],
            "mask": np.asarray(ts.mask)[rows], "gamma": np.asarray(ts.frame_weights)[rows]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1151, help="synthetic motions (train + val)")
    ap.add_argument("--hidden", type=int, default=128, help="LSTM width (the paper: 256)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--val-frac", type=float, default=0.15)
    ap.add_argument("--dropout", type=float, default=0.0)
    ap.add_argument("--alpha-g", type=float, default=1.0, help="Eq. 14 weight of the goal outputs")
    ap.add_argument("--alpha-s", type=float, default=1.0, help="Eq. 14 weight of the beta and s outputs")
    ap.add_argument("--weight-decay", type=float, default=0.0)
    ap.add_argument("--out", type=Path, default=DEFAULT_PATH)
    ap.add_argument("--quick", action="store_true", help="tiny run (n 64, hidden 16, 30 steps)")
    a = ap.parse_args(argv)
    if a.quick:
        a.n, a.hidden, a.steps, a.batch = 64, 16, 30, 16
    t_start = time.perf_counter()
    ds = synthetic_data(a.n, a.data_seed)
    tcfg = targets_lib.TargetConfig(alpha_g=a.alpha_g, alpha_s=a.alpha_s)
    tr_mask, va_mask = split_masks(a.n, a.data_seed, a.val_frac)
    ts, tg = training_arrays(ds, tcfg, "absolute", tr_mask)
    data = fit_arrays(ts, tr_mask)
    val = fit_arrays(ts, va_mask)
    mcfg = {"kind": "lstm", "n_in": 12, "n_out": tg.values.shape[-1], "hidden": a.hidden, "mlp": [a.hidden],
            "dropout": a.dropout}
    tc = train.TrainConfig(lr=a.lr, steps=a.steps, weight_decay=a.weight_decay, batch_size=min(a.batch, int(tr_mask.sum())),
                           warmup_steps=min(50, a.steps // 10), seed=a.seed, checkpoint_every=max(a.steps // 3, 1),
                           log_every=max(a.steps // 30, 1), eval_every=max(a.steps // 5, 1))
    loss_fn = train.make_loss(np.asarray(tg.weights))
    model = None

    def eval_fn(params):
        nonlocal model
        from jaxho import models
        model = model or models.build(mcfg)
        pred = jax.jit(model.apply)(params, jnp.asarray(val["x"]))
        loss, _ = loss_fn(pred, {k: jnp.asarray(v) for k, v in val.items()})
        return {"loss": float(loss)}

    run_dir = RESULTS / ("tmp_train_synthetic_quick" if a.quick else "tmp_train_synthetic")
    log(f"training LSTM hidden {a.hidden} on {int(tr_mask.sum())} motions, {a.steps} steps x batch {tc.batch_size}")
    shutil.rmtree(run_dir, ignore_errors=True)  # a fresh run each time (our own scratch directory)
    state, hist = train.fit(mcfg, tc, data, run_dir, loss_fn=loss_fn, eval_fn=eval_fn, resume=False)
    stats = PredictorStats(input_mean=ts.input_mean, input_std=ts.input_std, target_mean=tg.mean, target_std=tg.std)
    wall = time.perf_counter() - t_start
    extra = {"training": {"n_motions": a.n, "n_train": int(tr_mask.sum()), "n_val": int(va_mask.sum()),
                          "data_seed": a.data_seed, "scene_config": "SceneConfig() defaults",
                          "train_config": tc.to_dict(), "final_loss": hist[-1]["loss"],
                          "val_loss": hist[-1].get("val_loss"), "wall_s": round(wall, 1),
                          "machine": {k: v for k, v in machine_info().items() if k in
                                      ("cpu_model", "cpu_count", "jax", "backend", "commit")}}}
    # Fig. 3 errors of the final model on the validation split (metres / radians, by share of motion)
    from jaxho import evaluate as ev
    from jaxho import models

    model = models.build(mcfg)
    out_v = tg.unstandardize(jax.jit(model.apply)(state.params, jnp.asarray(val["x"])))
    lengths = jnp.asarray(np.asarray(ds.lengths)[va_mask])
    ecfg = ev.EvalConfig(dt=0.04, n_steps=int(np.ceil(float(lengths.max() - 1) / ds.rate_hz / 0.04)) + 1)
    errs = jax.jit(lambda p, t: ev.evaluate(tcfg, ecfg, p, t, "absolute"))(
        ev.prefix_outputs(out_v, lengths), jnp.asarray(np.asarray(tg.values)[va_mask])[:, None, :])
    extra["training"]["val_errors_by_share"] = {"shares": list(batching.SHARES), **{
        k: [round(float(x), 5) for x in v] for k, v in ev.mean_by_share(errs).items()}}
    log(f"val errors by share: { {k: v for k, v in extra['training']['val_errors_by_share'].items()} }")
    out = save_synthetic_predictor(a.out, state.params, mcfg, stats, tcfg, extra=extra)
    pred = load_synthetic_predictor(out)  # round trip
    size = sum(f.stat().st_size for f in out.iterdir())
    log(f"wrote {out} ({size / 1e6:.2f} MB, {pred.config['n_params']} parameters), val loss "
        f"{hist[-1].get('val_loss')}, {wall:.0f} s")
    print(json.dumps({"out": str(out), "val_loss": hist[-1].get("val_loss"), "loss": hist[-1]["loss"],
                      "wall_s": wall}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
