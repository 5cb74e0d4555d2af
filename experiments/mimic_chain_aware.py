"""Chain-aware training of architecture A (beyond the paper): lower components trained on upstream predictions.

The paper (Sec. 4.2) trains every component of architecture A on labels computed from the recorded joints: the
arm-RNN on J(θ) and wrist-RNN1 on (wv(θ), θ1..θ4). At run time they get the wv-RNN's and arm-RNN's predictions
instead, and ``experiments/mimic_chain_ablation.py`` shows that this mismatch is where A loses its orientation
accuracy (wrist-RNN1 alone is at the label floor, in the chain it is not). Here the arm-RNN is re-trained on
J = P_R − wv_pred (the trained wv-RNN's output on the training set) and then wrist-RNN1 on (wv_pred, the new
arm-RNN's θ1..θ4 prediction), same sizes and optimiser settings as the tables run; the wv-RNN is kept.

    python experiments/mimic_chain_aware.py [--steps 4000] [--batch 32]

Reads the pair cache and checkpoints that ``experiments/mimic_tables.py`` wrote (``runs/mimic/``), writes
``experiments/results/mimic_chain_aware.json`` and the checkpoint ``runs/mimic/full/A_chain``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import robots
from jaxho.mimic import networks, train
from jaxho.mimic.demo import score

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mimic_tables import ROOT, RESULTS, cached_pairs, predict_all  # noqa: E402


def run_component(m: networks.Mapping, name: str, feats: jax.Array, chunk: int = 16) -> jax.Array:
    """A component of ``m`` over whole trajectories feats (n, T, d) → (n, T, o), in chunks of trajectories."""
    c = m.cfg(name)
    f = jax.jit(lambda p, x: jax.vmap(lambda xi: networks.apply(c, p, networks.windows(xi, c.n_steps)))(x))
    return jnp.concatenate([f(m.nets[name], feats[i:i + chunk]) for i in range(0, feats.shape[0], chunk)], 0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help="pair cache (default: the one named in mimic_tables.json)")
    ap.add_argument("--checkpoints", default=str(ROOT / "runs" / "mimic" / "full"))
    ap.add_argument("--steps", type=int, default=None, help="training steps (default: the tables run's)")
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    tables = json.loads((RESULTS / "mimic_tables.json").read_text())
    meta = tables["meta"]
    data = Path(a.data or meta["timings_s"]["data_from_cache"])
    if not data.exists():
        raise FileNotFoundError(f"--data: {data} not found; run experiments/mimic_tables.py first")
    robot = robots.load("baxter")
    z = np.load(data)
    hyb, test = cached_pairs(z, "hyb"), cached_pairs(z, "test")
    base = train.load_mapping(Path(a.checkpoints) / "A")
    tcfg = train.TrainConfig(n_steps=a.steps or meta["train_steps"], batch=a.batch or meta["batch"],
                             log_every=250)
    k_arm, k_wrist = jax.random.split(jax.random.PRNGKey(a.seed))
    t0 = time.perf_counter()

    # stage 1: arm-RNN on J from the wv-RNN's predictions
    wv_p = run_component(base, "wv", networks.component_inputs("wv", hyb.x))
    J_p = networks.component_inputs("arm", hyb.x, wv=wv_p)
    print(f"wv-RNN on the training set: mean |wv error| {float(jnp.mean(jnp.linalg.norm(wv_p - train.fk_labels(robot, hyb.theta)[0], axis=-1))):.4f} m", flush=True)
    (arm_params,), arm_info = train.train_stack(k_arm, [base.cfg("arm")], [(J_p, hyb.theta[..., :4])], tcfg, verbose=True)
    # stage 2: wrist-RNN1 on (wv_pred, the new arm-RNN's prediction)
    chain1 = networks.Mapping(nets={**base.nets, "arm": arm_params}, arch="A", cfgs=base.cfgs)
    arm_p = run_component(chain1, "arm", J_p)
    (wrist_params,), wrist_info = train.train_stack(
        k_wrist, [base.cfg("wrist1")], [(networks.component_inputs("wrist1", hyb.x, wv=wv_p, theta_arm=arm_p),
                                         hyb.theta[..., 4:])], tcfg, verbose=True)
    chain = networks.Mapping(nets={**base.nets, "arm": arm_params, "wrist1": wrist_params}, arch="A", cfgs=base.cfgs)
    train_s = time.perf_counter() - t0
    train.save_mapping(Path(a.checkpoints) / "A_chain", chain, extra={"data": "hybrid", "chain_aware": True,
                                                                      "steps": tcfg.n_steps})

    res = {"meta": {"data": str(data), "steps": tcfg.n_steps, "batch": tcfg.batch, "seed": a.seed,
                    "train_s": round(train_s, 1), "machine": meta["machine"], "jax": jax.__version__},
           "train_mae": {"arm": [float(v) for v in arm_info["train_mae"][0]],
                         "wrist1": [float(v) for v in wrist_info["train_mae"][0]]},
           "table2": {}}
    for name, m in (("A", base), ("A_chain", chain)):
        res["table2"][name] = score(robot, predict_all(m, test.x), test.hand_pos, test.hand_quat)
    for name in ("single_rnn", "single_ann", "B"):
        res["table2"][name] = {k: tables["table2"][name][k] for k in ("pos", "quat", "angle_mean")}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "mimic_chain_aware.json").write_text(json.dumps(res, indent=1) + "\n")
    print("| mapping | position error Eq. 12 (m) | quaternion error Eq. 13 | mean angle (rad) |")
    print("|---|---|---|---|")
    for name, r in res["table2"].items():
        print(f"| {name} | {r['pos']:.3f} | {r['quat']:.3f} | {r['angle_mean']:.3f} |")
    print(f"training {train_s:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
