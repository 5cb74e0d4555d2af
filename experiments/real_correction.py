"""Calibrated post-hoc correction of the real-data predictors' outputs (issue 5 follow-up), cross-validated.

    python experiments/real_correction.py train   # per-salt nets (shipped recipes) on salts cv-a, cv-b
    python experiments/real_correction.py fit     # fit + score corrections, leave-one-salt-out

"train" trains, for each of the split salts ``cv-a`` and ``cv-b``, an LSTM and a transformer ensemble with the
shipped recipes (BENCHMARKS.md, "Real-data handover prediction") on that salt's training motions, and stores
each ensemble's predictions after every sample of that salt's validation motions under ``--work`` (a scratch
folder outside the repository: the arrays are derived row by row from the real data and are never committed).
For salt ``jaxho-real-split-v1`` the shipped checkpoints themselves are used if they were trained on its
training part; shipped checkpoints trained on every motion (``real_predictors.py --fit-all``) have seen its
validation motions, so that salt then gets its own nets too. So every stored prediction is out of sample for the
net that made it.

"fit" fits each correction on the pooled predictions of two salts (without the motions that are in the third
salt's validation set) and scores it on the third salt's validation set; reported: per-salt and mean errors at
20/40/60/80/100 % before and after, each fold's parameters and the parameters fitted on all three salts. The
fold that scores ``jaxho-real-split-v1`` is fitted on cv-a and cv-b only, so its parameters are the ones a
checkpoint ships (its validation numbers stay out of sample). ``shrink_t`` is jaxho.predict.Correction with
``by="time"`` (a, b per second), ``shrink_d`` with ``by="moved"`` (b here per dm: ×10 for per metre). Writes
experiments/results/real_correction.json (aggregate numbers only).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import jaxho  # noqa: F401,E402  (XLA flags before jax)
import real_predictors as RP  # noqa: E402

from jaxho import predict as P  # noqa: E402
from jaxho import score  # noqa: E402
from jaxho.data import real  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SALTS = ("jaxho-real-split-v1", "cv-a", "cv-b")
KINDS = ("lstm", "transformer")
RECIPES = {  # the recipes the correction was fitted for (BENCHMARKS.md); the LSTM's is the balanced one shipped
    # until the late-weighted LSTM (--eval-share 0.2 --share-weights 0,0,0,0,1), which carries no correction
    "lstm": ["--kinds", "lstm", "--members", "5", "--steps", "200", "--head", "anchor", "--feature-set", "2",
             "--center", "geomedian", "--share-weights", "1,1,1,2,2"],
    "transformer": ["--kinds", "transformer", "--members", "3", "--steps", "150", "--batch", "64"],
}


def parse_recipe(argv):
    """real_predictors' arguments for a recipe (its defaults for everything not given)."""
    return RP.build_parser().parse_args(argv)


def predictions(pred: P.HandoverPredictor, task: real.HandoverTask):
    """One predict_all per motion (as the scorer calls it): list of (n, 3)."""
    return [pred.predict_all(x) for x in task.inputs]


def save_preds(path: Path, task, preds):
    np.savez(path, names=np.asarray(task.names), lens=np.array([len(x) for x in task.inputs]),
             preds=np.concatenate(preds).astype(np.float64))


def _shipped(kind: str) -> Path:
    return ROOT / "checkpoints" / f"dynamic_handover_{kind}"


def _checkpoint(work: Path, kind: str, salt: str) -> Path:
    """The net whose stored predictions are (kind, salt)'s: a per-salt one under ``work``, or the shipped one."""
    ck = work / f"ckpt_{kind}_{salt}"
    return ck if ck.is_dir() or salt != real.DEFAULT_SPLIT_SALT else _shipped(kind)


def train(args):
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    task = real.load_task(args.data)
    for kind in args.kinds.split(","):
        for salt in SALTS:
            out = work / f"preds_{kind}_{salt}.npz"
            if out.exists():
                continue
            tr, va = real.split_indices(task.names, real.DEFAULT_VAL_FRACTION, salt)
            task_tr, task_va = task.subset(tr), task.subset(va)
            shipped = P.load_predictor(_shipped(kind)) if salt == real.DEFAULT_SPLIT_SALT else None
            # a shipped net trained on every motion (--fit-all) has seen this salt's validation motions: its fold
            # then gets a net of its own, trained like the other salts' (on that salt's training part)
            if shipped is not None and not RP.trained_on_every_motion(shipped):
                # the network's own output: without any correction its config.json may carry
                pred = dataclasses.replace(shipped, correction=None)
                info = {"checkpoint": f"checkpoints/dynamic_handover_{kind}"}
            else:
                a = parse_recipe(RECIPES[kind] + ["--salt", salt, "--data", args.data])
                logf = open(work / f"train_{kind}_{salt}.log", "w")

                def log(s):
                    print(s, flush=True)
                    logf.write(s + "\n")
                    logf.flush()

                t0 = time.time()
                cfg, params, fc, minfo = RP.run_kind(kind, task_tr, task_va, a, log)
                ck = work / f"ckpt_{kind}_{salt}"
                P.save_predictor(ck, cfg, params, fc, {"members": minfo, "args": vars(a)})
                pred = P.load_predictor(ck)
                info = {"train_seconds": time.time() - t0}
            preds = predictions(pred, task_va)
            save_preds(out, task_va, preds)
            e = score.errors_at_shares(task_va, preds).mean(1)
            print(f"{kind} {salt}: val " + " ".join(f"{v * 100:5.2f}" for v in e), info, flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("stage", choices=("train", "fit"))
    ap.add_argument("--data", default=os.environ.get(
        "JAXHO_HANDOVER_DATA", str(ROOT.parent / "shared/data/dynamic_handover/handovers_dev.npz")))
    ap.add_argument("--work", default="/tmp/jaxho_cv", help="scratch folder (outside the repository)")
    ap.add_argument("--kinds", default="lstm,transformer")
    ap.add_argument("--tag", default="real_correction", help="results file experiments/results/<tag>.json")
    args = ap.parse_args(argv)
    if args.stage == "train":
        train(args)
    else:
        fit(args)


# ----------------------------------------------------------------------------------------------- fitting


def load_salt(work: Path, kind: str, salt: str, task: real.HandoverTask, name_idx: dict):
    """Stored predictions of one (kind, salt) with everything the corrections may use, at the scored prefixes.

    Returns dict of arrays over (M, 5): pred (…, 3), target (M, 3), hand (…, 3) the current right hand,
    t (samples seen − 1), d (distance the right hand moved since the first sample), v (its speed over
    vel_lag samples, m/s), and the net's prior point ``center`` (3,) and ``hand_offset``.
    """
    d = np.load(work / f"preds_{kind}_{salt}.npz")
    fc = P.load_predictor(_checkpoint(work, kind, salt)).features
    names, lens, allp = list(d["names"]), d["lens"], d["preds"]
    offs = np.r_[0, np.cumsum(lens)]
    F = len(real.FRACTIONS)
    M = len(names)
    out = {k: np.zeros((M, F, 3)) for k in ("pred", "hand", "first")}
    out.update({k: np.zeros((M, F)) for k in ("t", "v")})
    out["target"] = np.zeros((M, 3))
    out["idx"] = np.array([name_idx[n] for n in names])
    for i, n in enumerate(names):
        x = np.asarray(P.fill_dropouts(np.asarray(task.inputs[name_idx[n]], np.float32), fc.fill), np.float64)
        assert len(x) == lens[i]
        rh = x[:, P.RIGHT_HAND]
        for j, f in enumerate(real.FRACTIONS):
            r = real.prefix_length(f, lens[i]) - 1
            out["pred"][i, j] = allp[offs[i] + r]
            out["hand"][i, j] = rh[r]
            out["first"][i, j] = rh[0]
            out["t"][i, j] = r
            s = min(r, fc.vel_lag)
            out["v"][i, j] = 0.0 if s == 0 else np.linalg.norm(rh[r] - rh[r - s]) / (s * P.DT)
        out["target"][i] = task.targets[name_idx[n]]
    out["d"] = np.linalg.norm(out["hand"] - out["first"], axis=-1)
    out["center"] = np.broadcast_to(np.asarray(fc.center, np.float64), (M, F, 3))
    return out


def sig(z):
    return 1.0 / (1.0 + np.exp(-z))


#: corrections: name → (n_params, initial params, apply(theta, data) → corrected points (M, 5, 3))
def _shrink(zfun):
    def apply(th, D):
        w = sig(th[0] + th[1] * zfun(D))[..., None]
        return D["center"] + w * (D["pred"] - D["center"])
    return apply


def _shrink2(zf1, zf2):
    def apply(th, D):
        w = sig(th[0] + th[1] * zf1(D) + th[2] * zf2(D))[..., None]
        return D["center"] + w * (D["pred"] - D["center"])
    return apply


def _shrink_gain(zfun):
    """w = (1 + g) σ(a + b z): the late weight may exceed 1 (an ensemble mean is shrunk already)."""
    def apply(th, D):
        w = ((1.0 + th[2]) * sig(th[0] + th[1] * zfun(D)))[..., None]
        return D["center"] + w * (D["pred"] - D["center"])
    return apply


def _shrink_hand(zfun, vfun):
    """Shrink (2 params) then blend toward hand + offset as the hand slows (2 params: a, b in σ(a − b·v))."""
    base = _shrink(zfun)

    def apply(th, D):
        y = base(th[:2], D)
        u = sig(th[2] - th[3] * vfun(D))[..., None]
        return y + u * (D["hand"] + D["offset"] - y)
    return apply


Z = {
    "t": lambda D: D["t"] * P.DT,                                                   # seconds since sample 0
    "d": lambda D: D["d"] * 10.0,                                                   # dm the right hand moved
    "e": lambda D: np.linalg.norm(D["pred"] - D["hand"], axis=-1) * 10.0,           # dm, hand to the net's point
    "h": lambda D: np.linalg.norm(D["hand"] - D["center"], axis=-1) * 10.0,         # dm from the hand to the prior
    "v": lambda D: D["v"],                                                          # right-hand speed, m/s
    "q": lambda D: D["d"] / (D["d"] + np.linalg.norm(D["pred"] - D["hand"], axis=-1) + 1e-3),  # moved / (moved + to go)
}
CORRECTIONS = {f"shrink_{k}": (np.array([0.0, 1.0]), _shrink(z)) for k, z in Z.items() if k != "v"}
CORRECTIONS.update({
    "shrink_d_e": (np.array([0.0, 1.0, -1.0]), _shrink2(Z["d"], Z["e"])),
    "shrink_t_e": (np.array([0.0, 1.0, -1.0]), _shrink2(Z["t"], Z["e"])),
    "shrink_q_gain": (np.array([0.0, 1.0, 0.0]), _shrink_gain(Z["q"])),
    "shrink_q_hand_v": (np.array([0.0, 1.0, -3.0, 5.0]), _shrink_hand(Z["q"], Z["v"])),
})
BOUND = 30.0  # |parameter| ≤ BOUND (z in dm / s / fractions: weights beyond that are hard steps, not calibration)


def errors(Y, D):
    return np.linalg.norm(Y - D["target"][:, None], axis=-1)  # (M, 5)


def fit_one(apply, th0, D):
    """Minimise the mean error over the five shares (equal weights) within |θ| ≤ BOUND: L-BFGS-B from a few
    starting points (the defaults and a small grid of intercepts/slopes), best of them."""
    from scipy.optimize import minimize

    obj = lambda th: errors(apply(th, D), D).mean()  # noqa: E731
    starts = [th0] + [np.r_[a, b, th0[2:]] for a in (-2.0, 0.0, 2.0) for b in (-2.0, 2.0)]
    best = None
    for x0 in starts:
        r = minimize(obj, x0, method="L-BFGS-B", bounds=[(-BOUND, BOUND)] * len(th0))
        if best is None or r.fun < best.fun:
            best = r
    return best.x


def pool(Ds):
    return {k: np.concatenate([D[k] for D in Ds]) for k in Ds[0]}


def subset(D, keep):
    return {k: v[keep] for k, v in D.items()}


def fit(args):
    work = Path(args.work)
    task = real.load_task(args.data)
    name_idx = {n: i for i, n in enumerate(task.names)}
    res = {"fractions": list(real.FRACTIONS), "salts": list(SALTS), "kinds": {}}
    for kind in args.kinds.split(","):
        data = {s: load_salt(work, kind, s, task, name_idx) for s in SALTS}
        for s, D in data.items():  # the typical hand-to-point offset at the handover, from that salt's training part
            tr, _ = real.split_indices(task.names, real.DEFAULT_VAL_FRACTION, s)
            X = [np.asarray(P.fill_dropouts(np.asarray(task.inputs[i], np.float32), np.zeros(12, np.float32)))
                 for i in tr]
            off = np.mean([task.targets[i] - x[-1, P.RIGHT_HAND] for i, x in zip(tr, X)], 0)
            D["offset"] = np.broadcast_to(off, D["pred"].shape).copy()
        rk = {"none": {s: errors(data[s]["pred"], data[s]).mean(0).tolist() for s in SALTS},
              "mean_point_prior": {s: errors(data[s]["center"], data[s]).mean(0).tolist() for s in SALTS}}
        fitted_all = {}
        for cname, (th0, apply) in CORRECTIONS.items():
            per = {}
            for s in SALTS:
                held = set(data[s]["idx"].tolist())
                others = [subset(data[o], ~np.isin(data[o]["idx"], list(held))) for o in SALTS if o != s]
                th = fit_one(apply, th0, pool(others))
                per[s] = errors(apply(th, data[s]), data[s]).mean(0).tolist()
                per[s + ":theta"] = th.tolist()
            th_all = fit_one(apply, th0, pool(list(data.values())))
            fitted_all[cname] = th_all.tolist()
            rk[cname] = per
            print(kind, cname, "theta(all salts)", np.round(th_all, 3).tolist(), flush=True)
        print_table(kind, rk)
        res["kinds"][kind] = {"errors_m": rk, "theta_all_salts": fitted_all}
    RP.RESULTS.mkdir(parents=True, exist_ok=True)
    (RP.RESULTS / f"{args.tag}.json").write_text(json.dumps(res, indent=1))


def print_table(kind, rk):
    print(f"\n{kind}: mean error (cm), 20/40/60/80/100 %, mean over shares")
    for cname, per in rk.items():
        rows = [np.array(per[s]) * 100 for s in SALTS]
        cv = np.mean(rows, 0)
        print(f"  {cname:18s} v1 " + " ".join(f"{v:5.2f}" for v in rows[0]) + f" | {rows[0].mean():5.2f}"
              + "   CV " + " ".join(f"{v:5.2f}" for v in cv) + f" | {cv.mean():5.2f}")


if __name__ == "__main__":
    main()
