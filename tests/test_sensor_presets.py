"""Per-tracker presets (ZED, NuiTrack), per-arm event rates, glitch-length distribution, and
jaxho.data.tracker_stats, measured against shared/data/sensor_noise.md's rows."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxho.data import sensor, synthetic, tracker_stats

# sensor_noise.md, 3-D jitter in cm of the giver's hand and wrist rows, per tracker; fast figures are upper bounds.
MEASURED = {
    "zed": {"still": (0.23, 0.26), "slow": (0.35, 0.35), "mid": (0.57, 0.60), "fast": (0.0, 1.54)},
    "nuitrack": {"still": (0.03, 0.06), "slow": (0.30, 0.35), "mid": (0.58, 0.90), "fast": (0.0, 1.01)},
}
TOL = 0.12  # relative slack for the finite sample
PRESETS = {"zed": sensor.SensorConfig.zed(), "nuitrack": sensor.SensorConfig.nuitrack()}


def _camera(x, R, t):
    return synthetic.to_camera_frame(x.reshape(x.shape[0], 6), R, t).reshape(x.shape)


@functools.partial(jax.jit, static_argnums=1)
def _simulate(key, cfg):
    """48 synthetic handovers at 30 Hz under cfg without events: clean and tracked (48, T, 4, 3)."""
    scene = synthetic.SceneConfig(sensor=cfg)
    k_scene, k_sensor = jax.random.split(key)
    sp = jax.vmap(lambda k: synthetic.scene_paths(k, scene))(jax.random.split(k_scene, 48))
    w, e, h = (jax.vmap(_camera)(a, sp.R, sp.t) for a in (sp.wrists, sp.elbows, sp.hands))
    obs = jax.vmap(lambda k, w_, e_: sensor.observe(k, cfg, w_, e_))(jax.random.split(k_sensor, 48), w, e)
    clean = jnp.stack([w[:, :, 0], h[:, :, 0], w[:, :, 1], h[:, :, 1]], axis=2)
    return clean, obs.landmarks.reshape(clean.shape)


@pytest.mark.parametrize("name", list(PRESETS))
def test_preset_jitter_matches_its_tracker(name):
    quiet = dataclasses.replace(PRESETS[name], glitch_rate=0.0, dropout_rate=0.0, empty_start_max=0)
    clean, tracked = (np.asarray(a) for a in _simulate(jax.random.key(3), quiet))
    table = tracker_stats.jitter_by_speed(clean, tracked, quiet.rate_hz)
    for cls, (lo, hi) in MEASURED[name].items():
        for kp, value in zip(sensor.LANDMARK_ORDER, table[cls]):
            assert value is not None, f"{name}: too few {cls} frames for {kp}"
            assert lo * (1 - TOL) <= value <= hi * (1 + TOL), f"{name} {kp} {cls}: {value:.3f} cm"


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
T_LONG = 60_000


@functools.partial(jax.jit, static_argnums=(1, 2))
def _still_arms(key, cfg, n_frames=T_LONG):
    w = jnp.broadcast_to(jnp.array([[-0.15, 0.1, 1.5], [0.15, 0.1, 1.5]]), (n_frames, 2, 3))
    return sensor.observe(key, cfg, w, w + jnp.array([0.0, 0.05, 0.26]))


def _length_probs(frames, decay):
    p = decay ** np.arange(frames[1] - frames[0] + 1, dtype=np.float64)
    return p / p.sum()


def _expected_fraction(rate, frames, decay):
    mean = float(np.dot(np.arange(frames[0], frames[1] + 1), _length_probs(frames, decay)))
    return rate * mean / (1 + rate * (mean - 1))  # renewal: an event starts only when none is running


def test_per_arm_glitch_rates_of_the_zed_preset():
    cfg = PRESETS["zed"]
    obs = _still_arms(jax.random.key(0), cfg)
    glitch = np.asarray(obs.glitch)
    assert not np.isnan(np.asarray(obs.landmarks)).any()
    for arm in range(2):
        stats = tracker_stats.event_stats(glitch[:, arm])
        expected = _expected_fraction(cfg.glitch_rate[arm], cfg.glitch_frames, cfg.glitch_decay)
        n_events = cfg.glitch_rate[arm] * T_LONG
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
    # 4 binomial standard deviations, plus the runs merged when an event starts right after one ends (rate)
    assert np.all(np.abs(hist - probs) <= 4 * np.sqrt(probs * (1 - probs) / len(lengths)) + rate), (hist, probs)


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
