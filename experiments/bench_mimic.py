"""Inference latency per tracking sample of each pose-mapping architecture (paper sizes: 5 x 101 LSTM, 15 steps).

    python experiments/bench_mimic.py [--n 300] [--ckpt runs/mimic/full]

Streaming (the real-time loop): one jitted :func:`jaxho.mimic.networks.stream_step` per 28-value Vive sample,
i.e. every RNN component re-runs its 15-sample window (A, B: three RNNs in series; single RNN: one; single
ANN: one dense pass). Also the batched throughput of :func:`jaxho.mimic.networks.predict` over a whole
trajectory (offline evaluation). Compile time is measured apart; steady-state times are medians of ``--n``
calls with ``block_until_ready``. Parameters are random unless ``--ckpt`` names a trained run (the cost does
not depend on the values). Writes experiments/results/bench_mimic.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import jaxho  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np

from jaxho.mimic import networks, train

ROOT = Path(__file__).resolve().parents[1]


def _mapping(arch: str, key) -> networks.Mapping:
    names = networks.ARCHS[arch]
    cfgs = tuple((n, networks.component_config(n)) for n in names)
    return networks.Mapping(nets={n: networks.init(jax.random.fold_in(key, i), c) for i, (n, c) in enumerate(cfgs)},
                            arch=arch, cfgs=cfgs)


def bench(m: networks.Mapping, x: np.ndarray, n: int) -> dict:
    step = jax.jit(networks.stream_step)
    st, _ = networks.stream_init(m, jnp.asarray(x[0]))
    t0 = time.perf_counter()
    st, th = step(m, st, jnp.asarray(x[1]))
    jax.block_until_ready(th)
    compile_s = time.perf_counter() - t0
    xs = [jnp.asarray(x[(i + 2) % len(x)]) for i in range(n)]
    ts = []
    for xi in xs:
        t0 = time.perf_counter()
        st, th = step(m, st, xi)
        jax.block_until_ready(th)
        ts.append(time.perf_counter() - t0)
    pred = jax.jit(networks.predict)
    xt = jnp.asarray(x)
    jax.block_until_ready(pred(m, xt))
    tb = []
    for _ in range(max(3, n // 50)):
        t0 = time.perf_counter()
        jax.block_until_ready(pred(m, xt))
        tb.append(time.perf_counter() - t0)
    return {"stream_median_ms": 1e3 * float(np.median(ts)), "stream_p90_ms": 1e3 * float(np.percentile(ts, 90)),
            "stream_compile_s": compile_s, "batch_per_sample_us": 1e6 * float(np.median(tb)) / len(x),
            "n_params": int(sum(networks.n_params(p) for p in m.nets.values()))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--T", type=int, default=320, help="trajectory length for the batched pass")
    ap.add_argument("--ckpt", default=None)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_mimic.json"))
    args = ap.parse_args(argv)
    x = np.asarray(jax.random.normal(jax.random.PRNGKey(0), (args.T, 28)), np.float32)
    res = {}
    for arch in ("single_ann", "single_rnn", "A", "B"):
        if args.ckpt:
            m = train.load_mapping(Path(args.ckpt) / arch)
        else:
            m = _mapping(arch, jax.random.PRNGKey(1))
        res[arch] = bench(m, x, args.n)
        print(arch, json.dumps(res[arch]), flush=True)
    try:
        commit = subprocess.check_output(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], text=True).strip()
    except Exception:
        commit = "unknown"
    meta = {"machine": platform.platform(), "processor": platform.processor(), "cpu_count": os.cpu_count(),
            "jax": jax.__version__, "backend": jax.default_backend(), "commit": commit,
            "load_avg_1min": os.getloadavg()[0], "tracking_period_ms": 25.0}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"meta": meta, "results": res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
