"""Train and evaluate the real-data handover-point predictors (issue 5, "Real-data predictors").

    python experiments/real_predictors.py --data ../shared/data/dynamic_handover/handovers_dev.npz

Trains an ensemble of LSTMs and one of causal transformers (jaxho.models) on the training part of the
deterministic split of jaxho.data.real, selects each member's stopping step on the validation part, evaluates
both ensembles and the two reference baselines on the validation part at 20/40/60/80/100 % observed, writes
experiments/results/real_predictors.json + real_predictors.png, and (with --ship) the checkpoints
checkpoints/dynamic_handover_{lstm,transformer}/.

The shipped LSTM (``--head anchor --feature-set 2 --center geomedian --share-weights 0,0,0,0,1 --eval-share 0.2
--fit-all``, see BENCHMARKS.md) decodes the network's output after sample t as a gate between a prior point (the geometric
median of the training handover points) and the right hand + the typical hand-to-handover-point offset, plus a
residual (jaxho.predict.decode). The loss is the Euclidean error in metres, weighted per motion: a share
(1 − eval_share) of a motion's weight spread evenly over all its prefixes, the rest on the five prefixes the
task scores (ceil(f·(h+1)), f = 20..100 %, in proportion to ``--share-weights``), so the network sees every
prefix but is not dominated by mid-motion ones. Where that weight sits picks a point on a trade-off, since the
net cannot tell the handover frame from the ones just before it: weight spread evenly is best at 40-80 %, weight
on the last prefix at 100 %; the shipped LSTM puts 0.2 on the last prefix (the same mean over the shares as the
earlier 0.7 on all five with 1,1,1,2,2, and 5.0 instead of 6.3 cm at 100 %).
``--salt`` picks another deterministic split, for cross-validating choices. The shipped LSTM uses these
options; the shipped transformer (v1) the defaults ("hand" head: the point relative to the current right hand,
feature set 1, equal share weights). Augmentation keeps the scene physical: a small rotation about the
vertical axis through the scene centre and a small translation of the whole scene (inputs and target
together), plus smooth per-keypoint jitter like the tracker's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import jaxho  # noqa: F401  (XLA flags before jax)
import jax
import jax.numpy as jnp
import optax

from jaxho import models
from jaxho import predict as P
from jaxho import score
from jaxho.data import real

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"


# ----------------------------------------------------------------------------------------------- data


def pad_task(task: real.HandoverTask):
    """Inputs padded at the end with the last sample: X (M, T, 12), lengths (M,), targets (M, 3)."""
    lens = np.array([len(x) for x in task.inputs])
    T = int(lens.max())
    X = np.stack([np.concatenate([x, np.repeat(x[-1:], T - len(x), 0)]) for x in task.inputs]).astype(np.float32)
    return X, lens, task.targets.astype(np.float32)


LEFT_ARM_FEATURES = np.r_[0:6, 12:18, 24:30, 36:39]  # positions, velocities, displacements, forearm of 7, 8
TIME_FEATURE = 42  # the elapsed-time column of jaxho.predict.frame_features


def time_warp(task: real.HandoverTask, scales) -> real.HandoverTask:
    """Copies of every motion replayed ``s`` times as fast (s in ``scales``), resampled at 15 Hz by linear
    interpolation on a grid that ends exactly at the handover frame; the handover point is unchanged."""
    names, inputs, targets = [], [], []
    for s in scales:
        for name, x, t in zip(task.names, task.inputs, task.targets):
            h = len(x) - 1
            tq = h - np.arange(int(np.floor(h / s)) + 1)[::-1] * s  # ascending, last = h, first >= 0
            k0 = np.clip(np.floor(tq).astype(int), 0, h)
            k1 = np.minimum(k0 + 1, h)
            w = (tq - k0)[:, None]
            inputs.append(((1 - w) * x[k0] + w * x[k1]).astype(np.float32))
            names.append(f"{name}@{s:.3f}")
            targets.append(t)
    n = len(names)
    z = np.zeros(n, np.int64)
    return real.HandoverTask(tuple(names), tuple(inputs), np.asarray(targets), z, z, z)


def trained_on_every_motion(pred: P.HandoverPredictor) -> bool:
    """Whether a checkpoint written by this script was trained with ``--fit-all`` (so it has seen every
    motion of handovers_dev.npz, any validation split's included)."""
    return bool((pred.info.get("args") or {}).get("fit_all"))


def odd_phase(m: real.Motions, names) -> real.HandoverTask:
    """The task of the named motions built from the other half of the source frames (30 Hz frames 1, 3, 5, …
    instead of 0, 2, 4, …): the same motions seen 1/30 s later, with their own tracker noise, handover frame and
    point — real samples, not interpolated ones."""
    wanted = set(names)
    keep = [i for i, n in enumerate(m.names) if n in wanted]
    shifted = real.Motions(tuple(m.names[i] + "@odd" for i in keep), *(tuple(c[i][1:] for i in keep) for c in
                                                                       (m.giver, m.receiver, m.object_pos,
                                                                        m.object_quat)))
    return real.make_task(shifted)


def concat_tasks(a: real.HandoverTask, b: real.HandoverTask) -> real.HandoverTask:
    return real.HandoverTask(a.names + b.names, a.inputs + b.inputs, np.concatenate([a.targets, b.targets]),
                             *(np.concatenate([getattr(a, k), getattr(b, k)])
                               for k in ("handover_frame", "giver_hand", "receiver_hand")))


def loss_weights(lens: np.ndarray, T: int, eval_share: float, share_weights=None) -> np.ndarray:
    """(M, T): per motion, (1 − eval_share) spread over its prefixes + eval_share over the scored ones
    (split between the five scored prefixes in proportion to ``share_weights``, default equal)."""
    sw = np.ones(len(real.FRACTIONS)) if share_weights is None else np.asarray(share_weights, np.float64)
    sw = sw / sw.sum()
    W = np.zeros((len(lens), T), np.float32)
    for i, n in enumerate(lens):
        W[i, :n] += (1.0 - eval_share) / n
        for f, w in zip(real.FRACTIONS, sw):
            W[i, real.prefix_length(f, n) - 1] += eval_share * w
    return W


def eval_index(lens: np.ndarray) -> np.ndarray:
    """(M, 5) row index of each scored prefix's last sample."""
    return np.array([[real.prefix_length(f, n) - 1 for f in real.FRACTIONS] for n in lens])


def feature_config(X: np.ndarray, lens: np.ndarray, Y: np.ndarray, vel_lag: int, left_arm: bool = True,
                   head: str = "hand", feature_set: int = 1, center: str = "mean") -> P.FeatureConfig:
    """Statistics from the training motions only.

    center: "mean" (the mean handover point) or "geomedian" (their geometric median, the point of least mean
    Euclidean distance: the best constant prediction under the task's metric), the prior of the gated heads.
    """
    center = Y.mean(0) if center == "mean" else geometric_median(Y)
    fill = X[:, 0].mean(0)
    time_scale = 2.5  # seconds: typical onset-to-handover time, so the time feature is O(1)
    allf = P.raw_features_np(X, vel_lag, center=center, feature_set=feature_set)  # (M, T, F), one vmapped pass
    raw = np.concatenate([allf[i, : lens[i]] for i in range(len(lens))])
    raw[:, TIME_FEATURE] /= time_scale
    mean, std = raw.mean(0), raw.std(0) + 1e-3
    mask = np.ones(P.n_features(feature_set), np.float32)
    if not left_arm:
        mask[LEFT_ARM_FEATURES] = 0.0
    # X is padded with each motion's last sample, so X[:, -1] is the handover frame
    hand_offset = (Y - X[:, -1, P.RIGHT_HAND]).mean(0) if head == "anchor" else None
    return P.FeatureConfig(center=center.astype(np.float32), fill=fill.astype(np.float32),
                           feat_mean=mean.astype(np.float32), feat_std=std.astype(np.float32),
                           target_scale=0.1, vel_lag=vel_lag, time_scale=time_scale,
                           feat_mask=None if left_arm else mask, head=head,
                           hand_offset=None if hand_offset is None else hand_offset.astype(np.float32),
                           feature_set=feature_set)


def geometric_median(Y: np.ndarray, iters: int = 200) -> np.ndarray:
    """Weiszfeld iterations from the mean: argmin_p Σ ‖Y_i − p‖, Y: (M, 3) → (3,)."""
    Y = np.asarray(Y, np.float64)
    g = Y.mean(0)
    for _ in range(iters):
        w = 1.0 / np.maximum(np.linalg.norm(Y - g, axis=1), 1e-6)
        g = (Y * w[:, None]).sum(0) / w.sum()
    return g


def rotz(theta):
    c, s = jnp.cos(theta), jnp.sin(theta)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2)


def augment(key, X, Y, center, rot_deg, trans_m, jitter_m, mirror_x=0.0):
    """Whole-scene rotation about z through ``center`` + translation; smooth jitter per keypoint; with
    probability ``mirror_x`` a reflection of world x through ``center`` first (the keypoints keep their labels).

    X: (B, T, 12), Y: (B, 3) → same shapes.
    """
    B, T, _ = X.shape
    k1, k2, k3 = jax.random.split(key, 3)  # the mirror's key apart: without it the draws are those of before
    th = jax.random.uniform(k1, (B,), minval=-1.0, maxval=1.0) * jnp.deg2rad(rot_deg)
    sx = jnp.where(jax.random.bernoulli(jax.random.fold_in(key, 1), mirror_x, (B,)), -1.0, 1.0)
    R = rotz(th) * jnp.stack([sx, jnp.ones_like(sx), jnp.ones_like(sx)], -1)[:, None, :]  # (B, 3, 3) = Rz · diag(sx, 1, 1)
    d = jax.random.normal(k2, (B, 1, 3)) * trans_m * jnp.array([1.0, 1.0, 0.3])
    kp = X.reshape(B, T, 4, 3) - center
    kp = jnp.einsum("bij,btkj->btki", R, kp) + center + d[:, :, None]
    Yn = jnp.einsum("bij,bj->bi", R, Y - center) + center + d[:, 0]
    # smooth jitter: white noise low-passed over ~3 frames, same on wrist and hand of an arm
    n = jax.random.normal(k3, (B, T + 4, 2, 3)) * jitter_m
    n = (n[:, :-4] + n[:, 1:-3] + n[:, 2:-2] + n[:, 3:-1] + n[:, 4:]) / jnp.sqrt(5.0)
    n = jnp.repeat(n, 2, axis=2)  # (B, T, 4, 3): [left wrist, left hand, right wrist, right hand]
    return (kp + n).reshape(B, T, 12), Yn


# ----------------------------------------------------------------------------------------------- training


def true_share(T: int, L):
    """(B, T) share of the motion seen after each sample, t / (L − 1) (> 1 in the padding); L: (B,) lengths."""
    return jnp.arange(T)[None] / jnp.maximum(L[:, None] - 1, 1)


def make_fns(module, fc: P.FeatureConfig, args):
    def feats(X, L):  # (B, T, 12), (B,) → (B, T, F) (+ 1 with --oracle-phase)
        f = jax.vmap(lambda x: P.frame_features(x, fc))(X)
        if not args.oracle_phase:
            return f
        # diagnostic only: the true share of the motion seen, which no causal predictor knows
        share = jnp.minimum(true_share(X.shape[1], L), 1.0)
        return jnp.concatenate([f, share[..., None].astype(f.dtype)], -1)

    def outputs(params, X, L, rng=None):  # (B, T, n_out)
        if rng is None:
            return module.apply(params, feats(X, L))
        return module.apply(params, feats(X, L), deterministic=False, rngs={"dropout": rng})

    def predict_abs(params, X, L, rng=None):
        return P.decode(fc, X[..., P.RIGHT_HAND], outputs(params, X, L, rng))  # (B, T, 3)

    def loss_fn(params, X, Y, W, L, rng):
        res = outputs(params, X, L, rng)
        pred = P.decode(fc, X[..., P.RIGHT_HAND], res)
        err = jnp.sqrt(jnp.sum((pred - Y[:, None]) ** 2, -1) + 1e-6)  # (B, T) metres
        loss = jnp.sum(err * W) / jnp.sum(W)
        if args.aux_phase > 0:  # auxiliary head: the share of the motion seen so far, t / h (training only)
            valid = jnp.arange(X.shape[1])[None] < L[:, None]
            perr = jnp.abs(jax.nn.sigmoid(res[..., P.HEADS[fc.head]]) - true_share(X.shape[1], L))
            loss = loss + args.aux_phase * jnp.sum(perr * valid) / jnp.sum(valid)
        return loss

    return feats, predict_abs, loss_fn


def train_member(module, init_params, fc, data, args, seed, log):
    Xtr, Ltr, Ytr, Wtr, Xva, Lva, Iva, Yva = data
    _, predict_abs, loss_fn = make_fns(module, fc, args)
    sched = optax.warmup_cosine_decay_schedule(0.0, args.lr, 50, args.steps, args.lr * 0.05)
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adamw(sched, weight_decay=args.wd))
    opt_state = opt.init(init_params)
    center = jnp.asarray(fc.center)

    @jax.jit
    def step(params, ema, opt_state, key):
        kb, ka, kd = jax.random.split(key, 3)
        idx = jax.random.choice(kb, Xtr.shape[0], (args.batch,), replace=False)
        X, Y = augment(ka, Xtr[idx], Ytr[idx], center, args.rot, args.trans, args.jitter, args.mirror_x)
        loss, g = jax.value_and_grad(loss_fn)(params, X, Y, Wtr[idx], Ltr[idx], kd)
        upd, opt_state = opt.update(g, opt_state, params)
        params = optax.apply_updates(params, upd)
        ema = jax.tree_util.tree_map(lambda e, p: args.ema * e + (1.0 - args.ema) * p, ema, params)
        return params, ema, opt_state, loss

    @jax.jit
    def val_errors(params):
        pred = predict_abs(params, Xva, Lva)  # (M, T, 3)
        p = jnp.take_along_axis(pred, Iva[:, :, None], axis=1)  # (M, 5, 3)
        return jnp.linalg.norm(p - Yva[:, None], axis=-1).mean(0)  # (5,)

    params = ema = init_params
    key = jax.random.PRNGKey(seed + 1000)
    best = (np.inf, params, 0, None)
    t0 = time.time()
    for it in range(1, args.steps + 1):
        key, k = jax.random.split(key)
        params, ema, opt_state, loss = step(params, ema, opt_state, k)
        if it % args.eval_every == 0 or it == args.steps:
            e = np.asarray(val_errors(ema))  # the parameter average (Polyak/EMA) is what gets selected
            score = float(e.mean())
            if score < best[0] or (args.last and it == args.steps):  # --last: the last average, no selection
                best = (score, ema, it, e)
            log(f"  seed {seed} step {it:5d} loss {float(loss) * 100:5.2f} cm  val "
                + " ".join(f"{v * 100:5.1f}" for v in e) + f"  mean {score * 100:5.2f}  ({time.time() - t0:.0f}s)")
    return best


def stack(trees):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)


def run_kind(kind, task_tr, task_va, args, log):
    Xtr, Ltr, Ytr = pad_task(task_tr)
    fc = feature_config(Xtr, Ltr, Ytr, args.vel_lag, left_arm=args.left_arm, head=args.head,
                        feature_set=args.feature_set, center=args.center)
    nf = P.n_features(args.feature_set) + (1 if args.oracle_phase else 0)
    if args.warp > 0:
        scales = [1.0] + [float(v) for v in np.linspace(1 - args.warp, 1 + args.warp, 4)]
        Xtr, Ltr, Ytr = pad_task(time_warp(task_tr, scales))
    Xva, Lva, Yva = pad_task(task_va)
    sw = None if args.share_weights is None else [float(v) for v in args.share_weights.split(",")]
    Wtr = loss_weights(Ltr, Xtr.shape[1], args.eval_share, sw)
    Iva = eval_index(Lva)
    n_out = P.HEADS[args.head] + (1 if args.aux_phase > 0 else 0)
    if kind == "lstm":
        cfg = dict(kind="lstm", n_in=nf, n_out=n_out, hidden=args.hidden, n_layers=3,
                   mlp=[args.hidden], activation="relu", dropout=args.dropout)
    else:
        cfg = dict(kind="transformer", n_in=nf, n_out=n_out, d_model=args.hidden, n_layers=4,
                   n_heads=4, ff_dim=2 * args.hidden, mlp=[args.hidden], activation="relu", dropout=args.dropout)
    cfg = models.normalize_config(cfg)
    module = models.build(cfg)
    data = tuple(map(jnp.asarray, (Xtr, Ltr, Ytr, Wtr, Xva, Lva, Iva, Yva)))
    members, info = [], []
    for m in range(args.members):
        init = module.init(jax.random.PRNGKey(args.seed * 100 + m), jnp.zeros((1, 2, nf)))
        score, params, it, e = train_member(module, init, fc, data, args, args.seed * 100 + m, log)
        log(f"{kind} member {m}: best step {it}, val mean {score * 100:.2f} cm")
        members.append(params)
        info.append({"seed": args.seed * 100 + m, "best_step": it, "val": [float(v) for v in e]})
    params = stack(members)
    return cfg, params, fc, info


def oracle_errors(cfg, params, fc, task_va, args) -> np.ndarray:
    """(5, M) errors of the --oracle-phase ensemble (mean of the members' points, as a predictor averages them),
    scored here since no predictor can be built from nets that read the true phase."""
    _, predict_abs, _ = make_fns(models.build(cfg), fc, args)
    X, L, _ = pad_task(task_va)
    pts = jnp.mean(jax.vmap(lambda p: predict_abs(p, jnp.asarray(X), jnp.asarray(L)))(params), 0)  # (M, T, 3)
    return score.errors_at_shares(task_va, np.asarray(pts))


def build_parser() -> argparse.ArgumentParser:
    """The command line of this script (also used by experiments/real_correction.py for the same recipes)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get(
        "JAXHO_HANDOVER_DATA", str(ROOT.parent / "shared/data/dynamic_handover/handovers_dev.npz")))
    ap.add_argument("--kinds", default="lstm,transformer")
    ap.add_argument("--members", type=int, default=3)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--wd", type=float, default=1e-3)
    ap.add_argument("--dropout", type=float, default=0.1)
    ap.add_argument("--rot", type=float, default=10.0, help="degrees, uniform ±")
    ap.add_argument("--trans", type=float, default=0.05, help="metres, std (z: 0.3×)")
    ap.add_argument("--jitter", type=float, default=0.003, help="metres, std per keypoint (smooth)")
    ap.add_argument("--vel-lag", type=int, default=2)
    ap.add_argument("--head", default="hand", choices=sorted(P.HEADS), help="output decoding, see jaxho.predict")
    ap.add_argument("--feature-set", type=int, default=1, choices=(1, 2), help="see jaxho.predict.n_features")
    ap.add_argument("--center", default="mean", choices=("mean", "geomedian"), help="prior point of the gated heads")
    ap.add_argument("--left-arm", action="store_true", help="keep the left-arm features (off by default)")
    ap.add_argument("--mirror-x", type=float, default=0.0,
                    help="probability of reflecting a training copy's world x (the handover point's widest axis) through the prior point")
    ap.add_argument("--warp", type=float, default=0.15, help="time-warp copies at speed 1 ± warp (0: none)")
    ap.add_argument("--eval-share", type=float, default=0.7)
    ap.add_argument("--share-weights", default=None, help="loss weights of the 20..100 %% prefixes, e.g. 1,1,1,1,2")
    ap.add_argument("--aux-phase", type=float, default=0.0,
                    help="weight of an auxiliary output trained on the share of the motion seen (t / h; L1); "
                         "the predictor ignores it")
    ap.add_argument("--oracle-phase", action="store_true",
                    help="diagnostic: feed the true share of the motion seen (t / h) as an extra input, to measure "
                         "how much knowing the phase would be worth; not a predictor (no checkpoint written)")
    ap.add_argument("--eval-every", type=int, default=20)
    ap.add_argument("--ema", type=float, default=0.9, help="decay of the parameter average that is evaluated")
    ap.add_argument("--val-fraction", type=float, default=real.DEFAULT_VAL_FRACTION)
    ap.add_argument("--salt", default=real.DEFAULT_SPLIT_SALT, help="split salt (other salts: cross-validation)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-fraction", type=float, default=1.0,
                    help="train on this share of the training motions (a learning curve; validation unchanged)")
    ap.add_argument("--odd-phase", action="store_true",
                    help="also train on each training motion's odd 30 Hz frames (a second real 15 Hz sampling)")
    ap.add_argument("--last", action="store_true",
                    help="keep each member's parameter average after --steps (no stopping step picked on validation)")
    ap.add_argument("--fit-all", action="store_true",
                    help="train on training + validation motions (implies --last; validation numbers are then in "
                         "sample): the shipped form, once a validation run has fixed the recipe")
    ap.add_argument("--ship", action="store_true", help="write checkpoints/dynamic_handover_<kind>/")
    ap.add_argument("--tag", default="real_predictors")
    ap.add_argument("--evaluate-only", action="store_true",
                    help="no training: evaluate the shipped checkpoints/dynamic_handover_<kind>/ on validation")
    return ap


def main(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    args.last = args.last or args.fit_all
    if args.oracle_phase and (args.ship or args.evaluate_only):
        ap.error("--oracle-phase is a diagnostic (its nets read the true phase): no --ship or --evaluate-only")

    RESULTS.mkdir(parents=True, exist_ok=True)
    logf = open(RESULTS / f"{args.tag}.log", "w")

    def log(s):
        print(s, flush=True)
        logf.write(s + "\n")
        logf.flush()

    motions = real.load_motions(args.data)
    task = real.make_task(motions)
    tr, va = real.split_indices(task.names, args.val_fraction, args.salt)
    if args.train_fraction < 1.0:  # learning curve: a deterministic subset of the training motions
        keep = np.random.default_rng(12345).permutation(len(tr))[: int(round(args.train_fraction * len(tr)))]
        tr = np.sort(np.asarray(tr)[keep])
    if args.fit_all:  # every motion; the validation numbers below are then in sample (logged, not selected on)
        tr = np.sort(np.concatenate([np.asarray(tr), np.asarray(va)]))
    task_tr, task_va = task.subset(tr), task.subset(va)
    log(f"{len(tr)} training / {len(va)} validation motions; args {vars(args)}")
    if args.odd_phase:
        task_tr = concat_tasks(task_tr, odd_phase(motions, task_tr.names))
        log(f"+ the odd-frame copies: {len(task_tr.names)} training sequences")

    mean_pt = task_tr.targets.mean(0)
    base = {
        "mean_point": real.evaluate(task_va, lambda x: mean_pt)["mean"],
        "most_moved_hand": real.evaluate(task_va, real.most_moved_hand)["mean"],
    }
    log("baselines on validation: " + json.dumps({k: [round(v * 100, 1) for v in b] for k, b in base.items()}))
    results = {"fractions": list(real.FRACTIONS), "n_train": len(tr), "n_val": len(va),
               "split": {"val_fraction": args.val_fraction, "salt": args.salt},
               "baselines_val_mean_m": base, "args": vars(args), "models": {},
               "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                           "jax": jax.__version__, "cpus": os.cpu_count()}}
    for kind in args.kinds.split(","):
        if args.evaluate_only:
            out = ROOT / "checkpoints" / f"dynamic_handover_{kind}"
            pred = P.load_predictor(out)
            t0 = time.time()
            errs = score.errors_by_share(pred, task_va)
            size = sum(f.stat().st_size for f in out.iterdir())
            results["models"][kind] = {
                "val_mean_m": errs.mean(1).tolist(), "val_median_m": np.median(errs, 1).tolist(),
                "members": pred.info.get("members"), "train_args": pred.info.get("args"),
                "checkpoint_bytes": size, "config": pred.model_config, "checkpoint": str(out.relative_to(ROOT)),
                "eval_seconds": time.time() - t0}
            seen = trained_on_every_motion(pred)  # trained on these motions too
            results["models"][kind]["in_sample"] = seen
            log(f"{kind} (shipped) on validation: " + " ".join(f"{v * 100:5.1f}" for v in errs.mean(1))
                + f"  (checkpoint {size / 1e6:.2f} MB)" + ("  IN SAMPLE: trained on every motion" if seen else ""))
            continue
        t0 = time.time()
        cfg, params, fc, info = run_kind(kind, task_tr, task_va, args, log)
        train_s = time.time() - t0
        if args.oracle_phase:
            errs = oracle_errors(cfg, params, fc, task_va, args)
            results["models"][kind] = {"val_mean_m": errs.mean(1).tolist(), "members": info, "oracle_phase": True,
                                       "train_seconds": train_s, "config": cfg}
            log(f"{kind} ensemble WITH THE TRUE PHASE AS INPUT (diagnostic) on validation: "
                + " ".join(f"{v * 100:5.1f}" for v in errs.mean(1)) + f"  (train {train_s:.0f}s)")
            continue
        tmp = Path(tempfile.gettempdir()) / f"jaxho_{args.tag}_{kind}"
        out = ROOT / "checkpoints" / f"dynamic_handover_{kind}" if args.ship else tmp
        extra = {"trained_on": f"{len(tr)} motions of handovers_dev.npz (split salt {args.salt}"
                              + (", training + validation)" if args.fit_all else ")"),
                 "members": info, "script": "experiments/real_predictors.py", "args": vars(args)}
        P.save_predictor(out, cfg, params, fc, extra)
        pred = P.load_predictor(out)
        errs = score.errors_by_share(pred, task_va)
        size = sum(f.stat().st_size for f in out.iterdir())
        results["models"][kind] = {"val_mean_m": errs.mean(1).tolist(), "val_median_m": np.median(errs, 1).tolist(),
                                   "members": info, "train_seconds": train_s, "checkpoint_bytes": size,
                                   "config": cfg,
                                   "checkpoint": str(out.relative_to(ROOT)) if out.is_relative_to(ROOT) else str(out)}
        log(f"{kind} ensemble on validation: " + " ".join(f"{v * 100:5.1f}" for v in errs.mean(1))
            + f"  (train {train_s:.0f}s, checkpoint {size / 1e6:.2f} MB)")
    (RESULTS / f"{args.tag}.json").write_text(json.dumps(results, indent=1))
    plot(results, RESULTS / f"{args.tag}.png")


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.array(results["fractions"]) * 100
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, v in results["baselines_val_mean_m"].items():
        ax.plot(f, np.array(v) * 100, "--o", label=f"baseline: {name.replace('_', ' ')}")
    for name, m in results["models"].items():
        ax.plot(f, np.array(m["val_mean_m"]) * 100, "-s", label=f"{name} ensemble")
    ax.set_xlabel("observed share of the motion (%)")
    ax.set_ylabel("mean handover-point error (cm)")
    ax.set_title(f"Validation ({results['n_val']} motions)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
