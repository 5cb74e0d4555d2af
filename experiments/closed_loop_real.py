"""Closed-loop handovers on REAL giver motions (issue 6): the validation motions of the dynamic-handover
dataset replayed in front of the Nextage, ours vs wait-then-move vs oracle, in one vmapped closed loop.

Each motion is placed rigidly so that its true handover point lies at a reachable spot (``jaxho.demo.real_scene``);
ours re-plans with the real-data predictor's goal after every 15 Hz sample (β and s from defaults: a 0.3 m box
held level), wait-then-move starts when the giver's hands stop, the oracle knows the true point from the start.
Only the predictor's validation split is used (motions it was not trained on).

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

from jaxho import control, predict, robots, sim  # noqa: E402
from jaxho.data import real, targets as tg  # noqa: E402
from jaxho.demo import precomputed_model, real_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
NAMES = ("ours", "wait-then-move", "oracle")
TAU = 81  # index of τ in the D_a layout (start 3, goal 3, 25×3 weights, τ, β, s)
DEFAULT_DATA = os.environ.get("JAXHO_HANDOVER_DATA", str(ROOT.parent / "shared" / "data" / "dynamic_handover" / "handovers_dev.npz"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=DEFAULT_DATA, help="handovers_dev.npz or the dataset's whole_motions folder")
    ap.add_argument("--predictor", default=str(ROOT / "checkpoints" / "dynamic_handover_lstm"))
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
    scenes = [real_scene(task, int(i), pr) for i in val]
    Ls = np.array([len(s[0]) for s in scenes])
    Lmax = int(Ls.max())
    lm = np.full((len(val), Lmax, 12), np.nan)
    yseq = np.zeros((len(val), Lmax, 84))
    for j, (x, *_rest) in enumerate(scenes):
        lm[j, : len(x)] = x
        yseq[j, : len(x)] = scenes[j][3]
        yseq[j, len(x):] = scenes[j][3][-1]
    R = np.stack([s[1] for s in scenes])
    t = np.stack([s[2] for s in scenes])
    ytrue = np.stack([s[4] for s in scenes])
    bw = np.array([s[6] for s in scenes])

    robot = robots.load("nextage")
    q0 = jnp.asarray(robot.q_home)
    ccfg, scfg, tcfg = control.ControllerConfig(), sim.SimConfig(), tg.TargetConfig()
    model = precomputed_model(yseq[0])
    ctrl = control.Controller(robot, sim.with_constant(model), ccfg)
    duration = float((Lmax - 1) / 15.0 + scfg.tail)
    f = jnp.float32 if not jax.config.jax_enable_x64 else jnp.float64

    @jax.jit
    def chunk(lm, L, R, t, y_t, ys, bw):
        def one(lm, L, R, t, y_t, ys, bw):
            # wait-then-move: the predictor's goal after the last sample (the hand the giver holds out), τ of the
            # synthetic baseline; the third-order DMP is time-scale invariant, so only the τ entry changes
            y_w = ys[L - 1].at[TAU].set(scfg.wait_tau)
            seqs = jnp.stack([lm, sim.wait_landmarks(lm, L), lm])
            consts = jnp.stack([jnp.zeros_like(y_t), y_w, y_t])
            use = jnp.array([False, True, True])
            gates = jnp.array([ccfg.speed_gate, -1.0, ccfg.speed_gate])
            grasp = sim.grasp_poses(ctrl, q0, y_t)
            t_stop = (L - 1) / 15.0

            def run(seq, y, u, g):
                out = ctrl.run(q0, seq, L, R, t, duration, speed_gate=g, model_params=(ys, y, u))
                return sim.metrics(scfg, out, grasp, t_stop, bw, ccfg.control_dt)

            return jax.vmap(run)(seqs, consts, use, gates)

        return jax.vmap(one)(lm, L, R, t, y_t, ys, bw)

    ms, t0 = [], time.perf_counter()
    n = len(val)
    for i in range(0, n, args.chunk):
        sl = slice(i, min(n, i + args.chunk))
        pad = args.chunk - (sl.stop - sl.start)  # keep one compiled shape
        take = lambda a: jnp.asarray(np.concatenate([a[sl], np.repeat(a[sl][-1:], pad, 0)]), )
        m = chunk(take(lm).astype(f), jnp.asarray(np.concatenate([Ls[sl], np.repeat(Ls[sl][-1:], pad)])),
                  take(R).astype(f), take(t).astype(f), take(ytrue).astype(f), take(yseq).astype(f), take(bw).astype(f))
        ms.append(jax.tree_util.tree_map(lambda a: np.asarray(a)[: sl.stop - sl.start], m))
        el = time.perf_counter() - t0
        print(f"  {sl.stop}/{n} motions ({el:.0f} s incl. compile)", flush=True)
    wall = time.perf_counter() - t0
    m = {k: np.concatenate([c[k] for c in ms]) for k in ms[0]}
    table = {}
    for j, name in enumerate(NAMES):
        table[name] = {
            "success_rate": float(m["success"][:, j].mean()),
            "median_time_to_ready_s": float(np.median(m["time_to_ready"][:, j])),
            "median_pos_err_at_stop_m": float(np.median(np.max(m["pos_err_stop"][:, j], -1))),
            "clear_rate": float(m["clear"][:, j].mean()),
            "median_rms_jerk": float(np.median(m["rms_jerk"][:, j])),
            "median_switches": float(np.median(m["n_switches"][:, j])),
        }
    both = np.isfinite(m["time_to_ready"][:, 0]) & np.isfinite(m["time_to_ready"][:, 1])
    saved = m["time_to_ready"][both, 1] - m["time_to_ready"][both, 0]
    res = {"machine": info, "n": n, "split": "validation (jaxho.data.real.split_indices defaults)",
           "predictor": args.predictor, "wall_s": wall, "table": table,
           "time_saved_vs_wait_median_s": float(np.median(saved)) if both.any() else None,
           "time_saved_n": int(both.sum())}
    print("\n| policy | success | median time to ready after stop (s) | median worse-gripper pos err at stop (m) | clear | median RMS jerk | switches |")
    print("|---|---|---|---|---|---|---|")
    for name, r in table.items():
        print(f"| {name} | {r['success_rate']:.1%} | {r['median_time_to_ready_s']:+.2f} | {r['median_pos_err_at_stop_m']:.3f} | "
              f"{r['clear_rate']:.1%} | {r['median_rms_jerk']:.0f} | {r['median_switches']:.0f} |")
    print(f"time saved against wait-then-move (median over {res['time_saved_n']}): {res['time_saved_vs_wait_median_s']}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
