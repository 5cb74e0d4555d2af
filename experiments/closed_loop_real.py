"""Closed-loop handovers on REAL giver motions (issue 6): the validation motions of the dynamic-handover
dataset replayed in front of the Nextage, ours vs wait-then-move vs oracle, in one vmapped closed loop.

Each motion is placed rigidly so that its true handover point lies at a reachable spot (``jaxho.demo.real_scene``);
ours re-plans with the real-data predictor's goal after every 15 Hz sample (β and s from defaults: a 0.3 m box
held level), wait-then-move starts when the giver's hands stop, the oracle knows the true point from the start.
Only the predictor's validation split is used: motions it was not trained on, unless the predictor was trained on
every motion (``real_predictors.py --fit-all``, as the shipped ones now are), which the script then says; for an
out-of-sample run pass ``--predictor`` a checkpoint trained on the training split only.

    python experiments/closed_loop_real.py --data ../shared/data/dynamic_handover/handovers_dev.npz
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags)
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_info  # noqa: E402
from closed_loop_eval import print_table, summarise, three_policies  # noqa: E402
from real_predictors import trained_on_every_motion  # noqa: E402

from jaxho import control, predict, robots, sim  # noqa: E402
from jaxho.data import real, targets as tg  # noqa: E402
from jaxho.demo import precomputed_model, real_scene  # noqa: E402
from jaxho.shipped import CHECKPOINTS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
DEFAULT_DATA = os.environ.get("JAXHO_HANDOVER_DATA", str(ROOT.parent / "shared" / "data" / "dynamic_handover" / "handovers_dev.npz"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=DEFAULT_DATA, help="handovers_dev.npz or the dataset's whole_motions folder")
    ap.add_argument("--predictor", default=str(CHECKPOINTS / "dynamic_handover_lstm"))
    ap.add_argument("--n", type=int, default=0, help="at most this many validation motions (0 = all)")
    ap.add_argument("--chunk", type=int, default=32)
    ap.add_argument("--out", default=str(RESULTS / "closed_loop_real.json"))
    args = ap.parse_args(argv)
    if not Path(args.data).exists():
        ap.error(f"--data: no such file or folder: {args.data}")
    info = machine_info()
    print("machine:", json.dumps(info), flush=True)
    task = real.load_task(args.data)
    _, val = real.split_indices(task.names)
    if args.n:
        val = val[: args.n]
    pr = predict.load_predictor(args.predictor)
    print(f"{len(val)} validation motions; predictions from {args.predictor}", flush=True)
    if trained_on_every_motion(pr):
        print("note: this predictor was trained on every motion, these included (in sample)", flush=True)
    scenes = [real_scene(task, int(i), pr) for i in val]
    Ls = np.array([len(s[0]) for s in scenes])
    Lmax = int(Ls.max())
    lm = np.full((len(val), Lmax, 12), np.nan)
    yseq = np.zeros((len(val), Lmax, scenes[0][3].shape[-1]))
    for j, (x, _, _, ys, *_) in enumerate(scenes):
        lm[j, : len(x)] = x
        yseq[j] = np.concatenate([ys, np.repeat(ys[-1:], Lmax - len(x), 0)])  # hold the last prediction
    R = np.stack([s[1] for s in scenes])
    t = np.stack([s[2] for s in scenes])
    ytrue = np.stack([s[4] for s in scenes])
    bw = np.array([s[6] for s in scenes])

    robot = robots.load("nextage")
    q0 = jnp.asarray(robot.q_home)
    ccfg, scfg = control.ControllerConfig(), sim.SimConfig()
    model = precomputed_model(yseq[0])
    ctrl = control.Controller(robot, sim.with_constant(model), ccfg)
    duration = float((Lmax - 1) / 15.0 + scfg.tail)
    f = jnp.float32 if not jax.config.jax_enable_x64 else jnp.float64
    tau_at = tg.absolute_layout(ccfg.dmp.n_basis).slice("tau").start  # τ's index in the D_a vector

    @jax.jit
    def chunk(lm, L, R, t, y_t, ys, bw):
        def one(lm, L, R, t, y_t, ys, bw):
            # wait-then-move: the predictor's goal after the last sample (the hand the giver holds out), τ of the
            # synthetic baseline; the third-order DMP is time-scale invariant, so only the τ entry changes
            y_w = ys[L - 1].at[tau_at].set(scfg.wait_tau)
            return three_policies(ctrl, q0, scfg, duration, lm, L, R, t, y_t, y_w, bw, ys)

        return jax.vmap(one)(lm, L, R, t, y_t, ys, bw)

    ms, t0 = [], time.perf_counter()
    n = len(val)
    for i in range(0, n, args.chunk):
        sl = slice(i, min(n, i + args.chunk))
        pad = args.chunk - (sl.stop - sl.start)  # keep one compiled shape
        take = lambda a: jnp.asarray(np.concatenate([a[sl], np.repeat(a[sl][-1:], pad, 0)]))
        m = chunk(take(lm).astype(f), jnp.asarray(np.concatenate([Ls[sl], np.repeat(Ls[sl][-1:], pad)])),
                  take(R).astype(f), take(t).astype(f), take(ytrue).astype(f), take(yseq).astype(f), take(bw).astype(f))
        ms.append(jax.tree_util.tree_map(lambda a: np.asarray(a)[: sl.stop - sl.start], m))
        el = time.perf_counter() - t0
        print(f"  {sl.stop}/{n} motions ({el:.0f} s incl. compile)", flush=True)
    wall = time.perf_counter() - t0
    m = {k: np.concatenate([c[k] for c in ms]) for k in ms[0]}
    table, saved = summarise(m)
    res = {"machine": info, "n": n, "split": "validation (jaxho.data.real.split_indices defaults)",
           "predictor": args.predictor, "wall_s": wall, "table": table, **saved}
    print_table(table, res)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
