"""Do reach-phase features of the giver's right hand carry what the real-data predictors miss? (issue 5 diagnostic)

    pip install scikit-learn      # this diagnostic only; not a jaxho dependency
    python experiments/real_phase_features.py [--data PATH/handovers_dev.npz] [--salts jaxho-real-split-v1 cv-a cv-b]

The issue suggests physically informed extrapolation (a minimum-jerk reach fitted to the observed part). A
minimum-jerk reach reveals its phase through its speed profile: the speed peaks half-way and falls towards the
end. So the question is whether causal summaries of the speed profile so far tell a regressor more about the
handover point (and about the phase t / h, which ``real_predictors.py --oracle-phase`` showed to be worth
0.6-1.4 cm at 60-80 %) than the per-frame features the networks already get.

Per frame, "base" is the predictors' feature set 2 (``jaxho.predict.raw_features_np``, velocity lag 2: the four
keypoints, their velocities and displacements since frame 0, the forearms, elapsed time, and the right hand's
speed, distance moved and velocity over 6 frames). "reach" adds the
running peak speed, speed / peak, time since the peak, distance moved at the peak and now / then, path length,
where the hand was at the peak, and a minimum-jerk end-point extrapolation (assuming the peak was half-way: the
hand at the peak + the displacement from the first frame to the peak). A gradient-boosted regressor per axis
(sklearn HistGradientBoosting, the same settings for both) is trained on every frame of the training motions
(each motion weighted 1) and scored at the five prefixes; likewise for the phase t / h (R^2 on those rows, mean absolute error per share).
Writes experiments/results/real_phase_features.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_info  # noqa: E402

from jaxho import predict  # noqa: E402
from jaxho.data import real  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DT = predict.DT
VEL_LAG = 2  # the shipped recipe's (real_predictors.py --vel-lag)


def base_features(xs) -> list[np.ndarray]:
    """Feature set 2 of the predictors (``jaxho.predict.raw_features_np``, unstandardised, absolute positions)
    of each (T_i, 12) sequence, in one compiled pass: edge-padded to the longest, which the causal features allow."""
    n = max(len(x) for x in xs)
    pad = np.stack([np.pad(np.asarray(x, np.float32), ((0, n - len(x)), (0, 0)), mode="edge") for x in xs])
    F = predict.raw_features_np(pad, VEL_LAG, feature_set=2)
    return [f[: len(x)].astype(np.float64) for f, x in zip(F, xs)]


def reach_features(x: np.ndarray, base: np.ndarray) -> np.ndarray:
    """x: (T, 12) finite giver keypoints 7, 8, 14, 15; base: its (T, 50) :func:`base_features` → (T, 13)."""
    rh = x[:, predict.RIGHT_HAND]
    sp = np.linalg.norm(base[:, 12:24][:, predict.RIGHT_HAND], axis=1)  # the velocity block, right hand
    moved = np.linalg.norm(rh - rh[0], axis=1)
    run = np.maximum.accumulate(sp)  # frame of the peak so far (the first one, as argmax picks it)
    ipk = np.maximum.accumulate(np.where(np.r_[True, sp[1:] > run[:-1]], np.arange(len(x)), 0))
    pk = sp[ipk]
    path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(rh, axis=0), axis=1))])
    end = rh[ipk] + (rh[ipk] - rh[0])  # minimum jerk: the peak speed is half-way
    return np.concatenate([pk[:, None], (sp / (pk + 1e-6))[:, None], ((np.arange(len(x)) - ipk) * DT)[:, None],
                           moved[ipk][:, None], (moved / (moved[ipk] + 1e-3))[:, None], path[:, None], rh[ipk], end],
                          axis=1)


def rows(task: real.HandoverTask, idx, reach: bool, every_frame: bool):
    """Feature rows, target points, phases t / h and per-row weights (each motion sums to 1)."""
    X, Y, S, W = [], [], [], []
    xs = [np.asarray(task.inputs[i], np.float64) for i in idx]
    for i, x, F in zip(idx, xs, base_features(xs)):
        n = len(x)
        if reach:
            F = np.concatenate([F, reach_features(x, F)], axis=1)
        sel = np.arange(n) if every_frame else np.array([real.prefix_length(f, n) - 1 for f in real.FRACTIONS])
        X.append(F[sel])
        Y.append(np.repeat(task.targets[i][None], len(sel), 0))
        S.append(sel / max(n - 1, 1))
        W.append(np.full(len(sel), 1.0 / len(sel)))
    return np.concatenate(X), np.concatenate(Y), np.concatenate(S), np.concatenate(W)


def _regressor():
    from sklearn.ensemble import HistGradientBoostingRegressor

    return HistGradientBoostingRegressor(max_iter=300, learning_rate=0.05, max_leaf_nodes=15, min_samples_leaf=40,
                                         random_state=0)


def run_salt(task: real.HandoverTask, salt: str) -> dict:
    tr, va = real.split_indices(task.names, salt=salt)
    out = {"n_train": int(len(tr)), "n_val": int(len(va)),
           "prior_cm": float(np.mean(np.linalg.norm(task.targets[va] - task.targets[tr].mean(0), axis=1)) * 100)}
    for name, reach in (("base", False), ("reach", True)):
        Xt, Yt, St, Wt = rows(task, tr, reach, every_frame=True)
        Xv, Yv, Sv, _ = rows(task, va, reach, every_frame=False)
        P = np.stack([_regressor().fit(Xt, Yt[:, k], sample_weight=Wt).predict(Xv) for k in range(3)], 1)
        err = np.linalg.norm(P - Yv, axis=1).reshape(-1, len(real.FRACTIONS)).mean(0) * 100
        ph = _regressor().fit(Xt, St, sample_weight=Wt).predict(Xv)
        r2 = 1.0 - np.sum((ph - Sv) ** 2) / np.sum((Sv - Sv.mean()) ** 2)
        mae = np.abs(ph - Sv).reshape(-1, len(real.FRACTIONS)).mean(0)
        out[name] = {"cm": [round(float(e), 3) for e in err], "mean_cm": round(float(err.mean()), 3),
                     "phase_r2": round(float(r2), 4), "phase_mae": [round(float(m), 4) for m in mae],
                     "n_features": int(Xt.shape[1])}
        print(f"{salt:>20} {name:>5}: " + " ".join(f"{e:5.2f}" for e in err) + f" | {err.mean():5.2f} cm; "
              f"phase R^2 {r2:.3f}, MAE " + " ".join(f"{m:.3f}" for m in mae), flush=True)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get(
        "JAXHO_HANDOVER_DATA", str(ROOT.parent / "shared/data/dynamic_handover/handovers_dev.npz")))
    ap.add_argument("--salts", nargs="+", default=["jaxho-real-split-v1", "cv-a", "cv-b"])
    ap.add_argument("--out", default=str(ROOT / "experiments/results/real_phase_features.json"))
    args = ap.parse_args(argv)
    try:
        import sklearn  # noqa: F401
    except ImportError:
        sys.exit("real_phase_features.py needs scikit-learn (pip install scikit-learn); jaxho itself does not")
    if not Path(args.data).exists():
        sys.exit(f"--data: {args.data} does not exist (the real data is not shipped; pass handovers_dev.npz)")
    t0 = time.perf_counter()
    task = real.load_task(args.data)
    res = {"machine": machine_info(), "salts": {s: run_salt(task, s) for s in args.salts}}
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.out} ({res['wall_s']} s)")


if __name__ == "__main__":
    main()
