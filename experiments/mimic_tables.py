"""Tables 1-4 and Figs. 6-8 / 10 of the pose-mapping paper, on simulated Vive tracking and our Baxter model.

    python experiments/mimic_tables.py            # paper sizes: 55,000-vector LfD / LfDr / hybrid sets, 5x101 LSTMs
    python experiments/mimic_tables.py --quick    # tiny data and networks (a smoke run, numbers meaningless)

Steps: collect LfD and LfDr pairs (each ~55,000 vectors) and the hybrid set (half of each); train the
components hierarchically (:mod:`jaxho.mimic.train`; all RNNs in one vmapped stack) on the hybrid set
(architectures A, B, single RNN, single ANN) and architecture A's components on the LfD set; evaluate every
mapping on held-out clean table-tennis rallies of new demonstrators (Baxter's end effector, by forward
kinematics of the predicted joints clipped to the limits, against the demonstrator's hand, Eqs. 12-14);
replay one slow 3.4 s forehand through each mapping at tracking rate with a joint servo (Table 3).

Writes experiments/results/mimic_tables.{json,md}, mimic_fig6_trajectories.png, mimic_fig7_position_error.png,
mimic_fig8_angle.png, mimic_fig10_lfd_vs_hybrid.png (``--tag`` suffixes the names), and orbax checkpoints of
every mapping under runs/mimic/<tag>/.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import robots
from jaxho.mimic import demos, metrics, motions, networks, train
from jaxho.mimic.demo import end_effector, score

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
ARCH_LABELS = {"A": "Arch. A", "B": "Arch. B", "single_rnn": "Single RNN", "single_ann": "Single ANN"}


def _git_commit() -> str:
    try:
        return subprocess.check_output(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], text=True).strip()
    except Exception:
        return "unknown"


def cached_pairs(z, prefix: str) -> demos.Pairs:
    """The pair set ``prefix`` ("lfd", "lfdr", "hyb", "test") of a loaded data cache (``np.load`` of
    runs/mimic/data_*.npz)."""
    return demos.Pairs(**{f: jnp.asarray(z[f"{prefix}.{f}"]) for f in demos.Pairs.__dataclass_fields__})


def build_mapping(arch: str, params: dict, cfgs: dict, prefix: str) -> networks.Mapping:
    names = networks.ARCHS[arch]
    return networks.Mapping(nets={n: params[f"{prefix}/{n}"] for n in names}, arch=arch,
                            cfgs=tuple((n, cfgs[f"{prefix}/{n}"]) for n in names))


def predict_all(m: networks.Mapping, x: jax.Array) -> jax.Array:
    """x (n, T, 28) → θ (n, T, 7)."""
    return jax.jit(lambda m, x: jax.vmap(networks.predict, (None, 0))(m, x))(m, x)


def servo(theta: np.ndarray, dt: float, delay_ticks: int, tau: float) -> np.ndarray:
    """Joint commands θ (T, 7) → joint positions of a first-order servo (time constant tau) fed with commands
    ``delay_ticks`` ticks late (compute latency); starts at the first command."""
    cmd = np.concatenate([np.repeat(theta[:1], delay_ticks, 0), theta[: len(theta) - delay_ticks]], 0)
    a = min(1.0, dt / tau)
    q = np.empty_like(cmd)
    q[0] = cmd[0]
    for t in range(1, len(cmd)):
        q[t] = q[t - 1] + a * (cmd[t] - q[t - 1])
    return q


def stream_latency(m: networks.Mapping, x: np.ndarray, n: int = 200) -> float:
    """Median seconds of one jitted streaming step (one tracking sample → θ) on this machine."""
    step = jax.jit(networks.stream_step)
    st, _ = networks.stream_init(m, jnp.asarray(x[0]))
    st, th = step(m, st, jnp.asarray(x[1]))
    jax.block_until_ready(th)
    ts = []
    for i in range(n):
        xi = jnp.asarray(x[(i + 2) % len(x)])
        t0 = time.perf_counter()
        st, th = step(m, st, xi)
        jax.block_until_ready(th)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


STROKE_START = 1.0


def table3_stroke(robot, ccfg) -> dict:
    """One slow 3.4 s forehand after 1 s at rest (clean pairs), through the same compiled collector."""
    h, _ = motions.single_stroke("forehand_drive", start=STROKE_START, duration=3.4, dt=ccfg.dt,
                                 n_samples=ccfg.traj_len)
    C = ccfg.chunk  # one chunk, the stroke repeated: no new compile
    rep = lambda a: jnp.repeat(jnp.asarray(a)[None], C, 0)  # noqa: E731
    st = demos.pairs_batch(robot, ccfg, jax.random.split(jax.random.PRNGKey(7), C), rep(h), rep(1.72),
                           rep(1.72), jnp.full((C,), demos.METHODS["clean"], jnp.int32))
    return {k: v[0] for k, v in st.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny data and networks (smoke run)")
    ap.add_argument("--steps", type=int, default=None, help="training steps per network")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--n-vectors", type=int, default=None, help="vectors per LfD / LfDr set (paper: ~55,000)")
    ap.add_argument("--n-test", type=int, default=None, help="held-out test trajectories")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hidden", type=int, default=None, help="LSTM/dense width (paper: 101)")
    ap.add_argument("--layers", type=int, default=None, help="hidden layers (paper: 5)")
    ap.add_argument("--log-every", type=int, default=100)
    ap.add_argument("--tag", default=None, help="suffix of output names (default: '' or 'quick')")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    quick = args.quick
    tag = args.tag if args.tag is not None else ("quick" if quick else "")
    sfx = f"_{tag}" if tag else ""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n_vec = args.n_vectors or (8 * 240 if quick else 55_000)
    steps = args.steps or (150 if quick else 3000)
    n_test = args.n_test or (4 if quick else 24)
    net_over = dict(hidden=16, n_layers=2) if quick else {}
    if args.hidden:
        net_over["hidden"] = args.hidden
    if args.layers:
        net_over["n_layers"] = args.layers
    ccfg = demos.CollectConfig(n_vectors=n_vec, traj_len=240 if quick else 320, chunk=8 if quick else 32)
    tcfg = train.TrainConfig(n_steps=steps, batch=args.batch, log_every=min(args.log_every, steps))
    robot = robots.load("baxter")
    key = jax.random.PRNGKey(args.seed)
    k_lfd, k_lfdr, k_hyb, k_test, k_train = jax.random.split(key, 5)
    timings = {}

    # ---------------------------------------------------------------- data (cached: runs/mimic/data_*.npz)
    # the key hashes the whole collection config (retargeting settings included): a changed config recollects
    ckey = hashlib.sha1(repr(ccfg).encode()).hexdigest()[:10]
    cache = ROOT / "runs" / "mimic" / f"data_{tag or 'full'}_{n_vec}_{n_test}_{args.seed}_{ckey}.npz"
    if cache.exists():
        z = np.load(cache)
        lfd, lfdr, hyb, test = (cached_pairs(z, p) for p in ("lfd", "lfdr", "hyb", "test"))
        stroke = {k[len("stroke."):]: jnp.asarray(z[k]) for k in z.files if k.startswith("stroke.")}
        timings["data_from_cache"] = str(cache)
    else:
        t0 = time.perf_counter()
        lfd = demos.collect(k_lfd, robot, ccfg, "lfd")
        jax.block_until_ready(lfd.x)
        timings["collect_lfd_incl_compile_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        lfdr = demos.collect(k_lfdr, robot, ccfg, "lfdr")
        hyb = demos.hybrid(k_hyb, lfd, lfdr)
        # held-out: clean rallies (stroke_fraction of "clean" = 1) by new demonstrators (another key)
        test = demos.collect(k_test, robot, ccfg, "clean", n=n_test)
        jax.block_until_ready(test.x)
        timings["collect_rest_s"] = time.perf_counter() - t0
        stroke = table3_stroke(robot, ccfg)
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, **{f"{p}.{f}": np.asarray(getattr(d, f)) for p, d in
                           (("lfd", lfd), ("lfdr", lfdr), ("hyb", hyb), ("test", test))
                           for f in demos.Pairs.__dataclass_fields__},
                 **{f"stroke.{k}": np.asarray(v) for k, v in stroke.items()})
    print(f"data: LfD {lfd.n_vectors}, LfDr {lfdr.n_vectors}, hybrid {hyb.n_vectors}, test {test.n_vectors} vectors; "
          f"{timings}", flush=True)

    def label_quality(p: demos.Pairs) -> dict:
        s = score(robot, p.theta, p.hand_pos, p.hand_quat)
        s["hidden_fraction"] = float(jnp.mean(p.hidden))
        s["ik_fail_fraction_1cm"] = float(jnp.mean(p.ik_pos_err > 0.01))
        # label continuity: trajectories whose recorded joints jump > 0.5 rad in one tick (IK branch changes)
        s["jump_traj_fraction_0.5rad"] = float(jnp.mean(jnp.max(jnp.abs(jnp.diff(p.theta, axis=1)), (1, 2)) > 0.5))
        return s

    data_q = {"lfd": label_quality(lfd), "lfdr": label_quality(lfdr), "hybrid": label_quality(hyb),
              "test": label_quality(test)}
    print("label quality (recorded joints' end effector vs the tracked person's hand):", json.dumps(data_q), flush=True)

    # ---------------------------------------------------------------- training
    jobs = {f"hyb/{n}": (n, hyb) for n in ("wv", "arm", "wrist1", "wrist2", "single_rnn", "single_ann")}
    jobs.update({f"lfd/{n}": (n, lfd) for n in ("wv", "arm", "wrist1")})
    t0 = time.perf_counter()
    params, cfgs, infos = train.train_components(k_train, robot, jobs, tcfg, net_overrides=net_over, verbose=True)
    timings["train_s"] = time.perf_counter() - t0
    mappings = {a: build_mapping(a, params, cfgs, "hyb") for a in networks.ARCHS}
    mappings["A_lfd"] = build_mapping("A", params, cfgs, "lfd")
    ckdir = ROOT / "runs" / "mimic" / (tag or "full")
    for name, m in mappings.items():
        train.save_mapping(ckdir / name, m, extra={"data": "lfd" if name.endswith("lfd") else "hybrid",
                                                   "steps": steps, "commit": _git_commit()})
    # checkpoint round trip
    m_back = train.load_mapping(ckdir / "A")
    assert np.allclose(np.asarray(networks.predict(m_back, test.x[0])),
                       np.asarray(networks.predict(mappings["A"], test.x[0])), atol=1e-5)

    # ---------------------------------------------------------------- Table 1 (training errors)
    table1 = {lb: [float(v) for v in info["train_mae"]] for lb, info in infos.items()}
    table1_mean = {lb: float(np.mean(v)) for lb, v in table1.items()}

    # ---------------------------------------------------------------- Table 2 / 4 (held-out)
    preds, ees, table2 = {}, {}, {}
    for name, m in mappings.items():
        th = predict_all(m, test.x)
        ee = end_effector(robot, th)
        preds[name], ees[name] = th, ee
        table2[name] = metrics.summary(test.hand_pos, test.hand_quat, ee[..., :3], ee[..., 3:])
        table2[name]["joint_mae_vs_ik"] = float(jnp.mean(jnp.abs(th - test.theta)))
    table2["ik_reference"] = score(robot, test.theta, test.hand_pos, test.hand_quat)
    print("Table 2/4:", json.dumps(table2, indent=1), flush=True)

    # ---------------------------------------------------------------- Table 3 (one slow stroke, streaming)
    dt = ccfg.dt
    start = STROKE_START
    hand = np.asarray(stroke["hand_pos"])
    table3 = {"Human": metrics.task_metrics(hand, dt)}
    stroke_ee, latency = {}, {}
    for name in ("single_ann", "single_rnn", "A", "B"):
        m = mappings[name]
        latency[name] = stream_latency(m, np.asarray(stroke["x"]), n=50 if quick else 200)
        th = np.asarray(networks.predict(m, stroke["x"]))
        q = servo(th, dt, delay_ticks=int(np.ceil(latency[name] / dt)), tau=0.05)
        p = np.asarray(end_effector(robot, jnp.asarray(q, jnp.float32))[:, :3])
        stroke_ee[name] = p
        table3[ARCH_LABELS[name]] = metrics.task_metrics(p, dt)
    for row in table3.values():  # times relative to the human's start
        for k in ("St", "Et"):
            row[k] = row[k] - start if np.isfinite(row[k]) else row[k]

    # ---------------------------------------------------------------- figures
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
        ax.plot(*hand.T, "k", lw=2.5, label="human hand (ground truth)")
        for name, p in stroke_ee.items():
            ax.plot(*p.T, label=ARCH_LABELS[name])
        ax.set_xlabel("x (m)"), ax.set_ylabel("y (m)"), ax.set_zlabel("z (m)")
        ax.legend(fontsize=7)
        ax.set_title("Fig. 6: end-effector path, forehand drive")
        fig.savefig(out / f"mimic_fig6_trajectories{sfx}.png", dpi=120, bbox_inches="tight")
        plt.close(fig)
        # Figs. 7, 8 on the first held-out rally (no servo: the networks' outputs)
        t_test = np.arange(test.x.shape[1]) * dt
        fig, ax = plt.subplots(figsize=(7, 3))
        for name in ("A", "B", "single_rnn", "single_ann"):
            d = np.linalg.norm(np.asarray(ees[name][0, :, :3] - test.hand_pos[0]), axis=-1)
            ax.plot(t_test, d, label=ARCH_LABELS[name], lw=1)
        ax.set_xlabel("t (s)"), ax.set_ylabel("position error (m)"), ax.legend(fontsize=7)
        ax.set_title("Fig. 7: |hand - end effector|, held-out rally")
        fig.savefig(out / f"mimic_fig7_position_error{sfx}.png", dpi=120, bbox_inches="tight")
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(7, 3))
        for name in ("A", "B", "single_rnn", "single_ann"):
            a = np.asarray(metrics.angle(test.hand_quat[0], ees[name][0, :, 3:]))
            ax.plot(t_test, a, label=ARCH_LABELS[name], lw=1)
        ax.set_xlabel("t (s)"), ax.set_ylabel("θ (rad), Eq. 14"), ax.legend(fontsize=7)
        ax.set_title("Fig. 8: orientation difference, held-out rally")
        fig.savefig(out / f"mimic_fig8_angle{sfx}.png", dpi=120, bbox_inches="tight")
        plt.close(fig)
        fig, axs = plt.subplots(1, 2, figsize=(10, 3))
        for name, lb in (("A_lfd", "trained on LfD"), ("A", "trained on hybrid")):
            d = np.linalg.norm(np.asarray(ees[name][0, :, :3] - test.hand_pos[0]), axis=-1)
            a = np.asarray(metrics.angle(test.hand_quat[0], ees[name][0, :, 3:]))
            axs[0].plot(t_test, d, label=lb, lw=1)
            axs[1].plot(t_test, a, label=lb, lw=1)
        axs[0].set_ylabel("position error (m)"), axs[1].set_ylabel("θ (rad)")
        for a_ in axs:
            a_.set_xlabel("t (s)"), a_.legend(fontsize=7)
        fig.suptitle("Fig. 10: architecture A, LfD vs hybrid training data")
        fig.savefig(out / f"mimic_fig10_lfd_vs_hybrid{sfx}.png", dpi=120, bbox_inches="tight")
        plt.close(fig)
    except Exception as err:  # figures are optional
        print("figures skipped:", err, file=sys.stderr)

    # ---------------------------------------------------------------- write
    meta = {
        "quick": quick, "seed": args.seed, "n_vectors_per_set": n_vec, "traj_len": ccfg.traj_len, "dt": dt,
        "train_steps": steps, "batch": args.batch, "net": networks.component_config("wv", **net_over).to_dict(),
        "n_test_traj": n_test, "commit": _git_commit(), "machine": platform.platform(),
        "cpu_count": os.cpu_count(), "jax": jax.__version__, "timings_s": timings,
    }
    res = {"meta": meta, "data_quality": data_q, "table1_train_mae": table1, "table1_mean": table1_mean,
           "table2": table2, "table3": table3, "stream_latency_s": latency,
           "table4": {"lfd": table2["A_lfd"], "hybrid": table2["A"]}}
    (out / f"mimic_tables{sfx}.json").write_text(json.dumps(res, indent=1))
    (out / f"mimic_tables{sfx}.md").write_text(render_md(res))
    print(render_md(res))
    return 0


def render_md(res: dict) -> str:
    m = res["meta"]
    L = [f"# Pose-mapping tables ({'QUICK smoke run, numbers meaningless' if m['quick'] else 'full run'})", "",
         f"commit {m['commit']}, {m['machine']}, {m['cpu_count']} CPUs, jax {m['jax']}; {m['n_vectors_per_set']} "
         f"vectors per LfD/LfDr set, {m['train_steps']} steps x batch {m['batch']} per network, net "
         f"{m['net']['n_layers']}x{m['net']['hidden']} LSTM / {m['net']['n_steps']} steps; "
         f"{m['n_test_traj']} held-out rallies.", "",
         "## Recorded-label quality (end effector of the recorded joints vs the tracked hand)", "",
         "| set | pos Eq.12 (m) | mean dist (m) | quat Eq.13 | mean θ Eq.14 (rad) | hidden | IK > 1 cm | "
         "traj. with a joint jump > 0.5 rad |", "|---|---|---|---|---|---|---|---|"]
    for k, v in res["data_quality"].items():
        L.append(f"| {k} | {v['pos']:.4f} | {v['pos_mean']:.4f} | {v['quat']:.4f} | {v['angle_mean']:.4f} | "
                 f"{v['hidden_fraction']:.3f} | {v['ik_fail_fraction_1cm']:.3f} | "
                 f"{v.get('jump_traj_fraction_0.5rad', float('nan')):.3f} |")
    L += ["", "## Table 1: training error (mean absolute, rad; wv in m)", "", "| component | error |", "|---|---|"]
    for k, v in res["table1_mean"].items():
        L.append(f"| {k} | {v:.3g} |")
    L += ["", "## Table 2: held-out error of Baxter's end effector vs the human hand (hybrid-trained)", "",
          "| architecture | pos Eq.12 (m) | mean dist (m) | quat Eq.13 | mean θ Eq.14 (rad) | joint MAE vs IK (rad) |",
          "|---|---|---|---|---|---|"]
    for k in ("single_ann", "single_rnn", "A", "B", "ik_reference"):
        v = res["table2"][k]
        lab = ARCH_LABELS.get(k, "IK retargeting (label floor)")
        L.append(f"| {lab} | {v['pos']:.4f} | {v['pos_mean']:.4f} | {v['quat']:.4f} | {v['angle_mean']:.4f} | "
                 f"{v.get('joint_mae_vs_ik', float('nan')):.4f} |")
    L += ["", "## Table 3: one 3.4 s forehand, streamed at 40 Hz through a joint servo (tau 0.05 s)", "",
          "| | St (s) | Et (s) | Tt (s) | Td (m) |", "|---|---|---|---|---|"]
    for k, v in res["table3"].items():
        L.append(f"| {k} | {v['St']:.3f} | {v['Et']:.3f} | {v['Tt']:.3f} | {v['Td']:.4f} |")
    L += ["", "Streaming latency per sample (jitted, this machine): " +
          ", ".join(f"{ARCH_LABELS[k]} {1e3 * v:.2f} ms" for k, v in res["stream_latency_s"].items()), "",
          "## Table 4: architecture A trained on LfD vs hybrid data", "",
          "| training data | pos Eq.12 (m) | quat Eq.13 | mean θ Eq.14 (rad) |", "|---|---|---|---|"]
    for k, v in res["table4"].items():
        L.append(f"| {k} | {v['pos']:.4f} | {v['quat']:.4f} | {v['angle_mean']:.4f} |")
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    sys.exit(main())
