"""Train and evaluate the real-data handover-point predictors (issue 5, "Real-data predictors").

    python experiments/real_predictors.py --data ../shared/data/dynamic_handover/handovers_dev.npz

Trains an ensemble of LSTMs and one of causal transformers (jaxho.models) on the training part of the
deterministic split of jaxho.data.real, selects each member's stopping step on the validation part, evaluates
both ensembles and the two reference baselines on the validation part at 20/40/60/80/100 % observed, writes
experiments/results/real_predictors.json + real_predictors.png, and (with --ship) the checkpoints
checkpoints/dynamic_handover_{lstm,transformer}/.

The shipped LSTM (``--head anchor --feature-set 2 --center geomedian --share-weights 0,0,0,0,1 --eval-share 0.2
--fit-all``, see BENCHMARKS.md) decodes the network's output after sample t as a gate between a prior point (the geometric
median of the training handover points) and the right hand + the typical hand-to-handover-point offset, plus a
residual (jaxho.predict.decode). The loss is the Euclidean error in metres, weighted per motion: a share
(1 − eval_share) of a motion's weight spread evenly over all its prefixes, the rest on the five prefixes the
task scores (ceil(f·(h+1)), f = 20..100 %, in proportion to ``--share-weights``), so the network sees every
prefix but is not dominated by mid-motion ones. Where that weight sits picks a point on a trade-off, since the
net cannot tell the handover frame from the ones just before it: weight spread evenly is best at 40-80 %, weight
on the last prefix at 100 %; the shipped LSTM puts 0.2 on the last prefix (the same mean over the shares as the
earlier 0.7 on all five with 1,1,1,2,2, and 5.0 instead of 6.3 cm at 100 %).
``--salt`` picks another deterministic split, for cross-validating choices. The shipped LSTM uses these
options; the shipped transformer (v1) the defaults ("hand" head: the point relative to the current right hand,
feature set 1, equal share weights). Augmentation keeps the scene physical: a small rotation about the
vertical axis through the scene centre and a small translation of the whole scene (inputs and target
together), plus smooth per-keypoint jitter like the tracker's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import jaxho  # noqa: F401  (XLA flags before jax)
import jax
import jax.numpy as jnp

from jaxho import models
from jaxho import predict as P
from jaxho import score
from jaxho.data import real
from jaxho.real_train import (  # noqa: F401  (re-exported for experiments/real_correction.py and old imports)
    augment, eval_index, feature_config, geometric_median, loss_weights, make_fns, pad_task, time_warp,
    train_ensemble as run_kind)

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"


# ----------------------------------------------------------------------------------------------- data
# The recipe itself (data padding, features, loss weights, augmentation, training) lives in jaxho.real_train,
# which `jaxho train` runs too; this script adds the experiment-only options and the evaluation.


def trained_on_every_motion(pred: P.HandoverPredictor) -> bool:
    """Whether a checkpoint written by this script was trained with ``--fit-all`` (so it has seen every
    motion of handovers_dev.npz, any validation split's included)."""
    return bool((pred.info.get("args") or {}).get("fit_all"))




def odd_phase(m: real.Motions, names) -> real.HandoverTask:
    """The task of the named motions built from the other half of the source frames (30 Hz frames 1, 3, 5, …
    instead of 0, 2, 4, …): the same motions seen 1/30 s later, with their own tracker noise, handover frame and
    point — real samples, not interpolated ones."""
    wanted = set(names)
    keep = [i for i, n in enumerate(m.names) if n in wanted]
    shifted = real.Motions(tuple(m.names[i] + "@odd" for i in keep), *(tuple(c[i][1:] for i in keep) for c in
                                                                       (m.giver, m.receiver, m.object_pos,
                                                                        m.object_quat)))
    return real.make_task(shifted)




def concat_tasks(a: real.HandoverTask, b: real.HandoverTask) -> real.HandoverTask:
    return real.HandoverTask(a.names + b.names, a.inputs + b.inputs, np.concatenate([a.targets, b.targets]),
                             *(np.concatenate([getattr(a, k), getattr(b, k)])
                               for k in ("handover_frame", "giver_hand", "receiver_hand")))


def oracle_errors(cfg, params, fc, task_va, args) -> np.ndarray:
    """(5, M) errors of the --oracle-phase ensemble (mean of the members' points, as a predictor averages them),
    scored here since no predictor can be built from nets that read the true phase."""
    _, predict_abs, _ = make_fns(models.build(cfg), fc, args)
    X, L, _ = pad_task(task_va)
    pts = jnp.mean(jax.vmap(lambda p: predict_abs(p, jnp.asarray(X), jnp.asarray(L)))(params), 0)  # (M, T, 3)
    return score.errors_at_shares(task_va, np.asarray(pts))


def build_parser() -> argparse.ArgumentParser:
    """The command line of this script (also used by experiments/real_correction.py for the same recipes)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get(
        "JAXHO_HANDOVER_DATA", str(ROOT.parent / "shared/data/dynamic_handover/handovers_dev.npz")))
    ap.add_argument("--kinds", default="lstm,transformer")
    ap.add_argument("--members", type=int, default=3)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--wd", type=float, default=1e-3)
    ap.add_argument("--dropout", type=float, default=0.1)
    ap.add_argument("--rot", type=float, default=10.0, help="degrees, uniform ±")
    ap.add_argument("--trans", type=float, default=0.05, help="metres, std (z: 0.3×)")
    ap.add_argument("--jitter", type=float, default=0.003, help="metres, std per keypoint (smooth)")
    ap.add_argument("--vel-lag", type=int, default=2)
    ap.add_argument("--head", default="hand", choices=sorted(P.HEADS), help="output decoding, see jaxho.predict")
    ap.add_argument("--feature-set", type=int, default=1, choices=(1, 2), help="see jaxho.predict.n_features")
    ap.add_argument("--center", default="mean", choices=("mean", "geomedian"), help="prior point of the gated heads")
    ap.add_argument("--left-arm", action="store_true", help="keep the left-arm features (off by default)")
    ap.add_argument("--mirror-x", type=float, default=0.0,
                    help="probability of reflecting a training copy's world x (the handover point's widest axis) through the prior point")
    ap.add_argument("--warp", type=float, default=0.15, help="time-warp copies at speed 1 ± warp (0: none)")
    ap.add_argument("--eval-share", type=float, default=0.7)
    ap.add_argument("--share-weights", default=None, help="loss weights of the 20..100 %% prefixes, e.g. 1,1,1,1,2")
    ap.add_argument("--aux-phase", type=float, default=0.0,
                    help="weight of an auxiliary output trained on the share of the motion seen (t / h; L1); "
                         "the predictor ignores it")
    ap.add_argument("--oracle-phase", action="store_true",
                    help="diagnostic: feed the true share of the motion seen (t / h) as an extra input, to measure "
                         "how much knowing the phase would be worth; not a predictor (no checkpoint written)")
    ap.add_argument("--eval-every", type=int, default=20)
    ap.add_argument("--ema", type=float, default=0.9, help="decay of the parameter average that is evaluated")
    ap.add_argument("--val-fraction", type=float, default=real.DEFAULT_VAL_FRACTION)
    ap.add_argument("--salt", default=real.DEFAULT_SPLIT_SALT, help="split salt (other salts: cross-validation)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-fraction", type=float, default=1.0,
                    help="train on this share of the training motions (a learning curve; validation unchanged)")
    ap.add_argument("--odd-phase", action="store_true",
                    help="also train on each training motion's odd 30 Hz frames (a second real 15 Hz sampling)")
    ap.add_argument("--last", action="store_true",
                    help="keep each member's parameter average after --steps (no stopping step picked on validation)")
    ap.add_argument("--fit-all", action="store_true",
                    help="train on training + validation motions (implies --last; validation numbers are then in "
                         "sample): the shipped form, once a validation run has fixed the recipe")
    ap.add_argument("--ship", action="store_true", help="write checkpoints/dynamic_handover_<kind>/")
    ap.add_argument("--tag", default="real_predictors")
    ap.add_argument("--evaluate-only", action="store_true",
                    help="no training: evaluate the shipped checkpoints/dynamic_handover_<kind>/ on validation")
    return ap


def main(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    args.last = args.last or args.fit_all
    if args.oracle_phase and (args.ship or args.evaluate_only):
        ap.error("--oracle-phase is a diagnostic (its nets read the true phase): no --ship or --evaluate-only")

    RESULTS.mkdir(parents=True, exist_ok=True)
    logf = open(RESULTS / f"{args.tag}.log", "w")

    def log(s):
        print(s, flush=True)
        logf.write(s + "\n")
        logf.flush()

    motions = real.load_motions(args.data)
    task = real.make_task(motions)
    tr, va = real.split_indices(task.names, args.val_fraction, args.salt)
    if args.train_fraction < 1.0:  # learning curve: a deterministic subset of the training motions
        keep = np.random.default_rng(12345).permutation(len(tr))[: int(round(args.train_fraction * len(tr)))]
        tr = np.sort(np.asarray(tr)[keep])
    if args.fit_all:  # every motion; the validation numbers below are then in sample (logged, not selected on)
        tr = np.sort(np.concatenate([np.asarray(tr), np.asarray(va)]))
    task_tr, task_va = task.subset(tr), task.subset(va)
    log(f"{len(tr)} training / {len(va)} validation motions; args {vars(args)}")
    if args.odd_phase:
        task_tr = concat_tasks(task_tr, odd_phase(motions, task_tr.names))
        log(f"+ the odd-frame copies: {len(task_tr.names)} training sequences")

    mean_pt = task_tr.targets.mean(0)
    base = {
        "mean_point": real.evaluate(task_va, lambda x: mean_pt)["mean"],
        "most_moved_hand": real.evaluate(task_va, real.most_moved_hand)["mean"],
    }
    log("baselines on validation: " + json.dumps({k: [round(v * 100, 1) for v in b] for k, b in base.items()}))
    results = {"fractions": list(real.FRACTIONS), "n_train": len(tr), "n_val": len(va),
               "split": {"val_fraction": args.val_fraction, "salt": args.salt},
               "baselines_val_mean_m": base, "args": vars(args), "models": {},
               "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                           "jax": jax.__version__, "cpus": os.cpu_count()}}
    for kind in args.kinds.split(","):
        if args.evaluate_only:
            out = ROOT / "checkpoints" / f"dynamic_handover_{kind}"
            pred = P.load_predictor(out)
            t0 = time.time()
            errs = score.errors_by_share(pred, task_va)
            size = sum(f.stat().st_size for f in out.iterdir())
            results["models"][kind] = {
                "val_mean_m": errs.mean(1).tolist(), "val_median_m": np.median(errs, 1).tolist(),
                "members": pred.info.get("members"), "train_args": pred.info.get("args"),
                "checkpoint_bytes": size, "config": pred.model_config, "checkpoint": str(out.relative_to(ROOT)),
                "eval_seconds": time.time() - t0}
            seen = trained_on_every_motion(pred)  # trained on these motions too
            results["models"][kind]["in_sample"] = seen
            log(f"{kind} (shipped) on validation: " + " ".join(f"{v * 100:5.1f}" for v in errs.mean(1))
                + f"  (checkpoint {size / 1e6:.2f} MB)" + ("  IN SAMPLE: trained on every motion" if seen else ""))
            continue
        t0 = time.time()
        cfg, params, fc, info = run_kind(kind, task_tr, task_va, args, log)
        train_s = time.time() - t0
        if args.oracle_phase:
            errs = oracle_errors(cfg, params, fc, task_va, args)
            results["models"][kind] = {"val_mean_m": errs.mean(1).tolist(), "members": info, "oracle_phase": True,
                                       "train_seconds": train_s, "config": cfg}
            log(f"{kind} ensemble WITH THE TRUE PHASE AS INPUT (diagnostic) on validation: "
                + " ".join(f"{v * 100:5.1f}" for v in errs.mean(1)) + f"  (train {train_s:.0f}s)")
            continue
        tmp = Path(tempfile.gettempdir()) / f"jaxho_{args.tag}_{kind}"
        out = ROOT / "checkpoints" / f"dynamic_handover_{kind}" if args.ship else tmp
        extra = {"trained_on": f"{len(tr)} motions of handovers_dev.npz (split salt {args.salt}"
                              + (", training + validation)" if args.fit_all else ")"),
                 "members": info, "script": "experiments/real_predictors.py", "args": vars(args)}
        P.save_predictor(out, cfg, params, fc, extra)
        pred = P.load_predictor(out)
        errs = score.errors_by_share(pred, task_va)
        size = sum(f.stat().st_size for f in out.iterdir())
        results["models"][kind] = {"val_mean_m": errs.mean(1).tolist(), "val_median_m": np.median(errs, 1).tolist(),
                                   "members": info, "train_seconds": train_s, "checkpoint_bytes": size,
                                   "config": cfg,
                                   "checkpoint": str(out.relative_to(ROOT)) if out.is_relative_to(ROOT) else str(out)}
        log(f"{kind} ensemble on validation: " + " ".join(f"{v * 100:5.1f}" for v in errs.mean(1))
            + f"  (train {train_s:.0f}s, checkpoint {size / 1e6:.2f} MB)")
    (RESULTS / f"{args.tag}.json").write_text(json.dumps(results, indent=1))
    plot(results, RESULTS / f"{args.tag}.png")


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.array(results["fractions"]) * 100
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, v in results["baselines_val_mean_m"].items():
        ax.plot(f, np.array(v) * 100, "--o", label=f"baseline: {name.replace('_', ' ')}")
    for name, m in results["models"].items():
        ax.plot(f, np.array(m["val_mean_m"]) * 100, "-s", label=f"{name} ensemble")
    ax.set_xlabel("observed share of the motion (%)")
    ax.set_ylabel("mean handover-point error (cm)")
    ax.set_title(f"Validation ({results['n_val']} motions)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
