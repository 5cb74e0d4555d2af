"""Tracker noise model: measured the way shared/data/sensor_noise.md measures real trackers.

Jitter = raw position minus a Savitzky–Golay fit over 13 frames (quadratic) at 30 Hz, 3-D = √(Σ axis var),
speed classes by the keypoint's own speed averaged over 0.5 s: still < 2, slow 2–10, mid 10–50, fast ≥ 50 cm/s.
The defaults against both trackers' rows, the ZED and NuiTrack presets against their own, per-arm event rates,
the glitch-length law, and jaxho.data.tracker_stats (the same measurement as a library function).
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxho.data import sensor, synthetic, tracker_stats

# Measured 3-D jitter (cm) from sensor_noise.md, hand and wrist rows of both trackers: (min, max) per class.
MEASURED = {"still": (0.03, 0.26), "slow": (0.30, 0.35), "mid": (0.57, 0.90), "fast": (0.87, 1.54)}
CLASSES = {"still": (0.0, 0.02), "slow": (0.02, 0.10), "mid": (0.10, 0.50), "fast": (0.50, np.inf)}
TOL = 0.15  # relative slack for the finite sample
WINDOW, HALF = 13, 6

QUIET = sensor.SensorConfig(glitch_rate=0.0, dropout_rate=0.0, empty_start_max=0)


def sg_residual(x: np.ndarray) -> np.ndarray:
    """x (..., T, d) minus its 13-frame quadratic Savitzky–Golay fit, valid part: (..., T − 12, d)."""
    A = np.vander(np.arange(-HALF, HALF + 1), 3, increasing=True).astype(np.float64)
    c = np.linalg.pinv(A)[0]  # fitted value at the window centre
    T = x.shape[-2]
    smooth = sum(c[i] * x[..., i:T - WINDOW + 1 + i, :] for i in range(WINDOW))
    return x[..., HALF:T - HALF, :] - smooth


def _camera(x, R, t):
    return synthetic.to_camera_frame(x.reshape(x.shape[0], 6), R, t).reshape(x.shape)


@functools.partial(jax.jit, static_argnums=1)
def _simulate(key, cfg):
    """64 synthetic handovers at 30 Hz under tracker cfg: clean and tracked camera-frame landmarks, (64, T, 4, 3)."""
    scene = synthetic.SceneConfig(sensor=cfg)
    k_scene, k_sensor = jax.random.split(key)
    sp = jax.vmap(lambda k: synthetic.scene_paths(k, scene))(jax.random.split(k_scene, 64))
    w, e, h = (jax.vmap(_camera)(a, sp.R, sp.t) for a in (sp.wrists, sp.elbows, sp.hands))
    obs = jax.vmap(lambda k, w_, e_: sensor.observe(k, cfg, w_, e_))(jax.random.split(k_sensor, 64), w, e)
    clean = jnp.stack([w[:, :, 0], h[:, :, 0], w[:, :, 1], h[:, :, 1]], axis=2)
    return clean, obs.landmarks.reshape(clean.shape)


@pytest.fixture(scope="module")
def measured():
    clean, noisy = (np.asarray(a, np.float64) for a in _simulate(jax.random.key(7), QUIET))
    res = sg_residual(noisy.reshape(*noisy.shape[:2], 12)).reshape(noisy.shape[0], -1, 4, 3)
    speed = np.linalg.norm(np.gradient(clean, 1 / 30, axis=1), axis=-1)  # (n, T, 4)
    k = np.ones(15) / 15  # 0.5 s average
    speed = np.apply_along_axis(lambda a: np.convolve(a, k, mode="same"), 1, speed)[:, HALF:-HALF]
    return dict(clean=clean, noisy=noisy, res=res, speed=speed)


def jitter_3d(res: np.ndarray) -> float:
    """res (m, 3) in m → 3-D jitter in cm."""
    return float(np.sqrt(np.sum(np.mean(res**2, axis=0))) * 100)


@pytest.mark.parametrize("cls", list(CLASSES))
def test_jitter_matches_measured_table(measured, cls):
    lo, hi = CLASSES[cls]
    m_lo, m_hi = MEASURED[cls]
    for j, name in enumerate(sensor.LANDMARK_ORDER):
        sel = (measured["speed"][:, :, j] >= lo) & (measured["speed"][:, :, j] < hi)
        assert sel.sum() > 200, f"too few {cls} frames for {name}"
        value = jitter_3d(measured["res"][:, :, j][sel])
        assert m_lo * (1 - TOL) <= value <= m_hi * (1 + TOL), f"{name} {cls}: {value:.3f} cm"


def test_jitter_grows_with_speed(measured):
    values = []
    for lo, hi in CLASSES.values():
        sel = (measured["speed"][:, :, 0] >= lo) & (measured["speed"][:, :, 0] < hi)
        values.append(jitter_3d(measured["res"][:, :, 0][sel]))
    assert np.all(np.diff(values) > 0), values


def test_noise_is_smooth_not_white(measured):
    noise = measured["noisy"] - measured["clean"]  # (n, T, 4, 3)
    d = np.diff(noise, axis=1)
    lag1 = np.mean([np.corrcoef(d[:, :-1, j, a].ravel(), d[:, 1:, j, a].ravel())[0, 1]
                    for j in range(4) for a in range(3)])
    assert 0.3 < lag1 < 0.85  # measured +0.4 … +0.8; white noise would give −0.5
    # Savitzky–Golay residual autocorrelation: positive at lag 1, clearly negative at lag 3.
    r = measured["res"][:, :, 0, :]

    def ac(k):
        return np.mean([np.corrcoef(r[:, :-k, a].ravel(), r[:, k:, a].ravel())[0, 1] for a in range(3)])

    assert 0.2 < ac(1) < 0.7
    assert ac(3) < -0.3


def test_hand_noise_is_wrist_noise_and_arms_independent(measured):
    res = measured["res"]
    for wrist, hand in ((0, 1), (2, 3)):
        c = np.mean([np.corrcoef(res[:, :, wrist, a].ravel(), res[:, :, hand, a].ravel())[0, 1] for a in range(3)])
        assert c > 0.98  # measured 0.98–0.998
    c_lr = np.mean([np.corrcoef(res[:, :, 1, a].ravel(), res[:, :, 3, a].ravel())[0, 1] for a in range(3)])
    assert abs(c_lr) < 0.1


def test_noise_larger_along_line_of_sight_when_slow(measured):
    clean, speed = measured["clean"], measured["speed"]
    res = measured["res"][:, :, 0]  # left wrist, (n, T', 3), camera frame
    sight = clean[:, HALF:-HALF, 0]
    sight = sight / np.linalg.norm(sight, axis=-1, keepdims=True)
    sel = speed[:, :, 0] < 0.10
    along = np.sum(res * sight, -1)[sel]
    across = np.linalg.norm(res - np.sum(res * sight, -1, keepdims=True) * sight, axis=-1)[sel]
    ratio = along.std() / np.sqrt(np.mean(across**2) / 2)
    assert 1.5 < ratio < 3.0  # ZED: 2–2.5x


# --------------------------------------------------------------------------------------------------------
# Glitches, dropouts, empty start
# --------------------------------------------------------------------------------------------------------
T_LONG = 4000
BUSY = sensor.SensorConfig(glitch_rate=0.01, glitch_frames=(1, 4), dropout_rate=0.01, dropout_frames=(2, 6),
                           empty_start_max=5)


@jax.jit
def _static_arm(key):
    """A still pair of arms 1.5 m in front of the camera, tracked for T_LONG frames under BUSY."""
    w = jnp.broadcast_to(jnp.array([[-0.15, 0.1, 1.5], [0.15, 0.1, 1.5]]), (T_LONG, 2, 3))
    e = w + jnp.array([0.0, 0.05, 0.26])
    return w, e, sensor.observe(key, BUSY, w, e)


@jax.jit
def _static_arm_jump(key):
    w, e, _ = _static_arm(key)
    return sensor.observe(key, dataclasses.replace(BUSY, dropout_nan=False), w, e)


def _length_probs(frames, decay):
    p = decay ** np.arange(frames[1] - frames[0] + 1, dtype=np.float64)
    return p / p.sum()


def _expected_fraction(rate, frames, decay=1.0):
    mean = float(np.dot(np.arange(frames[0], frames[1] + 1), _length_probs(frames, decay)))
    return rate * mean / (1 + rate * (mean - 1))  # renewal: an event can start only when none is running


def test_dropouts_are_nan_and_glitches_jump():
    w, e, obs = _static_arm(jax.random.key(1))
    lm = np.asarray(obs.landmarks).reshape(T_LONG, 2, 2, 3)
    lost, glitch = np.asarray(obs.lost), np.asarray(obs.glitch)
    assert np.array_equal(np.isnan(lm).any(axis=(-1, -2)), lost)
    frac = lost[10:].mean()
    assert abs(frac - _expected_fraction(BUSY.dropout_rate, BUSY.dropout_frames)) < 0.015
    g_frac = glitch[10:].mean()
    assert abs(g_frac - _expected_fraction(BUSY.glitch_rate, BUSY.glitch_frames)) < 0.01
    # glitch frames are displaced by 10–34 cm (plus small noise), other frames stay within a few cm
    err = np.linalg.norm(lm[:, :, 0] - np.asarray(w), axis=-1)
    ok = ~lost
    assert np.all(err[glitch & ok] > BUSY.glitch_jump[0] - 0.05)
    assert np.all(err[glitch & ok] < BUSY.glitch_jump[1] + 0.05)
    assert np.all(err[~glitch & ok] < 0.05)


def test_tracker_jump_mode_is_finite_and_moves_hand():
    obs = _static_arm_jump(jax.random.key(1))
    _, _, nan_obs = _static_arm(jax.random.key(1))
    lm = np.asarray(obs.landmarks).reshape(T_LONG, 2, 2, 3)
    lost = np.asarray(obs.lost)
    n_empty = int(np.isnan(lm[:, 0, 0, 0]).sum())
    assert np.all(np.isfinite(lm[n_empty:]))
    assert np.array_equal(lost, np.asarray(nan_obs.lost))  # same events for the same key
    wrist_hand = np.linalg.norm(lm[n_empty:, :, 1] - lm[n_empty:, :, 0], axis=-1)
    lost_only = lost[n_empty:]
    # forearm ≈ 0.265 m: 0.2 × forearm normally, 0.41 × forearm while lost
    assert np.all(np.abs(wrist_hand[~lost_only] - 0.2 * 0.265) < 0.03)
    assert np.all(np.abs(wrist_hand[lost_only] - 0.41 * 0.265) < 0.04)


def test_empty_start_frames():
    counts = []
    for seed in range(4):
        _, _, obs = _static_arm(jax.random.key(seed))
        all_nan = np.isnan(np.asarray(obs.landmarks)).all(-1)
        counts.append(int(np.argmin(all_nan)))  # leading frames with nothing tracked
        assert np.asarray(obs.lost)[: counts[-1]].all()
    assert max(counts) <= BUSY.empty_start_max and max(counts) > 0


# --------------------------------------------------------------------------------------------------------
# hold_last_valid
# --------------------------------------------------------------------------------------------------------
_hold = jax.jit(sensor.hold_last_valid)


def _hold_reference(x):
    pts = x.reshape(x.shape[0], -1, 3).copy()
    for k in range(pts.shape[1]):
        good = np.where(np.isfinite(pts[:, k]).all(-1))[0]
        if len(good) == 0:
            continue
        last = pts[good[0], k].copy()
        for i in range(pts.shape[0]):
            if np.isfinite(pts[i, k]).all():
                last = pts[i, k].copy()
            pts[i, k] = last
    return pts.reshape(x.shape)


@given(st.lists(st.tuples(st.booleans(), st.booleans(), st.booleans(), st.booleans()), min_size=12, max_size=12),
       st.integers(0, 2**31 - 1))
def test_hold_last_valid_matches_reference(mask, seed):
    x = np.random.default_rng(seed).normal(size=(12, 12)).astype(np.float32)
    bad = np.repeat(np.array(mask), 3, axis=1)
    x[bad] = np.nan
    x[3, 4] = np.nan  # one bad coordinate makes its whole point bad
    out = np.asarray(_hold(jnp.asarray(x)))
    np.testing.assert_array_equal(out, _hold_reference(x))


def test_hold_last_valid_respects_valid_mask():
    x = jnp.arange(36.0).reshape(3, 12).at[1].set(jnp.nan)
    valid = jnp.array([True, True, False])
    out = sensor.hold_last_valid(x, valid)
    np.testing.assert_array_equal(np.asarray(out[1]), np.asarray(x[0]))
    np.testing.assert_array_equal(np.asarray(out[2]), np.asarray(x[2]))


# --------------------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("field,value", [
    ("ar_radius", 1.0), ("ar_radius", 1 - 1e-12), ("sigma_max", 0.0), ("glitch_rate", 1.5), ("dropout_frames", (0, 3)),
    ("glitch_jump", (0.3, 0.1)), ("glitch_jump", (10.0, 34.0)), ("lost_jump", (0.1, 3.0)), ("sigma_max", 3.5),
    ("white_sigma", 0.6), ("depth_ratio", -1.0), ("empty_start_max", -1), ("knee_speed", 0.0),
])
def test_config_validation_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        sensor.SensorConfig(**{field: value})


@pytest.mark.parametrize("field,value", [
    ("dropout_nan", "no"), ("dropout_nan", 2), ("rate_hz", "30"), ("rate_hz", True), ("sigma_gain", None),
    ("empty_start_max", 2.5), ("empty_start_max", float("inf")), ("glitch_frames", (True, True)),
    ("dropout_frames", ("a", "b")), ("lost_jump", ("a", 1.0)),
])
def test_config_validation_of_types(field, value):
    """Booleans must be bools, numbers numbers (a truthy string or True for 1 used to pass or raise TypeError)."""
    with pytest.raises(ValueError, match=field):
        sensor.SensorConfig(**{field: value})


def test_config_accepts_numpy_scalars():
    cfg = sensor.SensorConfig(rate_hz=np.float32(30.0), empty_start_max=np.int64(1), dropout_nan=np.bool_(False))
    assert hash(cfg) == hash(cfg) and not cfg.dropout_nan


def test_config_ranges_as_lists_or_arrays_stay_hashable():
    """A range written as a list or a NumPy array is stored as a tuple: the config still hashes (a jit static
    argument) and equals the one written with tuples, in SensorConfig and in the SceneConfig that holds it."""
    from jaxho.data import synthetic

    cfg = sensor.SensorConfig(glitch_frames=[1, 3], lost_jump=np.array([0.2, 0.5]))
    ref = sensor.SensorConfig(glitch_frames=(1, 3), lost_jump=(0.2, 0.5))
    assert cfg == ref and hash(cfg) == hash(ref) and isinstance(cfg.glitch_frames, tuple)
    scene = synthetic.SceneConfig(goal_x=[0.4, 0.5], camera_aim=np.array([1.2, 0.0, 1.0]), sensor=cfg)
    assert scene == synthetic.SceneConfig(goal_x=(0.4, 0.5), camera_aim=(1.2, 0.0, 1.0), sensor=ref)
    assert hash(scene) == hash(synthetic.SceneConfig(goal_x=(0.4, 0.5), sensor=ref))
    with pytest.raises(ValueError, match="goal_x"):
        synthetic.SceneConfig(goal_x=[0.5])


@pytest.mark.parametrize("T", [0, 1])
def test_observe_needs_two_frames(T):
    with pytest.raises(ValueError, match="wrists.*2 frames"):
        sensor.observe(jax.random.key(0), QUIET, jnp.ones((T, 2, 3)), jnp.zeros((T, 2, 3)))
    with pytest.raises(ValueError, match="x must"):
        sensor.keypoint_speed(jnp.ones((T, 2, 3)), 30.0)


def test_observe_validates_shapes():
    with pytest.raises(ValueError, match="wrists"):
        sensor.observe(jax.random.key(0), QUIET, jnp.zeros((5, 3)), jnp.zeros((5, 3)))
    with pytest.raises(ValueError, match="elbows"):
        sensor.observe(jax.random.key(0), QUIET, jnp.zeros((5, 2, 3)), jnp.zeros((4, 2, 3)))
    obs = sensor.observe(jax.random.key(0), QUIET, np.zeros((5, 2, 3)).tolist(), np.zeros((5, 2, 3)).tolist())
    assert obs.landmarks.shape == (5, 12)  # nested lists are arrays
    for x, valid, match in ((jnp.zeros((5, 13)), None, "x must"), (jnp.zeros(12), None, "x must"),
                            (jnp.zeros((5, 12)), jnp.ones(6, bool), "valid")):
        with pytest.raises(ValueError, match=match):
            sensor.hold_last_valid(x, valid)
    with pytest.raises(ValueError, match="rate_hz"):
        sensor.keypoint_speed(jnp.zeros((5, 3)), 0.0)


def test_ar2_noise_unit_variance():
    z = np.asarray(jax.jit(lambda k: sensor.ar2_noise(k, QUIET, (8,), 2000))(jax.random.key(0)))
    assert abs(z.std() - 1.0) < 0.08


# --------------------------------------------------------------------------------------------------------
# Per-tracker presets (ZED, NuiTrack), per-arm rates, glitch lengths; jaxho.data.tracker_stats
# --------------------------------------------------------------------------------------------------------
# sensor_noise.md, 3-D jitter in cm of the giver's hand and wrist rows, per tracker; fast figures are upper bounds.
MEASURED_BY_TRACKER = {
    "zed": {"still": (0.23, 0.26), "slow": (0.35, 0.35), "mid": (0.57, 0.60), "fast": (0.0, 1.54)},
    "nuitrack": {"still": (0.03, 0.06), "slow": (0.30, 0.35), "mid": (0.58, 0.90), "fast": (0.0, 1.01)},
}
TOL_PRESET = 0.12  # relative slack for the finite sample
PRESETS = {"zed": sensor.SensorConfig.zed(), "nuitrack": sensor.SensorConfig.nuitrack()}


@pytest.mark.parametrize("name", list(PRESETS))
def test_preset_jitter_matches_its_tracker(name):
    quiet = dataclasses.replace(PRESETS[name], glitch_rate=0.0, dropout_rate=0.0, empty_start_max=0)
    clean, tracked = (np.asarray(a) for a in _simulate(jax.random.key(3), quiet))
    table = tracker_stats.jitter_by_speed(clean, tracked, quiet.rate_hz)
    for cls, (lo, hi) in MEASURED_BY_TRACKER[name].items():
        for kp, value in zip(sensor.LANDMARK_ORDER, table[cls]):
            assert value is not None, f"{name}: too few {cls} frames for {kp}"
            assert lo * (1 - TOL_PRESET) <= value <= hi * (1 + TOL_PRESET), f"{name} {kp} {cls}: {value:.3f} cm"


def test_preset_by_name():
    assert sensor.preset("default") == sensor.SensorConfig()
    assert sensor.preset("zed", glitch_rate=0.0) == sensor.SensorConfig.zed(glitch_rate=0.0)
    assert sensor.preset("nuitrack") == PRESETS["nuitrack"]
    with pytest.raises(ValueError, match="name must be one of"):
        sensor.preset("kinect")


def test_presets_differ_where_the_trackers_do():
    zed, nui = PRESETS["zed"], PRESETS["nuitrack"]
    assert zed.dropout_rate == 0 and zed.empty_start_max == 0  # the ZED reports no NaN
    assert nui.glitch_rate == 0 and nui.dropout_rate > 0  # NuiTrack's outliers are its dropouts
    assert zed.depth_ratio > 2 and nui.depth_ratio == 1
    assert sensor.SensorConfig.zed(dropout_rate=0.01).dropout_rate == 0.01  # overrides win
    with pytest.raises(ValueError, match="glitch_decay"):
        sensor.SensorConfig.zed(glitch_decay=0.0)


# --------------------------------------------------------------------------------------------------------
# Events: per-arm rates, length distribution
# --------------------------------------------------------------------------------------------------------
T_EVENTS = 60_000


@functools.partial(jax.jit, static_argnums=(1, 2))
def _still_arms(key, cfg, n_frames=T_EVENTS):
    w = jnp.broadcast_to(jnp.array([[-0.15, 0.1, 1.5], [0.15, 0.1, 1.5]]), (n_frames, 2, 3))
    return sensor.observe(key, cfg, w, w + jnp.array([0.0, 0.05, 0.26]))


def test_per_arm_glitch_rates_of_the_zed_preset():
    cfg = PRESETS["zed"]
    obs = _still_arms(jax.random.key(0), cfg)
    glitch = np.asarray(obs.glitch)
    assert not np.isnan(np.asarray(obs.landmarks)).any()
    for arm in range(2):
        stats = tracker_stats.event_stats(glitch[:, arm])
        expected = _expected_fraction(cfg.glitch_rate[arm], cfg.glitch_frames, cfg.glitch_decay)
        n_events = cfg.glitch_rate[arm] * T_EVENTS
        # Poisson count of events: 4 standard deviations
        assert abs(stats["percent_frames"] / 100 - expected) < 4 * expected / np.sqrt(n_events) + 1e-4, (arm, stats)
        assert 1 <= stats["min_length"] and stats["max_length"] <= cfg.glitch_frames[1]
    assert glitch[:, 0].mean() > 3 * glitch[:, 1].mean()  # the handing (right) hand glitches less


@settings(max_examples=5, deadline=None)
@given(decay=st.sampled_from([0.3, 0.6, 1.0, 1.5]), seed=st.integers(0, 2**16))
def test_glitch_lengths_follow_the_decay(decay, seed):
    rate = 0.01
    cfg = sensor.SensorConfig(glitch_rate=rate, glitch_frames=(1, 6), glitch_decay=decay, dropout_rate=0.0,
                              empty_start_max=0)
    glitch = np.asarray(_still_arms(jax.random.key(seed), cfg).glitch)
    lengths = []
    for arm in range(2):
        d = np.diff(np.pad(glitch[:, arm].astype(np.int8), 1))
        lengths.append(np.nonzero(d == -1)[0] - np.nonzero(d == 1)[0])
    lengths = np.concatenate(lengths)
    assert len(lengths) > 800 and lengths.min() >= 1  # (merged runs can be longer than 6)
    hist = np.bincount(lengths, minlength=7)[1:7] / len(lengths)
    probs = _length_probs((1, 6), decay)
    # 5 binomial standard deviations, plus the runs merged when an event starts right after one ends (rate)
    assert np.all(np.abs(hist - probs) <= 5 * np.sqrt(probs * (1 - probs) / len(lengths)) + rate), (hist, probs)


def test_scalar_rate_equals_the_same_rate_per_arm():
    a = _still_arms(jax.random.key(5), sensor.SensorConfig(glitch_rate=0.01, dropout_rate=0.02), 3000)
    b = _still_arms(jax.random.key(5), sensor.SensorConfig(glitch_rate=(0.01, 0.01), dropout_rate=[0.02, 0.02]),
                    3000)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("field,value", [
    ("glitch_rate", (0.1, 1.5)), ("glitch_rate", (0.1, 0.2, 0.3)), ("dropout_rate", (-0.1, 0.0)),
    ("dropout_rate", "0.1"), ("glitch_decay", 0.0), ("glitch_decay", float("nan")), ("glitch_decay", "fast"),
])
def test_rate_and_decay_validation_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        sensor.SensorConfig(**{field: value})


def test_per_arm_rates_as_lists_stay_hashable():
    cfg = sensor.SensorConfig(glitch_rate=[0.004, 0.001], dropout_rate=np.array([0.0, 0.002]))
    assert cfg == sensor.SensorConfig(glitch_rate=(0.004, 0.001), dropout_rate=(0.0, 0.002))
    assert hash(cfg) == hash(sensor.SensorConfig(glitch_rate=(0.004, 0.001), dropout_rate=(0.0, 0.002)))


# --------------------------------------------------------------------------------------------------------
# tracker_stats
# --------------------------------------------------------------------------------------------------------
@settings(max_examples=20, deadline=None)
@given(coef=st.lists(st.floats(-5, 5), min_size=3, max_size=3), t0=st.floats(-3, 3))
def test_sg_residual_is_zero_on_quadratics(coef, t0):
    t = t0 + np.arange(40) / 30.0
    x = (coef[0] + coef[1] * t + coef[2] * t**2)[:, None]
    res = tracker_stats.sg_residual(x)
    assert res.shape == (28, 1)
    np.testing.assert_allclose(res, 0.0, atol=1e-9 * (1 + np.abs(x).max()))


def test_sg_residual_of_white_noise_has_the_filter_gain():
    """For white noise of unit variance the residual variance is 1 − c₀ (c₀: the centre weight of the fit)."""
    x = np.random.default_rng(0).standard_normal((200_000, 1))
    c0 = np.linalg.pinv(np.vander(np.arange(-6, 7), 3, increasing=True))[0, 6]
    assert abs(tracker_stats.sg_residual(x).var() - (1 - c0)) < 0.01


def test_event_stats_on_hand_built_flags():
    a = np.zeros(1000, bool)
    a[[10, 11, 12, 500, 998, 999]] = True  # events of 3, 1 and 2 frames (the last one touches the end)
    s = tracker_stats.event_stats(a)
    assert s["percent_frames"] == pytest.approx(0.6) and s["events_per_1000"] == pytest.approx(3.0)
    assert (s["min_length"], s["mean_length"], s["max_length"]) == (1.0, 2.0, 3.0)
    two = tracker_stats.event_stats(np.stack([a, np.zeros(1000, bool)]))
    assert two["events_per_1000"] == pytest.approx(1.5) and two["max_length"] == 3.0
    assert tracker_stats.event_stats(np.zeros(5, bool))["events_per_1000"] == 0.0


def test_tracker_stats_validate_inputs():
    with pytest.raises(ValueError, match="window"):
        tracker_stats.sg_residual(np.zeros((20, 3)), window=12)
    with pytest.raises(ValueError, match="x must"):
        tracker_stats.sg_residual(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="tracked"):
        tracker_stats.jitter_by_speed(np.zeros((1, 20, 4, 3)), np.zeros((1, 20, 2, 3)))
    with pytest.raises(ValueError, match="clean"):
        tracker_stats.smoothed_speed(np.zeros((20, 4, 3)), 30.0)
    with pytest.raises(ValueError, match="active"):
        tracker_stats.event_stats(np.zeros((2, 0), bool))
    with pytest.raises(ValueError, match="active"):
        tracker_stats.event_stats(np.zeros((0, 10), bool))
    for rate in (0.0, -30.0, float("nan"), True):
        with pytest.raises(ValueError, match="rate_hz"):
            tracker_stats.smoothed_speed(np.zeros((1, 20, 1, 3)), rate)
    rest = np.random.default_rng(0).normal(size=(100, 12)) * 1e-3
    for kw, match in ((dict(margin=float("nan")), "margin"), (dict(margin=-5.0), "margin"),
                      (dict(sensor_dt=float("inf")), "sensor_dt"), (dict(sensor_dt=True), "sensor_dt"),
                      (dict(quantile=2.0), "quantile")):
        with pytest.raises(ValueError, match=match):
            tracker_stats.suggest_speed_gate(rest, **kw)


def test_smoothed_speed_is_exact_on_a_steady_path_up_to_the_ends():
    """A constant 0.2 m/s path reads 0.2 m/s at every frame: the moving average is over the frames that exist
    (zero padding read 0.107 at the first frame); a window longer than the recording is cut to it."""
    T = 40
    path = np.zeros((2, T, 1, 3))
    path[..., 0] = 0.2 * np.arange(T)[None, :, None] / 30.0
    np.testing.assert_allclose(tracker_stats.smoothed_speed(path, 30.0), 0.2, rtol=1e-9)
    np.testing.assert_allclose(tracker_stats.smoothed_speed(path[:, :5], 30.0, average_s=2.0), 0.2, rtol=1e-9)
