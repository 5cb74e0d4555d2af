"""Dual-arm IK benchmark: jaxho (vmapped Levenberg–Marquardt on the Eq. 3 absolute/relative Jacobian) side by
side with mink (differential IK with two frame tasks and configuration limits, a QP per iteration) on the same
Nextage model and the same dual-arm targets.

Targets: arm configurations drawn uniformly within the joint limits (less 5 % of each range at both ends), their
end-effector poses from MuJoCo's C kinematics; both solvers start at q_home. Success: absolute and relative
position within 1 mm and orientation within 0.01 rad (jaxho), the equivalent per-arm poses (mink: 1 mm /
0.01 rad per arm; it is given the two per-arm targets), all checked with MuJoCo's C forward kinematics.

Reported: single-solve latency (one unbatched jitted call per target), batched throughput at each batch size,
success rate, iterations, the warm-started control-tick update (``ik.track_bimanual``, 1-3 iterations, the
target moved 2 mm / 0.01 rad from a solved configuration), compile times apart from run times; machine, versions
and git commit. With ``--kinematics chain mjx`` (the default) jaxho runs once per forward-kinematics evaluator
(``IKConfig.kinematics``), the ticks of both interleaved on the same calls. Writes experiments/results/bench_ik.json and prints a markdown table.

    python experiments/bench_ik.py                     # CPU: batches 1, 64, 1024, with mink
    python experiments/bench_ik.py --batch 65536       # e.g. on a GPU (mink is skipped if not importable)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import jaxho  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxho import _xla, bimanual, ik, kinematics, robots

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _machine import at_least  # noqa: E402

POS_OK, ROT_OK = 1e-3, 1e-2
MARGIN = 0.05
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ------------------------------------------------------------------------------------------ targets / checks


def angle(qa, qb):
    return 2 * np.arccos(np.clip(np.abs(np.sum(qa * qb, axis=-1)), 0.0, 1.0))


_ABS_REL = jax.jit(bimanual.absolute_relative)


def abs_rel(p):
    return [np.asarray(t, np.float64) for t in _ABS_REL(p[:, 0], p[:, 1])]


def success_abs_rel(robot, q, targets):
    ap, aq, rp, rq = abs_rel(kinematics.mujoco_ee_poses(robot, q))
    tap, taq, trp, trq = targets
    pos = np.maximum(np.linalg.norm(ap - tap, axis=-1), np.linalg.norm(rp - trp, axis=-1))
    rot = np.maximum(angle(aq, taq), angle(rq, trq))
    return (pos <= POS_OK) & (rot <= ROT_OK)


def success_per_arm(robot, q, arm_poses):
    p = kinematics.mujoco_ee_poses(robot, q)
    pos = np.linalg.norm(p[..., :3] - arm_poses[..., :3], axis=-1).max(-1)
    rot = angle(p[..., 3:], arm_poses[..., 3:]).max(-1)
    return (pos <= POS_OK) & (rot <= ROT_OK)


def timed(fn, *args, reps):
    """(median seconds, output) of ``reps`` blocking calls."""
    ts, out = [], None
    for _ in range(reps):
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


# ------------------------------------------------------------------------------------------ jaxho


def bench_jaxho(robot, q_home, targets, batches, n_single, reps, cfg):
    res = {}
    solve = jax.jit(lambda q0, ap, aq, rp, rq: ik.solve_bimanual(robot, q0, ap, aq, rp, rq, cfg=cfg))

    # single solve latency: unbatched calls, one target after another
    t = time.perf_counter()
    jax.block_until_ready(solve(q_home, *(x[0] for x in targets)))
    compile_single = time.perf_counter() - t
    lat, qs = [], []
    for k in range(n_single):
        t = time.perf_counter()
        q, _ = jax.block_until_ready(solve(q_home, *(x[k] for x in targets)))
        lat.append(time.perf_counter() - t)
        qs.append(np.asarray(q))
    ok = success_abs_rel(robot, np.stack(qs), [x[:n_single] for x in targets])
    res["single"] = dict(
        latency_ms_median=1e3 * float(np.median(lat)), latency_ms_p90=1e3 * float(np.percentile(lat, 90)),
        success=float(ok.mean()), n=n_single, compile_s=compile_single,
    )

    res["batched"] = {}
    for b in batches:
        sub = [jnp.asarray(x[:b]) for x in targets]
        q0 = jnp.tile(jnp.asarray(q_home), (b, 1))
        t = time.perf_counter()
        jax.block_until_ready(solve(q0, *sub))
        compile_s = time.perf_counter() - t
        dt, (q, info) = timed(solve, q0, *sub, reps=reps if b <= 4096 else max(1, reps // 2))
        ok = success_abs_rel(robot, np.asarray(q), [x[:b] for x in targets])
        it = np.asarray(info.iterations)
        res["batched"][b] = dict(
            seconds=dt, solves_per_s=b / dt, us_per_solve=1e6 * dt / b, success=float(ok.mean()),
            iters_mean=float(it.mean()), iters_p50=float(np.median(it)), iters_max=int(it.max()), compile_s=compile_s,
        )
        if b == max(batches):
            solved = (np.asarray(q), ok)
    return res, solved


def bench_ticks(robot, targets, solved_q, solved_ok, n_single, cfgs):
    """Warm-started control tick, every evaluator in ``cfgs`` timed interleaved on the same calls: from a solved
    configuration, the target moved 2 mm / 0.01 rad."""
    rng = np.random.default_rng(1)
    k_ok = np.flatnonzero(solved_ok)[:n_single]
    out = {name: {} for name in cfgs}
    for n_iters in (1, 2, 3):
        fns = {}
        for name, cfg in cfgs.items():
            track = jax.jit(lambda q, ap, aq, rp, rq, n=n_iters, c=cfg: ik.track_bimanual(robot, q, ap, aq, rp, rq, n_iters=n, cfg=c))
            # the controller's form: only q is used, so XLA drops the residual's extra forward kinematics
            track_q = jax.jit(lambda q, ap, aq, rp, rq, n=n_iters, c=cfg: ik.track_bimanual(robot, q, ap, aq, rp, rq, n_iters=n, cfg=c)[0])
            fns[name] = (track, track_q)
        lat = {name: ([], [], []) for name in cfgs}
        compile_s, last = {}, {}
        for j, k in enumerate(k_ok):
            step = rng.normal(size=3)
            ap = targets[0][k] + 0.002 * step / np.linalg.norm(step)
            rot = np.concatenate([[1.0], 0.005 * rng.normal(size=3) / np.sqrt(3)])
            aq = np.asarray(bimanual.quat.normalize(bimanual.quat.mul(rot, targets[1][k])))
            # device-resident float32 inputs, as inside a jitted controller tick
            args = jax.device_put(tuple(np.asarray(a, np.float32) for a in (solved_q[k], ap, aq, targets[2][k], targets[3][k])))
            jax.block_until_ready(args)
            if j == 0:
                for name, (track, track_q) in fns.items():
                    t = time.perf_counter()
                    jax.block_until_ready(track(*args))
                    compile_s[name] = time.perf_counter() - t
                    jax.block_until_ready(track_q(*args))
            for _ in range(10):  # repeated and interleaved: the tick is short and the machine may be shared
                for name, (track, track_q) in fns.items():
                    t = time.perf_counter()
                    _, info = jax.block_until_ready(track(*args))
                    lat[name][0].append(time.perf_counter() - t)
                    t = time.perf_counter()
                    jax.block_until_ready(track_q(*args))
                    lat[name][1].append(time.perf_counter() - t)
                    last[name] = info
            for name, info in last.items():
                lat[name][2].append(bool(np.all(np.asarray(info.pos_err) <= POS_OK)
                                         and np.all(np.asarray(info.rot_err) <= ROT_OK)))
        for name in cfgs:
            full, q_only, oks = lat[name]
            out[name][n_iters] = dict(
                latency_ms_median=1e3 * float(np.median(full)), latency_ms_p90=1e3 * float(np.percentile(full, 90)),
                latency_ms_p10=1e3 * float(np.percentile(full, 10)), within_tol=float(np.mean(oks)),
                q_only_latency_ms_median=1e3 * float(np.median(q_only)),
                q_only_latency_ms_p10=1e3 * float(np.percentile(q_only, 10)),
                n_calls=len(full), n_targets=len(oks), compile_s=compile_s[name])
    return out


# ------------------------------------------------------------------------------------------ mink


def mink_model(robot):
    """The Nextage model with the chest and head joints (and their actuators) removed: mink moves the 12 arm
    joints, as jaxho does; with those joints at q_home (0) the kinematics are identical."""
    spec = mujoco.MjSpec.from_file(robots.xml_path(robot.name))
    fixed = [n for n in robot.joint_names if n not in {robot.joint_names[i] for i in robot.arm_qpos_flat}]
    for a in list(spec.actuators):
        if a.target in fixed:
            spec.delete(a)
    for n in fixed:
        spec.delete(spec.joint(n))
    return spec.compile()


def bench_mink(robot, q_home, arm_poses, n, max_iters=200, dt=1.0):
    import mink

    model = mink_model(robot)
    idx = list(robot.arm_qpos_flat)
    site_names = [robot.mj_model.site(s).name for s in robot.ee_sites]
    config = mink.Configuration(model)
    tasks = [mink.FrameTask(s, "site", position_cost=1.0, orientation_cost=1.0, lm_damping=0.1) for s in site_names]
    limits = [mink.ConfigurationLimit(model)]
    lat, iters, qs = [], [], []
    for k in range(n):
        for a, task in enumerate(tasks):
            p = arm_poses[k, a]
            task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(p[3:]), p[:3]))
        t = time.perf_counter()
        config.update(q_home[idx].copy())
        it = 0
        for it in range(1, max_iters + 1):
            vel = mink.solve_ik(config, tasks, dt, solver="daqp", damping=1e-3, limits=limits)
            config.integrate_inplace(vel, dt)
            errs = [task.compute_error(config) for task in tasks]
            if all(np.linalg.norm(e[:3]) <= 1e-4 and np.linalg.norm(e[3:]) <= 1e-3 for e in errs):
                break
        lat.append(time.perf_counter() - t)
        iters.append(it)
        q = q_home.copy()
        q[idx] = config.q
        qs.append(q)
    ok = success_per_arm(robot, np.stack(qs), arm_poses[:n])
    return dict(
        latency_ms_median=1e3 * float(np.median(lat)), latency_ms_mean=1e3 * float(np.mean(lat)),
        solves_per_s=1.0 / float(np.mean(lat)), success=float(ok.mean()), iters_mean=float(np.mean(iters)),
        iters_max=int(np.max(iters)), n=n, version=_version("mink"), max_iters=max_iters,
    )


# ------------------------------------------------------------------------------------------ report


def _version(dist):
    try:
        from importlib import metadata

        return metadata.version(dist)
    except Exception:
        return None


def machine():
    try:
        commit = subprocess.run(["git", "-C", ROOT, "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "-C", ROOT, "status", "--porcelain", "--", "jaxho", "experiments/bench_ik.py"],
                                    capture_output=True, text=True).stdout.strip())
    except OSError:
        commit, dirty = None, None
    return dict(
        platform=platform.platform(), processor=platform.processor() or platform.machine(), cpu_count=os.cpu_count(),
        python=platform.python_version(), jax=jax.__version__, jaxlib=_version("jaxlib"), mujoco=mujoco.__version__,
        mujoco_mjx=_version("mujoco-mjx"), mink=_version("mink"), devices=[str(d) for d in jax.devices()],
        backend=jax.default_backend(), xla_flag_status=_xla.STATUS, xla_flags=os.environ.get("XLA_FLAGS", ""),
        git_commit=commit, git_dirty=dirty, x64=bool(jax.config.jax_enable_x64),
        load_average=list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    )


def table(res):
    """Markdown: one column per kinematics evaluator, then mink."""
    runs, m = res["jaxho"], res.get("mink")
    names = list(runs)
    lines = ["| measure | " + " | ".join(f"jaxho ({n})" for n in names) + " | mink |",
             "|---|" + "---|" * (len(names) + 1)]

    def row(label, cells, mink_cell="–"):
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {mink_cell} |")

    single = [runs[n]["single"] for n in names]
    row("single solve latency, median (p90)", [f"{s['latency_ms_median']:.2f} ms ({s['latency_ms_p90']:.2f})" for s in single],
        f"{m['latency_ms_median']:.2f} ms (mean {m['latency_ms_mean']:.2f})" if m else "–")
    row("single solve success", [f"{100 * s['success']:.1f} % (n={s['n']})" for s in single],
        f"{100 * m['success']:.1f} % (n={m['n']})" if m else "–")
    for b in runs[names[0]]["batched"]:
        rs = [runs[n]["batched"][b] for n in names]
        ratio = (lambda r: f" (×{r['solves_per_s'] / m['solves_per_s']:.0f} mink)") if m else (lambda r: "")
        row(f"batch {b}: solves/s", [f"{r['solves_per_s']:,.0f} ({r['us_per_solve']:.0f} µs/solve){ratio(r)}" for r in rs],
            f"{m['solves_per_s']:,.0f} (sequential)" if m else "–")
        row(f"batch {b}: success, iterations mean / p50 / max",
            [f"{100 * r['success']:.1f} %, {r['iters_mean']:.1f} / {r['iters_p50']:.0f} / {r['iters_max']}" for r in rs],
            f"{100 * m['success']:.1f} %, {m['iters_mean']:.1f} / – / {m['iters_max']}" if m else "–")
    for k in runs[names[0]]["tick"]:
        ts = [runs[n]["tick"][k] for n in names]
        row(f"warm-started tick, {k} iteration(s), interleaved: median (p10 / p90), within 1 mm / 0.01 rad",
            [f"{t['latency_ms_median']:.3f} ms ({t['latency_ms_p10']:.3f} / {t['latency_ms_p90']:.3f}), "
             f"{100 * t['within_tol']:.0f} %" for t in ts])
        row("same, controller form (q only, residual dropped): median (p10)",
            [f"{t['q_only_latency_ms_median']:.3f} ms ({t['q_only_latency_ms_p10']:.3f})" for t in ts])
    row("compile time (jit, once per shape)",
        ["single {:.0f} s; batches {}".format(runs[n]["single"]["compile_s"], ", ".join(
            f"{b}: {r['compile_s']:.0f} s" for b, r in runs[n]["batched"].items())) for n in names])
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=at_least(1), nargs="+", default=[1, 64, 1024], help="batch sizes (default 1 64 1024)")
    ap.add_argument("--n-single", type=at_least(1), default=50, help="targets for the single-solve and tick latencies")
    ap.add_argument("--n-mink", type=at_least(1), default=200, help="targets solved by mink (sequential)")
    ap.add_argument("--reps", type=at_least(1), default=5, help="timed repetitions per batch size")
    ap.add_argument("--kinematics", nargs="+", default=list(kinematics.METHODS), choices=kinematics.METHODS,
                    help="forward-kinematics evaluators to compare (IKConfig.kinematics; default: all, ticks interleaved)")
    ap.add_argument("--no-mink", action="store_true", help="skip mink")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(ROOT, "experiments", "results", "bench_ik.json"))
    args = ap.parse_args(argv)

    robot = robots.load("nextage")
    rng = np.random.default_rng(args.seed)
    n = max(max(args.batch), args.n_single, args.n_mink)
    q_true = kinematics.random_configs(robot, rng, n, MARGIN)
    arm_poses = kinematics.mujoco_ee_poses(robot, q_true)
    targets = abs_rel(arm_poses)
    q_home = np.asarray(robot.q_home, np.float32)

    cfgs = {name: ik.IKConfig(kinematics=name) for name in args.kinematics}
    res = dict(machine=machine(), config=dict(vars(args), margin=MARGIN, pos_ok=POS_OK, rot_ok=ROT_OK,
                                              ik_config={n: c.__dict__ for n, c in cfgs.items()}))
    print(json.dumps(res["machine"], indent=1), flush=True)
    res["jaxho"], solved = {}, {}
    for name, cfg in cfgs.items():
        print(f"jaxho, kinematics={name}: single solves and batches {args.batch}", flush=True)
        res["jaxho"][name], solved[name] = bench_jaxho(robot, q_home, targets, args.batch, args.n_single, args.reps, cfg)
    solved_q, solved_ok = solved[args.kinematics[0]]
    print("warm-started ticks, evaluators interleaved", flush=True)
    for name, tick in bench_ticks(robot, targets, solved_q, solved_ok, args.n_single, cfgs).items():
        res["jaxho"][name]["tick"] = tick
    mink_ok = not args.no_mink
    if mink_ok:
        try:
            import mink  # noqa: F401
        except ImportError:
            print("mink not importable: skipped", flush=True)
            mink_ok = False
    if mink_ok:
        res["mink"] = bench_mink(robot, robot.q_home, arm_poses, args.n_mink)
    md = table(res)
    res["markdown"] = md
    print(md)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(res, fh, indent=1, default=str)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
