"""``jaxho score``: score handover-point predictors on real handovers, the way the real-data task is scored.

    jaxho score --data PATH/handovers_dev.npz                 # both shipped predictors, every motion
    jaxho score --data PATH/whole_motions --checkpoint DIR --json scores.json --plot scores.png

For every motion of ``--data`` (``handovers_dev.npz`` or the source repository's ``whole_motions/`` folder, see
:mod:`jaxho.data.real`) and every share f of 20/40/60/80/100 %: the Euclidean error of the prediction made after
the first ceil(f · (h + 1)) samples, one ``predict_all`` pass per motion (the same numbers as calling
``predictor(prefix)`` on each prefix). Printed next to the task's two reference baselines on the same motions:
the mean handover point of the scored motions (in sample, as the data README computes it) and the current
position of the giver's most-moved hand. ``--split val`` scores only the validation motions of
:func:`jaxho.data.real.split_indices` (``--salt``), for checkpoints trained on the rest.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from jaxho._checks import PLOT_SUFFIXES
from jaxho.data import real


def errors_at_shares(task: real.HandoverTask, preds) -> np.ndarray:
    """(len(real.FRACTIONS), M) errors in metres of stored predictions: preds[i] (n_i, 3) is the point predicted
    after every sample of motion i (what ``predict_all`` returns)."""
    errs = np.zeros((len(real.FRACTIONS), len(task)))
    for i, (x, t, allp) in enumerate(zip(task.inputs, task.targets, preds)):
        for j, f in enumerate(real.FRACTIONS):
            errs[j, i] = np.linalg.norm(allp[real.prefix_length(f, len(x)) - 1] - t)
    return errs


def errors_by_share(pred, task: real.HandoverTask, progress=None) -> np.ndarray:
    """(len(real.FRACTIONS), M) errors in metres of ``pred`` (a :class:`jaxho.predict.HandoverPredictor`).

    One ``pred.predict_all(x)`` per motion; ``progress(i, M)``, if given, is called after each motion.
    """
    preds = []
    for i, x in enumerate(task.inputs):
        preds.append(pred.predict_all(x))
        if progress is not None:
            progress(i + 1, len(task))
    return errors_at_shares(task, preds)


def baselines(task: real.HandoverTask, mean_point=None) -> dict[str, np.ndarray]:
    """The two reference baselines on ``task``: name → (len(real.FRACTIONS), M) errors in metres. ``mean_point``:
    the constant prediction (3,), e.g. the training motions' mean; default the mean of ``task``'s own points."""
    held = mean_point is not None
    mean_pt = np.asarray(mean_point) if held else task.targets.mean(0)
    return {
        f"mean handover point ({'training motions' if held else 'in sample'})":
            real.evaluate(task, lambda x: mean_pt)["errors"],
        "most-moved hand": real.evaluate(task, real.most_moved_hand)["errors"],
    }


def _default_checkpoints() -> list[Path]:
    from jaxho.shipped import CHECKPOINTS

    return [CHECKPOINTS / f"dynamic_handover_{k}" for k in ("lstm", "transformer")]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="jaxho score", description=__doc__.split("\n")[0].replace("``", ""))
    ap.add_argument("--data", default=os.environ.get("JAXHO_HANDOVER_DATA"),
                    help="handovers_dev.npz or a whole_motions/ folder (default: $JAXHO_HANDOVER_DATA)")
    ap.add_argument("--checkpoint", action="append", type=Path,
                    help="predictor folder (repeatable; default: both shipped dynamic_handover_* checkpoints)")
    ap.add_argument("--split", choices=("all", "val"), default="all", help="score every motion or the validation split")
    ap.add_argument("--salt", default=real.DEFAULT_SPLIT_SALT, help="split salt for --split val")
    ap.add_argument("--val-fraction", type=float, default=real.DEFAULT_VAL_FRACTION,
                    help="validation share for --split val (as the predictor was trained with)")
    ap.add_argument("--json", type=Path, help="write the per-share means and medians here")
    ap.add_argument("--plot", type=Path, help="write a PNG of mean error against share here")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if not args.data:
        print("jaxho score: --data is required (or set JAXHO_HANDOVER_DATA)", file=sys.stderr)
        return 2
    if not Path(args.data).exists():
        print(f"jaxho score: --data {args.data} does not exist", file=sys.stderr)
        return 2
    for flag, out in (("--json", args.json), ("--plot", args.plot)):  # before minutes of scoring, not after
        if out is not None and not Path(out).resolve().parent.is_dir():
            print(f"jaxho score: {flag} {out}: folder {Path(out).resolve().parent} does not exist", file=sys.stderr)
            return 2
        if out is not None and Path(out).is_dir():
            print(f"jaxho score: {flag} {out} is a folder; give a file name", file=sys.stderr)
            return 2
    if args.plot is not None and args.plot.suffix.lower() not in PLOT_SUFFIXES:
        print(f"jaxho score: --plot {args.plot}: the name must end in one of {', '.join(PLOT_SUFFIXES)}",
              file=sys.stderr)
        return 2
    from jaxho import predict as P  # jax only once the arguments are good

    preds = {}
    for path in args.checkpoint or _default_checkpoints():  # before the data: a bad folder fails in seconds
        try:
            preds[path] = P.load_predictor(path)
        except ValueError as e:
            print(f"jaxho score: --checkpoint {path}: {e}", file=sys.stderr)
            return 2
    try:
        task = real.load_task(args.data)
    except (ValueError, OSError) as e:
        print(f"jaxho score: --data {args.data}: {e}", file=sys.stderr)
        return 2
    if args.split == "val":
        try:
            task = task.subset(real.split_indices(task.names, args.val_fraction, salt=args.salt)[1])
        except ValueError as e:
            print(f"jaxho score: --val-fraction: {e}", file=sys.stderr)
            return 2
    if len(task) == 0:
        print(f"jaxho score: no motions to score in {args.data} (--split {args.split})", file=sys.stderr)
        return 2
    print(f"{len(task)} motions from {args.data} ({args.split})", flush=True)
    rows = baselines(task)
    base_names = set(rows)
    for path, pred in preds.items():
        t0, last = time.time(), [0.0]

        def progress(i, n, t0=t0, last=last):
            now = time.time() - t0
            if now - last[0] > 5.0 or i == n:
                last[0] = now
                print(f"  {Path(path).name}: {i}/{n} motions ({now:.0f} s)", flush=True)

        name = Path(path).name if Path(path).name != "predictor" else f"{Path(path).resolve().parent.name}/predictor"
        name = name if name not in rows else str(path)  # two folders of one name: full paths
        rows[name] = errors_by_share(pred, task, progress)
        trained = pred.info.get("trained_on")  # load_predictor refuses an info that is not an object
        targs = pred.info.get("args") if isinstance(pred.info.get("args"), dict) else {}
        held_out = (args.split == "val" and targs.get("fit_all") is False and targs.get("salt") == args.salt
                    and targs.get("val_fraction") == args.val_fraction)
        if held_out:
            print(f"  note: {name} was trained on the other motions of this split: every motion scored here is "
                  "held out", flush=True)
        elif trained:
            print(f"  note: {name} was trained on {trained}; any of those motions scored here is in sample",
                  flush=True)
    shares = [f"{round(f * 100)} %" for f in real.FRACTIONS]
    width = max(len(k) for k in rows)
    print(f"\n{'mean error (cm)':{width}} " + "".join(f"{s:>8}" for s in shares))
    for name, e in rows.items():
        print(f"{name:{width}} " + "".join(f"{v * 100:8.1f}" for v in e.mean(1)))
    if args.json:
        out = {"data": str(args.data), "split": args.split, "n_motions": len(task), "fractions": list(real.FRACTIONS),
               "mean_m": {k: e.mean(1).tolist() for k, e in rows.items()},
               "median_m": {k: np.median(e, 1).tolist() for k, e in rows.items()}}
        try:
            args.json.write_text(json.dumps(out, indent=1))
        except OSError as e:
            print(f"jaxho score: --json {args.json}: {e}", file=sys.stderr)
            return 2
        print(f"wrote {args.json}")
    if args.plot:
        try:
            _plot(rows, base_names, args.plot, f"{len(task)} motions ({args.split})")
        except OSError as e:
            print(f"jaxho score: --plot {args.plot}: {e}", file=sys.stderr)
            return 2
        print(f"wrote {args.plot}")
    return 0


def _plot(rows: dict[str, np.ndarray], base_names: set[str], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.array(real.FRACTIONS) * 100
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, e in rows.items():
        ax.plot(f, e.mean(1) * 100, "--o" if name in base_names else "-s", label=name)
    ax.set_xlabel("observed share of the motion (%)")
    ax.set_ylabel("mean handover-point error (cm)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
