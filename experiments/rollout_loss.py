"""Beyond the paper (issue 5): train through the DMP rollout and compare with the parameter loss of Eq. 14.

Two abs/rel LSTMs on the same synthetic handovers, same steps, seeds and data order:

* ``eq14``: the weighted parameter MSE of Eq. 14 (``train.make_loss``);
* ``eq14+rollout``: Eq. 14 plus λ × the mean squared distance between the rolled-out predicted absolute DMP and
  the true minimum-jerk path (sampled every ``--loss-dt`` s for t ≤ τ_true), for every ``--every``-th frame of
  each sequence, weighted by the same frame weights γ. The DMPs are differentiable, so the gradient flows
  through the integration (RK4 with a coarse ``--loss-max-dt`` sub-step inside the loss only).

Both are scored with the four errors of :mod:`jaxho.evaluate` on the held-out motions at 20–100 %.

    python experiments/rollout_loss.py                      # CPU-sized (the BENCHMARKS.md numbers)
    python experiments/rollout_loss.py --quick              # smoke run
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sys
import time
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags)
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_info  # noqa: E402
from fig3_prediction_errors import model_config, predict  # noqa: E402
from train_synthetic_checkpoint import fit_arrays, log, split_masks, synthetic_data, training_arrays  # noqa: E402

from jaxho import evaluate as ev  # noqa: E402
from jaxho import models, train  # noqa: E402
from jaxho.data import targets as targets_lib  # noqa: E402
from jaxho.data.batching import SHARES  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def rollout_loss(tcfg, tg, loss_ecfg: ev.EvalConfig, every: int):
    """extra(pred, batch) for ``train.make_loss``: γ-weighted mean squared trajectory distance (m²)."""
    mean, std = jnp.asarray(tg.mean), jnp.asarray(tg.std)

    def extra(pred, batch):
        sel = pred[:, every - 1 :: every]  # (B, T', m) standardised, every `every`-th frame
        mask = batch["mask"][:, every - 1 :: every].astype(pred.dtype)
        gamma = batch["gamma"][:, every - 1 :: every].astype(pred.dtype)
        p = ev.summarize_absolute(tcfg, loss_ecfg, sel * std + mean)  # traj (B, T', K, 3)
        t, kmask = ev.truth_summary(tcfg, loss_ecfg, batch["y"] * std + mean)  # traj (B, K, 3), (B, K)
        d2 = jnp.sum((p.traj - t.traj[:, None]) ** 2, -1)  # (B, T', K)
        per = jnp.sum(d2 * kmask[:, None], -1) / jnp.maximum(jnp.sum(kmask, -1)[:, None], 1.0)  # (B, T')
        w = mask * gamma
        return jnp.sum(per * w) / jnp.maximum(jnp.sum(w), 1.0), {}

    return extra


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1151)
    ap.add_argument("--test-frac", type=float, default=0.15)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--lstm-layers", type=int, default=3)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--weight", type=float, default=10.0, help="λ of the rollout term (m² against Eq. 14's units)")
    ap.add_argument("--every", type=int, default=4, help="roll out every k-th frame's prediction in the loss")
    ap.add_argument("--loss-dt", type=float, default=0.1, help="trajectory sample spacing in the loss (s)")
    ap.add_argument("--loss-max-dt", type=float, default=0.05, help="RK4 sub-step inside the loss (s)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(RESULTS / "rollout_loss.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.n, a.hidden, a.steps, a.batch, a.lstm_layers = 64, 16, 10, 8, 1
    a.tf_layers, a.heads = 1, 1  # unused (LSTM only); model_config reads them
    t0 = time.perf_counter()
    ds = synthetic_data(a.n, a.data_seed)
    tcfg = targets_lib.TargetConfig()
    tr, te = split_masks(a.n, a.data_seed, a.test_frac)
    ts, tg = training_arrays(ds, tcfg, "absolute", tr)
    data, test = fit_arrays(ts, tr), fit_arrays(ts, te)
    truth = np.asarray(tg.values)[te]
    lengths = np.asarray(ds.lengths)[te]
    max_tau = float((np.asarray(ds.lengths).max() - 1) / ds.rate_hz)
    ecfg = ev.EvalConfig(dt=0.04, n_steps=int(math.ceil(max_tau / 0.04)) + 1)
    loss_ecfg = ev.EvalConfig(dt=a.loss_dt, n_steps=int(math.ceil(max_tau / a.loss_dt)) + 1)
    loss_tcfg = dataclasses.replace(tcfg, dmp=dataclasses.replace(tcfg.dmp, max_dt=a.loss_max_dt))
    eval_fn = jax.jit(lambda p, t: ev.evaluate(tcfg, ecfg, p, t, "absolute"))
    mcfg = model_config("lstm", int(tg.values.shape[-1]), a)
    alpha = np.asarray(tg.weights)
    variants = {"eq14": train.make_loss(alpha),
                "eq14+rollout": train.make_loss(alpha, extra=rollout_loss(loss_tcfg, tg, loss_ecfg, a.every),
                                                extra_weight=a.weight)}
    log(f"{int(tr.sum())} train / {int(te.sum())} test motions, LSTM width {a.hidden}, {a.steps} steps x {a.batch}, "
        f"seeds {a.seeds}, λ = {a.weight}")
    res = {"config": vars(a), "shares": list(SHARES), "variants": {}}
    for name, loss_fn in variants.items():
        per_seed, walls = {}, {}
        for seed in a.seeds:
            t1 = time.perf_counter()
            run = RESULTS / "tmp_rollout_loss" / f"{name}_s{seed}"
            shutil.rmtree(run, ignore_errors=True)
            tc = train.TrainConfig(lr=a.lr, steps=a.steps, batch_size=min(a.batch, int(tr.sum())),
                                   warmup_steps=min(50, a.steps // 10), seed=seed, checkpoint_every=0,
                                   log_every=max(a.steps // 6, 1))
            state, hist = train.fit(mcfg, tc, data, run, loss_fn=loss_fn, resume=False)
            shutil.rmtree(run, ignore_errors=True)
            out = predict(models.build(mcfg), state.params, test["x"], test["mask"], 64)
            pred = ev.prefix_outputs(jnp.asarray(np.asarray(tg.unstandardize(jnp.asarray(out)))), jnp.asarray(lengths))
            per_seed[str(seed)] = {k: [float(x) for x in v] for k, v in
                                   ev.mean_by_share(eval_fn(pred, jnp.asarray(truth)[:, None, :])).items()}
            walls[str(seed)] = round(time.perf_counter() - t1, 1)
            log(f"  {name} seed {seed}: {walls[str(seed)]} s; trajectory cm at 20..100 %: "
                f"{np.round(100 * np.asarray(per_seed[str(seed)]['trajectory']), 2)}; goal cm: "
                f"{np.round(100 * np.asarray(per_seed[str(seed)]['goal']), 2)}")
        arr = {k: np.asarray([per_seed[s][k] for s in per_seed]) for k in ev.METRICS}
        res["variants"][name] = {"seeds": per_seed, "wall_s": walls, "mean": {k: v.mean(0).tolist() for k, v in arr.items()}}
    a_, b_ = res["variants"]["eq14"]["mean"], res["variants"]["eq14+rollout"]["mean"]
    res["rollout_better"] = {k: [bool(y < x) for x, y in zip(a_[k], b_[k])] for k in ev.METRICS}
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    res["machine"] = machine_info()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1) + "\n")
    print("| metric | share | Eq. 14 | Eq. 14 + rollout |\n|---|---|---|---|")
    for k in ev.METRICS:
        for j, s in enumerate(SHARES):
            print(f"| {k} | {s} % | {a_[k][j]:.4f} | {b_[k][j]:.4f} |")
    log(f"wrote {a.out} ({res['wall_s']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
