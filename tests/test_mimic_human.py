"""Kinematic human (jaxho.mimic.human) and simulated Vive tracking (jaxho.mimic.tracking)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jaxho  # noqa: F401
from jaxho import quat
from jaxho.mimic import human, tracking

FK = jax.jit(human.forward)
POSES = st.lists(st.floats(0.0, 1.0), min_size=human.N_POSE, max_size=human.N_POSE).map(
    lambda u: human.POSE_LOW + np.asarray(u) * (human.POSE_HIGH - human.POSE_LOW))
STATURE = st.floats(1.45, 2.0)


@settings(max_examples=25, deadline=None)
@given(POSES, STATURE)
def test_segment_lengths_and_unit_quaternions(pose, stature):
    b = human.make_body(stature)
    f = FK(b, jnp.asarray(pose, jnp.float32))
    np.testing.assert_allclose(np.linalg.norm(f.r_elbow - f.r_shoulder), float(b.upper_arm), rtol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(f.r_wrist_pos - f.r_elbow), float(b.forearm), rtol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(f.r_hand_pos - f.r_wrist_pos), 0.45 * float(b.hand), rtol=1e-3)
    for q in (f.head_quat, f.r_wrist_quat, f.r_hand_quat, f.l_hand_quat, f.torso_quat):
        np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-5)
    # shoulder height and width follow the stature whatever the arms do (torso upright at zero lean)
    upright = np.array(pose).copy()
    upright[:3] = 0.0
    g = FK(b, jnp.asarray(upright, jnp.float32))
    np.testing.assert_allclose(float(g.r_shoulder[2]), 0.818 * stature, rtol=1e-4)


@settings(max_examples=20, deadline=None)
@given(POSES, STATURE, st.floats(0.8, 1.25))
def test_positions_scale_with_stature(pose, stature, k):
    """With the feet fixed, every point's offset from the feet scales with the stature; orientations do not."""
    base = (0.1, -0.2, 0.0)
    f1 = FK(human.make_body(stature, base=base), jnp.asarray(pose, jnp.float32))
    f2 = FK(human.make_body(stature * k, base=base), jnp.asarray(pose, jnp.float32))
    b = np.asarray(base)
    for a1, a2 in ((f1.r_hand_pos, f2.r_hand_pos), (f1.head_pos, f2.head_pos), (f1.l_hand_pos, f2.l_hand_pos)):
        np.testing.assert_allclose(np.asarray(a2) - b, k * (np.asarray(a1) - b), atol=2e-5)
    assert float(quat.angle_between(f1.r_hand_quat, f2.r_hand_quat)) < 1e-3


@settings(max_examples=20, deadline=None)
@given(POSES)
def test_left_arm_mirrors_right(pose):
    """Equal angles on both arms (torso and head straight) give mirror-image hands about the body's midplane."""
    p = np.array(pose)
    p[:6] = 0.0
    p[list(human.LEFT_ARM)] = p[list(human.RIGHT_ARM)]
    b = human.make_body(1.72)
    f = FK(b, jnp.asarray(p, jnp.float32))
    mid_y = float(b.base[1])
    r, l = np.asarray(f.r_hand_pos), np.asarray(f.l_hand_pos)
    np.testing.assert_allclose([l[0], 2 * mid_y - l[1], l[2]], r, atol=2e-5)


def test_torso_yaw_rotates_about_the_vertical():
    b = human.make_body(1.8)
    p = jnp.zeros(human.N_POSE).at[human.IDX["r_sh_flex"]].set(1.2)
    f0 = FK(b, p)
    f1 = FK(b, p.at[0].set(0.5))
    hip = np.asarray(b.base) + np.array([0, 0, float(b.hip_h)])
    R = np.asarray(human.rot_z(jnp.asarray(0.5)))
    np.testing.assert_allclose(np.asarray(f1.r_hand_pos) - hip, R @ (np.asarray(f0.r_hand_pos) - hip), atol=2e-5)


def test_make_body_validates():
    for bad in (0.5, 3.0, float("nan"), [1.7, 1.8]):
        with pytest.raises(ValueError, match="stature"):
            human.make_body(bad)
    with pytest.raises(ValueError, match="base"):
        human.make_body(1.7, base=(0.0, 1.0))
    with pytest.raises(ValueError, match="stature"):
        human.make_body(True)
    for bad in ("0", np.zeros(2), float("inf")):
        with pytest.raises(ValueError, match="base_yaw"):
            human.make_body(1.7, base_yaw=bad)


def test_float64():
    with jax.enable_x64(True):
        b = human.make_body(1.7)
        f = human.forward(b, jnp.zeros(human.N_POSE, jnp.float64))
        assert f.r_hand_pos.dtype == jnp.float64 and f.r_hand_quat.dtype == jnp.float64


# ------------------------------------------------------------------------------------------------ tracking


def _traj(T=200):
    t = jnp.linspace(0, 1, T)[:, None]
    return human.clip_pose(jnp.asarray(human.POSE_LOW + 0.5 * (human.POSE_HIGH - human.POSE_LOW)) * t * 0.8)


TRACK = jax.jit(tracking.track, static_argnames=("noise", "dt"))


def test_input_layout_and_noise_free_tracking():
    b = human.make_body(1.72)
    poses = _traj()
    x, clean = TRACK(jax.random.PRNGKey(0), b, poses, noise=tracking.NoiseConfig().scaled(0.0), dt=0.025)
    assert x.shape == (200, 28)
    parts = tracking.split_input(x)
    frames = jax.jit(jax.vmap(human.forward, in_axes=(None, 0)))(b, poses)
    np.testing.assert_allclose(parts["P_R"], clean.pos[:, 0], atol=1e-6)
    np.testing.assert_allclose(parts["P_H"], clean.pos[:, 2], atol=1e-6)
    # the headset sits 4 cm in front of the eyes, the controller ~4 cm from the grip, the tracker at the wrist
    np.testing.assert_allclose(np.linalg.norm(parts["P_H"] - frames.head_pos, axis=-1), 0.04, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(parts["P_R"] - frames.r_hand_pos, axis=-1), 0.04, atol=1e-5)
    d_t = np.linalg.norm(parts["P_T"] - frames.r_wrist_pos, axis=-1)
    np.testing.assert_allclose(d_t, np.hypot(0.035, 0.02), atol=1e-5)
    for k in ("Q_R", "Q_L", "Q_H", "Q_T"):
        np.testing.assert_allclose(np.linalg.norm(parts[k], axis=-1), 1.0, atol=1e-5)
    # hemisphere of the reference orientation
    ref = tracking.q_ref()
    assert np.all(np.einsum("tdk,dk->td", np.asarray(clean.quat), ref) >= 0)


def test_tracker_ignores_wrist_flexion_controller_does_not():
    b = human.make_body(1.72)
    p = jnp.zeros(human.N_POSE).at[human.IDX["r_el_flex"]].set(1.2)
    f0 = jax.jit(tracking.device_poses)(human.forward(b, p))
    f1 = jax.jit(tracking.device_poses)(human.forward(b, p.at[human.IDX["r_wr_flex"]].set(0.6)))
    assert float(quat.angle_between(f0.quat[3], f1.quat[3])) < 1e-4  # tracker on the forearm
    np.testing.assert_allclose(float(quat.angle_between(f0.quat[0], f1.quat[0])), 0.6, atol=1e-4)


def test_noise_magnitudes():
    """White jitter alone: per-axis position std and rotation angle match the configuration."""
    b = human.make_body(1.72)
    poses = _traj()  # the same shape as the layout test: the jitted FK is reused
    cfg = tracking.NoiseConfig(offset_pos=0.0, drift_pos=0.0, white_pos=0.001, offset_rot=0.0, drift_rot=0.0,
                               white_rot=0.01)
    _, clean = TRACK(jax.random.PRNGKey(1), b, poses, noise=tracking.NoiseConfig().scaled(0.0), dt=0.025)
    clean = jax.tree_util.tree_map(lambda a: jnp.tile(a, (10,) + (1,) * (a.ndim - 1)), clean)  # 2000 samples
    noisy = jax.jit(tracking.add_noise, static_argnames=("noise", "dt"))(jax.random.PRNGKey(1), clean, noise=cfg,
                                                                         dt=0.025)
    dp = np.asarray(noisy.pos - clean.pos).reshape(-1, 12)
    np.testing.assert_allclose(dp.std(0), 0.001, rtol=0.15)
    ang = np.asarray(quat.angle_between(clean.quat, noisy.quat))
    # |rotation vector| of an isotropic 3-D Gaussian: mean sigma * sqrt(8 / pi)
    np.testing.assert_allclose(ang.mean(), 0.01 * np.sqrt(8 / np.pi), rtol=0.08)


def test_drift_is_slow():
    """AR(1) drift: strongly correlated over one sample, nearly uncorrelated after several tau."""
    xs = np.asarray(tracking._ar1(jax.random.PRNGKey(2), 20000, (), 1.0, float(np.exp(-0.025 / 1.5)), jnp.float32))
    assert abs(xs.std() - 1.0) < 0.15
    c1 = np.corrcoef(xs[:-1], xs[1:])[0, 1]
    assert c1 > 0.95


def test_tracking_validates():
    b = human.make_body(1.72)
    with pytest.raises(ValueError, match="poses"):
        tracking.track(jax.random.PRNGKey(0), b, jnp.zeros((5, 19)), tracking.NoiseConfig(), 0.025)
    with pytest.raises(ValueError, match="dt"):
        tracking.track(jax.random.PRNGKey(0), b, jnp.zeros((5, 20)), tracking.NoiseConfig(), 0.0)
    with pytest.raises(ValueError, match="k must"):
        tracking.NoiseConfig().scaled(-1.0)
    for kw in (dict(tau=0.0), dict(tau=-1.0), dict(white_pos=float("nan")), dict(drift_rot=True)):
        with pytest.raises(ValueError, match=next(iter(kw))):
            tracking.NoiseConfig(**kw)
    with pytest.raises(ValueError, match="28"):
        tracking.split_input(jnp.zeros((3, 27)))
