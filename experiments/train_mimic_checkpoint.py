"""Train the shipped pose-mapping checkpoint ``checkpoints/mimic_baxter_A`` (architecture A, hybrid data).

    python experiments/train_mimic_checkpoint.py                 # as shipped (~6 min on one CPU core)
    python experiments/train_mimic_checkpoint.py --quick --out /tmp/mimic_quick   # a smoke run

The same pipeline as ``experiments/mimic_tables.py`` at the paper's data size (LfD and LfDr sets of ~55,000
vectors each, the hybrid set half of each), but only architecture A's three components (wv-RNN, arm-RNN,
wrist-RNN1) and at 3 x 64 LSTMs instead of the paper's 5 x 101: the smaller networks scored the same on the
held-out rallies there (Eq. 12: 0.085 vs 0.089 m) and keep the checkpoint at 1 MB. Held-out clean rallies by
new demonstrators score the result (Eqs. 12-14); the numbers go into the checkpoint's ``mapping.json`` ("extra").
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags before JAX initialises)
import jax

from jaxho import robots
from jaxho.mimic import demos, networks, train
from jaxho.mimic.demo import score

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny data and training (smoke run)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--n-vectors", type=int, default=55_000, help="vectors per LfD / LfDr set")
    ap.add_argument("--n-test", type=int, default=8, help="held-out clean rallies")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "checkpoints" / "mimic_baxter_A"))
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.n_vectors, args.n_test, args.hidden, args.layers = 100, 8 * 240, 2, 16, 2
    ccfg = demos.CollectConfig(n_vectors=args.n_vectors, traj_len=240 if args.quick else 320,
                               chunk=8 if args.quick else 32)
    tcfg = train.TrainConfig(n_steps=args.steps, batch=args.batch, log_every=max(1, min(250, args.steps)))
    robot = robots.load("baxter")
    k_lfd, k_lfdr, k_hyb, k_test, k_train = jax.random.split(jax.random.PRNGKey(args.seed), 5)
    t0 = time.perf_counter()
    lfd = demos.collect(k_lfd, robot, ccfg, "lfd")
    lfdr = demos.collect(k_lfdr, robot, ccfg, "lfdr")
    hyb = demos.hybrid(k_hyb, lfd, lfdr)
    test = demos.collect(k_test, robot, ccfg, "clean", n=args.n_test)
    jax.block_until_ready(test.x)
    t_data = time.perf_counter() - t0
    print(f"data: hybrid {hyb.n_vectors} vectors, test {test.n_vectors}; {t_data:.0f} s", flush=True)

    over = dict(hidden=args.hidden, n_layers=args.layers)
    jobs = {n: (n, hyb) for n in networks.ARCHS["A"]}
    t0 = time.perf_counter()
    params, cfgs, infos = train.train_components(k_train, robot, jobs, tcfg, net_overrides=over, verbose=True)
    t_train = time.perf_counter() - t0
    m = networks.Mapping(nets={n: params[n] for n in jobs}, arch="A", cfgs=tuple((n, cfgs[n]) for n in jobs))

    th = jax.jit(jax.vmap(networks.predict, (None, 0)))(m, test.x)
    held_out = score(robot, th, test.hand_pos, test.hand_quat)
    floor = score(robot, test.theta, test.hand_pos, test.hand_quat)
    extra = {"data": "hybrid", "n_vectors_per_set": args.n_vectors, "steps": args.steps, "batch": args.batch,
             "seed": args.seed, "train_seconds": round(t_train, 1), "data_seconds": round(t_data, 1),
             "held_out": {"n_rallies": args.n_test, "mapping": held_out, "ik_labels": floor},
             "train_mae": {n: [float(v) for v in infos[n]["train_mae"]] for n in jobs}}
    extra = json.loads(json.dumps(extra, default=float))
    path = train.save_mapping(args.out, m, extra=extra, portable=True)
    print(json.dumps(extra["held_out"], indent=1))
    print(f"saved {path} (train {t_train:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
