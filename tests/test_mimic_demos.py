"""Demonstration error models (jaxho.mimic.demos, jaxho.mimic.motions) without the IK: one compile for all."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxho  # noqa: F401
from jaxho import quat
from jaxho.mimic import demos, human, motions

CFG = demos.CollectConfig(traj_len=96, n_vectors=96 * 4)
DT = CFG.dt
TARGETS = jax.jit(demos.label_targets, static_argnums=(1,))


def _motion():
    # a smooth forward-and-up reach at about 1 m/s, hand in view of the mover
    h, _ = motions.single_stroke("forehand_drive", start=0.2, duration=1.8, dt=DT, n_samples=CFG.traj_len)
    return h


def _best_shift(a, b, max_shift=20):
    """Shift s (samples) minimising |a(t) - b(t - s)| over t >= max_shift."""
    errs = [np.linalg.norm(a[max_shift:] - b[max_shift - s: len(b) - s], axis=-1).mean() for s in range(max_shift)]
    return int(np.argmin(errs)), errs


@pytest.fixture(scope="module")
def three():
    h = _motion()
    k = jax.random.PRNGKey(0)
    s = jnp.asarray(1.75, h.dtype)
    mover = jnp.asarray(1.65, h.dtype)
    return {name: jax.tree_util.tree_map(np.asarray, TARGETS(k, CFG, h, s, mover, code))
            for name, code in demos.METHODS.items()}


def test_clean_targets_are_the_hand(three):
    c = three["clean"]
    np.testing.assert_allclose(c["P"], c["hand_pos"], atol=1e-6)
    assert float(np.max(np.asarray(quat.angle_between(c["R"], c["hand_quat"])))) < 1e-3
    assert not c["hidden"].any()
    assert c["x"].shape == (CFG.traj_len, 28)


def test_lfd_labels_lag_the_demonstrator(three):
    d = three["lfd"]
    s, errs = _best_shift(d["P"], d["hand_pos"])
    lo, hi = CFG.lfd_lag
    assert lo / DT - 1 <= s <= hi / DT + 1, (s, errs)
    assert errs[s] < 0.6 * errs[0]
    # the height difference (mover 10 cm shorter) lowers the copied hand on average
    assert np.mean(d["P"][:, 2] - np.roll(d["hand_pos"][:, 2], s)) < 0.0


def test_lfdr_inputs_lag_the_robot(three):
    r, c = three["lfdr"], three["clean"]
    np.testing.assert_allclose(r["P"], c["P"], atol=1e-6)  # the robot plays the reference motion itself
    s, errs = _best_shift(r["hand_pos"], c["hand_pos"])
    assert 0 <= s <= CFG.lfdr_lag[1] / DT + 1
    # imitation errors are small next to LfD's copying errors
    e_lfdr = np.linalg.norm(r["hand_pos"] - r["P"], axis=-1).mean()
    e_lfd = np.linalg.norm(three["lfd"]["hand_pos"] - three["lfd"]["P"], axis=-1).mean()
    assert e_lfdr < 0.5 * e_lfd


def test_hidden_points_behind_the_torso():
    b = human.make_body(1.72)
    fk = jax.jit(jax.vmap(human.forward, in_axes=(None, 0)))
    front_right = jnp.zeros(human.N_POSE).at[human.IDX["r_sh_flex"]].set(1.4).at[human.IDX["r_sh_abd"]].set(0.5)
    # arm stretched backwards: the hand is behind the back
    behind_back = jnp.zeros(human.N_POSE).at[human.IDX["r_sh_flex"]].set(-0.9).at[human.IDX["r_el_flex"]].set(0.2)
    fr = fk(b, jnp.stack([front_right, behind_back]))
    hid = np.asarray(demos._hidden(fr, b))
    assert not hid[0] and hid[1]


def _fake_pairs(n, method):
    z = jnp.zeros((n, 16))
    ids = jnp.arange(n, dtype=jnp.float32)[:, None] + 1000.0 * method
    return demos.Pairs(x=jnp.broadcast_to(ids[..., None], (n, 16, 28)), theta=jnp.zeros((n, 16, 7)),
                       hand_pos=jnp.zeros((n, 16, 3)), hand_quat=jnp.zeros((n, 16, 4)), hidden=z.astype(bool),
                       ik_pos_err=z, method=jnp.full((n,), method, jnp.int32), stature=jnp.ones(n))


def test_hybrid_takes_half_of_each():
    lfd, lfdr = _fake_pairs(11, 0), _fake_pairs(11, 1)
    h = demos.hybrid(jax.random.PRNGKey(0), lfd, lfdr)
    assert h.x.shape[0] == 11 and h.n_vectors == lfd.n_vectors
    assert int((h.method == 0).sum()) == 5 and int((h.method == 1).sum()) == 6
    ids = np.asarray(h.x[:, 0, 0])
    assert len(set(ids.tolist())) == 11  # no trajectory twice
    with pytest.raises(ValueError, match="lfdr"):
        demos.hybrid(jax.random.PRNGKey(0), lfd, _fake_pairs(3, 1))


def test_collect_config_validates():
    with pytest.raises(ValueError, match="traj_len"):
        CFG.replace(traj_len=4).validate()
    with pytest.raises(ValueError, match="lfd_lag"):
        CFG.replace(lfd_lag=(0.3, 0.1)).validate()
    for kw in (dict(lfd_follow_tau=0.0), dict(lfd_copy_tau=-0.01), dict(lfdr_tau=float("nan")),
               dict(stroke_fraction=(0.5,)), dict(stroke_fraction=(0.5, 2.0, 1.0))):
        with pytest.raises(ValueError, match=next(iter(kw))):
            CFG.replace(**kw).validate()
    from jaxho.mimic import retarget, train

    for kw in (dict(n_iters=0), dict(n_iters=-1), dict(n_init_iters=1.5), dict(max_step=float("nan"))):
        with pytest.raises(ValueError, match=next(iter(kw))):
            retarget.RetargetConfig(**kw)
    for kw in (dict(clip=-1.0), dict(lr=float("inf")), dict(lr_end=-0.1)):
        with pytest.raises(ValueError, match=next(iter(kw))):
            train.TrainConfig(**kw).validate()
    # single_stroke: the last sample, at (n − 1)·dt, must reach the end of the stroke; dt is checked by name
    with pytest.raises(ValueError, match="does not cover"):
        motions.single_stroke(start=1.0, duration=3.0, dt=0.1, n_samples=40)
    assert motions.single_stroke(start=1.0, duration=3.0, dt=0.1, n_samples=41)[0].shape[0] == 41
    for dt in (0.0, float("nan"), True):
        with pytest.raises(ValueError, match="dt"):
            motions.single_stroke(dt=dt)
    assert demos.n_traj(demos.CollectConfig()) * 320 >= 55_000


def test_motions_stay_in_range_and_are_smooth():
    gen = jax.jit(jax.vmap(lambda k: motions.motion(k, 200, DT, 0.5)))
    h = np.asarray(gen(jax.random.split(jax.random.PRNGKey(1), 4)))
    assert np.all(h >= human.POSE_LOW - 1e-6) and np.all(h <= human.POSE_HIGH + 1e-6)
    v = np.abs(np.diff(h, axis=1)) / DT
    assert v.max() < 15.0  # rad/s: no jumps
    wrist = h[..., [human.IDX["r_pro"], human.IDX["r_wr_flex"]]]
    assert np.ptp(wrist, axis=1).max() > 1.0  # large wrist rotations


def test_shipped_mapping_follows_a_new_stroke(three):
    """The shipped architecture-A mapping (checkpoints/mimic_baxter_A), streamed one sample at a time over a
    forehand it was not trained on, puts Baxter's end effector near the person's hand: within 15 cm on average
    and at under a third of the error of an arm left at home."""
    from jaxho import robots
    from jaxho.mimic import demo, train

    m = train.load_mapping(demo.DEFAULT_MAPPING)
    assert m.arch == "A"
    c = three["clean"]
    theta, lat = demo.stream(m, c["x"])
    assert theta.shape == (CFG.traj_len, 7) and np.all(np.isfinite(theta)) and lat.shape == (CFG.traj_len - 1,)
    robot = robots.load("baxter")
    got = demo.score(robot, theta, c["hand_pos"], c["hand_quat"])
    home = demo.score(robot, np.broadcast_to(robot.q_home, theta.shape), c["hand_pos"], c["hand_quat"])
    assert got["pos_mean"] < 0.15 and got["pos_mean"] < home["pos_mean"] / 3, (got, home)
    with pytest.raises(ValueError, match="x must be"):
        demo.stream(m, c["x"][:, :27])
    with pytest.raises(ValueError, match="x\\[0\\] must be finite"):
        demo.stream(m, np.where(np.arange(len(c["x"]))[:, None] == 0, np.nan, c["x"]))
    held, _ = demo.stream(m, np.where(np.arange(len(c["x"]))[:, None] == 3, np.nan, c["x"]))  # a dropout: held
    assert np.all(np.isfinite(held)) and np.allclose(held[:3], theta[:3])
    assert demo.main(["--seconds", "0.1"]) == 2  # bad input: a message and exit status 2, nothing compiled
    assert demo.main(["--mapping", "/nonexistent"]) == 2
    for bad in (["--seconds", "inf"], ["--out", __file__], ["--out", __file__ + "/sub"],
                ["--seed", str(2**31)]):  # refused before a minute of compiling
        with pytest.raises(SystemExit):
            demo.main(bad)
