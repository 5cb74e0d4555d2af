"""Fig. 3 of the handover paper: prediction errors by share of observed motion, four models, several seeds.

Models: LSTM / transformer × absolute-relative (D_a, m = 84) / separate arms (D_s, m = 164), trained with the
Eq. 14 loss (``jaxho.train.fit``) on synthetic handovers (``jaxho.data.synthetic``), evaluated on a held-out
split at 20/40/60/80/100 % of each motion with the four errors of :mod:`jaxho.evaluate` (separate-arm
predictions converted to absolute position, angle and distance first).

    python experiments/fig3_prediction_errors.py --quick          # CI smoke run (tiny models, ~1 min on 2 cores)
    python experiments/fig3_prediction_errors.py                  # moderate CPU run (the BENCHMARKS.md numbers)
    python experiments/fig3_prediction_errors.py --n 1151 --hidden 256 --steps 3000 --seeds 0 1 2 \\
        --device-batch 256 --tag gpu                              # the paper's sizes, on a GPU

Writes ``experiments/results/fig3_prediction_errors[_<tag>].json`` (per model, seed, metric and share; means,
standard deviations over seeds; the paper's three findings checked; machine, versions, wall times) and the
figure ``...png`` (four panels, mean ± std over seeds).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jaxho  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine_info  # noqa: E402
from train_synthetic_checkpoint import fit_arrays, log, split_masks, synthetic_data, training_arrays  # noqa: E402

from jaxho import evaluate as ev  # noqa: E402
from jaxho import models, train  # noqa: E402
from jaxho.data import targets as targets_lib  # noqa: E402
from jaxho.data.batching import SHARES  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
MODELS = (("lstm", "absolute"), ("transformer", "absolute"), ("lstm", "separate"), ("transformer", "separate"))
LABEL = {"absolute": "abs/rel", "separate": "separate"}
UNITS = {"trajectory": ("avg. trajectory error", "cm", 100.0), "goal": ("goal error", "cm", 100.0),
         "angle": ("final angle error", "deg", 180.0 / math.pi), "distance": ("final distance error", "cm", 100.0)}


def name_of(net: str, kind: str) -> str:
    return f"{net}_{'absrel' if kind == 'absolute' else 'separate'}"


def model_config(net: str, m: int, a) -> dict:
    """Model config of the given size (the paper: width 256, 3 LSTM layers / 4 encoder layers)."""
    if net == "lstm":
        return {"kind": "lstm", "n_in": 12, "n_out": m, "hidden": a.hidden, "n_layers": a.lstm_layers,
                "mlp": [a.hidden]}
    return {"kind": "transformer", "n_in": 12, "n_out": m, "d_model": a.hidden, "n_layers": a.tf_layers,
            "n_heads": a.heads, "ff_dim": 2 * a.hidden, "mlp": [a.hidden]}


def predict(model, params, x: np.ndarray, mask: np.ndarray, batch: int) -> np.ndarray:
    """Standardised per-frame predictions (N, T, m), in chunks of ``batch`` sequences."""
    f = jax.jit(lambda p, x, m: model.apply(p, x, mask=m))
    out = [np.asarray(f(params, jnp.asarray(x[i:i + batch]), jnp.asarray(mask[i:i + batch])))
           for i in range(0, len(x), batch)]
    return np.concatenate(out, 0)


def findings(mean: dict) -> dict:
    """The paper's three findings, checked on the seed means: mean[model][metric] (S,) arrays."""
    s = list(SHARES)
    fall = {m: {k: bool(v[-1] < v[0]) for k, v in d.items()} for m, d in mean.items()}
    mono = {m: {k: int(np.sum(np.diff(v) < 0)) for k, v in d.items()} for m, d in mean.items()}
    dist = {}
    for net in ("lstm", "transformer"):
        a, b = np.asarray(mean[name_of(net, "absolute")]["distance"]), np.asarray(mean[name_of(net, "separate")]["distance"])
        dist[net] = {"absrel_smaller_at_shares": [p for p, x, y in zip(s, a, b) if x < y],
                     "ratio_absrel_over_separate": [round(float(x / y), 3) for x, y in zip(a, b)]}
    late, mid = {}, {}
    for kind in ("absolute", "separate"):
        for metric in ("trajectory", "goal"):
            l, t = np.asarray(mean[name_of("lstm", kind)][metric]), np.asarray(mean[name_of("transformer", kind)][metric])
            late[f"{kind}/{metric}"] = bool(np.all(l[3:] < t[3:]))  # 80 and 100 %
            mid[f"{kind}/{metric}"] = bool(np.all(t[1:3] < l[1:3]))  # 40 and 60 %
    return {
        "errors_fall_20_to_100": fall,
        "n_decreasing_steps_of_4": mono,
        "all_errors_fall": bool(all(all(d.values()) for d in fall.values())),
        "final_distance_absrel_vs_separate": dist,
        "absrel_smaller_distance_everywhere": bool(all(len(d["absrel_smaller_at_shares"]) == len(s) for d in dist.values())),
        "lstm_better_late_80_100": late,
        "transformer_better_mid_40_60": mid,
    }


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    style = {"lstm_absrel": ("C0", "-o"), "transformer_absrel": ("C1", "-s"),
             "lstm_separate": ("C0", "--o"), "transformer_separate": ("C1", "--s")}
    for ax, metric in zip(axes, ev.METRICS):
        title, unit, scale = UNITS[metric]
        for name, r in result["models"].items():
            c, ls = style[name]
            mu, sd = np.asarray(r["mean"][metric]) * scale, np.asarray(r["std"][metric]) * scale
            ax.errorbar(SHARES, mu, yerr=sd, fmt=ls, color=c, capsize=3, ms=4, label=r["label"])
        ax.set_title(title)
        ax.set_xlabel("observed motion (%)")
        ax.set_ylabel(unit)
        ax.set_xticks(SHARES)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    n_seeds = len(result["config"]["seeds"])
    fig.suptitle(f"Prediction errors by share of observed motion (synthetic, {result['data']['n_test']} test motions, "
                 f"mean ± std over {n_seeds} seed{'s' * (n_seeds > 1)})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1151, help="synthetic motions (train + test)")
    ap.add_argument("--test-frac", type=float, default=0.15)
    ap.add_argument("--hidden", type=int, default=64, help="LSTM width / transformer d_model (paper: 256)")
    ap.add_argument("--lstm-layers", type=int, default=3)
    ap.add_argument("--tf-layers", type=int, default=2, help="transformer encoder layers (paper: 4)")
    ap.add_argument("--heads", type=int, default=4)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--device-batch", "--batch", dest="batch", type=int, default=64,
                    help="sequences per training step and per evaluation chunk (raise on a GPU)")
    ap.add_argument("--alpha-g", type=float, default=1.0, help="Eq. 14 weight of the goal outputs (both layouts)")
    ap.add_argument("--alpha-s", type=float, default=1.0, help="Eq. 14 weight of beta and s (abs/rel only)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--models", nargs="+", default=[name_of(*m) for m in MODELS])
    ap.add_argument("--tag", default="", help="suffix of the result files")
    ap.add_argument("--quick", action="store_true", help="CI smoke run: 64 motions, width 16, 12 steps, batch 16, "
                    "seed 0, 1 transformer / 2 LSTM layers (these replace --n, --hidden, --steps, --batch, --seeds "
                    "and the layer counts)")
    ap.add_argument("--out-dir", default=str(RESULTS), help="where the JSON and PNG go (default experiments/results)")
    ap.add_argument("--merge", nargs="+", metavar="JSON",
                    help="combine result files of runs that split the models or seeds (same data and sizes) "
                         "into one result, then exit")
    a = ap.parse_args(argv)
    out_dir = Path(a.out_dir)
    if a.merge:
        missing = [f for f in a.merge if not Path(f).is_file()]
        if missing:
            raise SystemExit(f"fig3_prediction_errors.py: --merge: no such file {missing[0]}")
        result = merge([json.loads(Path(f).read_text()) for f in a.merge])
        write(result, out_dir, a.tag or result["config"].get("tag", ""))
        return 0
    if a.quick:
        a.n, a.hidden, a.steps, a.batch, a.seeds, a.tf_layers, a.lstm_layers = 64, 16, 12, 16, [0], 1, 2
        a.tag = a.tag or "quick"
    unknown = sorted(set(a.models) - {name_of(*m) for m in MODELS})
    if unknown:
        raise SystemExit(f"fig3_prediction_errors.py: --models: unknown {unknown} (known: "
                         f"{[name_of(*m) for m in MODELS]})")
    t0 = time.perf_counter()
    ds = synthetic_data(a.n, a.data_seed)
    tcfg = targets_lib.TargetConfig(alpha_g=a.alpha_g, alpha_s=a.alpha_s)
    tr, te = split_masks(a.n, a.data_seed, a.test_frac)
    sets = {kind: training_arrays(ds, tcfg, kind, tr) for kind in ("absolute", "separate")}
    truth = np.asarray(sets["absolute"][1].values)[te]  # (N_test, 84) true D_a
    lengths = np.asarray(ds.lengths)[te]
    max_tau = float((lengths.max() - 1) / ds.rate_hz)
    ecfg = ev.EvalConfig(dt=0.04, n_steps=int(math.ceil(max_tau / 0.04)) + 1)
    eval_fn = jax.jit(lambda p, t, kind: ev.evaluate(tcfg, ecfg, p, t, kind), static_argnums=2)
    log(f"data: {int(tr.sum())} train / {int(te.sum())} test motions; {len(a.models)} models x {len(a.seeds)} seeds, "
        f"{a.steps} steps x batch {a.batch}, width {a.hidden}")
    result = {"config": {k: v for k, v in vars(a).items()}, "shares": list(SHARES),
              "data": {"n": a.n, "n_train": int(tr.sum()), "n_test": int(te.sum()), "scene": "SceneConfig() defaults",
                       "data_seed": a.data_seed},
              "eval": {"dt": ecfg.dt, "n_steps": ecfg.n_steps}, "units": "metres and radians", "models": {}}
    prior = np.broadcast_to(np.asarray(sets["absolute"][1].mean), (len(truth), len(SHARES), truth.shape[-1]))
    result["mean_target_baseline"] = {k: [float(x) for x in v] for k, v in ev.mean_by_share(
        eval_fn(jnp.asarray(prior), jnp.asarray(truth)[:, None, :], "absolute")).items()}  # predict the train mean
    for net, kind in MODELS:
        name = name_of(net, kind)
        if name not in a.models:
            continue
        ts, tg = sets[kind]
        data = fit_arrays(ts, tr)
        test = fit_arrays(ts, te)
        mcfg = model_config(net, int(tg.values.shape[-1]), a)
        per_seed, walls = {}, {}
        for seed in a.seeds:
            t1 = time.perf_counter()
            run = Path(tempfile.mkdtemp(prefix=f"jaxho_fig3_{name}_s{seed}_"))  # the run folder: removed below
            tc = train.TrainConfig(lr=a.lr, steps=a.steps, batch_size=min(a.batch, int(tr.sum())),
                                   warmup_steps=min(50, a.steps // 10), seed=seed, checkpoint_every=0,
                                   log_every=max(a.steps // 8, 1))
            log(f"{name} seed {seed}: training")
            state, hist = train.fit(mcfg, tc, data, run, loss_fn=train.make_loss(np.asarray(tg.weights)),
                                    resume=False)
            model = models.build(mcfg)
            shutil.rmtree(run, ignore_errors=True)
            out = predict(model, state.params, test["x"], test["mask"], a.batch)  # (N, T, m) standardised
            raw = np.asarray(tg.unstandardize(jnp.asarray(out)))
            pred = ev.prefix_outputs(jnp.asarray(raw), jnp.asarray(lengths))  # (N, S, m)
            errs = eval_fn(pred, jnp.asarray(truth)[:, None, :], kind)
            per_seed[str(seed)] = {k: [float(x) for x in v] for k, v in ev.mean_by_share(errs).items()}
            walls[str(seed)] = round(time.perf_counter() - t1, 1)
            shown = " ".join(f"{k}={100 * np.asarray(per_seed[str(seed)][k])[[0, 2, 4]].round(4)}"
                             for k in ("goal", "distance"))
            log(f"  {name} seed {seed}: final loss {hist[-1]['loss']:.3g}, {walls[str(seed)]} s; cm at 20/60/100 %: {shown}")
        result["models"][name] = {
            "net": net, "kind": kind, "label": f"{'LSTM' if net == 'lstm' else 'transformer'} {LABEL[kind]}",
            "model_config": models.normalize_config(mcfg), "seeds": per_seed, "wall_s": walls,
            **seed_stats(per_seed)}
        result["wall_s"] = round(time.perf_counter() - t0, 1)
        result["machine"] = machine_info()
        write(result, out_dir, a.tag, quiet=True)  # partial results survive a kill
    if len(result["models"]) == len(MODELS):
        result["findings"] = findings({n: {k: np.asarray(v) for k, v in r["mean"].items()}
                                       for n, r in result["models"].items()})
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    write(result, out_dir, a.tag)
    return 0


def seed_stats(per_seed: dict) -> dict:
    """Mean and standard deviation over seeds of per_seed[seed][metric] (S,) lists."""
    arr = {k: np.asarray([per_seed[s][k] for s in per_seed]) for k in ev.METRICS}
    return {"mean": {k: v.mean(0).tolist() for k, v in arr.items()},
            "std": {k: (v.std(0, ddof=1) if len(v) > 1 else np.zeros(v.shape[1])).tolist() for k, v in arr.items()}}


def merge(results: list) -> dict:
    """One result from runs that split the models or the seeds; their data and sizes must agree."""
    keys = ("n", "test_frac", "hidden", "lstm_layers", "tf_layers", "heads", "steps", "lr", "batch", "alpha_g",
            "alpha_s", "data_seed")
    base = results[0]
    for r in results[1:]:
        bad = [k for k in keys if r["config"].get(k) != base["config"].get(k)]
        if bad:
            raise ValueError(f"--merge: the runs differ in {bad}; only runs of one configuration can be merged")
    out = json.loads(json.dumps(base))
    out["models"], seeds = {}, set()
    for r in results:
        for name, m in r["models"].items():
            dst = out["models"].setdefault(name, {**m, "seeds": {}, "wall_s": {}})
            dst["seeds"].update(m["seeds"])
            dst["wall_s"].update(m["wall_s"])
            seeds.update(int(s) for s in m["seeds"])
    for m in out["models"].values():
        m.update(seed_stats(m["seeds"]))
    out["config"]["seeds"] = sorted(seeds)
    out["config"]["models"] = sorted(out["models"])
    out["wall_s"] = round(sum(r["wall_s"] for r in results), 1)
    out["merged_from"] = [{"wall_s": r["wall_s"], "models": sorted(r["models"]), "seeds": r["config"]["seeds"],
                           "machine": r.get("machine")} for r in results]
    out.pop("findings", None)
    if len(out["models"]) == len(MODELS):
        out["findings"] = findings({n: {k: np.asarray(v) for k, v in r["mean"].items()}
                                    for n, r in out["models"].items()})
    return out


def write(result: dict, out_dir: Path, tag: str, quiet: bool = False) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    result.setdefault("machine", machine_info())
    stem = "fig3_prediction_errors" + (f"_{tag}" if tag else "")
    (out_dir / f"{stem}.json").write_text(json.dumps(result, indent=1) + "\n")
    if quiet:
        return
    plot(result, out_dir / f"{stem}.png")
    log(f"wrote {out_dir / stem}.json/.png ({result['wall_s']} s of runs)")
    if "findings" in result:
        f = result["findings"]
        print(json.dumps({k: f[k] for k in ("all_errors_fall", "absrel_smaller_distance_everywhere",
                                             "lstm_better_late_80_100", "transformer_better_mid_40_60")}, indent=1))


if __name__ == "__main__":
    sys.exit(main())
