"""Closed-loop handovers at scale (issue 6): success, time saved against wait-then-move, jerk; tick latency.

    python experiments/closed_loop_eval.py --n 1000 --chunk 250        # GPU or patient CPU
    python experiments/closed_loop_eval.py --latency-only               # one control tick on this CPU
    python experiments/closed_loop_eval.py --reseed-ticks 10,0         # IK re-seeding on / off, side by side
    python experiments/closed_loop_eval.py --settle 1,0                # settling on the resting hands on / off

Every synthetic handover runs three closed loops in one vmapped ``lax.scan`` (ours = the shipped abs/rel LSTM,
wait-then-move, oracle). Success: both grippers within 3 cm and 10° of their grasp points, staying there, at
most 2 s after the giver stops. Writes experiments/results/closed_loop_eval.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jaxho  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import at_least, machine_info, positive_float  # noqa: E402

from jaxho import control, robots, sim  # noqa: E402
from jaxho.data import sensor as sensor_model, synthetic, targets as tg  # noqa: E402
from jaxho.demo import CKPT, _models  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
NAMES = sim.POLICIES


def tick_latency(ctrl, q0, ds, n=600, mjx_ctrl=None, others=None):
    """Median / p99 of one jitted control tick (prediction + switch + integration + IK), batch 1, this device:
    the real-time form ``Controller.tick_params`` (model parameters outside the state) and, for reference, the
    plain ``Controller.tick`` (state with the parameters) and ``Controller.tick_packed`` (the state without them
    packed into flat buffers; also with those buffers donated), interleaved in one run; with ``mjx_ctrl`` (the same
    controller with ``IKConfig(kinematics="mjx")``) also its ``tick_params``, and ``tick_params`` of each of
    ``others`` ({name: controller}), interleaved."""
    def real_time(c, s):
        params, light = c.split_params(s)
        return jax.jit(c.tick_params), lambda st, *a: (params, st, *a), light

    s = ctrl.init(q0, ds.R[0], ds.t[0])
    params, packed = ctrl.pack(s)
    fns = {"tick_params": real_time(ctrl, s), "tick": (jax.jit(ctrl.tick), lambda st, *a: (st, *a), s),
           "tick_packed": (jax.jit(ctrl.tick_packed), lambda st, *a: (params, st, *a), packed),
           # the same with the state buffers donated (the caller always replaces its state with the returned one)
           "tick_packed_donated": (jax.jit(ctrl.tick_packed, donate_argnums=1), lambda st, *a: (params, st, *a),
                                   jax.tree_util.tree_map(jnp.copy, packed))}
    if mjx_ctrl is not None:
        fns["tick_params_mjx"] = real_time(mjx_ctrl, mjx_ctrl.init(q0, ds.R[0], ds.t[0]))
    for name, c in (others or {}).items():
        fns[f"tick_params_{name}"] = real_time(c, c.init(q0, ds.R[0], ds.t[0]))
    state = {k: v[2] for k, v in fns.items()}
    ts = {k: [] for k in fns}
    for k in range(n):
        has = jnp.asarray(k % 7 == 0)  # a 15 Hz sample about every 7th 100 Hz tick
        x, t = ds.landmarks[0, 5 + (k // 7) % 10], jnp.asarray(k * 0.01)
        for name, (f, args, _) in fns.items():
            t0 = time.perf_counter()
            state[name], q = f(*args(state[name], x, has, t))
            q.block_until_ready()
            ts[name].append(time.perf_counter() - t0)
    out = {}
    for name, v in ts.items():
        v = np.array(v[50:]) * 1e3
        out[name] = {"median_ms": float(np.median(v)), "p99_ms": float(np.percentile(v, 99)), "n": len(v)}
    res = {**out["tick_params"], "ik_kinematics": ctrl.cfg.ik.kinematics, "plain_tick": out["tick"],
           "tick_packed": out["tick_packed"], "tick_packed_donated": out["tick_packed_donated"]}
    if "tick_params_mjx" in out:
        res["tick_params_mjx_kinematics"] = out["tick_params_mjx"]
    for name in others or {}:
        res[f"tick_params_{name}"] = out[f"tick_params_{name}"]
    return res


def three_policies(ctrl, q0, scfg, duration, lm, L, R, t, y_t, y_w, bw, model_params, final=False, hold=False,
                   tail=None):
    """One handover run three ways (ours, wait-then-move toward ``y_w``, oracle toward ``y_t``) in one vmap;
    ``hold``: ours and the oracle keep seeing the giver at rest after the stop (``Controller.run``; wait-then-move
    needs only the last sample); ``tail``: the tracker's samples of the resting giver after the stop
    (``sim.rest_tail``; then the last of them is held);
    returns the :func:`jaxho.sim.metrics` dict with a leading axis of 3 (in :data:`NAMES` order), with
    ``final``: also each run's final joint command ``final_q`` and its final IK targets ``final_targets``
    (abs_pos, abs_quat, rel_pos, rel_quat)."""
    grasp = sim.grasp_poses(ctrl, q0, y_t)
    t_stop = (L - 1) / 15.0

    def score(out):
        m = sim.metrics(scfg, out, grasp, t_stop, bw, ctrl.cfg.control_dt)
        m["n_reseeds"] = out["n_reseeds"][-1]
        if final:
            s = out["final"]
            m.update(final_q=s.q, final_targets=ctrl.targets(s, s.rel_quat))
        return m

    return jax.vmap(score)(sim.run_policies(ctrl, q0, lm, L, R, t, duration, model_params, y_w, y_t, hold, tail))


def summarise(m: dict) -> tuple[dict, dict]:
    """Per-policy table of concatenated metrics m (n, 3, ...) and the time saved against wait-then-move."""
    table = {}
    for j, name in enumerate(NAMES):
        table[name] = {
            "success_rate": float(m["success"][:, j].mean()),
            "median_time_to_ready_s": float(np.median(m["time_to_ready"][:, j])),
            "median_pos_err_at_stop_m": float(np.median(m["pos_err_stop"][:, j])),
            "clear_rate": float(m["clear"][:, j].mean()),
            "median_peak_joint_velocity": float(np.median(m["peak_joint_velocity"][:, j])),
            "median_rms_jerk": float(np.median(m["rms_jerk"][:, j])),
            "median_switches": float(np.median(m["n_switches"][:, j])),
            "reseeded_rate": float(np.mean(m["n_reseeds"][:, j] > 0)),
        }
    both = np.isfinite(m["time_to_ready"][:, 0]) & np.isfinite(m["time_to_ready"][:, 1])
    saved = m["time_to_ready"][both, 1] - m["time_to_ready"][both, 0]
    return table, {"time_saved_vs_wait_median_s": float(np.median(saved)) if both.any() else None,
                   "time_saved_n": int(both.sum())}


def print_table(table: dict, res: dict) -> None:
    print("\n| policy | success | median time to ready after stop (s) | median pos err at stop (m) | clear | median RMS jerk | switches | re-seeded |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in table.items():
        print(f"| {name} | {r['success_rate']:.1%} | {r['median_time_to_ready_s']:+.2f} | {r['median_pos_err_at_stop_m']:.3f} | "
              f"{r['clear_rate']:.1%} | {r['median_rms_jerk']:.0f} | {r['median_switches']:.0f} | {r['reseeded_rate']:.1%} |")
    print(f"time saved against wait-then-move (median over {res['time_saved_n']}): {res['time_saved_vs_wait_median_s']}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=at_least(1), default=1000)
    ap.add_argument("--chunk", type=at_least(1), default=100)
    ap.add_argument("--seed", type=int, default=1234, help="data seed (not the training seed 0)")
    ap.add_argument("--duration", type=positive_float, default=6.0, help="simulated seconds per handover (≥ longest + tail)")
    ap.add_argument("--latency-only", action="store_true")
    ap.add_argument("--reseed-ticks", type=lambda v: [int(x) for x in v.split(",")], default=None,
                    help="ControllerConfig.reseed_ticks values run side by side (closed loops and tick latency); "
                         "the first is the headline")
    ap.add_argument("--settle", type=lambda v: [bool(int(x)) for x in v.split(",")], default=None,
                    help="ControllerConfig.settle values (1/0) run side by side, like --reseed-ticks (every pair)")
    ap.add_argument("--hold", type=lambda v: [bool(int(x)) for x in v.split(",")], default=[True],
                    help="1: after the stop the giver stands still and the tracker keeps reporting (default); 0: no "
                         "samples after the stop (the runs before --settle existed); several values run side by side")
    ap.add_argument("--speed-reopen", type=float, default=None,
                    help="ControllerConfig.speed_reopen (m/s; default 0): hysteresis of the gate after the start")
    ap.add_argument("--rest-tail", action="store_true",
                    help="after the stop the tracker goes on reporting the resting giver under --sensor (noise, "
                         "glitches, dropouts: sim.rest_tail) instead of repeating the last sample")
    ap.add_argument("--baseline-control", default=None,
                    help="another version of jaxho/control.py (e.g. `git show COMMIT:jaxho/control.py > f.py`): its "
                         "default controller's tick_params is timed interleaved with the others, as 'baseline'")
    ap.add_argument("--sensor", default="default", choices=sensor_model.PRESETS,
                    help="tracker model of the synthetic givers (jaxho.data.sensor.preset)")
    ap.add_argument("--speed-gate", type=float, default=None,
                    help="ControllerConfig.speed_gate (m/s; default its 0.02): above the tracker's speed at rest")
    ap.add_argument("--out", default=str(RESULTS / "closed_loop_eval.json"))
    args = ap.parse_args(argv)
    info = machine_info()
    print("machine:", json.dumps(info), flush=True)
    robot = robots.load("nextage")
    q0 = jnp.asarray(robot.q_home)
    _, model, _ = _models(CKPT / "synthetic_absrel_lstm")
    ccfg = control.ControllerConfig()
    if args.speed_gate is not None:
        ccfg = dataclasses.replace(ccfg, speed_gate=args.speed_gate)
    if args.speed_reopen is not None:
        ccfg = dataclasses.replace(ccfg, speed_reopen=args.speed_reopen)
    variants = [(dataclasses.replace(ccfg, reseed_ticks=r, settle=st), h) for r in (args.reseed_ticks or [ccfg.reseed_ticks])
                for st in (args.settle or [ccfg.settle]) for h in args.hold]
    ccfg = variants[0][0]
    scfg = sim.SimConfig()
    args.sensor_cfg = sensor_model.preset(args.sensor)  # the givers' tracker, also of the rest tails
    ds = synthetic.generate(jax.random.PRNGKey(args.seed), synthetic.SceneConfig(sensor=args.sensor_cfg), args.n)
    res = {"machine": info, "sensor": args.sensor, "speed_gate": ccfg.speed_gate, "speed_reopen": ccfg.speed_reopen,
           "rest_tail": args.rest_tail}
    lat_ctrl = control.Controller(robot, model, ccfg)
    mjx_ccfg = dataclasses.replace(ccfg, ik=dataclasses.replace(ccfg.ik, kinematics="mjx"))
    others = {_name(c).replace("=", "_").replace(",", "_"): control.Controller(robot, model, c)
              for c, _ in variants[1:] if c != ccfg}
    if args.baseline_control:
        base = load_module(args.baseline_control, "baseline_control")
        others["baseline"] = base.Controller(robot, model, base.ControllerConfig())
        res["baseline_control"] = args.baseline_control
    res["tick_latency"] = tick_latency(lat_ctrl, q0, ds, mjx_ctrl=control.Controller(robot, model, mjx_ccfg),
                                       others=others)
    print("tick latency:", res["tick_latency"], flush=True)
    if args.latency_only:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(res, indent=1))
        return
    tcfg = tg.TargetConfig()
    tau = (ds.lengths - 1) / ds.rate_hz
    y_true = tg.absolute_targets(tcfg, ds.final_hands, tau)

    for i_v, (c, hold) in enumerate(variants):  # side by side in one run; the first at the top level
        print(f"ControllerConfig({_name(c)}), hold={hold}", flush=True)
        r = closed_loops(control.Controller(robot, sim.with_constant(model), c), q0, scfg, args, ds, y_true, tcfg,
                         model.params, hold)
        print_table(r["table"], r)
        if i_v == 0:
            res.update(r)
        if len(variants) > 1:
            res.setdefault("by_config", {})[f"{_name(c)},hold={hold}"] = r
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))


def _name(c: control.ControllerConfig) -> str:
    return f"reseed_ticks={c.reseed_ticks},settle={c.settle}"


def load_module(path: str, name: str):
    """A Python file as a module (the ``--baseline-control`` version of the controller)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def closed_loops(ctrl, q0, scfg, args, ds, y_true, tcfg, params, hold) -> dict:
    """The three policies on ``args.n`` handovers, ``args.chunk`` per compiled call: the summary and timing."""
    n_tail = int(np.ceil(args.duration * 15))

    @jax.jit
    def chunk(lm, L, R, t, y_t, bw, clean, keys):
        def one(lm, L, R, t, y_t, bw, clean, key):
            y_w = sim.wait_inputs(lm, L, R, t, tcfg, scfg.wait_tau)
            tail = None
            if args.rest_tail:  # the resting pose of the last sample, tracked again (camera frame)
                final = synthetic.to_camera_frame(clean[L - 1], R, t)
                tail = sim.rest_tail(key, args.sensor_cfg, final, n_tail)
            return three_policies(ctrl, q0, scfg, args.duration, lm, L, R, t, y_t, y_w, bw, params, hold=hold,
                                  tail=tail)

        return jax.vmap(one)(lm, L, R, t, y_t, bw, clean, keys)

    ms = []
    keys = jax.random.split(jax.random.fold_in(jax.random.key(args.seed), 1), args.n)  # one per handover's tail
    t0 = time.perf_counter()
    for i in range(0, args.n, args.chunk):
        sl = slice(i, min(args.n, i + args.chunk))
        m = chunk(ds.landmarks[sl], ds.lengths[sl], ds.R[sl], ds.t[sl], y_true[sl], ds.box_width[sl], ds.clean[sl],
                  keys[sl])
        ms.append(jax.tree_util.tree_map(np.asarray, m))
        done = sl.stop
        el = time.perf_counter() - t0
        print(f"  {done}/{args.n} handovers ({el:.0f} s, {done / el:.1f} handovers/s incl. compile)", flush=True)
    wall = time.perf_counter() - t0
    m = {k: np.concatenate([c[k] for c in ms]) for k in ms[0]}
    table, saved = summarise(m)
    return {"n": args.n, "wall_s": wall, "handovers_per_s": args.n / wall, "table": table, **saved}


if __name__ == "__main__":
    main()
