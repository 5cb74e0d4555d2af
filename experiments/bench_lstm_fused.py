"""One LSTM layer, forward + backward, on a GPU: the fused Pallas kernel (``jaxho.models.lstm_fused``) at several
tile sizes against the XLA scan of ``lstm_layer`` (hoisted schedule) and PyTorch's cuDNN LSTM, interleaved.

    python experiments/bench_lstm_fused.py --batch 4096 --configs 16x64x4 32x64x4 --out results.json

First checks the kernel against ``lstm_layer`` on the device (values and all six gradients, f32 and bf16).
A config ``BxHxW`` is block_b × block_h × num_warps (W 0: the default tiles' warps); ``BxHxWxSxU`` also sets the
kernels' software-pipelining depth S (``lstm_fused.NUM_STAGES``) and the time steps per loop iteration U
(``lstm_fused.TIME_UNROLL``). Failing configs are recorded with
their error and skipped. Medians over ``--rounds`` interleaved rounds; compile time kept apart.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, nargs="+", default=[4096])
    p.add_argument("--steps", type=int, default=45)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--configs", nargs="+", default=["16x64x4", "32x64x4", "32x64x8", "64x64x8", "16x128x8"])
    p.add_argument("--dtypes", nargs="+", default=["bf16"], choices=["bf16", "f32"])
    p.add_argument("--stores", nargs="+", default=["auto"], choices=["auto", "float32"],
                   help="storage of the kernel's gates and input projections (auto: the matmul dtype)")
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--no-torch", action="store_true")
    p.add_argument("--no-check", action="store_true", help="skip the correctness check on the device")
    p.add_argument("--interpret", action="store_true", help="Pallas interpreter (CPU smoke test; slow)")
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_lstm_fused.json"))
    return p.parse_args(argv)


def main(argv=None):
    args = parse(argv)
    import jax
    import jax.numpy as jnp

    from jaxho.models import lstm_fused as LF
    from jaxho.models.lstm import lstm_layer
    from jaxho.models.lstm_fused import lstm_layer_fused

    H, T = args.hidden, args.steps
    out = {"machine": {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(),
                       "jax": jax.__version__, "platform": platform.platform()},
           "args": vars(args), "check": {}, "timings": {}, "errors": {}}

    def inputs(B, seed=0):
        k = jax.random.split(jax.random.key(seed), 7)
        s = 1.0 / np.sqrt(H)
        return (jax.random.normal(k[0], (H, 4 * H)) * s, jax.random.normal(k[1], (H, 4 * H)) * s,
                jax.random.normal(k[2], (4 * H,)) * 0.1, jax.random.normal(k[3], (T, B, H)),
                jnp.zeros((B, H)), jnp.zeros((B, H))), jax.random.normal(k[4], (T, B, H))

    def grad_fn(layer):
        def loss(args_, ct):
            return jnp.sum(layer(*args_) * ct)
        return jax.jit(jax.value_and_grad(loss))

    # --- correctness on the device ---
    a, ct = inputs(200, seed=1)
    checks = (("f32", None, None), ("bf16", "bfloat16", None), ("bf16_store_float32", "bfloat16", "float32"))
    for mm_name, mm, st in () if args.no_check else checks:
        ref = grad_fn(lambda *x: lstm_layer(*x, 1, mm, True))(a, ct)
        try:  # default tiles
            got = grad_fn(lambda *x: lstm_layer_fused(*x, mm, interpret=args.interpret, store=st))(a, ct)
            rel = [float(jnp.max(jnp.abs(g - r)) / (jnp.max(jnp.abs(r)) + 1e-30))
                   for g, r in zip(jax.tree.leaves(got[1]), jax.tree.leaves(ref[1]))]
            out["check"][mm_name] = {"loss_ref": float(ref[0]), "loss_fused": float(got[0]), "grad_rel_err": rel}
        except Exception as e:  # noqa: BLE001 - recorded, the sweep goes on
            out["check"][mm_name] = {"error": f"{type(e).__name__}: {e}"[:2000]}
        print("check", mm_name, out["check"][mm_name], flush=True)

    for B in args.batch:
        a, ct = inputs(B)
        for dname in args.dtypes:
            mm = "bfloat16" if dname == "bf16" else None
            runs = {"xla_hoist_u5": grad_fn(lambda *x: lstm_layer(*x, 5, mm, True))}
            knobs = {}  # run name -> (NUM_STAGES, TIME_UNROLL), set while it compiles (read at trace time)
            for c in args.configs:
                bb, bh, nw, *rest = (int(v) for v in c.split("x"))
                stages, unroll = (rest + [LF.NUM_STAGES, LF.TIME_UNROLL][len(rest):])[:2]
                for store in args.stores:
                    st = None if store == "auto" else store
                    name = f"fused_{c}" + ("" if store == "auto" else f"_store_{store}")
                    knobs[name] = (stages, unroll)
                    runs[name] = grad_fn(lambda *x, bb=bb, bh=bh, nw=nw, st=st:
                                         lstm_layer_fused(*x, mm, bb, bh, nw or None, args.interpret, st))
            fns = {}
            for name, f in runs.items():
                key = f"B{B}_{dname}_{name}"
                saved = LF.NUM_STAGES, LF.TIME_UNROLL
                LF.NUM_STAGES, LF.TIME_UNROLL = knobs.get(name, saved)
                try:
                    t0 = time.perf_counter()
                    jax.block_until_ready(f(a, ct))
                    out["timings"].setdefault(key, {})["compile_s"] = time.perf_counter() - t0
                    fns[key] = f
                    print(f"compiled {key} in {out['timings'][key]['compile_s']:.1f} s", flush=True)
                except Exception as e:  # noqa: BLE001
                    out["errors"][key] = traceback.format_exc()[-3000:]
                    print("FAILED", key, type(e).__name__, str(e)[:300], flush=True)
                finally:
                    LF.NUM_STAGES, LF.TIME_UNROLL = saved
            if not args.no_torch:
                fns.update(torch_fns(B, T, H, dname))
            times = {k: [] for k in fns}
            for _ in range(args.rounds):
                for k, f in fns.items():
                    t0 = time.perf_counter()
                    if k.endswith("_torch_cudnn"):
                        f()
                    else:
                        jax.block_until_ready(f(a, ct))
                    times[k].append(time.perf_counter() - t0)
            for k, v in times.items():
                out["timings"].setdefault(k, {})["median_ms"] = 1e3 * float(np.median(v))
                print(f"{k:40s} {1e3 * np.median(v):8.2f} ms", flush=True)
            write(args.out, out)  # after every batch and dtype: a run cut short keeps what it measured
    print("wrote", args.out)


def write(path, out: dict) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(out, indent=1))


def torch_fns(B, T, H, dname):
    try:
        import torch
    except ImportError:
        return {}
    if not torch.cuda.is_available():
        return {}
    dev = torch.device("cuda")
    lstm = torch.nn.LSTM(H, H, num_layers=1).to(dev)
    x = torch.randn(T, B, H, device=dev, requires_grad=True)
    ct = torch.randn(T, B, H, device=dev)

    def run():
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=dname == "bf16"):
            y, _ = lstm(x)
            loss = (y.float() * ct).sum()
        loss.backward()
        torch.cuda.synchronize()

    run()
    return {f"B{B}_{dname}_torch_cudnn": run}


if __name__ == "__main__":
    main()
