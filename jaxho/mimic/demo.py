"""``jaxho mimic-demo``: a new demonstrator's tracked table-tennis rally mapped onto Baxter's arm, live.

A simulated person (stature drawn as in the training data, but a motion and tracking noise the mapping has not
seen) plays a rally; its 28-value Vive inputs stream at 40 Hz, one sample at a time, through the shipped
architecture-A mapping (``checkpoints/mimic_baxter_A``), which commands Baxter's seven joints. Prints the
paper's errors (Eqs. 12-14) of Baxter's end effector against the person's hand, next to the IK retargeting the
mapping was trained to imitate (the label floor) and a robot that stays at home, plus the per-sample latency;
writes ``mimic_demo.png`` (path and errors over time) and ``mimic_demo.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxho._checks import ensure_out_dir, finite_at_least, inward, seed_arg
from jaxho.robots import Robot
from jaxho.shipped import CHECKPOINTS

DEFAULT_MAPPING = CHECKPOINTS / "mimic_baxter_A"


@jax.jit
def end_effector(robot: Robot, theta: jax.Array) -> jax.Array:
    """Baxter's end-effector poses (..., 7) (position, quaternion w, x, y, z) for joint targets θ (..., 7),
    clipped to the joint limits first (as the robot would execute them)."""
    from jaxho.mimic import retarget

    th = jnp.clip(theta, *(jnp.asarray(b) for b in inward(robot.q_low, robot.q_high, theta.dtype)))
    flat = th.reshape(-1, th.shape[-1])
    return jax.vmap(lambda t: retarget.ee_pose(robot, t))(flat).reshape(th.shape[:-1] + (7,))


def stream(m, x) -> tuple[np.ndarray, np.ndarray]:
    """Tracked inputs x (T, 28) through mapping ``m`` one sample at a time, as on the robot → (θ (T, 7), the
    seconds each sample after the first took, (T − 1,)). θ is the networks' raw output; :func:`score` clips it."""
    from jaxho.mimic import networks

    x = np.asarray(x)
    if x.ndim != 2 or x.shape[1] != 28 or len(x) < 2:
        raise ValueError(f"x must be (T, 28) with T >= 2, got {x.shape}")
    if not np.all(np.isfinite(x[0])):  # later dropouts are held by the networks' gate; the start needs a sample
        raise ValueError("x[0] must be finite: start at the first sample the tracker delivered whole")
    step = jax.jit(networks.stream_step)
    state, th0 = jax.jit(networks.stream_init)(m, jnp.asarray(x[0]))
    thetas, lat = [np.asarray(th0)], []
    for t in range(1, len(x)):
        xt = jnp.asarray(x[t])
        t0 = time.perf_counter()
        state, th = step(m, state, xt)
        th = np.asarray(th)  # blocks: the command is ready
        lat.append(time.perf_counter() - t0)
        thetas.append(th)
    return np.stack(thetas), np.asarray(lat)


def score(robot: Robot, theta, hand_pos, hand_quat) -> dict:
    """Eqs. 12-14 of Baxter's end effector at the clipped joints θ (..., T, 7) against the hand pose (..., T, 3),
    (..., T, 4), over all trajectories and samples."""
    return _errors(np.asarray(end_effector(robot, jnp.asarray(theta))), hand_pos, hand_quat)


def _errors(ee, hand_pos, hand_quat) -> dict:
    from jaxho.mimic import metrics

    return metrics.summary(hand_pos, hand_quat, ee[..., :3], ee[..., 3:])


def run(mapping_path: str | Path = DEFAULT_MAPPING, seed: int = 11, seconds: float = 8.0,
        out_dir: str | Path = ".", plot: bool = True, verbose: bool = True) -> dict:
    """Map one held-out rally (``seconds`` long, 40 Hz) through the mapping at ``mapping_path``; returns the
    metrics dict that is also written to ``out_dir/mimic_demo.json``."""
    from jaxho import robots
    from jaxho.mimic import demos, train

    finite_at_least("seconds", seconds, 0.5)
    t_start = time.perf_counter()
    m = train.load_mapping(mapping_path)
    robot = robots.load("baxter")
    dt = demos.CollectConfig().dt
    n = max(20, int(round(seconds / dt)))
    ccfg = demos.CollectConfig(traj_len=n, n_vectors=n, chunk=1)
    if verbose:
        print(f"simulating a {n * dt:.1f} s rally with Vive tracking and its IK retargeting (compiles: ~1 min)",
              flush=True)
    # keys from 10,000 on, away from the training script's; "clean": a rally, IK labels without LfD errors
    rally = jax.tree_util.tree_map(np.asarray, demos.collect(jax.random.PRNGKey(10_000 + seed), robot, ccfg,
                                                              "clean", n=1))
    theta, lat = stream(m, rally.x[0])
    hand_p, hand_q = rally.hand_pos[0], rally.hand_quat[0]
    home = np.broadcast_to(robot.q_home, theta.shape)
    ee, ee_ik, ee_home = (np.asarray(end_effector(robot, jnp.asarray(th))) for th in (theta, rally.theta[0], home))
    lat_ms = 1e3 * (lat[5:] if len(lat) > 10 else lat)  # the first calls warm caches
    res = {
        "mapping": str(mapping_path), "seed": seed, "samples": n, "rate_hz": 1.0 / dt,
        "stature_m": float(rally.stature[0]),
        "mapping_error": _errors(ee, hand_p, hand_q),
        "ik_retargeting_error": _errors(ee_ik, hand_p, hand_q),
        "robot_at_home_error": _errors(ee_home, hand_p, hand_q),
        "latency_ms": {"median": float(np.median(lat_ms)), "p90": float(np.percentile(lat_ms, 90)),
                       "period": 1e3 * dt},
        "outside_limits_fraction": float(np.mean((theta < robot.q_low) | (theta > robot.q_high))),
    }
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if plot:
        res["figure"] = _plot(out_dir / "mimic_demo.png", dt, hand_p, hand_q, ee, ee_ik)
    res["wall_s"] = time.perf_counter() - t_start
    (out_dir / "mimic_demo.json").write_text(json.dumps(res, indent=1))
    if verbose:
        print(_report(res))
    return res


def _report(res: dict) -> str:
    rows = [("mapping (shipped arch. A)", res["mapping_error"]), ("IK retargeting (label floor)",
            res["ik_retargeting_error"]), ("robot left at home", res["robot_at_home_error"])]
    lines = [f"pose mapping: {res['samples']} samples at {res['rate_hz']:.0f} Hz of a held-out rally "
             f"(demonstrator {res['stature_m']:.2f} m tall)", "",
             f"  {'':30s} {'pos Eq.12 (m)':>13s} {'mean dist (m)':>13s} {'quat Eq.13':>10s} {'θ (rad)':>8s}"]
    for name, s in rows:
        lines.append(f"  {name:30s} {s['pos']:13.3f} {s['pos_mean']:13.3f} {s['quat']:10.3f} {s['angle_mean']:8.3f}")
    la = res["latency_ms"]
    lines += ["", f"  streaming latency per sample: {la['median']:.2f} ms median, {la['p90']:.2f} ms p90 "
              f"(tracking period {la['period']:.0f} ms)",
              f"  joint targets outside Baxter's limits (clipped before commanding): "
              f"{100 * res['outside_limits_fraction']:.1f} %"]
    if res.get("figure"):
        lines.append(f"  wrote {res['figure']}")
    return "\n".join(lines)


def _plot(path: Path, dt, hand_p, hand_q, ee, ee_ik) -> str | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception as err:  # plotting is optional
        print(f"figure skipped: {err}", file=sys.stderr)
        return None
    from jaxho.mimic import metrics

    t = np.arange(len(hand_p)) * dt
    fig = plt.figure(figsize=(12, 3.8))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*hand_p.T, "k", lw=2, label="person's hand")
    ax.plot(*ee[:, :3].T, "C0", lw=1.2, label="Baxter (mapping)")
    ax.plot(*ee_ik[:, :3].T, "C1", lw=0.8, ls="--", label="IK retargeting")
    ax.set_xlabel("x (m)"), ax.set_ylabel("y (m)"), ax.set_zlabel("z (m)")
    ax.legend(fontsize=7)
    ax.set_title("end-effector path")
    curves = (("position error (m)", lambda e: np.linalg.norm(e[:, :3] - hand_p, axis=-1)),
              ("orientation θ (rad), Eq. 14", lambda e: np.asarray(metrics.angle(hand_q, e[:, 3:]))))
    for k, (name, f) in enumerate(curves):
        a = fig.add_subplot(1, 3, 2 + k)
        a.plot(t, f(ee), "C0", lw=1, label="mapping")
        a.plot(t, f(ee_ik), "C1", lw=0.8, ls="--", label="IK retargeting")
        a.set_xlabel("t (s)"), a.set_ylabel(name), a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="jaxho mimic-demo", description=__doc__.split("\n")[0])
    ap.add_argument("--mapping", default=str(DEFAULT_MAPPING), help="a checkpoint written by mimic.train.save_mapping")
    ap.add_argument("--seed", type=seed_arg(10_000), default=11, help="which held-out rally and demonstrator")
    ap.add_argument("--seconds", type=float, default=8.0, help="rally length")
    ap.add_argument("--out", default=".", help="folder for mimic_demo.png / .json")
    ap.add_argument("--no-plot", action="store_true")
    args = ap.parse_args(argv)
    if not math.isfinite(args.seconds):
        ap.error(f"--seconds must be a finite number, got {args.seconds}")
    try:
        ensure_out_dir(args.out)  # before the minutes of work, not after
    except ValueError as e:
        ap.error(str(e))
    try:
        run(args.mapping, args.seed, args.seconds, args.out, plot=not args.no_plot)
    except ValueError as err:
        print(f"jaxho mimic-demo: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"jaxho mimic-demo: error: writing to --out {args.out}: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
