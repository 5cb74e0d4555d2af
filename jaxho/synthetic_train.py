"""Training the synthetic-scene predictor the controller re-plans from (what ``jaxho train --synthetic N`` runs and
``experiments/train_synthetic_checkpoint.py`` ran for the shipped ``checkpoints/synthetic_absrel_lstm``).

An LSTM (:mod:`jaxho.models`) reads the giver's 12 robot-frame landmarks and outputs, after every sample, the
absolute/relative DMP parameter vector D_a (m = 84, :mod:`jaxho.data.targets`), trained with the Eq. 14 loss
(:func:`jaxho.train.make_loss`) on synthetic handovers (:func:`jaxho.data.synthetic.generate`). The result is a
:class:`~jaxho.synthetic_predictor.SyntheticPredictor` folder, which ``jaxho demo --model`` and
``SyntheticPredictor.streaming_model()`` use.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxho import train
from jaxho._checks import (check_field_types, dict_differences, ensure_out_dir, finite_at_least, fresh_output,
                           replace_from_flags, run_key)
from jaxho.data import batching, synthetic
from jaxho.data import targets as targets_lib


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


@dataclasses.dataclass(frozen=True)
class Recipe:
    """Hyper-parameters of :func:`train_predictor` (defaults: the shipped checkpoint's, except its 3,400 motions
    and 600 steps; BENCHMARKS.md, "Prediction errors").

    hidden: LSTM width (the paper: 256); steps, batch, lr, weight_decay, dropout: training; seed: initialisation
    and batch order; val_fraction: share of the motions held out (seeded by ``data_seed``); alpha_g, alpha_s: Eq. 14
    weights of the goal and of the β, s outputs."""

    hidden: int = 128
    steps: int = 1500
    batch: int = 64
    lr: float = 2e-3
    weight_decay: float = 0.0
    dropout: float = 0.0
    seed: int = 0
    data_seed: int = 0
    val_fraction: float = 0.15
    alpha_g: float = 1.0
    alpha_s: float = 1.0

    def __post_init__(self):
        check_field_types(self)
        for name in ("hidden", "steps", "batch"):
            finite_at_least(name, getattr(self, name), 1)
        for name in ("weight_decay", "dropout", "alpha_g", "alpha_s"):
            finite_at_least(name, getattr(self, name), 0.0)
        finite_at_least("lr", self.lr, 0.0, strict=True)
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction must lie in (0, 1), got {self.val_fraction}")
        if self.dropout >= 1:
            raise ValueError(f"dropout must lie in [0, 1), got {self.dropout}")


def train_predictor(ds: synthetic.HandoverDataset, recipe: Recipe, out: str | Path, run_dir: str | Path,
                    log=print, progress: bool = True, notes: dict | None = None,
                    resume: bool = False) -> tuple[Path, dict]:
    """Train the D_a LSTM on ``ds`` (its first ``1 − val_frac`` of the motions, by a seeded permutation) and write
    a :class:`~jaxho.synthetic_predictor.SyntheticPredictor` to ``out``; the orbax run (checkpoints,
    metrics.jsonl) goes to ``run_dir``, which must not hold another run (``resume``: continue the one it holds,
    which the caller has checked to be this one, from its newest checkpoint). Returns (out, the ``training`` record
    stored in its config.json: sizes, configs, final losses, the Fig. 3 errors on the held-out motions, and
    ``notes``, e.g. the scene and the machine)."""
    from jaxho import evaluate as ev
    from jaxho import models
    from jaxho.synthetic_predictor import PredictorStats, save_synthetic_predictor

    r = recipe
    t_start = time.perf_counter()
    n = int(ds.landmarks.shape[0])
    tcfg = targets_lib.TargetConfig(alpha_g=r.alpha_g, alpha_s=r.alpha_s)
    tr_mask, va_mask = split_masks(n, r.data_seed, r.val_fraction)
    if not tr_mask.any():
        raise ValueError(f"val_fraction {r.val_fraction} leaves no training motion of {n}")
    ts, tg = training_arrays(ds, tcfg, "absolute", tr_mask)
    data = fit_arrays(ts, tr_mask)
    val = fit_arrays(ts, va_mask)
    mcfg = {"kind": "lstm", "n_in": 12, "n_out": tg.values.shape[-1], "hidden": r.hidden, "mlp": [r.hidden],
            "dropout": r.dropout}
    tc = train.TrainConfig(lr=r.lr, steps=r.steps, weight_decay=r.weight_decay,
                           batch_size=min(r.batch, int(tr_mask.sum())), warmup_steps=min(50, r.steps // 10),
                           seed=r.seed, checkpoint_every=max(r.steps // 3, 1), log_every=max(r.steps // 30, 1),
                           eval_every=max(r.steps // 5, 1))
    loss_fn = train.make_loss(np.asarray(tg.weights))
    model = models.build(mcfg)
    apply = jax.jit(model.apply)

    def eval_fn(params):
        pred = apply(params, jnp.asarray(val["x"]))
        loss, _ = loss_fn(pred, {k: jnp.asarray(v) for k, v in val.items()})
        return {"loss": float(loss)}

    log(f"training LSTM hidden {r.hidden} on {int(tr_mask.sum())} motions, {r.steps} steps x batch {tc.batch_size}")
    state, hist = train.fit(mcfg, tc, data, run_dir, loss_fn=loss_fn, eval_fn=eval_fn, resume=resume,
                            progress=progress)
    if not hist:  # a resumed run that had already finished: its metrics log has the records
        lines = (Path(run_dir) / "metrics.jsonl").read_text().splitlines()
        hist = [json.loads(line) for line in lines if line.strip()]
    last = lambda k: next((h[k] for h in reversed(hist) if k in h), None)  # noqa: E731
    stats = PredictorStats(input_mean=ts.input_mean, input_std=ts.input_std, target_mean=tg.mean, target_std=tg.std)
    record = {"n_motions": n, "n_train": int(tr_mask.sum()), "n_val": int(va_mask.sum()),
              "data_seed": r.data_seed, **(notes or {}), "train_config": tc.to_dict(),
              "final_loss": last("loss"), "val_loss": last("val_loss"),
              "wall_s": round(time.perf_counter() - t_start, 1)}
    # Fig. 3 errors of the final model on the held-out motions (metres / radians, by share of motion)
    out_v = tg.unstandardize(apply(state.params, jnp.asarray(val["x"])))
    lengths = jnp.asarray(np.asarray(ds.lengths)[va_mask])
    ecfg = ev.EvalConfig(dt=0.04, n_steps=int(np.ceil(float(lengths.max() - 1) / ds.rate_hz / 0.04)) + 1)
    errs = jax.jit(lambda p, t: ev.evaluate(tcfg, ecfg, p, t, "absolute"))(
        ev.prefix_outputs(out_v, lengths), jnp.asarray(np.asarray(tg.values)[va_mask])[:, None, :])
    record["val_errors_by_share"] = {"shares": list(batching.SHARES), **{
        k: [round(float(x), 5) for x in v] for k, v in ev.mean_by_share(errs).items()}}
    log(f"val errors by share: {record['val_errors_by_share']}")
    out = save_synthetic_predictor(out, state.params, mcfg, stats, tcfg, extra={"training": record})
    return Path(out), record


# ----------------------------------------------------------------------------------------------- command line


def build_parser():
    import argparse

    p = argparse.ArgumentParser(
        prog="jaxho train --synthetic N", description="Generate N synthetic handovers (jaxho.data.synthetic, "
        "SceneConfig defaults or --scene) and train the absolute/relative LSTM the controller re-plans from into "
        "OUT/predictor, which `jaxho demo --model OUT/predictor` and load_synthetic_predictor read.")
    p.add_argument("--synthetic", type=int, required=True, metavar="N", help="synthetic motions (train + val)")
    p.add_argument("--out", required=True, help="output folder: predictor/ (the checkpoint), run/ (orbax, metrics)")
    p.add_argument("--scene", default=None, help="JSON object or file: SceneConfig fields (ranges as [low, high])")
    for f in dataclasses.fields(Recipe):
        p.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=None,
                       help=f"default {f.default}")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def main(argv: list[str] | None = None) -> int:
    """``jaxho train --synthetic N --out DIR``; returns the exit code. An interrupted run (DIR/run without
    DIR/predictor) resumes from its newest checkpoint when the same command is given again."""
    import os
    import shutil
    import sys

    args = build_parser().parse_args(argv)
    out = Path(args.out)
    try:
        if args.synthetic < 2:
            raise ValueError(f"--synthetic must be at least 2 motions, got {args.synthetic}")
        over = {f.name: getattr(args, f.name) for f in dataclasses.fields(Recipe) if getattr(args, f.name) is not None}
        recipe = replace_from_flags(Recipe(), **over)
        scene, scene_note = synthetic.SceneConfig(), "SceneConfig() defaults"
        if args.scene is not None:
            scene_note, scene = _scene(args.scene)
        fresh_output(out, ("predictor",))
        key = run_key(synthetic=args.synthetic, scene=scene_note, recipe=dataclasses.asdict(recipe))
        key_path = out / "run_key.json"
        resume = (out / "run").exists()
        if resume:
            try:
                old = json.loads(key_path.read_text())
            except (OSError, json.JSONDecodeError):
                old = {}
            if old != key:
                raise ValueError(f"--out: {out / 'run'} holds another training ("
                                 + (", ".join(dict_differences(old, key)) if old else "no readable run_key.json")
                                 + "); give another --out or remove it")
        out = ensure_out_dir(out)
        key_path.write_text(json.dumps(key, indent=1))
    except ValueError as e:
        print(f"jaxho train: error: {e}", file=sys.stderr)
        return 2

    def log(s: str) -> None:
        if not args.quiet:
            print(f"[{time.strftime('%H:%M:%S')}] {s}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    log(f"generating {args.synthetic} synthetic motions (seed {recipe.data_seed}) ..."
        + (f" (resuming the run in {out / 'run'})" if resume else ""))
    tmp = out / "predictor.tmp"
    try:
        ds = synthetic.generate(jax.random.key(recipe.data_seed), scene, args.synthetic)
        jax.block_until_ready(ds.landmarks)
        log(f"  generated in {time.perf_counter() - t0:.1f} s")
        notes = {"recipe": dataclasses.asdict(recipe), "scene_config": scene_note, "script": "jaxho train"}
        shutil.rmtree(tmp, ignore_errors=True)
        _, record = train_predictor(ds, recipe, tmp, out / "run", log, progress=not args.quiet, notes=notes,
                                    resume=resume)
        os.replace(tmp, out / "predictor")  # whole or not at all
    except ValueError as e:
        print(f"jaxho train: error: {e}", file=sys.stderr)
        return 2
    except FloatingPointError as e:  # the loss diverged (lr too high?); the run's log and checkpoints stay
        print(f"jaxho train: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"jaxho train: interrupted; the run's checkpoints are in {out / 'run'}: the same command resumes "
              "from the newest", file=sys.stderr)
        return 130
    path = out / "predictor"
    log(f"wrote {path}; run it with `jaxho demo --model {path}`")
    print(json.dumps({"out": str(path), "val_loss": record["val_loss"], "loss": record["final_loss"],
                      "wall_s": round(time.perf_counter() - t0, 1)}))
    return 0


def _scene(text: str):
    """(JSON-able note, SceneConfig) from ``--scene`` (a JSON object or file of SceneConfig fields; ranges as
    [low, high], ``sensor`` as an object of SensorConfig fields); ValueError naming ``--scene``."""
    from jaxho.data.sensor import SensorConfig

    try:
        fields = train._json_arg(text)
    except ValueError as e:
        raise ValueError(f"--scene: {e}") from None
    known = {f.name for f in dataclasses.fields(synthetic.SceneConfig)}
    if set(fields) - known:
        raise ValueError(f"--scene: unknown SceneConfig fields {sorted(set(fields) - known)}")
    tup = lambda d: {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}  # noqa: E731
    conf = tup(fields)
    try:
        if isinstance(conf.get("sensor"), dict):
            conf["sensor"] = dataclasses.replace(SensorConfig(), **tup(conf["sensor"]))
        return fields, dataclasses.replace(synthetic.SceneConfig(), **conf)
    except (TypeError, ValueError) as e:
        raise ValueError(f"--scene: {e}") from None
