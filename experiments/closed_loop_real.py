"""Closed-loop handovers on REAL giver motions (issue 6): the validation motions of the dynamic-handover
dataset replayed in front of the Nextage, ours vs wait-then-move vs oracle, in one vmapped closed loop.

Each motion is placed rigidly so that its true handover point lies at a reachable spot (``jaxho.demo.real_scene``);
ours re-plans with the real-data predictor's goal after every 15 Hz sample (β and s from defaults: a 0.3 m box
held level), wait-then-move starts when the giver's hands stop, the oracle knows the true point from the start.
Only the predictor's validation split is used: motions it was not trained on, unless the predictor was trained on
every motion (``real_predictors.py --fit-all``, as the shipped ones now are), which the script then says; for an
out-of-sample run pass ``--predictor`` a checkpoint trained on the training split only.

    python experiments/closed_loop_real.py --data ../shared/data/dynamic_handover/handovers_dev.npz

``--diagnose`` also looks at the motions where wait-then-move succeeds and ours does not: ours' final tracking
residual against its own final IK targets, the arm joints it left at a joint limit (less the controller's
``limit_margin``), and whether a fresh ``ik.solve_bimanual`` from q_home reaches those same targets (an IK
branch problem rather than a prediction one). ``--limit-margins 0,0.15`` and ``--reseed-ticks 10,0`` run those
``ControllerConfig`` settings side by side.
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

from jaxho import bimanual, control, ik, kinematics, predict, robots, sim  # noqa: E402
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
    ap.add_argument("--diagnose", action="store_true", help="why ours fails where wait-then-move succeeds")
    ap.add_argument("--limit-margins", type=lambda v: [float(x) for x in v.split(",")], default=[0.0],
                    help="ControllerConfig.limit_margin values (rad) run side by side, e.g. 0,0.15")
    ap.add_argument("--reseed-ticks", type=lambda v: [int(x) for x in v.split(",")],
                    default=[control.ControllerConfig().reseed_ticks],
                    help="ControllerConfig.reseed_ticks values run side by side (each with every margin), e.g. 0,10")
    ap.add_argument("--speed-gates", type=lambda v: [float(x) for x in v.split(",")],
                    default=[control.ControllerConfig().speed_gate],
                    help="ControllerConfig.speed_gate values (m/s) run side by side (each with every other setting)")
    ap.add_argument("--speed-reopens", type=lambda v: [float(x) for x in v.split(",")],
                    default=[control.ControllerConfig().speed_reopen],
                    help="ControllerConfig.speed_reopen values (m/s) run side by side (each with every other setting)")
    ap.add_argument("--tau", default=str(sim.SimConfig().wait_tau),
                    help="τ (s) of the plans toward the predicted and the true goal (default: wait-then-move's), or "
                         "'duration' (the motion's duration up to the handover, which a causal controller does not "
                         "know; the default until 2026-12-22)")
    args = ap.parse_args(argv)
    try:
        tau = None if args.tau == "duration" else float(args.tau)
    except ValueError:
        ap.error(f"--tau: a number of seconds or 'duration', got {args.tau!r}")
    if tau is not None and not (np.isfinite(tau) and tau > 0):
        ap.error(f"--tau must be a positive number of seconds, got {args.tau!r}")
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
    scenes = [real_scene(task, int(i), pr, tau=tau) for i in val]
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
    scfg = sim.SimConfig()
    model = sim.with_constant(precomputed_model(yseq[0]))
    duration = float((Lmax - 1) / 15.0 + scfg.tail)
    f = jnp.float32 if not jax.config.jax_enable_x64 else jnp.float64
    res = {"machine": info, "n": len(val), "split": "validation (jaxho.data.real.split_indices defaults)",
           "predictor": args.predictor, "tau": args.tau, "in_sample": trained_on_every_motion(pr), "by_limit_margin": {},
           "by_config": {}}
    cast = lambda *arrays: [a if a.dtype.kind == "i" else a.astype(f) for a in arrays]  # noqa: E731
    configs = [dict(limit_margin=m, reseed_ticks=r, speed_gate=g, speed_reopen=o) for o in args.speed_reopens
               for g in args.speed_gates for r in args.reseed_ticks for m in args.limit_margins]
    for i_m, kw in enumerate(configs):  # side by side in one run
        ctrl = control.Controller(robot, model, control.ControllerConfig(**kw))
        name = ",".join(f"{k}={v}" for k, v in kw.items())
        print(f"ControllerConfig({name})", flush=True)
        m, wall = closed_loops(ctrl, q0, scfg, duration, args.chunk, cast(lm, Ls, R, t, ytrue, yseq, bw),
                               final=args.diagnose)
        table, saved = summarise(m)
        r = {"wall_s": wall, "table": table, **saved}
        print_table(table, r)
        if args.diagnose:
            r["diagnosis"] = diagnose(ctrl, q0, m, [int(v) for v in val])
            print("diagnosis:", json.dumps({k: v for k, v in r["diagnosis"].items() if k != "motions"}), flush=True)
        res["by_config"][name] = r
        if (kw["reseed_ticks"], kw["speed_gate"], kw["speed_reopen"]) == (args.reseed_ticks[0], args.speed_gates[0],
                                                                          args.speed_reopens[0]):
            res["by_limit_margin"][str(kw["limit_margin"])] = r
        if i_m == 0:
            res.update(r)  # the first margin's results also at the top level (the layout of earlier runs)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))


def closed_loops(ctrl, q0, scfg, duration, chunk_size, arrays, final=False) -> tuple[dict, float]:
    """Ours, wait-then-move and the oracle on every motion, ``chunk_size`` motions per compiled call.
    arrays: (lm, L, R, t, y_true, y_seq, box width) over the motions. Returns per-motion metrics (n, 3, ...;
    with ``final`` also the final commands and IK targets) and the wall time (s, compile included)."""
    tau_at = tg.absolute_layout(ctrl.cfg.dmp.n_basis).slice("tau").start  # τ's index in the D_a vector

    @jax.jit
    def chunk(lm, L, R, t, y_t, ys, bw):
        def one(lm, L, R, t, y_t, ys, bw):
            # wait-then-move: the predictor's goal after the last sample (the hand the giver holds out), τ of the
            # synthetic baseline; the third-order DMP is time-scale invariant, so only the τ entry changes
            y_w = ys[L - 1].at[tau_at].set(scfg.wait_tau)
            return three_policies(ctrl, q0, scfg, duration, lm, L, R, t, y_t, y_w, bw, ys, final=final)

        return jax.vmap(one)(lm, L, R, t, y_t, ys, bw)

    ms, t0 = [], time.perf_counter()
    n = len(arrays[0])
    for i in range(0, n, chunk_size):
        sl = slice(i, min(n, i + chunk_size))
        pad = chunk_size - (sl.stop - sl.start)  # keep one compiled shape
        m = chunk(*(jnp.asarray(np.concatenate([a[sl], np.repeat(a[sl][-1:], pad, 0)])) for a in arrays))
        ms.append(jax.tree_util.tree_map(lambda a: np.asarray(a)[: sl.stop - sl.start], m))
        print(f"  {sl.stop}/{n} motions ({time.perf_counter() - t0:.0f} s incl. compile)", flush=True)
    return jax.tree_util.tree_map(lambda *c: np.concatenate(c), *ms), time.perf_counter() - t0


def diagnose(ctrl, q0, m, names) -> dict:
    """The motions where only wait-then-move succeeded, from the scored runs' final states (``final=True``):
    ours' tracking residual (abs, rel position, m) against its own final IK targets, its arm joints within 1 mrad
    of where the commands stop (``Controller.command_limits``), and the residual of a fresh solve from q_home
    to the same targets."""
    sel = np.where(m["success"][:, 1] & ~m["success"][:, 0])[0]
    out = {"wait_only": int(len(sel)), "ours_never_ready": int(np.sum(~np.isfinite(m["time_to_ready"][sel, 0]))),
           "ours_motions_with_a_reseed": int(np.sum(m["n_reseeds"][:, 0] > 0)),
           "oracle_motions_with_a_reseed": int(np.sum(m["n_reseeds"][:, 2] > 0))}
    if len(sel) == 0:
        return out
    robot = ctrl.robot
    arm = np.asarray(robot.arm_qpos_flat)
    lo, hi = (a[arm] for a in ctrl.command_limits())

    @jax.jit
    def check(q, tgt):
        def one(q, tgt):
            p = kinematics.ee_poses(robot, q)
            got = bimanual.absolute_relative(p[0], p[1])
            _, fresh = ik.solve_bimanual(robot, q0, *tgt)
            q1, _ = ik.track_bimanual(robot, q, *tgt, n_iters=ctrl.cfg.ik_iters, cfg=ctrl.cfg.ik)
            return (jnp.stack([jnp.linalg.norm(got[0] - tgt[0]), jnp.linalg.norm(got[2] - tgt[2])]), fresh.pos_err,
                    jnp.max(jnp.abs(q1 - q)))

        return jax.vmap(one)(q, tgt)

    q = m["final_q"][sel, 0]
    resid, fresh, step = (np.asarray(a) for a in check(jnp.asarray(q), tuple(jnp.asarray(a[sel, 0]) for a in m["final_targets"])))
    at_limit = (q[:, arm] <= lo + 1e-3) | (q[:, arm] >= hi - 1e-3)
    stuck = resid.max(-1) > 0.01
    out.update({
        "ours_tracking_residual_over_1cm": int(stuck.sum()),
        "of_those_with_an_arm_joint_at_a_limit": int(np.sum(stuck & at_limit.any(-1))),
        "of_those_solved_from_q_home_to_1mm": int(np.sum(stuck & (fresh.max(-1) < 1e-3))),
        "motions": [{"motion": names[j], "ours_time_to_ready_s": float(m["time_to_ready"][j, 0]),
                     "tracking_residual_m": resid[k].round(4).tolist(),
                     "joints_at_limit": [int(arm[i]) for i in np.where(at_limit[k])[0]],
                     "fresh_solve_residual_m": fresh[k].round(5).tolist(),
                     "tracker_step_rad": float(step[k]), "n_reseeds": int(m["n_reseeds"][j, 0])} for k, j in enumerate(sel)],
    })
    return out


if __name__ == "__main__":
    main()
