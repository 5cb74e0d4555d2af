"""Does a causal smoothing of the predicted handover point over the prefixes help? (issue 5, real data)

    python experiments/real_predictors.py --kinds lstm --members 5 --steps 200 --head anchor --feature-set 2 \
        --center geomedian --share-weights 0,0,0,0,1 --eval-share 0.2 --last --tag expl_late_v1
    python experiments/real_smoothing.py --predictor /tmp/jaxho_expl_late_v1_lstm

Scores a predictor trained on the training split (the first command writes one to the temp folder) on the
validation split at 20/40/60/80/100 %, with its predictions after every sample replaced by an exponential moving
average p̂_t = (1 − λ) p̂_{t−1} + λ · net_t for several λ (1 = none). Writes
experiments/results/real_smoothing.json.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

import jaxho  # noqa: F401  (XLA flags before jax)
from jaxho import predict as P
from jaxho import score
from jaxho.data import real

ROOT = Path(__file__).resolve().parents[1]


def ema(p: np.ndarray, lam: float) -> np.ndarray:
    """(n, 3) predictions after every sample → their causal EMA with weight ``lam`` on the newest."""
    q = p.copy()
    for t in range(1, len(q)):
        q[t] = (1 - lam) * q[t - 1] + lam * p[t]
    return q


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=os.environ.get(
        "JAXHO_HANDOVER_DATA", str(ROOT.parent / "shared" / "data" / "dynamic_handover" / "handovers_dev.npz")))
    ap.add_argument("--predictor", required=True, help="a checkpoint trained on the training split of --salt")
    ap.add_argument("--salt", default=real.DEFAULT_SPLIT_SALT)
    ap.add_argument("--lambdas", default="1,0.8,0.6,0.5,0.4,0.3")
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "real_smoothing.json"))
    args = ap.parse_args(argv)
    lams = [float(v) for v in args.lambdas.split(",")]
    if not all(0 < v <= 1 for v in lams):
        ap.error(f"--lambdas must lie in (0, 1], got {args.lambdas}")
    if not Path(args.data).exists():
        ap.error(f"--data: no such file: {args.data}")
    task = real.load_task(args.data)
    _, va = real.split_indices(task.names, real.DEFAULT_VAL_FRACTION, args.salt)
    tva = task.subset(va)
    pred = P.load_predictor(args.predictor)
    preds = [np.asarray(pred.predict_all(x)) for x in tva.inputs]
    res = {"predictor": args.predictor, "salt": args.salt, "n_val": len(va), "fractions": list(real.FRACTIONS),
           "mean_cm": {}}
    for lam in lams:
        e = score.errors_at_shares(tva, [ema(p, lam) for p in preds]).mean(1) * 100
        res["mean_cm"][str(lam)] = e.tolist()
        print(f"lambda {lam:.2f}: " + " ".join(f"{v:6.2f}" for v in e) + f" | mean {e.mean():.2f} cm", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    print("->", args.out)
    return res


if __name__ == "__main__":
    main()
