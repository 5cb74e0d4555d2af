"""Training recipe of the real-data handover-point predictors (what ``jaxho train`` runs on a real handover
dataset and ``experiments/real_predictors.py`` runs for the BENCHMARKS tables).

An ensemble of small nets (:mod:`jaxho.models`, LSTM or causal transformer) reads per-frame features of the
giver's wrists and hands (:func:`jaxho.predict.frame_features`) and outputs, after every sample, a handover point
through one of the heads of :func:`jaxho.predict.decode`. The loss is the Euclidean error in metres, weighted per
motion (:func:`loss_weights`): a share ``1 − eval_share`` of a motion's weight spread evenly over its prefixes,
the rest on the five prefixes the task scores in proportion to ``share_weights``. Augmentation keeps the scene
physical (:func:`augment`: a rotation about the vertical through the prior point, a translation, smooth
per-keypoint jitter like a tracker's) and adds time-warped copies (:func:`time_warp`). :meth:`Recipe.shipped`
gives the recipes of the shipped checkpoints (BENCHMARKS.md, "Real-data handover prediction").
"""

from __future__ import annotations

import dataclasses
import json
import time
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxho import models
from jaxho import predict as P
from jaxho._checks import (check_field_types, dict_differences, ensure_out_dir, finite_at_least, fresh_output,
                           replace_from_flags, run_key)
from jaxho.data import real


@dataclasses.dataclass(frozen=True)
class Recipe:
    """Hyper-parameters of :func:`train_ensemble` (the defaults are the shipped LSTM's recipe, trained on every
    motion with ``last=True``; :meth:`shipped` gives both shipped recipes).

    members: nets in the ensemble; hidden: width; steps, batch, lr, wd (AdamW weight decay), dropout;
    rot (degrees, uniform ±), trans (metres, std; z 0.3×), jitter (metres, std per keypoint): augmentation;
    vel_lag: frames of the velocity features; head, feature_set, center ("mean" | "geomedian"): see
    :mod:`jaxho.predict`; left_arm: keep the left-arm features; mirror_x: probability of reflecting a copy's world x
    through the prior point; warp: time-warp copies at speed 1 ± warp (0: none); eval_share, share_weights
    ("w20,w40,w60,w80,w100" or None for equal): the loss weights (:func:`loss_weights`); aux_phase: weight of an
    auxiliary phase output (training only); oracle_phase: diagnostic, the true phase as an input (not a
    predictor); eval_every: steps between validation evaluations; ema: decay of the evaluated parameter average;
    seed; last: keep each member's last average instead of the best validation step.
    """

    members: int = 5
    hidden: int = 64
    steps: int = 200
    batch: int = 128
    lr: float = 1e-3
    wd: float = 1e-3
    dropout: float = 0.1
    rot: float = 10.0
    trans: float = 0.05
    jitter: float = 0.003
    vel_lag: int = 2
    head: str = "anchor"
    feature_set: int = 2
    center: str = "geomedian"
    left_arm: bool = False
    mirror_x: float = 0.0
    warp: float = 0.15
    eval_share: float = 0.2
    share_weights: str | None = "0,0,0,0,1"
    aux_phase: float = 0.0
    oracle_phase: bool = False
    eval_every: int = 20
    ema: float = 0.9
    seed: int = 0
    last: bool = True

    @classmethod
    def shipped(cls, kind: str) -> "Recipe":
        """The recipe of ``checkpoints/dynamic_handover_<kind>`` (kind "lstm" or "transformer"; the shipped
        transformer also carries a post-hoc early shrinkage fitted by ``experiments/real_correction.py``)."""
        if kind == "lstm":
            return cls()
        if kind == "transformer":
            return cls(members=3, steps=150, batch=64, head="hand", feature_set=1, center="mean", eval_share=0.7,
                       share_weights=None)
        raise ValueError(f"kind must be 'lstm' or 'transformer', got {kind!r}")

    def __post_init__(self):
        check_field_types(self)
        for name in ("members", "hidden", "steps", "batch", "eval_every", "vel_lag"):
            finite_at_least(name, getattr(self, name), 1)
        for name in ("wd", "rot", "trans", "jitter", "aux_phase"):
            finite_at_least(name, getattr(self, name), 0.0)
        finite_at_least("lr", self.lr, 0.0, strict=True)
        for name in ("dropout", "mirror_x", "eval_share", "ema", "warp"):
            v = finite_at_least(name, getattr(self, name), 0.0)
            if v > 1 or (v == 1 and name in ("dropout", "warp")):
                raise ValueError(f"{name} must lie in [0, 1{')' if name in ('dropout', 'warp') else ']'}, got {v}")
        if self.head not in P.HEADS:
            raise ValueError(f"head must be one of {sorted(P.HEADS)}, got {self.head!r}")
        if self.feature_set not in (1, 2):
            raise ValueError(f"feature_set must be 1 or 2, got {self.feature_set!r}")
        if self.center not in ("mean", "geomedian"):
            raise ValueError(f"center must be 'mean' or 'geomedian', got {self.center!r}")
        if self.share_weights is not None:
            try:
                w = [float(v) for v in str(self.share_weights).split(",")]
            except ValueError:
                w = []
            if len(w) != len(real.FRACTIONS) or min(w) < 0 or sum(w) <= 0 or not np.all(np.isfinite(w)):
                raise ValueError(f"share_weights must be {len(real.FRACTIONS)} comma-separated weights >= 0 with a "
                                 f"positive sum, got {self.share_weights!r}")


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
    """Rotation matrices about z: theta (...,) → (..., 3, 3)."""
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


def make_fns(module, fc: P.FeatureConfig, recipe):
    """(features, absolute predictions, loss) of one net for ``recipe``: the Euclidean error in metres weighted per
    frame (:func:`loss_weights`), plus the optional auxiliary phase term."""
    def feats(X, L):  # (B, T, 12), (B,) → (B, T, F) (+ 1 with --oracle-phase)
        f = jax.vmap(lambda x: P.frame_features(x, fc))(X)
        if not recipe.oracle_phase:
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
        if recipe.aux_phase > 0:  # auxiliary head: the share of the motion seen so far, t / h (training only)
            valid = jnp.arange(X.shape[1])[None] < L[:, None]
            perr = jnp.abs(jax.nn.sigmoid(res[..., P.HEADS[fc.head]]) - true_share(X.shape[1], L))
            loss = loss + recipe.aux_phase * jnp.sum(perr * valid) / jnp.sum(valid)
        return loss

    return feats, predict_abs, loss_fn


def train_member(module, init_params, fc, data, recipe, seed, log):
    """One member: AdamW with warm-up and cosine decay, a Polyak average of the parameters (``recipe.ema``), the
    average evaluated on the validation prefixes every ``recipe.eval_every`` steps. Returns (mean validation
    error, parameters, step, errors at the five shares)."""
    Xtr, Ltr, Ytr, Wtr, Xva, Lva, Iva, Yva = data
    _, predict_abs, loss_fn = make_fns(module, fc, recipe)
    warmup = min(50, recipe.steps // 2)  # 50 in every recipe (steps >= 100); short runs still schedule
    sched = optax.warmup_cosine_decay_schedule(0.0, recipe.lr, warmup, recipe.steps, recipe.lr * 0.05)
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adamw(sched, weight_decay=recipe.wd))
    opt_state = opt.init(init_params)
    center = jnp.asarray(fc.center)

    @jax.jit
    def step(params, ema, opt_state, key):
        kb, ka, kd = jax.random.split(key, 3)
        idx = jax.random.choice(kb, Xtr.shape[0], (min(recipe.batch, Xtr.shape[0]),), replace=False)  # ≤ the pool
        X, Y = augment(ka, Xtr[idx], Ytr[idx], center, recipe.rot, recipe.trans, recipe.jitter, recipe.mirror_x)
        loss, g = jax.value_and_grad(loss_fn)(params, X, Y, Wtr[idx], Ltr[idx], kd)
        upd, opt_state = opt.update(g, opt_state, params)
        params = optax.apply_updates(params, upd)
        ema = jax.tree_util.tree_map(lambda e, p: recipe.ema * e + (1.0 - recipe.ema) * p, ema, params)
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
    for it in range(1, recipe.steps + 1):
        key, k = jax.random.split(key)
        params, ema, opt_state, loss = step(params, ema, opt_state, k)
        if it % recipe.eval_every == 0 or it == recipe.steps:
            e = np.asarray(val_errors(ema))  # the parameter average (Polyak/EMA) is what gets selected
            score = float(e.mean())
            if score < best[0] or (recipe.last and it == recipe.steps):  # --last: the last average, no selection
                best = (score, ema, it, e)
            log(f"  seed {seed} step {it:5d} loss {float(loss) * 100:5.2f} cm  val "
                + " ".join(f"{v * 100:5.1f}" for v in e) + f"  mean {score * 100:5.2f}  ({time.time() - t0:.0f}s)")
    return best


def stack(trees):
    """Member parameter trees stacked along a new leading axis."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)


def train_ensemble(kind: str, task_tr: real.HandoverTask, task_va: real.HandoverTask, recipe: "Recipe",
                   log=print, member_dir=None):
    """An ensemble of ``recipe.members`` nets of ``kind`` ("lstm" or "transformer") trained on ``task_tr``, each
    member's stopping step picked on ``task_va`` (the last parameter average with ``recipe.last``). Returns
    (model config, stacked member parameters, FeatureConfig, per-member info) — what
    :func:`jaxho.predict.save_predictor` writes. ``log`` gets one progress line every ``recipe.eval_every`` steps.

    ``member_dir``: a folder where each finished member is saved (``member_<k>.npz``, written atomically, with
    what makes two trainings the same: :func:`_run_key`), from which a rerun of the same training takes the
    finished members instead of training them again, so an interrupted run loses at most the member in progress.
    A member file of another training raises :class:`StaleMember`."""
    Xtr, Ltr, Ytr = pad_task(task_tr)
    fc = feature_config(Xtr, Ltr, Ytr, recipe.vel_lag, left_arm=recipe.left_arm, head=recipe.head,
                        feature_set=recipe.feature_set, center=recipe.center)
    nf = P.n_features(recipe.feature_set) + (1 if recipe.oracle_phase else 0)
    if recipe.warp > 0:
        scales = [1.0] + [float(v) for v in np.linspace(1 - recipe.warp, 1 + recipe.warp, 4)]
        Xtr, Ltr, Ytr = pad_task(time_warp(task_tr, scales))
    Xva, Lva, Yva = pad_task(task_va)
    sw = None if recipe.share_weights is None else [float(v) for v in recipe.share_weights.split(",")]
    Wtr = loss_weights(Ltr, Xtr.shape[1], recipe.eval_share, sw)
    Iva = eval_index(Lva)
    n_out = P.HEADS[recipe.head] + (1 if recipe.aux_phase > 0 else 0)
    if kind == "lstm":
        cfg = dict(kind="lstm", n_in=nf, n_out=n_out, hidden=recipe.hidden, n_layers=3,
                   mlp=[recipe.hidden], activation="relu", dropout=recipe.dropout)
    else:
        cfg = dict(kind="transformer", n_in=nf, n_out=n_out, d_model=recipe.hidden, n_layers=4,
                   n_heads=4, ff_dim=2 * recipe.hidden, mlp=[recipe.hidden], activation="relu", dropout=recipe.dropout)
    cfg = models.normalize_config(cfg)
    module = models.build(cfg)
    data = tuple(map(jnp.asarray, (Xtr, Ltr, Ytr, Wtr, Xva, Lva, Iva, Yva)))
    key = None
    if member_dir is not None:  # (experiments/real_predictors.py passes its argparse namespace, and no folder)
        key = _run_key(kind, recipe, task_tr, task_va)
        member_dir = Path(member_dir)
        member_dir.mkdir(parents=True, exist_ok=True)
    members, info = [], []
    for m in range(recipe.members):
        init = module.init(jax.random.PRNGKey(recipe.seed * 100 + m), jnp.zeros((1, 2, nf)))
        saved = None if member_dir is None else _load_member(member_dir / f"member_{m}.npz", init, key)
        if saved is not None:
            params, member_info = saved
            log(f"{kind} member {m}: taken from {member_dir} (trained before)")
        else:
            score, params, it, e = train_member(module, init, fc, data, recipe, recipe.seed * 100 + m, log)
            log(f"{kind} member {m}: best step {it}, val mean {score * 100:.2f} cm")
            member_info = {"seed": recipe.seed * 100 + m, "best_step": it, "val": [float(v) for v in e]}
            if member_dir is not None:
                _save_member(member_dir / f"member_{m}.npz", params, member_info, key)
        members.append(params)
        info.append(member_info)
    params = stack(members)
    return cfg, params, fc, info


class StaleMember(ValueError):
    """A saved member of another training (other kind, recipe, motions, precision or jaxho version)."""


def _run_key(kind, recipe, task_tr, task_va) -> dict:
    """What makes two trainings the same (a saved member is reused only by such a run)."""
    import hashlib

    def digest(task):
        h = hashlib.sha256()
        for name, x, t in zip(task.names, task.inputs, task.targets):
            h.update(str(name).encode())
            h.update(np.ascontiguousarray(x, np.float32).tobytes())
            h.update(np.ascontiguousarray(t, np.float32).tobytes())
        return h.hexdigest()

    return run_key(kind=kind, recipe=dataclasses.asdict(recipe), train_motions=digest(task_tr),
                   val_motions=digest(task_va))


def _save_member(path: Path, params, info: dict, key: dict) -> None:
    import os

    leaves = jax.tree_util.tree_leaves(params)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, info=np.array(json.dumps(info)), key=np.array(json.dumps(key)),
             **{f"p{i}": np.asarray(a) for i, a in enumerate(leaves)})
    os.replace(tmp, path)  # atomic: a kill mid-write leaves no half member


def _load_member(path: Path, like, key: dict):
    """(params shaped like ``like``, info) from a member file of this training (``key``), None if there is no
    usable file; :class:`StaleMember` if it belongs to another training."""
    if not path.is_file():
        return None
    leaves, treedef = jax.tree_util.tree_flatten(like)
    try:
        with np.load(path, allow_pickle=False) as z:
            saved_key = json.loads(str(z["key"]))
            got = [z[f"p{i}"] for i in range(len(leaves))]
            info = json.loads(str(z["info"]))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None  # damaged (not written by _save_member, which renames a finished file): train it again
    if saved_key != key:
        raise StaleMember(f"{path} is a member of another training ({', '.join(dict_differences(saved_key, key))}); "
                          "give another --out or remove its members/ folder")
    if any(g.shape != np.shape(a) for g, a in zip(got, leaves)):
        return None
    return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(g, jnp.asarray(a).dtype) for g, a in zip(got, leaves)]), info


# ----------------------------------------------------------------------------------------------- command line


def is_real_dataset(path) -> bool:
    """Whether ``path`` holds real handover motions (a ``handovers_dev.npz``-style archive with ``giver`` and
    ``offsets``, or a folder, as :func:`jaxho.data.real.load_motions` reads) rather than ``jaxho train``'s arrays."""
    import os
    import zipfile

    if os.path.isdir(path):
        return True
    try:
        with zipfile.ZipFile(path) as z:
            names = {n.removesuffix(".npy") for n in z.namelist()}
    except (OSError, zipfile.BadZipFile):
        return False
    return {"giver", "offsets"} <= names


def build_parser():
    import argparse

    p = argparse.ArgumentParser(
        prog="jaxho train --data <real handovers>", description="Train a handover-point predictor on real "
        "handovers (the recipe of the shipped checkpoints, jaxho.real_train) and write OUT/predictor, which "
        "jaxho.predict.load_predictor and `jaxho score --checkpoint OUT/predictor` read. (Any folder or "
        "handovers_dev.npz-style file as --data selects this mode.)")
    p.add_argument("--data", required=True, help="handovers_dev.npz or a folder of motion pickles")
    p.add_argument("--out", required=True, help="output folder: predictor/ (the checkpoint), members/ (each finished "
                   "member; the same command resumes from them after an interruption), scores.json, train.log")
    p.add_argument("--model", default="lstm", choices=("lstm", "transformer"),
                   help="network kind; its shipped recipe is the default (Recipe.shipped)")
    for flag, field, typ in (("members", "members", int), ("steps", "steps", int), ("hidden", "hidden", int),
                             ("batch", "batch", int), ("lr", "lr", float), ("weight-decay", "wd", float),
                             ("seed", "seed", int)):
        p.add_argument(f"--{flag}", dest=field, type=typ, default=None,
                       help=f"Recipe.{field} (default: the shipped recipe's)")
    p.add_argument("--val-fraction", type=float, default=real.DEFAULT_VAL_FRACTION,
                   help="share of the motions held out for validation scores (deterministic by name)")
    p.add_argument("--salt", default=real.DEFAULT_SPLIT_SALT, help="split salt (another salt: another split)")
    p.add_argument("--fit-all", action="store_true",
                   help="train on every motion, as the shipped checkpoints are (the validation scores are then in "
                        "sample)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def main(argv: list[str] | None = None) -> int:
    """``jaxho train --data <real handovers> --out DIR``: train, validate and write a predictor; the exit code.
    Progress goes to stderr (and DIR/train.log), a JSON summary to stdout, as the other train commands do."""
    import sys

    args = build_parser().parse_args(argv)
    out = Path(args.out)
    try:
        over = {k: getattr(args, k) for k in ("members", "steps", "hidden", "batch", "lr", "wd", "seed")
                if getattr(args, k) is not None}
        recipe = replace_from_flags(Recipe.shipped(args.model), {"wd": "weight-decay"}, **over)
        fresh_output(out, ("predictor",))
        try:
            task = real.load_task(args.data)
        except ValueError as e:
            raise ValueError(f"--data: {e}") from None
        try:
            tr, va = real.split_indices(task.names, args.val_fraction, args.salt)
        except ValueError as e:
            raise ValueError(f"--val-fraction: {e}") from None
        if len(tr) == 0 or len(va) == 0:
            raise ValueError(f"--val-fraction {args.val_fraction}: {len(tr)} training / {len(va)} validation "
                             f"motions of {len(task)}; both need at least one")
        out = ensure_out_dir(out)
    except (ValueError, OSError) as e:
        print(f"jaxho train: error: {e}", file=sys.stderr)
        return 2
    if args.fit_all:
        tr = np.sort(np.concatenate([tr, va]))
    with open(out / "train.log", "a") as logf:

        def log(s: str) -> None:
            if not args.quiet:
                print(s, file=sys.stderr, flush=True)
            logf.write(s + "\n")
            logf.flush()

        try:
            return _train_and_write(args, recipe, task, tr, va, out, log)
        except StaleMember as e:
            print(f"jaxho train: error: --out: {e}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            done = sorted((out / "members").glob("member_*.npz")) if (out / "members").is_dir() else []
            print("jaxho train: interrupted; " + (f"{len(done)} finished member(s) in {out / 'members'}: the same "
                  "command resumes from them" if done else "no member had finished (each takes a while); the same "
                  "command starts again"), file=sys.stderr)
            return 130


def _train_and_write(args, recipe: Recipe, task, tr, va, out: Path, log) -> int:
    import os
    import shutil

    from jaxho import score

    task_tr, task_va = task.subset(tr), task.subset(va)
    log(f"{args.model}: {len(tr)} training / {len(va)} validation motions of {args.data}"
        + (" (--fit-all: validation is in sample)" if args.fit_all else "") + f"; {recipe}")
    t0 = time.time()
    cfg, params, fc, info = train_ensemble(args.model, task_tr, task_va, recipe, log, member_dir=out / "members")
    extra = {"trained_on": f"{len(tr)} motions of {Path(args.data).name} (split salt {args.salt}"
                           + (", training + validation)" if args.fit_all else ")"),
             "members": info, "script": "jaxho train", "recipe": dataclasses.asdict(recipe),
             "args": {"fit_all": bool(args.fit_all), "salt": args.salt, "val_fraction": args.val_fraction}}
    tmp = out / "predictor.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    P.save_predictor(tmp, cfg, params, fc, extra)
    os.replace(tmp, out / "predictor")  # whole or not at all: an interrupted save leaves no half predictor
    pred = P.load_predictor(out / "predictor")
    errs = score.errors_by_share(pred, task_va)
    base = score.baselines(task_va, mean_point=task_tr.targets.mean(0))
    rows = {"predictor": errs.mean(1), **{k: e.mean(1) for k, e in base.items()}}
    log(f"validation ({len(va)} motions{', in sample' if args.fit_all else ''}), mean error in cm at "
        + " / ".join(f"{f:.0%}" for f in real.FRACTIONS) + ":")
    for name, v in rows.items():
        log(f"  {name:40s} " + " ".join(f"{x * 100:5.1f}" for x in v))
    scores = {"fractions": list(real.FRACTIONS), "n_train": len(tr), "n_val": len(va), "in_sample": args.fit_all,
              "val_mean_m": {k: [float(x) for x in v] for k, v in rows.items()}, "train_seconds": time.time() - t0}
    (out / "scores.tmp.json").write_text(json.dumps(scores, indent=1))
    os.replace(out / "scores.tmp.json", out / "scores.json")
    split = "" if args.fit_all else (" --split val" + ("" if args.salt == real.DEFAULT_SPLIT_SALT else
                                                        f" --salt {args.salt}")
                                     + ("" if args.val_fraction == real.DEFAULT_VAL_FRACTION else
                                        f" --val-fraction {args.val_fraction}"))
    log(f"wrote {out / 'predictor'} ({time.time() - t0:.0f} s); score it on the motions it did not see with "
        f"`jaxho score --data {args.data} --checkpoint {out / 'predictor'}{split}`")
    print(json.dumps({"out": str(out / "predictor"), "val_mean_m": scores["val_mean_m"]["predictor"],
                      "in_sample": bool(args.fit_all), "wall_s": round(time.time() - t0, 1)}))
    return 0
