"""A DMP goal-switching demo: a receiving trajectory re-planned at 15 Hz toward a converging prediction.

It shows the core property of Section III-C: every new prediction switches the running third-order DMPs
(position and orientation) with the state initialisation of Eqs. 8-9, and the executed motion stays smooth.
Prints the largest velocity/acceleration jump over all switches (ours vs. a naive parameter swap) and writes
a Fig. 5-style PNG.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxho import dmp, quat
from jaxho import trajectory as tr
from jaxho._checks import PLOT_SUFFIXES, seed_arg

CONTROL_DT = 0.01  # s, 100 Hz integration/output
PREDICT_DT = 1.0 / 15.0  # s, 15 Hz predictions


def _goal_stream(key, y0, goal, n):
    """A prediction stream that starts off and converges to ``goal`` (like Fig. 5): (n, 3) goals, (n,) τ."""
    k1, k2 = jax.random.split(key)
    frac = jnp.linspace(0.0, 1.0, n)[:, None]
    first = y0 + jnp.array([0.25, -0.15, 0.05])
    drift = first + (goal - first) * (1 - jnp.exp(-4.0 * frac)) / (1 - np.exp(-4.0))
    noise = 0.02 * jax.random.normal(k1, (n, 3)) * (1 - frac)
    taus = 1.6 + 0.3 * jax.random.uniform(k2, (n,)) * (1 - frac[:, 0])
    return drift + noise, taus


def run(out_png: str | Path = "switching_demo.png", seed: int = 0, n_predictions: int = 20) -> dict:
    cfg = dmp.DMPConfig()
    y0 = jnp.array([0.30, 0.0, 1.00])
    goal = jnp.array([0.55, 0.12, 0.92])
    goals, taus = _goal_stream(jax.random.PRNGKey(seed), y0, goal, n_predictions)
    betas = jnp.linspace(0.6, 0.25, n_predictions)

    def plan(g, tau, beta):
        """DMP parameters of one predicted receiving trajectory (min-jerk position + SLERP yaw)."""
        t = jnp.linspace(0.0, 1.0, 101)
        y = tr.minimum_jerk_at(y0, g, 1.0, t)
        q = tr.slerp_minimum_jerk_at(quat.identity(), quat.from_yaw(beta), 1.0, t)
        p = dmp.fit_position(cfg, y, 0.01)
        pq = dmp.fit_quaternion(cfg, q, 0.01)
        return p.replace(tau=tau), pq.replace(tau=tau)

    params = jax.jit(jax.vmap(plan))(goals, taus, betas)
    p_pos, p_quat = params
    take = lambda tree, i: jax.tree_util.tree_map(lambda a: a[i], tree)
    steps = np.round(np.arange(1, n_predictions) * PREDICT_DT / CONTROL_DT).astype(np.int32)
    n_steps = int(steps[-1] + 3.0 / CONTROL_DT)
    sched_pos = dmp.Schedule(params=take(p_pos, slice(1, None)), steps=jnp.asarray(steps))
    sched_quat = dmp.Schedule(params=take(p_quat, slice(1, None)), steps=jnp.asarray(steps))

    t0 = time.perf_counter()
    roll = jax.jit(lambda: (dmp.rollout_position(cfg, take(p_pos, 0), CONTROL_DT, n_steps, sched_pos),
                            dmp.rollout_quaternion(cfg, take(p_quat, 0), CONTROL_DT, n_steps, sched_quat)))
    y, q = jax.block_until_ready(roll())
    elapsed = time.perf_counter() - t0

    # continuity at every switch, from the exact state derivatives (ours vs a naive parameter swap)
    @jax.jit
    def jumps():
        def body(carry, k):
            s, sq, cur, curq = carry
            j = jnp.sum(jnp.asarray(steps) <= k)
            new, newq = take(p_pos, j), take(p_quat, j)
            do = (j > 0) & jnp.any(jnp.asarray(steps) == k)
            v0, a0 = dmp.position_derivatives(cfg, cur, s)
            sn = dmp.switch_position(cfg, cur, new, s)
            v1, a1 = dmp.position_derivatives(cfg, new, sn)
            vn, an = dmp.position_derivatives(cfg, new, s)
            w0, dw0 = dmp.quaternion_derivatives(cfg, curq, sq)
            sqn = dmp.switch_quaternion(cfg, curq, newq, sq)
            w1, dw1 = dmp.quaternion_derivatives(cfg, newq, sqn)
            sel = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(do, x, y), a, b)
            s, sq, cur, curq = sel(sn, s), sel(sqn, sq), sel(new, cur), sel(newq, curq)
            s = dmp.step_position(cfg, cur, s, CONTROL_DT)
            sq = dmp.step_quaternion(cfg, curq, sq, CONTROL_DT)
            m = lambda x: jnp.where(do, jnp.linalg.norm(x), 0.0)
            return (s, sq, cur, curq), jnp.stack([m(v1 - v0), m(a1 - a0), m(vn - v0), m(an - a0), m(w1 - w0), m(dw1 - dw0)])

        p0, q0 = take(p_pos, 0), take(p_quat, 0)
        init = (dmp.init_position(cfg, p0), dmp.init_quaternion(cfg, q0), p0, q0)
        _, out = jax.lax.scan(body, init, jnp.arange(n_steps))
        return jnp.max(out, axis=0)

    j = np.asarray(jumps())
    metrics = {
        "switches": int(len(steps)),
        "max_velocity_jump_m_s": float(j[0]),
        "max_acceleration_jump_m_s2": float(j[1]),
        "naive_max_velocity_jump_m_s": float(j[2]),
        "naive_max_acceleration_jump_m_s2": float(j[3]),
        "max_angular_velocity_jump_rad_s": float(j[4]),
        "max_angular_acceleration_jump_rad_s2": float(j[5]),
        "final_position_error_mm": float(jnp.linalg.norm(y[-1] - goal) * 1e3),
        "final_orientation_error_mrad": float(quat.angle_between(q[-1], quat.from_yaw(betas[-1])) * 1e3),
        "max_quaternion_norm_error": float(jnp.max(jnp.abs(jnp.linalg.norm(q, axis=-1) - 1))),
        "rollout_seconds_incl_compile": elapsed,
    }
    _plot(out_png, y, p_pos, steps, goal, cfg)
    metrics["png"] = str(out_png)
    return metrics


def _plot(path, y, p_pos, steps, goal, cfg):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(len(y)) * CONTROL_DT
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    take = lambda tree, i: jax.tree_util.tree_map(lambda a: a[i], tree)
    n = len(steps) + 1
    colors = plt.cm.viridis(np.linspace(0, 1, n))
    # planned trajectory after each switch: the new DMP rolled forward from the switched state
    starts = np.concatenate([[0], steps])
    n_plan = int(2.5 / CONTROL_DT)

    state = dmp.init_position(cfg, take(p_pos, 0))
    cur = take(p_pos, 0)
    step_n = jax.jit(lambda p, s, n: jax.lax.fori_loop(0, n, lambda _, s: dmp.step_position(cfg, p, s, CONTROL_DT), s))
    switch = jax.jit(lambda a, b, s: dmp.switch_position(cfg, a, b, s))
    plan_fn = jax.jit(lambda p, s: dmp.integrate_position(cfg, p, s, CONTROL_DT, n_plan))
    for i in range(n):
        new = take(p_pos, i)
        if i > 0:
            state = step_n(cur, state, int(starts[i] - starts[i - 1]))
            state = switch(cur, new, state)
        cur = new
        plan = np.asarray(plan_fn(cur, state))
        tp = (starts[i] + np.arange(len(plan))) * CONTROL_DT
        for d in range(3):
            axes[d].plot(tp, plan[:, d], "--", color=colors[i], lw=0.8)
    for d, name in enumerate("xyz"):
        axes[d].plot(t, np.asarray(y)[:, d], "k-", lw=2, label="executed")
        axes[d].axhline(float(goal[d]), color="r", ls=":", label="true goal")
        for s in steps:
            axes[d].axvline(s * CONTROL_DT, color="0.85", lw=0.5, zorder=0)
        axes[d].set_ylabel(f"{name} [m]")
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title("Absolute position: plan after each 15 Hz switch (dashed), executed (solid)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="jaxho dmp-demo", description=__doc__)
    ap.add_argument("--out", default="switching_demo.png",
                    help="figure file to write (.png, .pdf, .svg, .jpg; its folder must exist)")
    ap.add_argument("--seed", type=seed_arg(), default=0, help="seed of the random goal switches")
    args = ap.parse_args(argv)
    from pathlib import Path

    if Path(args.out).is_dir() or not Path(args.out).resolve().parent.is_dir():
        ap.error(f"--out: {args.out} must be a file path in an existing folder")
    if Path(args.out).suffix.lower() not in PLOT_SUFFIXES:
        ap.error(f"--out: {args.out} must end in one of {', '.join(PLOT_SUFFIXES)}")
    print("jaxho: DMP goal-switching demo (15 Hz re-planning, 100 Hz integration) ...", flush=True)
    try:
        m = run(args.out, args.seed)
    except OSError as e:
        print(f"jaxho dmp-demo: error: writing --out {args.out}: {e}", file=sys.stderr)
        return 2
    print(json.dumps(m, indent=2))
    ok = m["max_acceleration_jump_m_s2"] < 1e-3 * max(1.0, m["naive_max_acceleration_jump_m_s2"])
    print(f"continuity: acceleration jump {m['max_acceleration_jump_m_s2']:.2e} m/s² "
          f"(naive switch: {m['naive_max_acceleration_jump_m_s2']:.2f} m/s²) -> {'smooth' if ok else 'NOT smooth'}")
    return 0 if ok else 1
