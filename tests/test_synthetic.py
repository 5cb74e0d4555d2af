"""Synthetic handover recordings: shapes, determinism, the camera transform (Eq. 1 / Section III-A), geometry."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from jaxho.data import synthetic
from jaxho.data.sensor import HAND_RATIO, LANDMARK_ORDER

CFG = synthetic.SceneConfig()
N = 8
_gen = synthetic.generate


@pytest.fixture(scope="module")
def ds():
    return jax.tree_util.tree_map(np.asarray, _gen(jax.random.key(0), CFG, N))


def test_shapes_and_dtypes(ds):
    L = CFG.max_len
    assert ds.landmarks.shape == (N, L, 12) and ds.clean.shape == (N, L, 12)
    assert ds.lengths.shape == (N,) and ds.lengths.dtype == np.int32
    assert ds.R.shape == (N, 3, 3) and ds.t.shape == (N, 3)
    assert ds.lost.shape == (N, L, 2) and ds.lost.dtype == bool
    assert ds.final_hands.shape == (N, 2, 3)
    for f in ("beta", "box_width", "duration", "onset"):
        assert getattr(ds, f).shape == (N,)
    assert ds.landmarks.dtype == (np.float64 if jax.config.jax_enable_x64 else np.float32)  # the default float
    assert ds.rate_hz == CFG.capture_hz
    assert LANDMARK_ORDER == ("left_wrist", "left_hand", "right_wrist", "right_hand")


def test_padding_and_lengths(ds):
    assert np.all(ds.lengths >= 2) and np.all(ds.lengths <= CFG.max_len)
    for i in range(N):
        Li = ds.lengths[i]
        assert np.all(ds.landmarks[i, Li:] == 0) and np.all(ds.clean[i, Li:] == 0)
        assert not ds.lost[i, Li:].any()
        assert np.all(np.isfinite(ds.clean[i, :Li]))
        # NaN exactly where an arm is lost
        nan = np.isnan(ds.landmarks[i, :Li].reshape(Li, 2, 6)).any(-1)
        assert np.array_equal(nan, ds.lost[i, :Li])
        # capture covers onset + duration at 15 Hz
        assert (Li - 1) / CFG.capture_hz >= ds.onset[i] + 0.5 * ds.duration[i]
        assert (Li - 1) / CFG.capture_hz <= ds.onset[i] + ds.duration[i] + 1 / CFG.capture_hz + 1e-5


def test_deterministic_by_seed_and_independent_of_n(ds):
    again = _gen(jax.random.key(0), CFG, N)
    np.testing.assert_array_equal(np.asarray(again.landmarks), ds.landmarks)
    other = _gen(jax.random.key(1), CFG, N)
    assert not np.allclose(np.asarray(other.clean), ds.clean)
    few = _gen(jax.random.key(0), CFG, 3)  # the same motions: random streams do not depend on n (the compiled
    # program does, so rounding may differ: the test suite runs XLA at -O0, see conftest.py)
    np.testing.assert_allclose(np.asarray(few.clean), ds.clean[:3], rtol=1e-5, atol=1e-6)


def test_camera_measurements_map_to_robot_frame(ds):
    # Section III-A: c = Rᵀ l − Rᵀ t; checked against the explicit formula on single points
    i, f = 0, 3
    l = ds.landmarks[i, f].reshape(4, 3)
    if np.isnan(l).any():
        l = np.nan_to_num(l)
    c = (ds.R[i].T @ l.T).T - ds.R[i].T @ ds.t[i]
    got = np.asarray(synthetic.to_robot_frame(jnp.asarray(l.reshape(12)), ds.R[i], ds.t[i])).reshape(4, 3)
    np.testing.assert_allclose(got, c, atol=1e-5)
    # the tracked landmarks, brought to the robot frame, lie near the clean ones (a few cm, glitches aside)
    robot = np.asarray(synthetic.to_robot_frame(jnp.asarray(ds.landmarks), ds.R, ds.t))
    valid = np.arange(CFG.max_len)[None] < ds.lengths[:, None]
    err = np.linalg.norm((robot - ds.clean).reshape(N, -1, 4, 3), axis=-1)
    ok = valid[..., None] & np.isfinite(err) & ~np.repeat(ds.glitch, 2, axis=-1)
    assert np.median(err[ok]) < 0.03 and np.max(err[ok]) < 0.15
    np.testing.assert_allclose(np.asarray(ds_robot(ds)), robot, equal_nan=True)


def ds_robot(ds):
    return synthetic.HandoverDataset(**{f.name: getattr(ds, f.name) for f in dataclasses.fields(ds)}).robot_landmarks()


def test_extrinsics_are_rotations_and_camera_sees_giver(ds):
    for R in ds.R:
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
        assert np.linalg.det(R) > 0.999
    for aim in ([0.0, 0.0, 1.0], [0.0, 0.0, 3.0]):  # looking straight down / up: no horizon, still a rotation
        R, t = synthetic.camera_pose(jnp.array([0.0, 0.0, 2.0]), jnp.array(aim), 0.3)
        R, t = np.asarray(R), np.asarray(t)
        assert np.all(np.isfinite(R)) and np.all(np.isfinite(t))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
        assert np.linalg.det(R) > 0.999 and np.sign(R[2, 2]) == np.sign(aim[2] - 2.0)
    valid = np.arange(CFG.max_len)[None] < ds.lengths[:, None]
    depth = ds.landmarks.reshape(N, -1, 4, 3)[..., 2][valid]
    assert np.nanmin(depth) > 0.2  # in front of the camera


@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3), st.lists(st.floats(-2, 2), min_size=3, max_size=3),
       st.lists(st.floats(-2, 2), min_size=12, max_size=12))
def test_frame_round_trip(rotvec, trans, pts):
    from jaxho import quat

    R = quat.to_matrix(quat.from_rotvec(jnp.asarray(rotvec, jnp.float32)))
    t = jnp.asarray(trans, jnp.float32)
    x = jnp.asarray(pts, jnp.float32).reshape(1, 12)
    back = synthetic.to_robot_frame(synthetic.to_camera_frame(x, R, t), R, t)
    np.testing.assert_allclose(np.asarray(back), np.asarray(x), atol=1e-4)


def test_frame_batch_broadcasting():
    R = jnp.broadcast_to(jnp.eye(3), (2, 3, 3))
    t = jnp.array([[1.0, 0, 0], [0, 1.0, 0]])
    x = jnp.zeros((2, 5, 12))
    c = np.asarray(synthetic.to_robot_frame(x, R, t)).reshape(2, 5, 4, 3)
    np.testing.assert_allclose(c[0], -1.0 * np.broadcast_to([1, 0, 0], (5, 4, 3)))
    np.testing.assert_allclose(c[1], -1.0 * np.broadcast_to([0, 1, 0], (5, 4, 3)))
    with pytest.raises(ValueError, match="R"):
        synthetic.to_robot_frame(x, jnp.eye(4), t)
    with pytest.raises(ValueError, match="t"):
        synthetic.to_robot_frame(x, R, t[0])


def test_scene_geometry(ds):
    pts = ds.clean.reshape(N, -1, 4, 3)
    lw, lh, rw, rh = (pts[:, :, j] for j in range(4))
    valid = np.arange(CFG.max_len)[None] < ds.lengths[:, None]
    # hand point 0.2 forearm (4.8–5.8 cm) beyond the wrist
    d = np.linalg.norm(lh - lw, axis=-1)[valid]
    lo, hi = CFG.forearm_length
    assert np.all(d > HAND_RATIO * lo - 1e-4) and np.all(d < HAND_RATIO * hi + 1e-4)
    # start 1–2.5 m away, hands at rest before onset
    start_mid = 0.5 * (lh[:, 0] + rh[:, 0])
    r = np.linalg.norm(start_mid[:, :2], axis=-1)
    assert np.all(r > CFG.start_distance[0] - 1e-4) and np.all(r < CFG.start_distance[1] + 1e-4)
    # final hands: midpoint within reach, width and yaw as reported
    mid = ds.final_hands.mean(1)
    for k, rng in enumerate((CFG.goal_x, CFG.goal_y, CFG.goal_z)):
        assert np.all(mid[:, k] > rng[0] - 0.01) and np.all(mid[:, k] < rng[1] + 0.01)
    diff = ds.final_hands[:, 1] - ds.final_hands[:, 0]
    np.testing.assert_allclose(np.linalg.norm(diff, axis=-1), ds.box_width, rtol=1e-5)
    np.testing.assert_allclose(np.arctan2(-diff[:, 0], diff[:, 1]), ds.beta, atol=1e-5)
    assert np.all(np.abs(ds.beta) <= CFG.beta_max + 0.01)
    assert np.all((ds.box_width > CFG.box_width[0] - 0.01) & (ds.box_width < CFG.box_width[1] + 0.01))
    last = np.stack([lh[np.arange(N), ds.lengths - 1], rh[np.arange(N), ds.lengths - 1]], 1)
    np.testing.assert_allclose(last, ds.final_hands, atol=1e-6)
    # no tilt by default: both hands at the same height at the end
    np.testing.assert_allclose(diff[:, 2], 0.0, atol=1e-4)


def test_hands_stop_at_the_end(ds):
    pts = ds.clean.reshape(N, -1, 4, 3)
    idx = np.arange(N)
    L = ds.lengths
    v_end = np.linalg.norm(pts[idx, L - 1] - pts[idx, L - 2], axis=-1).max(-1) * CFG.capture_hz
    v_peak = (np.linalg.norm(np.diff(pts, axis=1), axis=-1).max(-1) * CFG.capture_hz)
    v_peak = np.array([v_peak[i, : L[i] - 1].max() for i in range(N)])
    assert np.all(v_end < 0.1)
    assert np.all(v_peak > 0.3) and np.all(v_peak < 3.0)


def test_tilt_option():
    cfg = dataclasses.replace(CFG, tilt_max=0.3)
    sp = jax.jit(synthetic.scene_paths, static_argnums=1)(jax.random.key(3), cfg)
    d = np.asarray(sp.hands[-1, 1] - sp.hands[-1, 0])
    assert abs(d[2]) > 1e-4  # one hand higher


@pytest.mark.parametrize("kwargs,name", [
    (dict(max_len=10), "max_len"), (dict(box_width=(0.5, 0.2)), "box_width"), (dict(capture_hz=7.0), "capture_hz"),
    (dict(stop_speed=0.0), "stop_speed"), (dict(via_time=(0.0, 0.5)), "via_time"), (dict(sensor=1), "sensor"),
    (dict(max_len=56.0), "max_len"), (dict(capture_hz="15"), "capture_hz"), (dict(start_bearing=None), "start_bearing"),
    (dict(camera_aim=("a", 0.0, 1.0)), "camera_aim"), (dict(goal_x=(True, 1.0)), "goal_x"),
    (dict(beta_max=30.0), "beta_max is an angle in radians"), (dict(tilt_max=1.6), "tilt_max"),
    (dict(camera_roll=5.0), "camera_roll"), (dict(forearm_elevation=(-0.2, 20.0)), "forearm_elevation"),
    (dict(start_bearing=4.0), "start_bearing"),
    (dict(camera_x=(1.2, 1.2), camera_y=(0.0, 0.0), camera_z=(1.0, 1.0), camera_aim_spread=0.0), "camera_aim"),
])
def test_config_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        synthetic.SceneConfig(**kwargs)


def test_generate_validation():
    with pytest.raises(ValueError, match="n"):
        synthetic.generate(jax.random.key(0), CFG, 0)
    with pytest.raises(ValueError, match="cfg"):
        synthetic.generate(jax.random.key(0), "default", 3)
    with pytest.raises(ValueError, match="key"):
        synthetic.generate(jnp.zeros(3), CFG, 3)


def test_default_size():
    assert synthetic.N_MOTIONS == 1151
    out = jax.eval_shape(lambda k: synthetic.generate(k, CFG), jax.random.key(0))
    assert out.landmarks.shape == (1151, CFG.max_len, 12)


def test_float64_mode():
    with jax.enable_x64(True):
        ds64 = _gen(jax.random.key(0), CFG, 2)  # jit's cache keys on the x64 mode: its own compile
        assert ds64.landmarks.dtype == jnp.float64 and ds64.clean.dtype == jnp.float64
        assert ds64.R.dtype == jnp.float64
        L = int(ds64.lengths[0])
        assert np.all(np.isfinite(np.asarray(ds64.clean[0, :L])))
    # one seed, one scene in either mode: the random draws are float32 in both (a dataset differs by rounding)
    ds32 = _gen(jax.random.key(0), CFG, 2)
    np.testing.assert_array_equal(np.asarray(ds64.lengths), np.asarray(ds32.lengths))
    l32, l64 = np.asarray(ds32.landmarks, np.float64), np.asarray(ds64.landmarks)
    np.testing.assert_array_equal(np.isnan(l64), np.isnan(l32))  # the same dropouts
    np.testing.assert_allclose(np.nan_to_num(l64), np.nan_to_num(l32), atol=1e-4)
