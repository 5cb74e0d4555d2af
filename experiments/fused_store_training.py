"""Does the fused LSTM kernel's bf16 storage train as well as float32 storage? (issue 5, GPU training)

    python experiments/fused_store_training.py --batch 4096 --steps 400     # on a GPU
    python experiments/fused_store_training.py --batch 32 --steps 20        # CPU smoke test (Pallas interpreter)

With bf16 matmuls the fused kernel (``jaxho.models.lstm_fused``) stores its input projections, gates and cell
states in bf16 by default. This trains the Fig. 2 LSTM of ``bench_train.py`` (Dense 256 → 3 × LSTM 256 →
MLP → 84, Eq. 14 loss over masked prefixes, Adam 1e-3) on a learnable sequence task three times — the fused
kernel with bf16 storage (the default), with float32 storage, and the XLA scan (layer after layer, bf16
matmuls) — from the same initial parameters on the same batches, and compares the loss curves. Task: smooth
random 12-d walks; the 84 targets are a fixed random nonlinear map of the walk's last sample and its mean, so a
prefix predicts them only partly and the loss falls over hundreds of steps.
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

import jaxho  # noqa: F401  (XLA flags before jax)

ROOT = Path(__file__).resolve().parents[1]
D_IN, N_OUT, T = 12, 84, 45
VARIANTS = ("fused_bf16_store", "fused_f32_store", "xla_layers")


def batches(B: int, n: int, seed: int = 0) -> list[dict]:
    """``n`` batches of B smooth 12-d walks with targets from one fixed random map."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(D_IN, N_OUT)) / np.sqrt(D_IN)
    C = rng.normal(size=(D_IN, N_OUT)) / np.sqrt(D_IN)
    out = []
    for _ in range(n):
        lengths = rng.integers(T // 3, T + 1, B)
        mask = np.arange(T)[None] < lengths[:, None]
        x = np.cumsum(rng.normal(size=(B, T, D_IN)) * 0.3, axis=1)
        x = x * mask[..., None]
        x_end = x[np.arange(B), lengths - 1]
        x_mean = x.sum(1) / lengths[:, None]
        y = np.tanh(x_end @ A) + 0.5 * np.sin(x_mean @ C)
        gamma = 1.0 / (1.0 + np.exp(-(np.arange(T)[None] - lengths[:, None] / 3) / 3.0))
        out.append({"x": x.astype(np.float32), "y": y.astype(np.float32), "mask": mask,
                    "gamma": (gamma * mask).astype(np.float32)})
    return out


def run(variant: str, data: list[dict], steps: int, log_every: int) -> dict:
    import jax
    import optax

    from jaxho import models, train
    from jaxho.models import lstm_fused

    cfg = {"kind": "lstm", "n_in": D_IN, "n_out": N_OUT, "hidden": 256, "n_layers": 3,
           "matmul_dtype": "bfloat16", "fused": variant.startswith("fused"), "wavefront": False}
    model = models.build(cfg)
    opt = optax.adam(1e-3)
    step = train.make_train_step(model, opt)
    state = train.init_state(model, opt, jax.random.key(0), D_IN)  # the same initial parameters for all
    dev = [train.shard_batch(b, step.mesh) for b in data]
    kernel = lstm_fused.lstm_layer_fused
    if variant == "fused_f32_store":  # the layers look the kernel up when traced
        lstm_fused.lstm_layer_fused = functools.partial(kernel, store="float32")
    losses, t0 = [], time.perf_counter()
    try:
        for i in range(steps):
            state, m = step.jitted(state, dev[i % len(dev)])
            losses.append(float(m["loss"]))
            if i == 0:
                lstm_fused.lstm_layer_fused = kernel
                t_first = time.perf_counter() - t0
            if (i + 1) % log_every == 0 or i + 1 == steps:
                print(f"{variant:18s} step {i + 1:5d}/{steps}  loss {losses[-1]:.5f}", file=sys.stderr, flush=True)
    finally:
        lstm_fused.lstm_layer_fused = kernel
    if not np.all(np.isfinite(losses)):
        raise SystemExit(f"{variant}: non-finite loss")
    tail = max(1, steps // 8)
    return {"losses": losses, "first_step_s": t_first, "total_s": time.perf_counter() - t0,
            "final_mean": float(np.mean(losses[-tail:])), "tail_steps": tail}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--n-batches", type=int, default=16, help="distinct batches, cycled")
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "fused_store_training.json"))
    args = p.parse_args(argv)
    if args.batch < 1 or args.steps < 1 or args.n_batches < 1:
        raise SystemExit("--batch, --steps and --n-batches must be ≥ 1")
    import jax

    data = batches(args.batch, args.n_batches)
    res = {"machine": {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(),
                       "jax": jax.__version__, "platform": platform.platform()},
           "args": vars(args), "runs": {}}
    for v in VARIANTS:
        res["runs"][v] = run(v, data, args.steps, args.log_every)
    ref = res["runs"]["fused_f32_store"]["final_mean"]
    for v, r in res["runs"].items():
        r["final_vs_f32_store"] = r["final_mean"] / ref
        print(f"{v:18s} loss over the last {r['tail_steps']} steps {r['final_mean']:.5f} "
              f"({r['final_vs_f32_store']:.4f}x float32 storage), first step {r['first_step_s']:.1f} s, "
              f"all {r['total_s']:.1f} s")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    print("->", args.out)
    return res


if __name__ == "__main__":
    main()
