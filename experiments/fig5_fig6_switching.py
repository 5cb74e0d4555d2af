"""Figs. 5 and 6 of the handover paper: DMP switching driven by the shipped abs/rel LSTM on synthetic handovers.

Fig. 5: one handover's absolute position — the planned trajectory after each 15 Hz switch (dashed), the executed
(switched) trajectory (solid) and the ground-truth receiving trajectory (dotted). Fig. 6: executed vs ground truth
for four handovers with different goals. Both from the predictions after every observed sample, switched with
Eqs. 8-9's positional counterpart inside one ``lax.scan`` (jaxho.dmp.rollout_position with a Schedule).

    python experiments/fig5_fig6_switching.py [--seed 11]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jaxho  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import dmp
from jaxho.data import synthetic, targets as tg
from jaxho.synthetic_predictor import load_synthetic_predictor

RESULTS = Path(__file__).resolve().parent / "results"
DT = 0.01
PER = round((1 / 15) / DT, 6)
ROBOT_START = tg.ROBOT_INIT.abs_pos


def switching_rollout(cfg, ys, n_out):
    """ys (L, 84) predictions after every sample → (executed (n_out+1, 3), params stack, switch steps)."""
    a = tg.decode_absolute(ys)
    start = jnp.broadcast_to(jnp.asarray(ROBOT_START, ys.dtype), a.dmp.start.shape)  # the robot's fixed start
    p = a.dmp.replace(tau=jnp.clip(a.dmp.tau, 0.4, 4.0), start=start)
    take = lambda tree, i: jax.tree_util.tree_map(lambda v: v[i], tree)
    L = ys.shape[0]
    steps = jnp.asarray(np.ceil(np.arange(1, L) * PER - 1e-9).astype(np.int32))
    sched = dmp.Schedule(params=take(p, slice(1, None)), steps=steps)
    y = dmp.rollout_position(cfg, take(p, 0), DT, n_out, sched)
    return y, p, steps


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pred = load_synthetic_predictor()
    tcfg = pred.target_config
    cfg = tcfg.dmp
    ds = synthetic.generate(jax.random.PRNGKey(args.seed), synthetic.SceneConfig(), 4)
    x = ds.robot_landmarks()
    tau = (ds.lengths - 1) / ds.rate_hz
    y_true = tg.absolute_targets(tcfg, ds.final_hands, tau)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = []
    fig6, ax6 = plt.subplots(3, 4, figsize=(13, 7), sharex="col")
    for m in range(4):
        L = int(ds.lengths[m])
        ys = jax.jit(pred.predict_sequence)(x[m])[:L]
        n_out = int(round((L - 1) / 15 / DT + 2.0 / DT))
        y, p, steps = switching_rollout(cfg, ys, n_out)
        gt = tg.decode_absolute(y_true[m]).dmp
        y_gt = dmp.rollout_position(cfg, gt, DT, n_out)
        t = np.arange(n_out + 1) * DT
        err_end = float(jnp.linalg.norm(y[-1] - gt.goal))
        acc = np.diff(np.asarray(y, np.float64), 2, axis=0) / DT**2
        summary.append({"motion": m, "samples": L, "final_error_m": err_end,
                        "max_acc_jump_m_s2": float(np.abs(np.diff(acc, axis=0)).max())})
        for d in range(3):
            ax6[d, m].plot(t, np.asarray(y)[:, d], "k-", lw=1.6, label="executed (switched)")
            ax6[d, m].plot(t, np.asarray(y_gt)[:, d], "b:", lw=1.4, label="ground truth")
            ax6[d, m].set_ylabel(f"{'xyz'[d]} [m]") if m == 0 else None
        ax6[0, m].set_title(f"goal {np.round(np.asarray(gt.goal), 2)}", fontsize=8)
        if m == 0:  # Fig. 5
            fig5, ax5 = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
            state = dmp.init_position(cfg, jax.tree_util.tree_map(lambda v: v[0], p))
            cur = jax.tree_util.tree_map(lambda v: v[0], p)
            step_n = jax.jit(lambda pp, s, n: jax.lax.fori_loop(0, n, lambda _, s: dmp.step_position(cfg, pp, s, DT), s))
            plan_fn = jax.jit(lambda pp, s: dmp.integrate_position(cfg, pp, s, DT, 250))
            starts = np.concatenate([[0], np.asarray(steps)])
            colors = plt.cm.viridis(np.linspace(0, 1, len(starts)))
            for i, k in enumerate(starts):
                new = jax.tree_util.tree_map(lambda v: v[i], p)
                if i > 0:
                    state = step_n(cur, state, int(k - starts[i - 1]))
                    state = dmp.switch_position(cfg, cur, new, state)
                cur = new
                plan = np.asarray(plan_fn(cur, state))
                tp = (k + np.arange(len(plan))) * DT
                for d in range(3):
                    ax5[d].plot(tp, plan[:, d], "--", color=colors[i], lw=0.7)
            for d in range(3):
                ax5[d].plot(t, np.asarray(y)[:, d], "k-", lw=2, label="executed")
                ax5[d].plot(t, np.asarray(y_gt)[:, d], "b:", lw=1.5, label="ground truth")
                ax5[d].set_ylabel(f"{'xyz'[d]} [m]")
            ax5[0].legend(fontsize=8)
            ax5[0].set_title("Fig. 5: plan after each 15 Hz switch (dashed), executed (solid), ground truth (dotted)")
            ax5[-1].set_xlabel("t [s]")
            fig5.tight_layout()
            fig5.savefig(out_dir / "fig5_switching.png", dpi=110)
    ax6[0, 0].legend(fontsize=7)
    fig6.suptitle("Fig. 6: executed (switched) vs ground-truth absolute position for four goals")
    fig6.tight_layout()
    fig6.savefig(out_dir / "fig6_goals.png", dpi=100)
    (out_dir / "fig5_fig6.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
