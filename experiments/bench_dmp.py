"""Cartesian DMP rollouts: jaxho (vmapped, switching schedule) vs movement_primitives' CartesianDMP.

Side by side in one run: movement_primitives ``CartesianDMP.open_loop`` (its Cython RK4 position step and
Cython quaternion step, 1 s, 25 weights per dimension, 1 ms integration step) against our vmapped Cartesian
(position + quaternion) third-order rollouts of 1 s with a random 3-switch schedule (parameters are inputs,
generated once outside the timing), outputs at 100 Hz, at
integration steps of 1 ms (same as the reference) and 10 ms (our default accuracy class: RK4/RKMK4 with the phase
and filtered goal in closed form). Compile time is reported apart; medians of repeats.

    python experiments/bench_dmp.py                      # CPU, batches 1 64 1024 4096
    python experiments/bench_dmp.py --batch 65536 262144 --int-dt 0.01   # on a GPU
    python experiments/bench_dmp.py --against 7548386 --batch 1 1024 --int-dt 0.01   # + an older jaxho.dmp,
                                                                          # interleaved in the same process
    python experiments/bench_dmp.py --integrator rk4 heun --chunk 256 --int-dt 0.01   # DMPConfig.integrator:
                                      # each one's rows, accuracy and deviation from RK4 at 1 ms, interleaved
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags)
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import at_least, machine_info, positive_float  # noqa: E402

from jaxho import dmp, quat  # noqa: E402
from jaxho import trajectory as tr  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def _rand_cart(key, tau=1.0):
    k = jax.random.split(key, 4)
    pos = dmp.PositionDMP(start=jnp.zeros(3), goal=jax.random.normal(k[0], (3,)) * 0.3, tau=jnp.asarray(tau),
                          weights=jax.random.normal(k[1], (25, 3)) * 0.1)
    rot = dmp.QuaternionDMP(start=quat.identity(), goal=quat.from_rotvec(jax.random.normal(k[2], (3,)) * 0.5),
                            tau=jnp.asarray(tau), weights=jax.random.normal(k[3], (25, 3)) * 0.1)
    return dmp.CartesianDMP(pos=pos, rot=rot)


def random_problems(B: int, seed: int = 0):
    """B random Cartesian DMPs, each with a 3-set switching schedule (taking over at steps 20, 40, 60): inputs
    of the timed function, generated once outside the timing."""
    def one(key):
        ks = jax.random.split(key, 4)
        return _rand_cart(ks[0]), jax.vmap(_rand_cart)(ks[1:])

    return jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(seed), B))


def _one_rollout(cfg, mod=dmp):
    """One timed problem: 1 s at 100 Hz outputs, the schedule's sets taking over at steps 20, 40, 60."""
    def one(p0, sched_params):
        sched = mod.Schedule(params=sched_params, steps=jnp.array([20, 40, 60]))
        return mod.rollout_cartesian(cfg, p0, 0.01, 100, sched)

    return one


def make_rollout(cfg, mod=dmp):
    return jax.jit(jax.vmap(_one_rollout(cfg, mod)))


def make_chunked(cfg, chunk: int):
    """The same rollouts as :func:`make_rollout` through ``dmp.batched`` (``chunk`` lanes at a time)."""
    return jax.jit(dmp.batched(_one_rollout(cfg), chunk))


def dmp_at_commit(commit: str):
    """``jaxho/dmp.py`` as it was at a git commit (or a file holding it), imported as a separate module."""
    if Path(commit).is_file():  # a saved copy (e.g. on a machine without the git history)
        path = Path(commit)
    else:
        root = Path(__file__).resolve().parents[1]
        src = subprocess.run(["git", "show", f"{commit}:jaxho/dmp.py"], cwd=root, check=True, capture_output=True,
                             text=True).stdout
        path = Path(tempfile.mkdtemp()) / f"dmp_{commit}.py"
        path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"dmp_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def interleaved(fns: dict, args, rounds: int) -> dict:
    """Median seconds per call of each function, timed round-robin (the machine is noisy)."""
    for f in fns.values():
        jax.block_until_ready(f(*args))
    ts = {k: [] for k in fns}
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(*args))
            ts[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in ts.items()}


def compare(args, label: str, make_fns, extra) -> list:
    """Interleaved medians of ``make_fns(int_dt)`` (name -> jitted rollout) at every ``--int-dt`` and
    ``--batch``: one row per pair, with ``extra(batch, medians)`` merged in."""
    rows = []
    for int_dt in args.int_dt:
        fns = make_fns(int_dt)
        for B in args.batch:
            med = interleaved(fns, random_problems(B), args.rounds if B > 64 else 10 * args.rounds)
            row = {"int_dt": int_dt, "batch": B, "median_s": med, **extra(B, med)}
            rows.append(row)
            print(label, json.dumps(row), flush=True)
    return rows


def time_fn(fn, *args, repeats=5, min_time=1.0):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    ts = []
    t_start = time.perf_counter()
    while len(ts) < repeats or (time.perf_counter() - t_start < min_time and len(ts) < 200):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return compile_s, float(np.median(ts))


def bench_movement_primitives(repeats=20):
    try:
        from movement_primitives.dmp import CartesianDMP
    except Exception as e:  # pragma: no cover
        return {"error": f"movement_primitives not importable: {e}"}
    T = np.linspace(0, 1, 101)
    y = np.asarray(tr.minimum_jerk(np.zeros(3), np.array([0.3, 0.2, -0.1]), 1.0, 0.01), np.float64)
    q = np.asarray(tr.slerp_minimum_jerk(quat.identity(), quat.from_yaw(1.0), 1.0, 0.01), np.float64)
    Y = np.hstack([y, q])
    d = CartesianDMP(execution_time=1.0, dt=0.01, n_weights_per_dim=25, int_dt=0.001)
    d.imitate(T, Y)
    d.configure(start_y=Y[0], goal_y=Y[-1])
    d.open_loop()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, Yr = d.open_loop()
        ts.append(time.perf_counter() - t0)
    med = float(np.median(ts))
    err = float(np.sqrt(np.mean(np.sum((Yr[:101, :3] - y) ** 2, -1))))
    return {"median_s_per_rollout": med, "rollouts_per_s": 1.0 / med, "repro_rmse_mm": err * 1e3}


def switching_deviation(cfg, B: int = 64):
    """Integration error on the timed problems themselves: max / RMS distance of ``cfg``'s rollouts of
    :func:`random_problems` (B lanes) from RK4 at a 1 ms step (position mm, orientation mrad)."""
    probs = random_problems(B)
    ref_cfg = dataclasses.replace(cfg, integrator="rk4", max_dt=0.001)
    y, q = make_rollout(cfg)(*probs)
    y_ref, q_ref = make_rollout(ref_cfg)(*probs)
    ey = np.linalg.norm(np.asarray(y - y_ref, np.float64), axis=-1) * 1e3
    eq = np.asarray(quat.angle_between(q, q_ref), np.float64) * 1e3
    return {"pos_rms_mm": float(np.sqrt(np.mean(ey**2))), "pos_max_mm": float(ey.max()),
            "rot_rms_mrad": float(np.sqrt(np.mean(eq**2))), "rot_max_mrad": float(eq.max())}


def accuracy(cfg):
    y = tr.minimum_jerk(jnp.zeros(3), jnp.array([0.3, 0.2, -0.1]), 1.0, 0.01)
    q = tr.slerp_minimum_jerk(quat.identity(), quat.from_yaw(1.0), 1.0, 0.01)
    p = dmp.CartesianDMP(pos=dmp.fit_position(cfg, y, 0.01), rot=dmp.fit_quaternion(cfg, q, 0.01))
    yr, qr = dmp.rollout_cartesian(cfg, p, 0.01, 300)
    return {
        "repro_rmse_mm": float(jnp.sqrt(jnp.mean(jnp.sum((yr[:101] - y) ** 2, -1)))) * 1e3,
        "repro_rms_mrad": float(jnp.sqrt(jnp.mean(quat.angle_between(qr[:101], q) ** 2))) * 1e3,
        "goal_err_mm_at_3tau": float(jnp.linalg.norm(yr[-1] - y[-1])) * 1e3,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=at_least(1), nargs="+", default=[1, 64, 1024, 4096])
    ap.add_argument("--int-dt", type=positive_float, nargs="+", default=[0.001, 0.01])
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--against", metavar="COMMIT", help="also time jaxho/dmp.py of this git commit, interleaved")
    ap.add_argument("--rounds", type=at_least(1), default=15, help="interleaved rounds for --against / --unroll / --materialize / --chunk")
    ap.add_argument("--unroll", type=at_least(1), nargs="+", metavar="U",
                    help="also time these DMPConfig.unroll values against each other, interleaved")
    ap.add_argument("--materialize", action="store_true",
                    help="also time DMPConfig.materialize on / off against each other, interleaved")
    ap.add_argument("--chunk", type=at_least(1), nargs="+", metavar="C",
                    help="also time dmp.batched with these chunk sizes against the flat vmap, interleaved")
    ap.add_argument("--integrator", nargs="+", default=["rk4"], choices=sorted(dmp._TABLEAUS),
                    help="DMPConfig.integrator values: each gets its rows and accuracy; several are also timed "
                         "against each other, interleaved (with --chunk: also through dmp.batched at each chunk)")
    ap.add_argument("--out", default=str(RESULTS / "bench_dmp.json"))
    args = ap.parse_args(argv)
    info = machine_info()
    print("machine:", json.dumps(info))
    res = {"machine": info, "ours": [], "accuracy": {}}
    if not args.no_reference:
        res["movement_primitives"] = bench_movement_primitives()
        print("movement_primitives:", res["movement_primitives"], flush=True)
    for integ in args.integrator:
        for int_dt in args.int_dt:
            cfg = dataclasses.replace(dmp.DMPConfig(), max_dt=int_dt, integrator=integ)
            key = str(int_dt) if integ == "rk4" else f"{integ} {int_dt}"
            res["accuracy"][key] = {**accuracy(cfg), "switching_vs_rk4_1ms": switching_deviation(cfg)}
            print("accuracy", key, json.dumps(res["accuracy"][key]), flush=True)
            fn = make_rollout(cfg)
            for B in args.batch:
                c, med = time_fn(fn, *random_problems(B))
                row = {"integrator": integ, "int_dt": int_dt, "batch": B, "compile_s": c, "median_s": med,
                       "rollouts_per_s": B / med}
                res["ours"].append(row)
                print(json.dumps(row), flush=True)
    if len(args.integrator) > 1:
        def integ_fns(dt):
            fns = {}
            for integ in args.integrator:
                cfg = dataclasses.replace(dmp.DMPConfig(), max_dt=dt, integrator=integ)
                fns[integ] = make_rollout(cfg)
                for c in args.chunk or ():
                    fns[f"{integ} chunk {c}"] = make_chunked(cfg, c)
            return fns

        res["integrator"] = compare(args, "integrator", integ_fns,
                                    lambda B, med: {"rollouts_per_s": {k: B / v for k, v in med.items()}})
    if args.against:
        old = dmp_at_commit(args.against)
        res["against"] = {"commit": args.against, "rows": compare(
            args, "against",
            lambda dt: {"this": make_rollout(dataclasses.replace(dmp.DMPConfig(), max_dt=dt), dmp),
                        args.against: make_rollout(dataclasses.replace(old.DMPConfig(), max_dt=dt), old)},
            lambda B, med: {"speedup": med[args.against] / med["this"]})}
    if args.unroll:
        res["unroll"] = compare(
            args, "unroll",
            lambda dt: {f"unroll {u}": make_rollout(dataclasses.replace(dmp.DMPConfig(), max_dt=dt, unroll=u))
                        for u in args.unroll},
            lambda B, med: {"rollouts_per_s": {k: B / v for k, v in med.items()}})
    if args.materialize:
        res["materialize"] = compare(
            args, "materialize",
            lambda dt: {f"materialize {m}": make_rollout(dataclasses.replace(dmp.DMPConfig(), max_dt=dt, materialize=m))
                        for m in (True, False)},
            lambda B, med: {"rollouts_per_s": {k: B / v for k, v in med.items()},
                            "speedup": med["materialize False"] / med["materialize True"]})
    if args.chunk and len(args.integrator) == 1:  # (with several integrators the comparison above has them)
        def chunk_fns(dt):
            cfg = dataclasses.replace(dmp.DMPConfig(), max_dt=dt)
            return {"vmap": make_rollout(cfg), **{f"chunk {c}": make_chunked(cfg, c) for c in args.chunk}}

        res["chunk"] = compare(args, "chunk", chunk_fns,
                               lambda B, med: {"rollouts_per_s": {k: B / v for k, v in med.items()}})
    mp = res.get("movement_primitives", {}).get("rollouts_per_s")
    print("\n| integrator | integration step | batch | compile s | median ms | rollouts/s | × movement_primitives |")
    print("|---|---|---|---|---|---|---|")
    for r in res["ours"]:
        ratio = f"{r['rollouts_per_s'] / mp:.0f}×" if mp else "–"
        print(f"| {r['integrator']} | {r['int_dt'] * 1e3:g} ms | {r['batch']} | {r['compile_s']:.1f} | "
              f"{r['median_s'] * 1e3:.2f} | {r['rollouts_per_s']:.0f} | {ratio} |")
    if mp:
        print(f"| movement_primitives (Cython, 1 ms) | – | 1 | – | {1e3 / mp:.2f} | {mp:.0f} | 1× |")
    print("accuracy:", json.dumps(res["accuracy"]))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
