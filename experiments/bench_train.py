"""Training-step and streaming-inference benchmark: jaxho's LSTM (Fig. 2 top) against the same network in PyTorch.

One run times, interleaved round by round so that both see the same machine load:

* train step (forward, backward, Adam update) at batch B × T = 45 steps, 12 inputs, 84 outputs, loss Eq. 14:
  - ``jaxho f32``        : jaxho.train.make_train_step with jaxho.models.LSTMNet (float32)
  - ``jaxho bf16-matmul``: the same with ``matmul_dtype="bfloat16"`` (bf16 operands, f32 accumulation/state)
  - ``flax nn.RNN``      : straightforward Flax (nn.RNN + nn.OptimizedLSTMCell, autodiff), for reference
  - ``torch f32``        : torch.nn.LSTM (+ the same Dense/MLP/residual), Adam; CPU: torch.set_num_threads
  - ``torch bf16-autocast``: the same under torch.autocast(bfloat16)
* streaming inference, batch 1, one sample per call with carried state: jaxho ``LSTMNet.step`` (jitted) and
  torch.nn.LSTM with (h, c) state under inference_mode.

Medians (and minima) over the timed rounds, compile/first-call time apart, ratios against torch f32.
Writes experiments/results/bench_train.json (machine, versions, git commit, load average, all samples).

    python experiments/bench_train.py                       # CPU, batch 256
    python experiments/bench_train.py --device-batch 256 4096 --rounds 20   # e.g. on a GPU (torch uses cuDNN)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import at_least  # noqa: E402

T_STEPS, D_IN, N_OUT, HIDDEN, N_LAYERS = 45, 12, 84, 256, 3


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device-batch", type=at_least(1), nargs="+", default=[256], help="batch sizes (sequences per step)")
    p.add_argument("--rounds", type=at_least(1), default=7, help="timed rounds per variant (median reported)")
    p.add_argument("--warmup", type=at_least(0), default=1, help="untimed steps after compilation")
    p.add_argument("--pipeline", type=at_least(1), default=1, metavar="K",
                   help="steps per timed sample, run back to back with one synchronisation at the end (as a training "
                        "loop that logs every K steps runs them); 1 (default): every step waits for its loss")
    p.add_argument("--threads", type=at_least(1), default=2, help="CPU threads for torch (and CPU affinity if < cores)")
    p.add_argument("--stream-samples", type=at_least(0), default=300, help="timed streaming calls")
    p.add_argument("--stream-transformer", type=int, default=0, metavar="N",
                   help="also stream the Fig. 2 transformer over N samples, cached against full passes (0: skip)")
    p.add_argument("--variants", default="jaxho_f32,jaxho_bf16,flax_rnn,torch_f32,torch_bf16",
                   help="comma-separated subset of jaxho_f32, jaxho_bf16 (bf16 matmuls), jaxho_bf16all (the whole model in "
                        "bfloat16 with bf16 matmuls, as PyTorch's autocast; parameters float32) (add _hoist or _perstep to force the "
                        "layer-after-layer LSTM schedule, _wave for the wavefront stack, _layers for layer after "
                        "layer with its per-backend schedule, _fused for the Pallas LSTM kernel; default per backend), flax_rnn, torch_f32, torch_bf16")
    p.add_argument("--unroll", type=lambda v: v if v == "auto" else int(v), default="auto",
                   help="lax.scan unroll of jaxho's LSTM: an int or auto (1 on CPU, 5 on GPU)")
    p.add_argument("--no-torch", action="store_true", help="skip PyTorch even if installed")
    p.add_argument("--omp-wait-policy", default="auto", choices=["auto", "ACTIVE", "PASSIVE", "default"],
                   help="OMP_WAIT_POLICY for torch's OpenMP threads; auto = PASSIVE when the machine is "
                        "oversubscribed (1-min load > CPUs: spinning OpenMP threads then slow torch 4x), "
                        "else libgomp's default")
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_train.json"))
    return p.parse_args(argv)


def machine_info(torch_mod) -> dict:
    import jax
    import jaxlib

    import flax
    import optax

    cpu = platform.processor()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
        mine = ["jaxho/models", "jaxho/train.py", "jaxho/checkpoint.py", "experiments/bench_train.py"]
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", *mine],
                                    cwd=ROOT, capture_output=True, text=True).stdout.strip())
    except OSError:
        commit, dirty = "unknown", None
    dev = jax.devices()[0]
    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "cpu_affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "jax_backend": jax.default_backend(),
        "jax_device": getattr(dev, "device_kind", str(dev)),
        "n_devices": jax.device_count(),
        "versions": {"jax": jax.__version__, "jaxlib": jaxlib.__version__, "flax": flax.__version__,
                     "optax": optax.__version__, "numpy": np.__version__,
                     "torch": getattr(torch_mod, "__version__", None)},
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "git_commit": commit,
        "git_dirty": dirty,
    }
    if torch_mod is not None:
        info["torch_threads"] = torch_mod.get_num_threads()
        info["torch_cuda"] = bool(torch_mod.cuda.is_available())
        if info["torch_cuda"]:
            info["torch_device"] = torch_mod.cuda.get_device_name(0)
    return info


# ----------------------------------------------------------------------------------------------------------
# Data
# ----------------------------------------------------------------------------------------------------------


def make_batch(B: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(T_STEPS // 3, T_STEPS + 1, B)
    mask = np.arange(T_STEPS)[None] < lengths[:, None]  # padded prefixes, like real batches
    gamma = (1.0 / (1.0 + np.exp(-(np.arange(T_STEPS) - T_STEPS / 3) / 3.0)))[None].repeat(B, 0)
    return {
        "x": (rng.normal(size=(B, T_STEPS, D_IN)) * mask[..., None]).astype(np.float32),
        "y": rng.normal(size=(B, N_OUT)).astype(np.float32),
        "mask": mask,
        "gamma": gamma.astype(np.float32),
    }


# ----------------------------------------------------------------------------------------------------------
# JAX variants
# ----------------------------------------------------------------------------------------------------------


def check_variant(variant: str) -> None:
    """Raise ValueError naming ``--variants`` for a name this benchmark does not know."""
    parts = variant.split("_")
    ok = variant in ("flax_rnn", "torch_f32", "torch_bf16") or (
        parts[0] == "jaxho" and len(parts) in (2, 3) and parts[1] in ("f32", "bf16", "bf16all")
        and (len(parts) == 2 or parts[2] in ("hoist", "perstep", "wave", "layers", "fused", "fused32", "fused128",
                                             "fusedold") or _knobs(parts[2]) is not None))
    if not ok:
        raise ValueError(f"--variants: unknown variant {variant!r}")


def _knobs(sched: str):
    """(NUM_STAGES, TIME_UNROLL) of the fused kernel for a schedule name ``fuseds<S>u<U>``, else None."""
    import re

    m = re.fullmatch(r"fuseds(\d+)u(\d+)", sched)
    return None if m is None else (int(m[1]), int(m[2]))


def jax_train_step(variant: str, batch: dict, unroll: int):
    """(run, compile_seconds) where run() does one timed, synchronised training step; ``variant`` as checked by
    :func:`check_variant` (``main`` checks them all before anything compiles)."""
    import jax
    import optax

    from jaxho import models, train

    opt = optax.adam(1e-3)
    # jaxho_{f32|bf16|bf16all}[_{hoist|perstep|wave|layers|fused|fused32|fused128|fusedold}]: default is per
    # backend; the last three are the fused kernel with other settings than its defaults, for side-by-sides of
    # those choices: float32 storage of its gates and input projections (the default stores them in bf16 with
    # bf16 matmuls), the 16x128x4 tiles (default at H 256: 16x256x8), and both (the defaults until 2026-12-22);
    # fuseds<S>u<U>: the default kernel with Triton pipelining depth S and U time steps per loop iteration
    patch = {"fused32": dict(store="float32"), "fused128": dict(block_h=128, num_warps=4),
             "fusedold": dict(store="float32", block_h=128, num_warps=4)}.get(variant.split("_")[-1])
    if variant.startswith("jaxho_"):
        parts = variant.split("_")
        sched = parts[2] if len(parts) == 3 else "auto"
        hoist = sched == "hoist" if sched in ("hoist", "perstep") else "auto"
        wavefront = "auto" if sched == "auto" else sched == "wave"
        cfg = {"kind": "lstm", "n_in": D_IN, "n_out": N_OUT, "hidden": HIDDEN, "n_layers": N_LAYERS,
               "unroll": unroll, "matmul_dtype": None if parts[1] == "f32" else "bfloat16", "hoist": hoist,
               "dtype": "bfloat16" if parts[1] == "bf16all" else "float32",
               "wavefront": wavefront, "fused": "auto" if sched == "auto" else sched.startswith("fused")}
        model = models.build(cfg)
        step = train.make_train_step(model, opt)
        state = train.init_state(model, opt, jax.random.key(0), D_IN)
        dev_batch = train.shard_batch(batch, step.mesh)
        jitted = step.jitted
    elif variant == "flax_rnn":
        import flax.linen as nn

        class FlaxRNN(nn.Module):  # the straightforward version: nn.RNN + OptimizedLSTMCell, autodiff
            @nn.compact
            def __call__(self, x, mask=None, deterministic=True):
                u = nn.relu(nn.Dense(HIDDEN)(x))
                h = u
                for _ in range(N_LAYERS):
                    h = nn.RNN(nn.OptimizedLSTMCell(HIDDEN))(h)
                return nn.Dense(N_OUT)(nn.relu(nn.Dense(256)(h + u)))

        model = FlaxRNN()
        step = train.make_train_step(model, opt)
        state = train.init_state(model, opt, jax.random.key(0), D_IN)
        dev_batch = train.shard_batch(batch, step.mesh)
        jitted = step.jitted
    box = {"state": state}

    def run(sync: bool = True):
        box["state"], m = jitted(box["state"], dev_batch)
        if not sync:  # queued: the next call (or a later sync) waits for it
            return m["loss"]
        jax.block_until_ready(m["loss"])
        return float(m["loss"])

    run.sync = lambda loss: float(jax.block_until_ready(loss))

    knobs = _knobs(variant.split("_")[-1])
    t0 = time.perf_counter()
    if knobs:  # read when the kernels are traced
        from jaxho.models import lstm_fused

        saved = lstm_fused.NUM_STAGES, lstm_fused.TIME_UNROLL
        lstm_fused.NUM_STAGES, lstm_fused.TIME_UNROLL = knobs
        try:
            run()
        finally:
            lstm_fused.NUM_STAGES, lstm_fused.TIME_UNROLL = saved
    elif patch:  # the layers look the kernel up when traced: trace this variant's step with those settings
        import functools

        from jaxho.models import lstm_fused

        kernel = lstm_fused.lstm_layer_fused
        lstm_fused.lstm_layer_fused = functools.partial(kernel, **patch)
        try:
            run()
        finally:
            lstm_fused.lstm_layer_fused = kernel
    else:
        run()
    return run, time.perf_counter() - t0


def jax_stream(n_samples: int):
    """Per-call seconds of LSTMNet.step at batch 1 (jitted, params as arguments, state carried), interleaved
    sample by sample with the primed form: ``step`` on a carry whose recurrent half was done ahead by
    ``LSTMNet.prime`` (latency = sample in → prediction on the host; total = that + the blocking prime that a
    real-time loop would leave to run during the gap before the next sample).

    Returns ({"full": times, "primed_latency": times, "primed_total": times}, compile seconds, max |Δy|)."""
    import jax

    from jaxho import models

    model, params = models.init({"kind": "lstm", "n_in": D_IN, "n_out": N_OUT}, jax.random.key(0))
    step = jax.jit(lambda p, c, x: model.apply(p, c, x, method=models.LSTMNet.step))
    prime = jax.jit(lambda p, c: model.apply(p, c, method=models.LSTMNet.prime))
    xs = np.random.default_rng(1).normal(size=(n_samples, 1, D_IN)).astype(np.float32)
    carry = model.init_carry(1)
    t0 = time.perf_counter()
    carry, y = step(params, carry, xs[0])
    y.block_until_ready()
    primed = jax.block_until_ready(prime(params, model.init_carry(1)))
    jax.block_until_ready(step(params, primed, xs[0]))
    compile_s = time.perf_counter() - t0
    carry, primed = model.init_carry(1), primed
    times = {"full": [], "primed_latency": [], "primed_total": []}
    max_diff = 0.0
    for x in xs:
        t = time.perf_counter()
        carry, y = step(params, carry, x)
        y_full = np.asarray(y)  # the controller needs the value on the host
        times["full"].append(time.perf_counter() - t)
        t = time.perf_counter()
        nxt, y = step(params, primed, x)
        y_primed = np.asarray(y)
        times["primed_latency"].append(time.perf_counter() - t)
        primed = jax.block_until_ready(prime(params, nxt))
        times["primed_total"].append(time.perf_counter() - t)
        max_diff = max(max_diff, float(np.abs(y_full - y_primed).max()))
    return times, compile_s, max_diff


def jax_stream_transformer(n_samples: int):
    """Per-sample seconds of the Fig. 2 transformer (d_model 256, 4 layers, 4 heads) at batch 1 over one stream
    of ``n_samples``: the key/value-cached ``transformer.stream_step`` (cache of the next power of two ≥
    n_samples) against one causal pass over the prefix so far, padded to the next power of two (≥ 16) as
    ``PredictorStream`` did before the cache — first calls (compilations) included: a real-time loop sees them.

    Returns ({"cached": times, "full_pass": times}, max |Δy|)."""
    import jax
    import jax.numpy as jnp

    from jaxho import models
    from jaxho.models import transformer

    cfg = {"kind": "transformer", "n_in": D_IN, "n_out": N_OUT, "d_model": HIDDEN, "n_layers": 4, "n_heads": 4,
           "ff_dim": 512}
    model, params = models.init(cfg, jax.random.key(0))
    bucket = lambda n: max(16, 1 << (int(n) - 1).bit_length())  # noqa: E731
    step = jax.jit(lambda p, c, x: transformer.stream_step(model, p, c, x))
    row = jax.jit(lambda p, x, i: model.apply(p, x)[0, i])
    xs = np.random.default_rng(1).normal(size=(n_samples, D_IN)).astype(np.float32)
    cache = transformer.init_cache(model, D_IN, 1, bucket(n_samples))
    times = {"cached": [], "full_pass": []}
    max_diff = 0.0
    for t in range(n_samples):
        t0 = time.perf_counter()
        cache, y = step(params, cache, jnp.asarray(xs[t : t + 1]))
        y_c = np.asarray(y)[0]
        times["cached"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        pad = np.zeros((1, bucket(t + 1), D_IN), np.float32)
        pad[0, : t + 1] = xs[: t + 1]
        y_f = np.asarray(row(params, jnp.asarray(pad), t))
        times["full_pass"].append(time.perf_counter() - t0)
        max_diff = max(max_diff, float(np.abs(y_c - y_f).max()))
    return times, max_diff


# ----------------------------------------------------------------------------------------------------------
# PyTorch variants
# ----------------------------------------------------------------------------------------------------------


def torch_net(torch):
    class TorchNet(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.embed = torch.nn.Linear(D_IN, HIDDEN)
            self.lstm = torch.nn.LSTM(HIDDEN, HIDDEN, N_LAYERS, batch_first=True)
            self.mlp = torch.nn.Sequential(torch.nn.Linear(HIDDEN, 256), torch.nn.ReLU(), torch.nn.Linear(256, N_OUT))

        def forward(self, x, state=None):
            u = torch.relu(self.embed(x))
            h, state = self.lstm(u, state)
            return self.mlp(h + u), state

    return TorchNet


def torch_train_step(torch, variant: str, batch: dict, device: str):
    net = torch_net(torch)().to(device)
    opt = torch.optim.Adam(net.parameters(), 1e-3, fused=device == "cuda")  # the fastest Adam torch has on a GPU
    b = {k: torch.from_numpy(np.asarray(v, np.float32)).to(device) for k, v in batch.items()}
    autocast = variant == "torch_bf16"
    device_sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)

    def run(sync: bool = True):
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=autocast):
            pred, _ = net(b["x"])
        err = ((pred.float() - b["y"][:, None]) ** 2).sum(-1)  # Eq. 14 with alpha = 1
        L = b["mask"].sum(-1)
        loss = ((err * b["mask"] * b["gamma"]).sum(-1) / L.clamp(min=1)).mean()
        loss.backward()
        opt.step()
        if not sync:
            return loss.detach()
        device_sync()
        return float(loss.detach())

    run.sync = lambda loss: (device_sync(), float(loss))[1]

    t0 = time.perf_counter()
    run()
    return run, time.perf_counter() - t0


def torch_stream(torch, n_samples: int, threads: int):
    """Per-call seconds of the torch net at batch 1 with carried (h, c); ``threads`` torch threads."""
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    net = torch_net(torch)().eval()
    xs = torch.from_numpy(np.random.default_rng(1).normal(size=(n_samples, 1, 1, D_IN)).astype(np.float32))
    times = []
    with torch.inference_mode():
        state = None
        t0 = time.perf_counter()
        net(xs[0], state)
        first = time.perf_counter() - t0
        for x in xs:
            t = time.perf_counter()
            y, state = net(x, state)
            y.numpy()
            times.append(time.perf_counter() - t)
    torch.set_num_threads(old)
    return times, first


# ----------------------------------------------------------------------------------------------------------


def summary(ts) -> dict:
    a = np.asarray(ts)
    return {"median_ms": float(np.median(a) * 1e3), "min_ms": float(a.min() * 1e3),
            "p90_ms": float(np.percentile(a, 90) * 1e3), "n": int(a.size)}


def main(argv=None) -> dict:
    args = parse(argv)
    if hasattr(os, "sched_setaffinity") and args.threads < len(os.sched_getaffinity(0)):
        os.sched_setaffinity(0, set(sorted(os.sched_getaffinity(0))[: args.threads]))
    load0 = os.getloadavg()
    policy = args.omp_wait_policy
    if policy == "auto":
        policy = "PASSIVE" if load0[0] > len(os.sched_getaffinity(0)) else "default"
    if policy != "default":
        os.environ["OMP_WAIT_POLICY"] = policy  # read by libgomp when torch loads
    import jaxho  # noqa: F401  (sets jaxho's XLA CPU flags before JAX starts)
    import jax

    torch = None
    if not args.no_torch:
        try:
            import torch

            torch.set_num_threads(args.threads)
        except ImportError:
            print("torch not installed: skipping the PyTorch side", file=sys.stderr)
    variants = [v for v in args.variants.split(",") if v]
    for v in variants:  # before anything compiles
        try:
            check_variant(v)
        except ValueError as e:
            raise SystemExit(f"bench_train.py: {e}") from None
    if torch is None:
        variants = [v for v in variants if not v.startswith("torch")]
    torch_device = "cuda" if torch is not None and torch.cuda.is_available() else "cpu"
    if torch is not None and torch_device == "cuda":
        torch.backends.cudnn.benchmark = True

    result = {"benchmark": "bench_train", "machine": machine_info(torch), "config": {
        "T": T_STEPS, "d_in": D_IN, "n_out": N_OUT, "hidden": HIDDEN, "n_layers": N_LAYERS, "rounds": args.rounds,
        "unroll": args.unroll, "threads": args.threads, "pipeline": args.pipeline, "torch_device": torch_device if torch else None},
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"),
        "load_avg_start": load0, "train": {}, "stream": {}}
    for B in args.device_batch:
        n_dev = jax.device_count()
        if B % n_dev:
            raise SystemExit(f"--device-batch {B} must be divisible by the number of JAX devices ({n_dev})")
        batch = make_batch(B)
        runs, res = {}, {}
        for v in variants:
            print(f"[B={B}] compiling {v} ...", file=sys.stderr, flush=True)
            try:
                if v.startswith("torch"):
                    run, first = torch_train_step(torch, v, batch, torch_device)
                else:
                    run, first = jax_train_step(v, batch, args.unroll)
                for _ in range(args.warmup):
                    run()
            except Exception as e:  # noqa: BLE001 - a variant that fails to compile is recorded, the others run
                print(f"[B={B}] {v} failed: {type(e).__name__}: {str(e)[:2000]}", file=sys.stderr, flush=True)
                result.setdefault("failed", {})[f"{B}/{v}"] = f"{type(e).__name__}: {str(e)[:4000]}"
                continue
            runs[v] = run
            res[v] = {"compile_or_first_s": first, "samples_s": [], "cpu_samples_s": []}
        for r in range(args.rounds):  # interleaved: every variant sees the same load
            for v, run in runs.items():
                t, c = time.perf_counter(), time.process_time()
                if args.pipeline == 1:
                    run()
                else:
                    for _ in range(args.pipeline - 1):
                        run(sync=False)
                    run.sync(run(sync=False))
                res[v]["samples_s"].append((time.perf_counter() - t) / args.pipeline)  # per step
                res[v]["cpu_samples_s"].append((time.process_time() - c) / args.pipeline)  # all threads of this process
            print(f"[B={B}] round {r + 1}/{args.rounds}: " + ", ".join(
                f"{v} {res[v]['samples_s'][-1] * 1e3:.0f} ms" for v in runs), file=sys.stderr, flush=True)
        base = res.get("torch_f32")
        for v in res:
            res[v].update(summary(res[v]["samples_s"]))
            res[v]["cpu_median_ms"] = float(np.median(res[v]["cpu_samples_s"]) * 1e3)
            res[v]["sequences_per_s"] = B / (res[v]["median_ms"] / 1e3)
        for v in res:
            if base:
                res[v]["speedup_vs_torch_f32"] = base["median_ms"] / res[v]["median_ms"]
                res[v]["cpu_time_ratio_vs_torch_f32"] = base["cpu_median_ms"] / res[v]["cpu_median_ms"]
            if "torch_bf16" in res:
                res[v]["speedup_vs_torch_bf16"] = res["torch_bf16"]["median_ms"] / res[v]["median_ms"]
        result["train"][str(B)] = res

    if args.stream_samples:
        times, first, diff = jax_stream(args.stream_samples)
        result["stream"]["jaxho"] = {"compile_s": first, **summary(times["full"])}
        result["stream"]["jaxho_primed_latency"] = {"max_abs_diff_vs_full": diff, **summary(times["primed_latency"])}
        result["stream"]["jaxho_primed_total"] = summary(times["primed_total"])
    if args.stream_transformer:
        times, diff = jax_stream_transformer(args.stream_transformer)
        for k, v in times.items():
            result["stream"][f"transformer_{k}"] = {**summary(v), "max_ms": float(np.max(v) * 1e3),
                                                    "total_s": float(np.sum(v)), "max_abs_diff": diff}
    if torch is not None and args.stream_samples:  # batch 1: 1 thread is torch's best (thread wake-ups dominate)
        for nt in sorted({1, args.threads}):
            times, first = torch_stream(torch, args.stream_samples, nt)
            result["stream"][f"torch_cpu_{nt}thread"] = {"first_s": first, **summary(times)}
    result["load_avg_end"] = os.getloadavg()

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    m = result["machine"]
    print(f"\n{m['cpu']} ({m['cpu_count']} CPUs), {m['jax_backend']} {m['jax_device']}, jax {m['versions']['jax']}, "
          f"torch {m['versions']['torch']} ({result['config']['torch_device']}), commit {m['git_commit'][:10]}"
          f"{' (dirty)' if m['git_dirty'] else ''}; load avg {result['load_avg_start'][0]:.1f} → "
          f"{result['load_avg_end'][0]:.1f}; OMP_WAIT_POLICY {result['omp_wait_policy']}")
    for B, res in result["train"].items():
        print(f"train step, batch {B} x {T_STEPS}:")
        for v, r in res.items():
            sp = (f"  {r['speedup_vs_torch_f32']:.2f}x torch f32 (CPU time {r['cpu_time_ratio_vs_torch_f32']:.2f}x)"
                  if "speedup_vs_torch_f32" in r else "")
            print(f"  {v:12s} median {r['median_ms']:8.1f} ms  min {r['min_ms']:8.1f}  cpu {r['cpu_median_ms']:8.1f}  "
                  f"compile/first {r['compile_or_first_s']:.1f} s{sp}")
    for k, r in result["stream"].items():
        print(f"stream {k:18s} median {r['median_ms']:.3f} ms/sample  min {r['min_ms']:.3f}  p90 {r['p90_ms']:.3f}")
    print(f"-> {out}")
    return result


if __name__ == "__main__":
    main()
