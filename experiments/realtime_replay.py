"""Real-time replay: the packed control tick driven by the wall clock, as on a robot.

    python experiments/realtime_replay.py                  # one synthetic handover, 100 Hz, this CPU
    python experiments/realtime_replay.py --seed 7 --duration 5

A template for a robot's control loop and a check of it. One synthetic handover (the demo's generator) and the
shipped synthetic abs/rel LSTM; every ``control_dt`` of wall-clock time the loop validates the newest sample at
the boundary (``Controller.check_sample``), calls the jitted ``Controller.tick_packed`` and would send the
command. Samples arrive on the schedule ``Controller.run`` uses (sample i at the first tick at or after
i · sensor_dt), so the commands must equal the scanned closed loop's on the same inputs: the script reports the
largest difference, the compute time per tick (median / p99 / max), ticks over the period (deadline misses) and
how late the loop woke. Writes ``experiments/results/realtime_replay.json`` and a PNG.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jaxho  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_info  # noqa: E402

from jaxho import control, robots  # noqa: E402
from jaxho.data import synthetic  # noqa: E402
from jaxho.demo import CKPT, _models  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def replay(ctrl, q0, lm, R, tcam, duration: float, hold: bool = True) -> dict:
    """Run ``duration`` s of ticks on the host: returns commands (n, nq), compute times and wake-up delays (s).
    ``hold``: after the last sample the giver rests and the last finite sample keeps arriving (``Controller.run``)."""
    cfg = ctrl.cfg
    n = int(round(duration / cfg.control_dt))
    finite = np.flatnonzero(np.all(np.isfinite(lm), -1))
    if hold and len(finite):
        lm = np.concatenate([lm, np.repeat(lm[finite[-1]][None], int(np.ceil(duration / cfg.sensor_dt)) + 1, 0)])
    arrive = control.sample_schedule(cfg, n, lm.shape[0])
    params, state = ctrl.pack(ctrl.init(q0, R, tcam))
    tick = jax.jit(ctrl.tick_packed, donate_argnums=1)  # the state buffers are reused: 7-10 % faster on CPU
    nan = np.full(12, np.nan)
    # compile before the clock starts (a robot loop does this at start-up, not on its first tick), on a copy: a
    # donated state cannot be used again
    warm = jax.tree_util.tree_map(jnp.copy, state)
    jax.block_until_ready(tick(params, warm, jnp.asarray(nan, q0.dtype), jnp.asarray(False), jnp.asarray(0.0, q0.dtype)))
    qs, compute, late = [], [], []
    t_start = time.perf_counter()
    for k in range(n):
        due = t_start + k * cfg.control_dt
        while (now := time.perf_counter()) < due:
            if due - now > 1e-3:
                time.sleep(due - now - 5e-4)
        late.append(now - due)
        t0 = time.perf_counter()
        i = arrive[k]
        sample = ctrl.check_sample(lm[i]) if i >= 0 else nan
        state, q_cmd = tick(params, state, jnp.asarray(sample, q0.dtype), jnp.asarray(i >= 0),
                            jnp.asarray(k * cfg.control_dt, q0.dtype))
        q_cmd = np.asarray(q_cmd)  # on the host: what a robot driver would send
        compute.append(time.perf_counter() - t0)
        qs.append(q_cmd)
    return {"q": np.stack(qs), "compute": np.array(compute), "late": np.array(late), "final": state.unpack()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1234, help="data seed of the synthetic handover")
    ap.add_argument("--duration", type=float, default=4.0, help="seconds of control ticks")
    ap.add_argument("--no-hold", action="store_true", help="no samples after the giver stops (default: the giver "
                    "rests and the tracker keeps reporting, Controller.run's hold)")
    ap.add_argument("--out", default=str(RESULTS / "realtime_replay.json"))
    args = ap.parse_args(argv)
    if args.duration <= 0:
        raise SystemExit("--duration must be > 0")
    info = machine_info()
    print("machine:", json.dumps(info), flush=True)
    robot = robots.load("nextage")
    q0 = jnp.asarray(robot.q_home)
    _, model, _ = _models(CKPT / "synthetic_absrel_lstm")
    ctrl = control.Controller(robot, model)
    ds = synthetic.generate(jax.random.PRNGKey(args.seed), synthetic.SceneConfig(), 1)
    L = int(ds.lengths[0])
    lm = np.asarray(ds.landmarks[0, :L], np.float64)
    print(f"handover: {L} samples ({L / ds.rate_hz:.2f} s); compiling the tick and the scanned loop ...", flush=True)
    hold = not args.no_hold
    ref = jax.jit(lambda: ctrl.run(q0, ds.landmarks[0], ds.lengths[0], ds.R[0], ds.t[0], args.duration, hold=hold))()
    q_ref = np.asarray(ref["q"])
    out = replay(ctrl, q0, lm, ds.R[0], ds.t[0], args.duration, hold)
    dt = ctrl.cfg.control_dt
    c, late = out["compute"] * 1e3, out["late"] * 1e3
    res = {
        "machine": info, "seed": args.seed, "duration_s": args.duration, "hold": hold, "control_dt_s": dt, "n_ticks": len(c),
        "compute_ms": {"median": float(np.median(c)), "p99": float(np.percentile(c, 99)), "max": float(c.max())},
        "deadline_misses": int(np.sum(c > dt * 1e3)),
        "wake_late_ms": {"median": float(np.median(late)), "p99": float(np.percentile(late, 99)), "max": float(late.max())},
        "max_abs_diff_vs_run_rad": float(np.max(np.abs(out["q"] - q_ref))),
        "n_switches": int(out["final"].n_switches), "n_reseeds": int(out["final"].n_reseeds),
    }
    print(json.dumps({k: v for k, v in res.items() if k != "machine"}, indent=1), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no figure")
        return
    t = np.arange(len(c)) * dt
    fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax[0].plot(t, c, lw=0.8, label="tick compute")
    ax[0].plot(t, late, lw=0.8, label="wake-up delay")
    ax[0].axhline(dt * 1e3, color="k", ls="--", lw=0.8, label="period")
    ax[0].set_ylabel("ms")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[0].set_title(f"packed control tick at {1 / dt:.0f} Hz, wall clock: median {res['compute_ms']['median']:.2f} ms, "
                    f"{res['deadline_misses']} misses", fontsize=9)
    ax[1].plot(t, out["q"], lw=0.8)
    ax[1].set_ylabel("joint commands (rad)")
    ax[1].set_xlabel("t (s)")
    ax[1].set_title(f"max |q − q_run| = {res['max_abs_diff_vs_run_rad']:.1e} rad against the scanned closed loop", fontsize=9)
    fig.tight_layout()
    png = Path(args.out).with_suffix(".png")
    fig.savefig(png, dpi=120)
    print("wrote", args.out, "and", png)


if __name__ == "__main__":
    main()
