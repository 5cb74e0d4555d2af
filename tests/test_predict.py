"""Real-data predictors (jaxho.predict): shapes, NaN robustness, streaming = batch, checkpoint round trip."""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxho import models
from jaxho import predict as P

ROOT = Path(__file__).parents[1]
SHIPPED = [ROOT / "checkpoints" / f"dynamic_handover_{k}" for k in ("lstm", "transformer")]


def motion(n=23, seed=0):
    """A plausible (n, 12) giver prefix: both arms, the right hand sweeping toward the receiver."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)[:, None]
    lw, rw = np.array([0.15, 0.1, 1.0]), np.array([0.25, -0.3, 1.05])
    lw = lw + 0.01 * rng.normal(size=(n, 3))
    rw = rw + t * np.array([-0.1, -0.25, 0.08]) + 0.005 * rng.normal(size=(n, 3))
    fore = np.array([0.0, -0.05, 0.0])
    return np.concatenate([lw, lw + fore, rw, rw + fore], -1).astype(np.float32)


def tiny_predictor(tmp_path, kind, members=2, head="hand", feature_set=1, n_aux=0):
    n_out = P.HEADS[head] + n_aux
    nf = P.n_features(feature_set)
    if kind == "lstm":
        cfg = dict(kind="lstm", n_in=nf, n_out=n_out, hidden=8, n_layers=3, mlp=[8])
    else:
        cfg = dict(kind="transformer", n_in=nf, n_out=n_out, d_model=8, n_layers=2, n_heads=2,
                   ff_dim=16, mlp=[8])
    cfg = models.normalize_config(cfg)
    module = models.build(cfg)
    ps = [module.init(jax.random.PRNGKey(k), np.zeros((1, 2, nf), np.float32)) for k in range(members)]
    params = jax.tree_util.tree_map(lambda *a: np.stack(a), *ps)
    x = motion(40)
    center = np.array([0.24, -0.6, 1.14], np.float32)
    raw = P.raw_features_np(x, 2, center=center, feature_set=feature_set)
    fc = P.FeatureConfig(center=center, fill=x[0],
                         feat_mean=raw.mean(0).astype(np.float32), feat_std=(raw.std(0) + 0.01).astype(np.float32),
                         feat_mask=np.r_[np.zeros(6), np.ones(nf - 6)].astype(np.float32), head=head,
                         hand_offset=np.array([0.02, -0.03, 0.04], np.float32) if head == "anchor" else None,
                         feature_set=feature_set)
    path = tmp_path / f"pred_{kind}_{head}_{feature_set}_{n_aux}"
    P.save_predictor(path, cfg, params, fc, {"note": "test"})
    return path


@pytest.fixture(scope="module", params=[("lstm", "hand", 1), ("lstm", "anchor", 2), ("transformer", "anchor", 2)],
                ids=lambda p: "-".join(map(str, p)))
def tiny(request, tmp_path_factory):
    kind, head, fs = request.param
    return P.load_predictor(tiny_predictor(tmp_path_factory.mktemp("ckpt"), kind, head=head, feature_set=fs))


def test_gated_head_starts_at_the_prior():
    fc = P.FeatureConfig(center=np.array([0.2, -0.6, 1.1], np.float32), fill=np.zeros(12, np.float32),
                         feat_mean=np.zeros(43, np.float32), feat_std=np.ones(43, np.float32), head="gated")
    hand = np.array([0.3, -0.3, 1.0], np.float32)
    y = np.asarray(P.decode(fc, hand, np.zeros(4, np.float32)))
    np.testing.assert_allclose(y, fc.center + (hand - fc.center) / (1 + np.exp(P.GATE_SHIFT)), atol=1e-6)
    y = np.asarray(P.decode(fc, hand, np.array([100.0, 0.1, 0, 0], np.float32)))
    np.testing.assert_allclose(y, hand + [0.1 * fc.target_scale, 0, 0], atol=1e-6)


def test_anchor_head_is_prior_or_hand_plus_offset():
    fc = P.FeatureConfig(center=np.array([0.2, -0.6, 1.1], np.float32), fill=np.zeros(12, np.float32),
                         feat_mean=np.zeros(50, np.float32), feat_std=np.ones(50, np.float32), head="anchor",
                         hand_offset=np.array([0.02, -0.03, 0.04], np.float32), feature_set=2)
    hand = np.array([0.3, -0.3, 1.0], np.float32)
    y = np.asarray(P.decode(fc, hand, np.array([-100.0, 0, 0, 0], np.float32)))
    np.testing.assert_allclose(y, fc.center, atol=1e-6)  # gate closed: the prior mean point
    y = np.asarray(P.decode(fc, hand, np.array([100.0, 0, 0, 0], np.float32)))
    np.testing.assert_allclose(y, hand + fc.hand_offset, atol=1e-6)  # gate open: hand + typical offset
    d = fc.to_json()
    assert P.FeatureConfig.from_json(d).feature_set == 2
    d.pop("hand_offset")
    with pytest.raises(ValueError, match="hand_offset"):
        P.FeatureConfig.from_json(d)


def test_feature_set_2_columns():
    """The 7 extra right-hand columns: speed, distance to the centre, distance moved, slow velocity and its norm."""
    x = motion(30).astype(np.float64)
    c = np.array([0.24, -0.6, 1.14])
    f1 = P.raw_features_np(x, 2, center=c, feature_set=1)
    f2 = P.raw_features_np(x, 2, center=c, feature_set=2)
    assert f2.shape == (30, 50)
    np.testing.assert_allclose(f2[:, :43], f1, atol=1e-6)
    rh = x[:, 9:12]
    np.testing.assert_allclose(f2[:, 43], np.linalg.norm(f1[:, 21:24], axis=1), atol=1e-4)
    np.testing.assert_allclose(f2[:, 44], np.linalg.norm(rh - c, axis=1), atol=1e-4)
    np.testing.assert_allclose(f2[:, 45], np.linalg.norm(rh - rh[0], axis=1), atol=1e-4)
    lag = 2 * P.LONG_LAG_FACTOR
    np.testing.assert_allclose(f2[10, 46:49], (rh[10] - rh[10 - lag]) * 15.0 / lag, atol=1e-4)
    np.testing.assert_allclose(f2[2, 46:49], (rh[2] - rh[0]) * 15.0 / 2, atol=1e-4)
    np.testing.assert_allclose(f2[0, 46:49], 0.0, atol=1e-6)


def test_shape_and_finite(tiny):
    y = tiny(motion(17))
    assert y.shape == (3,) and np.all(np.isfinite(y))
    allp = tiny.predict_all(motion(17))
    assert allp.shape == (17, 3)
    np.testing.assert_allclose(allp[-1], y, atol=1e-6)
    assert tiny(motion(1)).shape == (3,)


def test_nan_dropouts_give_finite_predictions(tiny):
    x = motion(20)
    x[3:6, 9:12] = np.nan  # right hand lost for 3 frames
    x[10, :] = np.nan  # whole sample lost
    x[0, 0:3] = np.inf  # first sample: a keypoint never seen yet
    assert np.all(np.isfinite(tiny(x)))
    assert np.all(np.isfinite(tiny.predict_all(x)))
    assert np.all(np.isfinite(tiny(np.full((4, 12), np.nan))))
    # a lost keypoint equals its constant-velocity continuation for EXTRAPOLATE_FRAMES frames, then held there
    clean = motion(20)
    held = clean.copy()
    held[12:17, 9:12] = np.nan
    v = clean[11, 9:12] - clean[10, 9:12]
    rep = clean.copy()
    rep[12:17, 9:12] = clean[11, 9:12] + np.minimum(np.arange(1, 6), P.EXTRAPOLATE_FRAMES)[:, None] * v
    np.testing.assert_allclose(tiny.predict_all(held), tiny.predict_all(rep), atol=1e-5)


def test_prior_point_until_the_handing_hand_is_seen(tiny):
    """No finite sample of the right hand (keypoint 15) yet: the prediction is the prior point ``center``, in
    batch and streaming alike; from its first sample on, the network's."""
    c = np.asarray(tiny.features.center, np.float32)
    np.testing.assert_allclose(tiny(np.full((4, 12), np.nan)), c, atol=1e-7)
    x = motion(12, seed=6)
    x[:3, 9:12] = np.nan  # the other keypoints are seen from frame 0
    x[1, 9] = 0.5  # one coordinate alone is not a sample
    y = tiny.predict_all(x)
    np.testing.assert_allclose(y[:3], np.broadcast_to(c, (3, 3)), atol=1e-7)
    assert np.min(np.linalg.norm(y[3:] - c, axis=1)) > 1e-4
    s = tiny.stream()
    np.testing.assert_allclose(np.stack([s.update(v) for v in x]), y, atol=2e-5)


def test_far_coordinates_are_dropouts(tiny):
    """A finite coordinate beyond MAX_COORD (float32 overflow in the features otherwise) is a dropout: the
    predictions stay finite, earlier rows unchanged (causal), and equal to the same sample given as NaN."""
    x = motion(14, seed=8)
    far, lost = x.copy(), x.copy()
    far[9, 9] = 1e19
    lost[9, 9:12] = np.nan
    y = tiny.predict_all(far)
    assert np.all(np.isfinite(y))
    np.testing.assert_allclose(y, tiny.predict_all(lost), atol=1e-6)
    np.testing.assert_allclose(y[:9], tiny.predict_all(x)[:9], atol=1e-6)
    s = tiny.stream()
    np.testing.assert_allclose(np.stack([s.update(v) for v in far]), y, atol=2e-5)
    # beyond float32's range (a float64 prefix): the same dropout, and no overflow RuntimeWarning on the way
    huge = np.asarray(x, np.float64)
    huge[9, 9] = 1e300
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(tiny.predict_all(huge), y, atol=1e-6)
        s = tiny.stream()
        np.testing.assert_allclose(np.stack([s.update(v) for v in huge]), y, atol=2e-5)


def test_bucket_lengths():
    """Prefixes are padded to a power of two up to 512 samples, then to a multiple of 256 (the transformer's cost
    grows as n²: 4,097 samples padded to 8,192 took 4× the time and memory of 4,096)."""
    for n in (1, 15, 16, 17, 300, 512, 513, 4096, 4097, 10_000):
        b = P._bucket(n)
        assert b >= n and b - n < max(n, 256) and (b & (b - 1) == 0 if n <= 512 else b % 256 == 0)
    assert P._bucket(4097) == 4352


def test_fill_dropouts_extrapolates_then_holds():
    fill = np.arange(12, dtype=np.float32)
    x = np.full((9, 12), np.nan, np.float32)
    x[1, :3], x[3, :3] = 1.0, 2.0  # keypoint 0: seen at frames 1 and 3 (velocity 0.5 a frame), then lost
    x[:, 3:6] = np.arange(9)[:, None]  # keypoint 1: never lost
    x[4, 6] = np.inf  # keypoint 2: only one finite sample ...
    x[2, 6:9] = 7.0  # ... at frame 2: velocity 0, so it holds
    out = np.asarray(P.fill_dropouts(x, fill))
    np.testing.assert_array_equal(out[0, :3], fill[:3])  # before its first sample: the fill
    # frame 2: one sample so far, so held; from frame 4 on at 0.5 a frame for 3 frames, then held
    np.testing.assert_allclose(out[:, 0], [0.0, 1.0, 1.0, 2.0, 2.5, 3.0, 3.5, 3.5, 3.5])
    np.testing.assert_array_equal(out[:, 3:6], x[:, 3:6])  # finite samples pass unchanged
    np.testing.assert_array_equal(out[2:, 6:9], 7.0)
    np.testing.assert_array_equal(out[:, 9:12], np.broadcast_to(fill[9:12], (9, 3)))  # never seen: fill
    held = np.asarray(P.fill_dropouts(x, fill, 0))  # 0: hold at once
    np.testing.assert_allclose(held[:, 0], [0.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0])


def test_extrapolate_frames_config(tiny, tmp_path):
    """features.extrapolate_frames: saved, loaded (absent = EXTRAPOLATE_FRAMES), validated, used by batch and
    stream alike."""
    assert tiny.features.extrapolate_frames == P.EXTRAPOLATE_FRAMES
    fc0 = tiny.features.replace(extrapolate_frames=0)
    assert P.FeatureConfig.from_json(fc0.to_json()).extrapolate_frames == 0
    d = tiny.features.to_json()
    del d["extrapolate_frames"]
    assert P.FeatureConfig.from_json(d).extrapolate_frames == P.EXTRAPOLATE_FRAMES
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="extrapolate_frames"):
            P.FeatureConfig.from_json(dict(d, extrapolate_frames=bad))
    x = motion(16, seed=5)
    x[8:13, 9:12] = np.nan
    hold = dataclasses.replace(tiny, features=fc0)
    y_hold, y_ext = hold.predict_all(x), tiny.predict_all(x)
    assert np.max(np.abs(y_hold[8:] - y_ext[8:])) > 1e-4 and np.allclose(y_hold[:8], y_ext[:8], atol=1e-6)
    s = hold.stream()
    np.testing.assert_allclose(np.stack([s.update(v) for v in x]), y_hold, atol=2e-5)


def test_stream_equals_batch(tiny):
    x = motion(21, seed=3)
    x[5, 9:12] = np.nan
    x[9:14, 0:3] = np.nan  # longer than EXTRAPOLATE_FRAMES: continued, then held
    x[0, 6:9] = np.nan  # not seen at the first sample
    s = tiny.stream()
    ys = np.stack([s.update(v) for v in x])
    np.testing.assert_allclose(ys, tiny.predict_all(x), atol=2e-5)


def test_stream_outgrows_its_transformer_cache(tiny, monkeypatch):
    """A stream longer than the key/value cache moves to a longer one that keeps its keys and values: no change,
    and one network step per sample (it used to replay every earlier sample: seconds at a growth)."""
    monkeypatch.setattr(P.PredictorStream, "CACHE_LEN", 4)
    calls = []
    step = P._tf_step
    monkeypatch.setattr(P, "_tf_step", lambda *a: calls.append(1) or step(*a))
    x = motion(21, seed=4)
    s = tiny.stream()
    ys = np.stack([s.update(v) for v in x])
    if tiny.kind == "transformer":
        assert s._cache_len == 32  # 4 → 8 → 16 → 32
        assert len(calls) == len(x)
    s = tiny.stream(max_len=len(x))  # sized up front: never grows
    np.testing.assert_allclose(np.stack([s.update(v) for v in x]), ys, atol=2e-5)
    if tiny.kind == "transformer":
        assert s._cache_len == len(x)
    for bad in (0, -3, 2.5, True, "8"):
        with pytest.raises(ValueError, match="max_len"):
            tiny.stream(max_len=bad)
    np.testing.assert_allclose(ys, tiny.predict_all(x), atol=2e-5)


def test_bad_input(tiny):
    with pytest.raises(ValueError, match="prefix"):
        tiny(np.zeros((5, 11)))
    with pytest.raises(ValueError, match="prefix"):
        tiny(np.zeros((0, 12)))
    with pytest.raises(ValueError, match="sample"):
        tiny.stream().update(np.zeros(13))
    # not silently cast: NumPy dropped an imaginary part with only a warning and read True as 1
    for bad in (np.ones((3, 12), complex), np.ones((3, 12), bool), "abc", None, [[0.0] * 12, [0.0] * 11]):
        with pytest.raises(ValueError, match="prefix"):
            tiny(bad)
    for bad in (np.ones(12, complex), np.ones(12, bool), "a" * 12, None):
        with pytest.raises(ValueError, match="sample"):
            tiny.stream().update(bad)


def test_round_trip_and_bad_checkpoints(tmp_path):
    path = tiny_predictor(tmp_path, "lstm")
    a, b = P.load_predictor(path), P.load_predictor(path)
    np.testing.assert_array_equal(a(motion(9)), b(motion(9)))
    assert a.n_members == 2 and a.info["note"] == "test"
    cfg = json.loads((path / "config.json").read_text())
    cfg["model"]["hidden"] = 16
    (path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="do not match"):
        P.load_predictor(path)
    cfg["format"] = "something-else"
    (path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="format"):
        P.load_predictor(path)
    with pytest.raises(ValueError, match="path"):
        P.load_predictor(tmp_path / "missing")


def test_inconsistent_checkpoints_are_refused_by_name(tmp_path):
    """Edited or damaged checkpoint folders: a ValueError that names the key or file, never a NaN predictor."""
    import shutil

    src = tiny_predictor(tmp_path, "lstm")
    base = json.loads((src / "config.json").read_text())

    def variant(name, edit=None, params=None, raw=None):
        path = tmp_path / name
        shutil.copytree(src, path)
        if raw is not None:
            (path / "config.json").write_text(raw)
        elif edit is not None:
            cfg = json.loads(json.dumps(base))
            edit(cfg)
            (path / "config.json").write_text(json.dumps(cfg))
        if params is not None:
            params(path / "params.npz")
        return path

    def nan_params(f):
        with np.load(f) as d:
            flat = {k: d[k] for k in d.files}
        first = sorted(flat)[0]
        flat[first] = np.full_like(flat[first], np.nan)
        np.savez(f, **flat)

    cases = [
        (variant("no_model", lambda c: c.pop("model")), r"lacks keys \['model'\]"),
        (variant("list", raw="[1, 2]"), "not a jaxho-handover-predictor"),
        (variant("badjson", raw="{"), "not valid JSON"),
        (variant("members", lambda c: c.update(n_members="five")), "n_members"),
        (variant("no_center", lambda c: c["features"].pop("center")), r"missing keys \['center'\]"),
        (variant("center2", lambda c: c["features"].update(center=[0.0, 1.0])), "center must hold 3"),
        (variant("nan_center", lambda c: c["features"].update(center=[0.0, float("nan"), 1.0])), "center contains NaN"),
        (variant("lag0", lambda c: c["features"].update(vel_lag=0)), "vel_lag"),
        (variant("scale0", lambda c: c["features"].update(target_scale=0.0)), "target_scale"),
        (variant("nan_params", params=nan_params), "NaN or inf parameters"),
        (variant("trunc", params=lambda f: f.write_bytes(f.read_bytes()[:200])), "cannot read"),
        (variant("hidden", lambda c: c["model"].update(hidden=16)), r"do not match the model config; first differences: .*\("),
        (variant("hidden_str", lambda c: c["model"].update(hidden="x")), r"config.json: model: .*hidden"),
        (variant("lag_list", lambda c: c["features"].update(vel_lag=[2])), "vel_lag must be an integer"),
        (variant("scale_str", lambda c: c["features"].update(target_scale="0.1")), "target_scale must be a number"),
        (variant("info_list", lambda c: c.update(info=[1])), "info must be a JSON object"),
    ]
    for path, match in cases:
        with pytest.raises(ValueError, match=match):
            P.load_predictor(path)
    model_dir = tmp_path / "train_model"
    model_dir.mkdir()
    (model_dir / "config.json").write_text("{}")
    (model_dir / "params.msgpack").write_bytes(b"")
    with pytest.raises(ValueError, match="jaxho train"):  # what `jaxho train` writes is another kind of model
        P.load_predictor(model_dir)


def test_auxiliary_outputs_are_ignored(tmp_path):
    """Outputs beyond the head's (training-only auxiliary heads) never reach the point; too few are refused."""
    fc = P.FeatureConfig(center=np.array([0.2, -0.6, 1.1], np.float32), fill=np.zeros(12, np.float32),
                         feat_mean=np.zeros(43, np.float32), feat_std=np.ones(43, np.float32), head="hand")
    hand = np.array([0.3, -0.3, 1.0], np.float32)
    out = np.array([0.1, -0.2, 0.3], np.float32)
    for extra in ([7.0], [-3.0, 2.0]):
        np.testing.assert_array_equal(P.decode(fc, hand, np.r_[out, extra].astype(np.float32)),
                                      P.decode(fc, hand, out))
    pred = P.load_predictor(tiny_predictor(tmp_path, "lstm", members=1, n_aux=1))
    x = motion(10)
    s = pred.stream()
    np.testing.assert_allclose([s.update(v) for v in x][-1], pred(x), atol=1e-5)
    path = tiny_predictor(tmp_path, "lstm", members=1)
    cfg = json.loads((path / "config.json").read_text())
    cfg["model"]["n_out"] = 2
    (path / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="n_out"):
        P.load_predictor(path)


def test_x64_mode(tmp_path):
    path = tiny_predictor(tmp_path, "lstm", members=1)
    y32 = P.load_predictor(path)(motion(12))
    with jax.enable_x64(True):
        pred = P.load_predictor(path)
        y64 = pred(motion(12))
        s = pred.stream()
        ys = [s.update(v) for v in motion(12)]
    np.testing.assert_allclose(y64, y32, atol=1e-5)
    np.testing.assert_allclose(ys[-1], y32, atol=1e-5)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_checkpoint(path):
    if not (path / "config.json").exists():
        pytest.skip(f"{path.name} not shipped yet")
    size = sum(f.stat().st_size for f in path.iterdir())
    assert size < 3_000_000
    pred = P.load_predictor(path)
    x = motion(30, seed=5)
    x[7, 9:12] = np.nan
    y = pred(x)
    assert y.shape == (3,) and np.all(np.isfinite(y))
    assert np.linalg.norm(y - np.array([0.24, -0.6, 1.14])) < 1.0  # a point in the scene, not far off
    s = pred.stream()
    ys = np.stack([s.update(v) for v in x[:12]])
    np.testing.assert_allclose(ys, pred.predict_all(x[:12]), atol=5e-5)


@pytest.mark.parametrize("by", sorted(P.CORRECTION_BY))
@pytest.mark.parametrize("kind,head,fs", [("lstm", "anchor", 2), ("transformer", "hand", 1)])
def test_correction_applied_and_stream_equals_batch(tmp_path, kind, head, fs, by):
    """config.json "correction": read by load_predictor, applied as c + σ(a + b·z)(point − c) in both paths."""
    path = tiny_predictor(tmp_path, kind, head=head, feature_set=fs)
    plain = P.load_predictor(path)
    assert plain.correction is None  # absent key: off, older checkpoints load unchanged
    cfg = json.loads((path / "config.json").read_text())
    cfg["correction"] = {"by": by, "a": -1.0, "b": 8.0 if by == "moved" else 1.5}
    (path / "config.json").write_text(json.dumps(cfg))
    pred = P.load_predictor(path)
    assert pred.correction == P.Correction(by=by, a=-1.0, b=cfg["correction"]["b"])
    x = motion(21, seed=4)
    x[0, 9:12] = np.nan  # right hand not seen at the first sample: its fill is the first hand
    x[5, 9:12] = np.nan
    x[11, :] = np.nan
    y0, y = plain.predict_all(x), pred.predict_all(x)
    assert np.all(np.isfinite(y))
    # the formula, from the uncorrected output and the dropout-filled right hand
    xf = np.asarray(P.fill_dropouts(x, plain.features.fill), np.float64)
    rh = xf[:, 9:12]
    z = np.linalg.norm(rh - rh[0], axis=1) if by == "moved" else np.arange(len(x)) / 15.0
    w = 1.0 / (1.0 + np.exp(-(-1.0 + cfg["correction"]["b"] * z)))
    c = np.asarray(plain.features.center, np.float64)
    np.testing.assert_allclose(y, c + w[:, None] * (y0 - c), atol=2e-5)
    assert np.max(np.abs(y - y0)) > 1e-3  # it is applied (w ≈ 0.27 at the first sample)
    s = pred.stream()
    ys = np.stack([s.update(v) for v in x])
    np.testing.assert_allclose(ys, y, atol=2e-5)
    assert np.all(np.isfinite(pred(np.full((3, 12), np.nan))))


def test_correction_config_checks(tmp_path):
    path = tiny_predictor(tmp_path, "lstm")
    cfg = json.loads((path / "config.json").read_text())
    for bad, msg in [({"by": "speed", "a": 0, "b": 1}, "by"), ({"by": "moved", "a": 0}, "b"),
                     ({"by": "moved", "a": 0, "b": float("nan")}, "finite"), ({"a": 0, "b": 1, "w": 2}, "expected")]:
        cfg["correction"] = bad
        (path / "config.json").write_text(json.dumps(cfg))
        with pytest.raises(ValueError, match=msg):
            P.load_predictor(path)
    # save_predictor writes it; the loaded one matches
    pred = P.load_predictor(tiny_predictor(tmp_path, "lstm"))
    corr = P.Correction(by="time", a=0.5, b=2.0)
    P.save_predictor(tmp_path / "c", pred.model_config, pred.params, pred.features, {"note": "c"}, correction=corr)
    assert P.load_predictor(tmp_path / "c").correction == corr


def motion_folder(tmp_path, n_motions: int):
    """A folder of ``n_motions`` source-format motion pickles (the original dataset's layout)."""
    import pickle

    folder = tmp_path / "whole_motions"
    folder.mkdir()
    rng = np.random.default_rng(3)
    for i in range(n_motions):
        n = 20 + 4 * (i % 3)
        g = np.zeros((n, 34, 3), np.float32) + np.array([0.0, 0.0, 1.0], np.float32)
        g[:, [7, 8, 14, 15]] = motion(n, seed=i).reshape(n, 4, 3)
        r = g + np.array([0.6, 0.0, 0.0], np.float32) + 0.02 * rng.normal(size=g.shape).astype(np.float32)
        d = {"pose_giver": g, "pose_receiver": r, "pose_object": g[:, 15], "quat_object": np.tile([1.0, 0, 0, 0], (n, 1))}
        with open(folder / f"motion_normal_{i}.pkl", "wb") as fh:
            pickle.dump(d, fh)
    return folder


def test_train_command_on_real_handovers(tmp_path, capsys):
    """``jaxho train --data <real handovers>`` trains a handover-point predictor with the shipped recipe into
    OUT/predictor, which load_predictor and ``jaxho score`` read; bad options are named."""
    from jaxho import real_train, score, train
    from jaxho.data import real

    folder = motion_folder(tmp_path, 8)
    assert real_train.is_real_dataset(folder) and not real_train.is_real_dataset(tmp_path / "missing.npz")
    task = real.load_task(folder)
    tr, va = real.split_indices(task.names, 0.5)
    assert len(tr) and len(va)
    out = tmp_path / "run"
    small = ["--members", "1", "--steps", "2", "--hidden", "8", "--batch", "4", "--val-fraction", "0.5"]
    assert train.main(["--data", str(folder), "--out", str(out), *small]) == 0
    cap = capsys.readouterr()
    assert "mean handover point" in cap.err and "--split val" in cap.err  # progress on stderr, as everywhere
    assert json.loads(cap.out)["out"] == str(out / "predictor")  # the summary on stdout
    pred = P.load_predictor(out / "predictor")
    assert pred.n_members == 1 and pred.info["recipe"]["steps"] == 2 and pred.features.head == "anchor"
    assert np.all(np.isfinite(pred(task.inputs[0])))
    res = json.loads((out / "scores.json").read_text())
    assert res["n_val"] == len(va) and len(res["val_mean_m"]["predictor"]) == 5
    assert score.main(["--data", str(folder), "--checkpoint", str(out / "predictor")]) == 0
    assert "run/predictor" in capsys.readouterr().out
    assert score.main(["--data", str(folder), "--checkpoint", str(out / "predictor"), "--split", "val",
                       "--val-fraction", "0.5"]) == 0
    assert "every motion scored here is held out" in capsys.readouterr().out
    from jaxho.synthetic_predictor import load_synthetic_predictor

    with pytest.raises(ValueError, match="real-data handover-point predictor"):  # `jaxho demo --model` says so
        load_synthetic_predictor(out / "predictor")
    with pytest.raises(ValueError, match="predictor"):  # the output folder itself: the hint names predictor/
        P.load_predictor(out)
    assert train.main(["--data", str(folder), "--out", str(out), *small]) == 2  # never overwrites
    assert "exists" in capsys.readouterr().err
    # an interrupted run resumes from its finished members (here: all of them), giving the same predictor
    import shutil

    shutil.rmtree(out / "predictor")
    assert train.main(["--data", str(folder), "--out", str(out), *small]) == 0
    assert "taken from" in capsys.readouterr().err
    again = P.load_predictor(out / "predictor")
    for a, b in zip(jax.tree_util.tree_leaves(again.params), jax.tree_util.tree_leaves(pred.params)):
        np.testing.assert_array_equal(a, b)
    shutil.rmtree(out / "predictor")  # members of another recipe are never mixed in
    assert train.main(["--data", str(folder), "--out", str(out), *small, "--seed", "1"]) == 2
    assert "another training (recipe.seed 0 -> 1)" in capsys.readouterr().err
    # a run that failed before any member was saved does not block its folder
    assert train.main(["--data", str(folder), "--out", str(tmp_path / "r2"), *small, "--lr", "-1"]) == 2
    capsys.readouterr()
    (tmp_path / "r2" / "members").mkdir(parents=True)
    assert train.main(["--data", str(folder), "--out", str(tmp_path / "r2"), *small[:2], "--steps", "1",
                       *small[4:]]) == 0
    for flag, bad in (("--members", "0"), ("--lr", "-1"), ("--steps", "0")):
        assert train.main(["--data", str(folder), "--out", str(tmp_path / "bad"), *small, flag, bad]) == 2
        assert flag in capsys.readouterr().err
    assert train.main(["--data", str(folder), "--out", str(tmp_path / "bad"), *small[:-2], "--val-fraction",
                       "0.01"]) == 2
    assert "--val-fraction" in capsys.readouterr().err


def test_score_command(tmp_path, capsys):
    """``jaxho score``: one predict_all pass per motion gives the per-prefix errors; JSON, plot, bad --data."""
    from jaxho import score
    from jaxho.data import real

    folder = motion_folder(tmp_path, 3)
    ckpt = tiny_predictor(tmp_path, "lstm", members=1)
    pred = P.load_predictor(ckpt)
    task = real.load_task(folder)
    np.testing.assert_allclose(score.errors_by_share(pred, task), real.evaluate(task, pred)["errors"], atol=1e-5)
    out_json, out_png = tmp_path / "s.json", tmp_path / "s.png"
    assert score.main(["--data", str(folder), "--checkpoint", str(ckpt), "--json", str(out_json),
                       "--plot", str(out_png)]) == 0
    res = json.loads(out_json.read_text())
    assert res["n_motions"] == 3 and len(res["mean_m"][ckpt.name]) == 5 and out_png.stat().st_size > 0
    assert set(res["mean_m"]) == {ckpt.name, *score.baselines(task)}
    assert ckpt.name in capsys.readouterr().out
    assert score.main(["--data", str(tmp_path / "missing.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert score.main(["--data", str(folder), "--checkpoint", str(tmp_path / "nothing")]) == 2
    assert "--checkpoint" in capsys.readouterr().err
    (tmp_path / "junk.npz").write_bytes(b"not an npz")
    assert score.main(["--data", str(tmp_path / "junk.npz")]) == 2
    assert "--data" in capsys.readouterr().err
    for flag in ("--json", "--plot"):  # refused before the scoring, not after it
        assert score.main(["--data", str(folder), "--checkpoint", str(ckpt), flag, str(tmp_path / "no" / "x")]) == 2
        assert f"{flag} " in capsys.readouterr().err
        assert score.main(["--data", str(folder), "--checkpoint", str(ckpt), flag, str(tmp_path)]) == 2
        assert "is a folder" in capsys.readouterr().err
    assert score.main(["--data", str(folder), "--checkpoint", str(ckpt), "--plot", str(tmp_path / "p.foo")]) == 2
    assert "must end in" in capsys.readouterr().err
    val = real.split_indices(task.names)[1]
    assert len(val) == 0  # these 3 names have no validation motion: nothing to score is an error, not NaN
    assert score.main(["--data", str(folder), "--checkpoint", str(ckpt), "--split", "val"]) == 2
    assert "no motions" in capsys.readouterr().err
