"""How the shipped real-data predictors degrade under tracker faults (issue 5): dropouts and glitches injected
into the giver's keypoints of the dynamic-handover task, scored by share of observed motion.

Faults, applied to the whole input sequence (frames 0..h) with a fixed seed per condition:
- dropouts (NaN) in bursts of 1–6 frames, about the given share of frames lost on average, either the whole 12-vector
  ("frame") or only the handing (right) arm's wrist and hand ("arm"), as a body tracker loses one arm;
- glitches: the handing arm displaced by a 10–34 cm jump for 1–6 frames (the ZED's figures in
  ``../shared/data/sensor_noise.md``) on the given share of frames;
- the last observed frame of every prefix lost (the frame that matters most at 100 %).
``--extrapolate-frames`` compares how long a lost keypoint continues at its last velocity before it holds.

The shipped checkpoints were trained on all 800 motions of ``handovers_dev.npz``, so the clean row is in sample;
what this measures is the change from it, not an out-of-sample error.

    python experiments/real_robustness.py --data ../shared/data/dynamic_handover/handovers_dev.npz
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
from _machine import at_least, machine_info  # noqa: E402

from jaxho import predict  # noqa: E402
from jaxho.data import real  # noqa: E402
from jaxho.shipped import CHECKPOINTS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = os.environ.get("JAXHO_HANDOVER_DATA",
                              str(ROOT.parent / "shared" / "data" / "dynamic_handover" / "handovers_dev.npz"))
ARM = slice(6, 12)  # right wrist and hand: the handing arm in all 800 motions


def bursts(rng: np.random.Generator, n: int, share: float, lengths=(1, 6)) -> np.ndarray:
    """(n,) bool mask of bursts of 1–6 frames, each frame starting one with probability share / 3.5 (the mean
    burst length), so that ≈ ``share`` of all frames are hit on average (also where share · n < 1)."""
    hit = np.zeros(n, bool)
    starts = np.flatnonzero(rng.random(n) < share / np.mean(lengths))
    for s in starts:
        hit[s:s + rng.integers(lengths[0], lengths[1] + 1)] = True
    return hit


def corrupt(x: np.ndarray, kind: str, share: float, rng: np.random.Generator) -> np.ndarray:
    """A faulty copy of one input sequence x (n, 12)."""
    x = x.copy()
    if kind == "clean" or kind == "last":
        return x
    hit = bursts(rng, len(x), share)
    if kind == "frame":
        x[hit] = np.nan
    elif kind == "arm":
        x[hit, ARM] = np.nan
    elif kind == "glitch":
        start = np.flatnonzero(hit & ~np.concatenate([[False], hit[:-1]]))
        for s in start:  # one jump per burst, the whole arm displaced by it
            e = s
            while e < len(x) and hit[e]:
                e += 1
            d = rng.normal(size=3)
            jump = d / np.linalg.norm(d) * rng.uniform(0.10, 0.34)
            x[s:e, ARM] += np.tile(jump, 2)
    else:
        raise ValueError(f"unknown fault kind {kind!r}")
    return x


def score(pred: predict.HandoverPredictor, task: real.HandoverTask, kind: str, share: float, seed: int) -> dict:
    """Mean error (m) at the task's shares and the number of non-finite predictions, for one fault condition."""
    rng = np.random.default_rng(seed)
    errs = np.zeros((len(real.FRACTIONS), len(task)))
    bad = 0
    for i, (x, t) in enumerate(zip(task.inputs, task.targets)):
        xc = corrupt(x, kind, share, rng)
        if kind == "last":  # every prefix ends in a dropout: one call per prefix
            rows = []
            for f in real.FRACTIONS:
                n = real.prefix_length(f, len(x))
                p = xc[:n].copy()
                p[-1] = np.nan
                rows.append(pred(p))
            out = np.stack(rows)
        else:
            allp = pred.predict_all(xc)
            out = np.stack([allp[real.prefix_length(f, len(x)) - 1] for f in real.FRACTIONS])
        bad += int((~np.isfinite(out)).any(axis=-1).sum())
        errs[:, i] = np.linalg.norm(out - t, axis=-1)
    return {"kind": kind, "share": share, "mean_cm": (100 * np.nanmean(errs, 1)).round(2).tolist(),
            "non_finite": bad}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=DEFAULT_DATA, help="handovers_dev.npz or the dataset's whole_motions folder")
    ap.add_argument("--predictors", nargs="+", default=["dynamic_handover_lstm", "dynamic_handover_transformer"],
                    help="checkpoint folders (names under checkpoints/ or paths)")
    ap.add_argument("--shares", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2],
                    help="shares of frames hit by dropouts")
    ap.add_argument("--glitch-shares", type=float, nargs="+", default=[0.005, 0.02, 0.05],
                    help="shares of frames hit by glitches (the ZED's giver: 0.1-0.6 %%)")
    ap.add_argument("--extrapolate-frames", type=at_least(0), nargs="+", default=[0, 1, 3, 6],
                    help="FeatureConfig.extrapolate_frames settings run side by side (0: a lost keypoint holds at "
                         "once; the shipped default is jaxho.predict.EXTRAPOLATE_FRAMES)")
    ap.add_argument("--n", type=at_least(0), default=0, help="at most this many motions (0 = all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "real_robustness.json"))
    args = ap.parse_args(argv)
    if not Path(args.data).exists():
        sys.exit(f"--data: {args.data} not found (the dynamic-handover dataset is not shipped; pass its path)")
    task = real.load_task(args.data)
    if args.n:
        task = task.subset(np.arange(min(args.n, len(task))))
    conditions = [("clean", 0.0), ("last", 0.0)]
    conditions += [(k, s) for k in ("frame", "arm") for s in args.shares]
    conditions += [("glitch", s) for s in args.glitch_shares]
    out = {"machine": machine_info(), "args": vars(args), "fractions": list(real.FRACTIONS), "results": {}}
    t0 = time.perf_counter()
    for name in args.predictors:
        path = Path(name) if Path(name).exists() else CHECKPOINTS / name
        try:
            loaded = predict.load_predictor(path)
        except ValueError as e:
            raise SystemExit(f"real_robustness.py: --predictors {name}: {e}") from None
        for e in args.extrapolate_frames:
            pred = dataclasses.replace(loaded, features=loaded.features.replace(extrapolate_frames=e))
            label = f"{path.name} extrapolate_frames={e}"
            rows = []
            for j, (kind, share) in enumerate(conditions):  # the same faults (seeds) for every setting
                if kind == "clean" and e != args.extrapolate_frames[0]:
                    continue  # no dropout: the fill changes nothing
                r = score(pred, task, kind, share, args.seed + j)
                rows.append(r)
                print(f"{label:45s} {kind:6s} {share:5.1%}  " + "  ".join(f"{v:5.2f}" for v in r["mean_cm"])
                      + f"  cm   non-finite {r['non_finite']}   ({time.perf_counter() - t0:.0f} s)", flush=True)
            out["results"][label] = rows
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
