#!/usr/bin/env python3
"""Plot a few synthetic handover motions (and real ones with ``--data PATH``) to PNG.

    python experiments/plot_data.py                       # experiments/results/data_synthetic.png
    python experiments/plot_data.py --data ../shared/data/dynamic_handover/handovers_dev.npz
                                                          # + experiments/results/data_real.png

Synthetic panels (robot frame): top view and side view of the tracked hand points (dots; NaN dropouts are
gaps) over the noise-free paths (lines), the final hands, the D_a goal of the receiving trajectory and the
decoded DMP rollout from the robot's initial absolute position; tracked hand speed over time.
Real panels (world frame of the ZED recordings, 15 Hz task input): the giver's two hands up to the handover
frame and the handover point.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags before JAX starts)
import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import sys  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import at_least  # noqa: E402
from jaxho import dmp  # noqa: E402
from jaxho.data import synthetic, targets  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
HANDS = (1, 3)  # left hand, right hand in LANDMARK_ORDER


def plot_synthetic(out: Path, n: int, seed: int) -> None:
    cfg = synthetic.SceneConfig()
    ds = synthetic.generate(jax.random.key(seed), cfg, n)
    tcfg = targets.TargetConfig()
    tg = targets.from_dataset(tcfg, ds, "absolute")
    dec = targets.decode_absolute(tg.values)
    noisy = np.asarray(ds.robot_landmarks()).reshape(n, cfg.max_len, 4, 3)
    clean = np.asarray(ds.clean).reshape(n, cfg.max_len, 4, 3)
    L = np.asarray(ds.lengths)

    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    colors = plt.cm.tab10(np.arange(n) % 10)
    for j in range(n):
        c = colors[j]
        for h, marker in zip(HANDS, ("o", "s")):
            axes[0].plot(clean[j, : L[j], h, 0], clean[j, : L[j], h, 1], "-", color=c, lw=1)
            axes[0].plot(noisy[j, : L[j], h, 0], noisy[j, : L[j], h, 1], marker, color=c, ms=2.5, alpha=0.6)
            axes[1].plot(clean[j, : L[j], h, 0], clean[j, : L[j], h, 2], "-", color=c, lw=1)
            axes[1].plot(noisy[j, : L[j], h, 0], noisy[j, : L[j], h, 2], marker, color=c, ms=2.5, alpha=0.6)
            v = np.linalg.norm(np.diff(noisy[j, : L[j], h], axis=0), axis=-1) * cfg.capture_hz
            axes[2].plot(np.arange(1, L[j]) / cfg.capture_hz, v, "-" if h == 1 else "--", color=c, lw=1)
        fh = np.asarray(ds.final_hands[j])
        axes[0].plot(fh[:, 0], fh[:, 1], "k-", lw=2)
        p = dmp.PositionDMP(start=dec.dmp.start[j], goal=dec.dmp.goal[j], tau=dec.dmp.tau[j],
                            weights=dec.dmp.weights[j])
        y = np.asarray(dmp.rollout_position(tcfg.dmp, p, float(p.tau) / 50, 50))
        for ax, k in ((axes[0], 1), (axes[1], 2)):
            ax.plot(y[:, 0], y[:, k], ":", color=c, lw=1.5)
            ax.plot(*np.asarray(dec.dmp.goal[j])[[0, k]], "*", color=c, ms=12, mec="k")
    for ax, k in ((axes[0], 1), (axes[1], 2)):
        ax.plot(targets.ROBOT_INIT.abs_pos[0], targets.ROBOT_INIT.abs_pos[k], "kP", ms=10, label="robot initial y_a")
        ax.set_xlabel("x (m, toward the giver)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y (m)")
    axes[0].set_title("top view: hands (clean lines, tracked dots), D_a goal (*) and DMP (dotted)")
    axes[1].set_ylabel("z (m)")
    axes[1].axhline(0.75, color="0.5", lw=3, alpha=0.4)
    axes[1].set_title("side view (grey: table top)")
    axes[1].legend(loc="lower right", fontsize=8)
    axes[2].set_xlabel("time since start signal (s)")
    axes[2].set_ylabel("tracked hand speed (m/s)")
    axes[2].set_title("hand speed (solid: left, dashed: right)")
    axes[2].grid(alpha=0.3)
    fig.suptitle(f"{n} synthetic bimanual handovers (seed {seed}, 15 Hz, robot frame)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print("wrote", out)


def plot_real(path: str, out: Path, n: int) -> None:
    from jaxho.data import real

    task = real.load_task(path)
    idx = np.linspace(0, len(task) - 1, n).astype(int)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    colors = plt.cm.tab10(np.arange(n) % 10)
    for c, i in zip(colors, idx):
        x = np.asarray(task.inputs[i]).reshape(-1, 4, 3)
        for h, ls in zip(HANDS, ("-", "--")):
            axes[0].plot(x[:, h, 0], x[:, h, 1], ls, color=c, lw=1)
            axes[1].plot(x[:, h, 0], x[:, h, 2], ls, color=c, lw=1)
        t = task.targets[i]
        axes[0].plot(t[0], t[1], "*", color=c, ms=12, mec="k")
        axes[1].plot(t[0], t[2], "*", color=c, ms=12, mec="k")
    for ax, lab in zip(axes, ("y (m)", "z (m)")):
        ax.set_xlabel("x (m)")
        ax.set_ylabel(lab)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].set_title("top view: giver hands (solid: keypoint 8, dashed: 15), handover point (*)")
    axes[1].set_title("side view")
    fig.suptitle(f"{n} real handovers of {len(task)} ({Path(path).name}, 15 Hz task input, world frame)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print("wrote", out)
    print_real_geometry(task)


def print_real_geometry(task) -> None:
    """Which way the scene's motions go (world frame), over every motion: the spread of the handover point per
    axis, where the two hands start and how the handing hand (keypoint 15) gets from its start to the point."""
    first = np.stack([np.asarray(x[0]) for x in task.inputs]).reshape(-1, 4, 3)
    y = np.asarray(task.targets)
    left, right = (first[:, h] for h in HANDS)
    for name, v in (("handover point", y), ("right hand (15) at the start", right),
                    ("right - left hand at the start", right - left), ("handover point - right hand start", y - right)):
        print(f"  {name:34s} mean {np.round(v.mean(0), 3)} m, std {np.round(v.std(0), 3)} m (x, y, z)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=at_least(1), default=6, help="motions to draw")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default=None, help="real data: handovers_dev.npz or a folder of pickles")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    if args.data and not Path(args.data).exists():
        ap.error(f"--data: no such file or folder: {args.data}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot_synthetic(out / "data_synthetic.png", args.n, args.seed)
    if args.data:
        plot_real(args.data, out / "data_real.png", args.n)


if __name__ == "__main__":
    main()
