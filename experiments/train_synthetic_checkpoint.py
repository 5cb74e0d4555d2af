"""Train the absolute/relative (D_a, m = 84) LSTM on synthetic handovers and ship it as a small checkpoint.

    python experiments/train_synthetic_checkpoint.py                  # default: hidden 128, 1151 motions
    python experiments/train_synthetic_checkpoint.py --quick --out /tmp/ck   # seconds-scale smoke run

Writes ``checkpoints/synthetic_absrel_lstm/`` (params.msgpack + config.json with the model config, the input and
target standardisation statistics and the TargetConfig; see :mod:`jaxho.synthetic_predictor`), loadable with
``jaxho.synthetic_predictor.load_synthetic_predictor(path)`` without the training run. The run directory
(orbax checkpoints, metrics.jsonl) goes to ``experiments/results/tmp_train_synthetic/`` (git-ignored).

The training itself is :func:`jaxho.synthetic_train.train_predictor` (also ``jaxho train --synthetic N``); this script
adds the dataset cache. :func:`synthetic_data` and the re-exported :func:`training_arrays` are shared with
``fig3_prediction_errors.py``.
Generated datasets are cached as ``experiments/results/tmp_synth_<n>_<seed>.npz`` (git-ignored).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_info  # noqa: E402

from jaxho import synthetic_train  # noqa: E402
from jaxho.data import synthetic  # noqa: E402
from jaxho.synthetic_predictor import DEFAULT_PATH, load_synthetic_predictor  # noqa: E402
from jaxho.synthetic_train import fit_arrays, split_masks, training_arrays  # noqa: E402, F401  (used by fig3, rollout_loss)

RESULTS = Path(__file__).resolve().parent / "results"
_FIELDS = ("landmarks", "lengths", "R", "t", "clean", "lost", "glitch", "final_hands", "beta", "box_width",
           "duration", "onset")


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def synthetic_data(n: int, seed: int, cache: bool = True) -> synthetic.HandoverDataset:
    """``synthetic.generate(key(seed), SceneConfig(), n)``, cached on disk (numpy arrays, float32)."""
    f = RESULTS / f"tmp_synth_{n}_{seed}.npz"
    if cache and f.is_file():
        z = np.load(f)
        return synthetic.HandoverDataset(**{k: jnp.asarray(z[k]) for k in _FIELDS}, rate_hz=float(z["rate_hz"]))
    t0 = time.perf_counter()
    log(f"generating {n} synthetic motions (seed {seed}) ...")
    ds = synthetic.generate(jax.random.key(seed), synthetic.SceneConfig(), n)
    jax.block_until_ready(ds.landmarks)
    log(f"  generated in {time.perf_counter() - t0:.1f} s")
    if cache:
        RESULTS.mkdir(parents=True, exist_ok=True)
        np.savez(f, **{k: np.asarray(getattr(ds, k)) for k in _FIELDS}, rate_hz=ds.rate_hz)
    return ds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1151, help="synthetic motions (train + val)")
    ap.add_argument("--hidden", type=int, default=128, help="LSTM width (the paper: 256)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--val-frac", type=float, default=0.15)
    ap.add_argument("--dropout", type=float, default=0.0)
    ap.add_argument("--alpha-g", type=float, default=1.0, help="Eq. 14 weight of the goal outputs")
    ap.add_argument("--alpha-s", type=float, default=1.0, help="Eq. 14 weight of the beta and s outputs")
    ap.add_argument("--weight-decay", type=float, default=0.0)
    ap.add_argument("--out", type=Path, default=DEFAULT_PATH)
    ap.add_argument("--quick", action="store_true", help="tiny run (n 64, hidden 16, 30 steps)")
    a = ap.parse_args(argv)
    if a.quick:
        a.n, a.hidden, a.steps, a.batch = 64, 16, 30, 16
    ds = synthetic_data(a.n, a.data_seed)
    recipe = synthetic_train.Recipe(hidden=a.hidden, steps=a.steps, batch=a.batch, lr=a.lr, weight_decay=a.weight_decay,
                                    dropout=a.dropout, seed=a.seed, data_seed=a.data_seed, val_fraction=a.val_frac,
                                    alpha_g=a.alpha_g, alpha_s=a.alpha_s)
    run_dir = RESULTS / ("tmp_train_synthetic_quick" if a.quick else "tmp_train_synthetic")
    shutil.rmtree(run_dir, ignore_errors=True)  # a fresh run each time (our own scratch directory)
    machine = {k: v for k, v in machine_info().items() if k in ("cpu_model", "cpu_count", "jax", "backend", "commit")}
    out, record = synthetic_train.train_predictor(ds, recipe, a.out, run_dir, log, progress=True,
                                                  notes={"scene_config": "SceneConfig() defaults", "machine": machine})
    pred = load_synthetic_predictor(out)  # round trip
    size = sum(f.stat().st_size for f in out.iterdir())
    log(f"wrote {out} ({size / 1e6:.2f} MB, {pred.config['n_params']} parameters), val loss "
        f"{record['val_loss']}, {record['wall_s']:.0f} s")
    print(json.dumps({"out": str(out), "val_loss": record["val_loss"], "loss": record["final_loss"],
                      "wall_s": record["wall_s"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
