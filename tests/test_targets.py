"""Training targets (Section III-E): layouts, encode/decode, DMP round trips, generic constructed motions."""

import dataclasses
import warnings
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxho import dmp, quat, trajectory
from jaxho.data import targets as T

CFG = T.TargetConfig()
N = 6
N_ROLL = 100


def _final_hands(seed, n=N):
    """Random final hand pairs around a handover location (n, 2, 3), and durations (n,)."""
    rng = np.random.default_rng(seed)
    mid = rng.uniform([0.4, -0.25, 0.85], [0.7, 0.25, 1.05], size=(n, 3))
    beta = rng.uniform(-0.5, 0.5, n)
    width = rng.uniform(0.2, 0.6, n)
    u = np.stack([-np.sin(beta), np.cos(beta), np.zeros(n)], -1)
    hands = np.stack([mid - 0.5 * width[:, None] * u, mid + 0.5 * width[:, None] * u], 1)
    tau = rng.uniform(1.0, 3.0, n)
    return hands.astype(np.float32), tau.astype(np.float32), beta, width


_abs = T.absolute_targets  # each jits itself (one compile per shape)
_sep = T.separate_targets


@jax.jit
def _rollout(p):
    """Roll out batched position DMPs over [0, τ] in N_ROLL steps: (n, N_ROLL + 1, 3)."""
    with warnings.catch_warnings():  # a per-lane dt (τ / N_ROLL) is traced: one RK4 sub-step per output step
        warnings.filterwarnings("ignore", "dt is traced")
        return jax.vmap(lambda q: dmp.rollout_position(CFG.dmp, q, q.tau / N_ROLL, N_ROLL))(p)


@jax.jit
def _min_jerk(start, goal, tau):
    return jax.vmap(lambda a, b, t: trajectory.minimum_jerk_at(a, b, t, jnp.linspace(0.0, 1.0, N_ROLL + 1) * t))(
        start, goal, tau)


def test_layouts():
    a = T.absolute_layout()
    assert a.size == 84
    assert a.slice("start") == slice(0, 3) and a.slice("goal") == slice(3, 6)
    assert a.slice("weights") == slice(6, 81)
    assert a.slice("tau") == slice(81, 82) and a.slice("beta") == slice(82, 83) and a.slice("s") == slice(83, 84)
    s = T.separate_layout()
    assert s.size == 164
    assert s.slice("weights_0") == slice(6, 81) and s.slice("tau_0") == slice(81, 82)
    assert s.slice("start_1") == slice(82, 85) and s.slice("tau_1") == slice(163, 164)
    assert T.absolute_layout(10).size == 39
    with pytest.raises(KeyError):
        a.slice("nope")


@settings(max_examples=8)
@given(st.integers(0, 2**31 - 1), st.sampled_from([(), (2,), (3, 2)]))
def test_encode_decode_round_trip(seed, batch):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=batch + (84,)).astype(np.float32)
    d = T.decode_absolute(v)
    assert d.dmp.weights.shape == batch + (25, 3) and d.dmp.tau.shape == batch and d.beta.shape == batch
    np.testing.assert_array_equal(np.asarray(d.dmp.weights[..., 2, 1]), v[..., 6 + 3 * 2 + 1])
    np.testing.assert_array_equal(np.asarray(T.encode_absolute(d)), v)
    w = rng.normal(size=batch + (164,)).astype(np.float32)
    p = T.decode_separate(w)
    assert p.start.shape == batch + (2, 3) and p.tau.shape == batch + (2,)
    np.testing.assert_array_equal(np.asarray(p.goal[..., 1, :]), w[..., 82 + 3:82 + 6])
    np.testing.assert_array_equal(np.asarray(T.encode_separate(p)), w)


def test_decode_validation():
    with pytest.raises(ValueError, match="v"):
        T.decode_absolute(np.zeros(83))
    with pytest.raises(ValueError, match="v"):
        T.decode_separate(np.zeros(84))
    with pytest.raises(ValueError, match="v"):
        T.decode_absolute(np.zeros(84), n_basis=20)


def test_absolute_targets_round_trip_hits_goal():
    hands, tau, beta, width = _final_hands(0)
    v = _abs(CFG, hands, tau)
    assert v.shape == (N, 84)
    d = T.decode_absolute(v)
    # contents (Eq. 11)
    np.testing.assert_allclose(np.asarray(d.dmp.start), np.broadcast_to(T.ROBOT_INIT.abs_pos, (N, 3)), atol=1e-6)
    facing = np.stack([-np.cos(beta), -np.sin(beta), np.zeros(N)], -1)
    goal = hands.mean(1) + CFG.approach_offset * facing
    np.testing.assert_allclose(np.asarray(d.dmp.goal), goal, atol=1e-5)
    assert np.all(np.asarray(d.dmp.goal)[:, 0] < hands.mean(1)[:, 0])  # offset toward the robot
    np.testing.assert_allclose(np.asarray(d.dmp.tau), tau, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(d.beta), beta, atol=1e-5)
    np.testing.assert_allclose(np.asarray(d.s), width + CFG.distance_offset, atol=1e-5)
    # the end point alone (what the controller settles on): the same goal, β and s, batched or one pair
    g, b, s = T.handover_goal(CFG, jnp.asarray(hands))
    np.testing.assert_allclose(np.asarray(g), goal, atol=1e-5)
    np.testing.assert_allclose(np.asarray(b), beta, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s), width + CFG.distance_offset, atol=1e-5)
    np.testing.assert_allclose(np.asarray(T.handover_goal(CFG, jnp.asarray(hands[0]))[0]), goal[0], atol=1e-5)
    # roll out the decoded DMP: it follows the minimum-jerk path and ends on the goal
    y = np.asarray(_rollout(d.dmp))
    ref = np.asarray(_min_jerk(d.dmp.start, d.dmp.goal, d.dmp.tau))
    assert np.abs(y - ref).max() < 2e-3
    np.testing.assert_allclose(y[:, -1], goal, atol=1e-3)


def test_separate_targets_consistent_with_absolute():
    hands, tau, beta, width = _final_hands(1)
    p = T.decode_separate(_sep(CFG, hands, tau))
    d = T.decode_absolute(_abs(CFG, hands, tau))
    np.testing.assert_allclose(np.asarray(p.start[:, 0]), np.broadcast_to(T.ROBOT_INIT.arm_positions[0], (N, 3)))
    assert np.all(np.asarray(p.start[:, 0, 1]) > np.asarray(p.start[:, 1, 1]))  # arm 0 = robot's left (+y)
    g, b, s = T.separate_to_absolute(p)
    np.testing.assert_allclose(np.asarray(g), np.asarray(d.dmp.goal), atol=1e-5)
    np.testing.assert_allclose(np.asarray(b), beta, atol=1e-5)
    np.testing.assert_allclose(np.asarray(s), width + CFG.distance_offset, atol=1e-5)
    # arm 0 goes to the giver's right hand, arm 1 to the left
    gl = np.asarray(p.goal)
    assert np.all(np.linalg.norm(gl[:, 0] - hands[:, 1], axis=-1) < np.linalg.norm(gl[:, 0] - hands[:, 0], axis=-1))
    np.testing.assert_allclose(np.asarray(jax.vmap(lambda h: T.arm_goals(CFG, h))(jnp.asarray(hands))), gl, atol=1e-5)
    # coincident hands (they gave NaN goals): the arms sit across the yaw's hand line, continuous with nearly
    # coincident ones
    h = jnp.asarray(hands[0])
    same = np.asarray(T.arm_goals(CFG, h.at[1].set(h[0])))
    near = np.asarray(T.arm_goals(CFG, h.at[1].set(h[0] + jnp.array([0.0, 1e-6, 0.0], h.dtype))))
    assert np.all(np.isfinite(same)) and np.allclose(same, near, atol=1e-4)
    for arm in (0, 1):
        arm_p = jax.tree_util.tree_map(lambda a: a[:, arm], p)
        y = np.asarray(_rollout(arm_p))
        np.testing.assert_allclose(y[:, -1], gl[:, arm], atol=1e-3)


@flax.struct.dataclass
class _Recordings:
    final_hands: jax.Array
    lengths: jax.Array
    rate_hz: float = flax.struct.field(pytree_node=False, default=15.0)


def test_from_dataset_uses_recorded_duration():
    hands, _, beta, _ = _final_hands(2)
    lengths = np.random.default_rng(2).integers(16, 50, N).astype(np.int32)
    ds = _Recordings(final_hands=jnp.asarray(hands), lengths=jnp.asarray(lengths))
    tg = jax.jit(lambda d: T.from_dataset(CFG, d, "absolute"))(ds)
    assert tg.kind == "absolute" and tg.values.shape == (N, 84)
    np.testing.assert_allclose(np.asarray(tg.values[:, 81]), (lengths - 1) / 15.0, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(tg.values[:, 82]), beta, atol=1e-5)
    with pytest.raises(ValueError, match="kind"):
        T.from_dataset(CFG, ds, "relative")


def test_standardisation_statistics_and_decode():
    hands, tau, _, _ = _final_hands(1)
    values = _sep(CFG, hands, tau)
    tg = T.make_targets(CFG, values, "separate")
    assert tg.layout.size == 164 and tg.weights.shape == (164,)
    z = np.asarray(tg.standardized())
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-4)
    varying = np.asarray(values).std(0) > 1e-6
    assert not varying[:3].any()  # the fixed start does not vary ...
    np.testing.assert_allclose(z[:, :3], 0.0, atol=1e-6)  # ... and standardises to 0
    np.testing.assert_allclose(z.std(0)[varying], 1.0, atol=1e-3)
    dec = tg.decode(jnp.asarray(z))
    np.testing.assert_allclose(np.asarray(dec.goal), np.asarray(T.decode_separate(values).goal), atol=1e-5)
    np.testing.assert_allclose(np.asarray(tg.unstandardize(tg.standardized())), np.asarray(values), atol=1e-5)
    # statistics from a subset (a training split)
    mask = np.arange(N) < 3
    tg3 = T.make_targets(CFG, values, "separate", mask=jnp.asarray(mask))
    np.testing.assert_allclose(np.asarray(tg3.mean), np.asarray(values)[:3].mean(0), atol=1e-5)
    nan_out = T.make_targets(CFG, jnp.asarray(values).at[5, 7].set(jnp.nan), "separate", mask=jnp.asarray(mask))
    np.testing.assert_allclose(np.asarray(nan_out.mean), np.asarray(tg3.mean), atol=1e-6)  # masked rows: ignored
    with pytest.raises(ValueError, match="values"):
        T.make_targets(CFG, values, "absolute")


def test_loss_weights_follow_alphas():
    cfg = dataclasses.replace(CFG, alpha_g=2.0, alpha_y=3.0, alpha_tau=4.0, alpha_s=5.0)
    w = T.loss_weights(cfg, T.absolute_layout())
    assert w.shape == (84,)
    np.testing.assert_array_equal(w[:3], 3.0)
    np.testing.assert_array_equal(w[3:6], 2.0)
    np.testing.assert_array_equal(w[6:81], 1.0)
    assert w[81] == 4.0 and w[82] == 5.0 and w[83] == 5.0
    ws = T.loss_weights(cfg, T.separate_layout())
    assert ws.shape == (164,) and ws[85] == 2.0 and ws[163] == 4.0


@jax.jit
def _orientation(beta, tau):
    p = jax.vmap(lambda b, t: T.absolute_orientation_dmp(CFG, b, t))(beta, tau)
    with warnings.catch_warnings():  # as in _rollout
        warnings.filterwarnings("ignore", "dt is traced")
        q = jax.vmap(lambda r: dmp.rollout_quaternion(CFG.dmp, r, r.tau / N_ROLL, N_ROLL))(p)
    return p, q


def test_generic_absolute_orientation_reaches_yaw_goal():
    beta = jnp.array([-0.4, 0.0, 0.3])
    tau = jnp.array([1.0, 2.0, 2.5])
    p, q = _orientation(beta, tau)
    goal = T.absolute_goal_quat(beta)
    np.testing.assert_allclose(np.asarray(p.goal), np.asarray(goal), atol=1e-5)
    np.testing.assert_allclose(np.asarray(q[:, 0]), np.broadcast_to(T.ROBOT_INIT.abs_quat, (3, 4)), atol=1e-6)
    err = np.asarray(quat.angle_between(q[:, -1], goal))
    assert np.all(err < 5e-3)
    # the grippers stay level: the rotation is about z only
    np.testing.assert_allclose(np.asarray(q[..., 1:3]), 0.0, atol=1e-5)


def test_generic_relative_position_and_orientation():
    s, tau = 0.45, 2.0
    p = jax.jit(lambda a, b: T.relative_position_dmp(CFG, a, b))(s, tau)
    y = np.asarray(_rollout(jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (N,) + a.shape), p)))[0]
    np.testing.assert_allclose(y[0], T.ROBOT_INIT.rel_pos, atol=1e-6)
    np.testing.assert_allclose(y[-1], [0.0, -s, 0.0], atol=1e-3)
    np.testing.assert_allclose(y[:, [0, 2]], 0.0, atol=1e-6)  # only the y coordinate moves
    np.testing.assert_array_equal(np.asarray(T.relative_orientation()), [1.0, 0.0, 0.0, 0.0])
    # world frame: arm 1 − arm 0 of the separate goals, for the same β and s
    hands, tau_, beta, width = _final_hands(3)
    p2 = T.decode_separate(_sep(CFG, hands, tau_))
    rel = np.asarray(p2.goal[:, 1] - p2.goal[:, 0])
    s2 = width + CFG.distance_offset
    y_r = np.stack([np.zeros(N), -s2, np.zeros(N)], -1)
    np.testing.assert_allclose(np.asarray(T.relative_position_world(jnp.asarray(y_r), jnp.asarray(beta))), rel,
                               atol=1e-5)


def test_validation():
    with pytest.raises(ValueError, match="n_fit"):
        T.TargetConfig(n_fit=3)
    with pytest.raises(ValueError, match="alpha_g"):
        T.TargetConfig(alpha_g=0.0)
    with pytest.raises(ValueError, match="abs_quat"):
        T.RobotInit(abs_quat=(1.0, 1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="final_hands"):
        T.absolute_targets(CFG, np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ValueError, match="tau"):
        T.absolute_targets(CFG, np.zeros((3, 2, 3)), np.ones(2))
    with pytest.raises(ValueError, match="tau"):
        T.separate_targets(CFG, np.zeros((3, 2, 3)), np.zeros(3))
    for n in (0, -1, 2.5):
        with pytest.raises(ValueError, match="n_basis must be an integer"):
            T.decode_absolute(np.zeros((1, 6)), n)
    with pytest.raises(ValueError, match="n_basis"):
        T.decode_separate(np.zeros(14), 0)
    with pytest.raises(ValueError, match="tau must be finite"):
        T.absolute_targets(CFG, np.zeros((3, 2, 3)), np.array([1.0, np.inf, 1.0]))
    with pytest.raises(ValueError, match="final_hands contains NaN"):
        T.separate_targets(CFG, np.full((3, 2, 3), np.nan), np.ones(3))
    for kw in (dict(approach_offset="x"), dict(n_fit=float("nan")), dict(n_fit=True), dict(alpha_s="1")):
        with pytest.raises(ValueError, match=next(iter(kw))):
            T.TargetConfig(**kw)
    with pytest.raises(ValueError, match="distance"):
        T.RobotInit(distance="0.3")
    with pytest.raises(ValueError, match="abs_pos"):
        T.RobotInit(abs_pos=("0.3", 0.0, 1.0))
    r = T.RobotInit(abs_pos=[0.3, 0.0, 1.0])  # a list is stored as a tuple: hashable, equal to the default
    assert r == T.ROBOT_INIT and hash(r) == hash(T.ROBOT_INIT)
    with pytest.raises(ValueError, match="values"):
        T.statistics(jnp.arange(5.0))
    with pytest.raises(ValueError, match="mask"):
        T.statistics(jnp.zeros((5, 2)), jnp.ones(4, bool))
    # a Python float tau, as documented (tau ()), gives the array tau's DMP
    a = T.minimum_jerk_dmp(CFG, jnp.zeros(3), jnp.ones(3), 1.5)
    b = T.minimum_jerk_dmp(CFG, jnp.zeros(3), jnp.ones(3), jnp.asarray(1.5))
    np.testing.assert_allclose(np.asarray(a.weights), np.asarray(b.weights), atol=1e-6)


def test_float64_mode():
    hands, tau, beta, _ = _final_hands(4, n=2)
    with jax.enable_x64(True):
        v = T.absolute_targets(CFG, np.asarray(hands, np.float64), np.asarray(tau, np.float64))
        assert v.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(v[:, 82]), beta, atol=1e-6)
