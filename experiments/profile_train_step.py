"""Where the time of one LSTM train step goes: a device trace of ``bench_train``'s step, summed per kernel.

Runs one ``bench_train.py`` JAX variant (same model, batch and step), traces ``--steps`` steps with
``jax.profiler`` and reads the trace back with ``jax.profiler.ProfileData`` (no TensorBoard needed): per device
line (GPU stream, "XLA Ops", ...), the time of each event name per step, largest first. Prints a table and
writes ``experiments/results/profile_train_step_<tag>.json``. On a CPU the host threads are summed instead
(XLA:CPU does not trace its ops one by one, so read the GPU runs).

    python experiments/profile_train_step.py --variant jaxho_bf16 --device-batch 4096 --tag h100
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import _machine  # noqa: E402
import bench_train  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", default="jaxho_bf16", help="a bench_train.py JAX variant")
    p.add_argument("--device-batch", type=_machine.at_least(1), default=4096)
    p.add_argument("--unroll", type=_machine.at_least(1), default=5)
    p.add_argument("--warmup", type=_machine.at_least(1), default=3)
    p.add_argument("--steps", type=_machine.at_least(1), default=10, help="traced steps")
    p.add_argument("--top", type=_machine.at_least(1), default=30, help="events listed per line")
    p.add_argument("--host", action="store_true", help="also sum the host threads' events")
    p.add_argument("--tag", default="run")
    a = p.parse_args(argv)
    bench_train.check_variant(a.variant)
    if a.variant.startswith(("torch", "flax")):
        p.error("--variant: a jaxho_* variant (this script traces JAX)")
    return a


def summarize(xplane: str, n_steps: int, top: int, host: bool = False) -> dict:
    """Per device (or host) plane and line: total ms per step and the ``top`` event names by ms per step."""
    from jax.profiler import ProfileData

    data = ProfileData.from_file(xplane)
    planes = [pl for pl in data.planes if pl.name.startswith("/device:")]
    if host or not planes:
        planes += [pl for pl in data.planes if pl.name.startswith("/host:CPU")]
    out = {}
    for pl in planes:
        lines = {}
        for ln in pl.lines:
            tot, cnt, gaps = collections.Counter(), collections.Counter(), collections.Counter()
            evs = sorted(((e.start_ns, e.duration_ns, e.name) for e in ln.events))
            for _, dur, name in evs:
                tot[name] += dur
                cnt[name] += 1
            if not tot:
                continue
            span = [evs[0][0], max(s + d for s, d, _ in evs)]
            for (s0, d0, n0), (s1, _, n1) in zip(evs, evs[1:]):  # idle time between kernels, by neighbours
                gaps[f"{n0} -> {n1}"] += max(0.0, s1 - (s0 + d0))
            per = max(1, len(evs) // n_steps)  # one step's events, from the middle of the trace
            mid = evs[len(evs) // 2 - per // 2:][:per]
            timeline = [{"name": n, "start_us": (s - mid[0][0]) / 1e3, "us": d / 1e3} for s, d, n in mid]
            events = [{"name": k, "ms_per_step": v / 1e6 / n_steps, "calls_per_step": cnt[k] / n_steps}
                      for k, v in tot.most_common(top)]
            lines[ln.name] = {"ms_per_step": sum(tot.values()) / 1e6 / n_steps,
                              "span_ms_per_step": (span[1] - span[0]) / 1e6 / n_steps,
                              "idle_ms_per_step": sum(gaps.values()) / 1e6 / n_steps, "n_names": len(tot),
                              "events": events,
                              "gaps": [{"between": k, "ms_per_step": v / 1e6 / n_steps} for k, v in gaps.most_common(top)],
                              "timeline": timeline}
        out[pl.name] = lines
    return out


def main(argv=None) -> dict:
    args = parse(argv)
    import jax

    batch = bench_train.make_batch(args.device_batch)
    run, compile_s = bench_train.jax_train_step(args.variant, batch, args.unroll)
    for _ in range(args.warmup):
        run()
    walls = []
    for _ in range(args.steps):  # untraced, for the wall time beside the trace
        t0 = time.perf_counter()
        run()
        walls.append(time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d)
        for _ in range(args.steps):
            run()
        jax.profiler.stop_trace()
        found = glob.glob(os.path.join(d, "**", "*.xplane.pb"), recursive=True)
        if not found:
            raise RuntimeError("jax.profiler wrote no .xplane.pb trace")
        summary = summarize(found[0], args.steps, args.top, args.host)
    walls.sort()
    res = {"machine": _machine.machine_info(), "variant": args.variant,
           "device_batch": args.device_batch, "steps": args.steps, "compile_s": compile_s,
           "wall_ms_median": 1e3 * walls[len(walls) // 2], "backend": jax.default_backend(),
           "devices": [str(d) for d in jax.devices()], "planes": summary}
    print(f"{args.variant} B={args.device_batch}: wall {res['wall_ms_median']:.2f} ms/step (median of "
          f"{args.steps}, untraced), compile {compile_s:.1f} s")
    for pname, lines in summary.items():
        for lname, ln in lines.items():
            print(f"\n[{pname} | {lname}] {ln['ms_per_step']:.3f} ms/step busy, span {ln['span_ms_per_step']:.3f}, "
                  f"{ln['n_names']} names")
            for e in ln["events"]:
                print(f"  {e['ms_per_step']:8.3f} ms  x{e['calls_per_step']:<5g} {e['name'][:110]}")
            print(f"  idle between kernels {ln['idle_ms_per_step']:.3f} ms/step; largest:")
            for g in ln["gaps"][:12]:
                print(f"  {g['ms_per_step']:8.3f} ms  {g['between'][:120]}")
    os.makedirs(RESULTS, exist_ok=True)
    path = os.path.join(RESULTS, f"profile_train_step_{args.tag}.json")
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    print(f"\nwrote {path}")
    return res


if __name__ == "__main__":
    main()
