"""Dual-arm (absolute/relative) and single-arm IK: success from q_home checked with MuJoCo's C kinematics,
joint limits, unreachable targets, warm-started tracking, input validation, float32 and float64."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st

from jaxho import bimanual, ik, kinematics, robots

NEXTAGE = robots.load("nextage")
BAXTER = robots.load("baxter")
N_REACH = 160  # targets from random reachable configurations, solved from q_home
N_START = 16  # the same kind of targets from random start configurations
N_FAR = 8  # unreachable targets
POS_OK, ROT_OK = 1e-3, 1e-2  # success: 1 mm and 0.01 rad, absolute and relative

SOLVE = jax.jit(lambda q0, ap, aq, rp, rq: ik.solve_bimanual(NEXTAGE, q0, ap, aq, rp, rq))
TRACK = jax.jit(lambda q, ap, aq, rp, rq: ik.track_bimanual(NEXTAGE, q, ap, aq, rp, rq, n_iters=2))
TRACK_MJX = jax.jit(lambda q, ap, aq, rp, rq: ik.track_bimanual(NEXTAGE, q, ap, aq, rp, rq, n_iters=2,
                                                                cfg=ik.IKConfig(kinematics="mjx")))
ABS_REL = jax.jit(bimanual.absolute_relative)
QMUL = jax.jit(bimanual.quat.mul)


def angle(qa, qb):
    """Rotation angle between unit quaternions, float64, from the vector part of qa q̄b (precise near 0)."""
    qa, qb = np.asarray(qa, np.float64), np.asarray(qb, np.float64)
    aw, av = qa[..., :1], qa[..., 1:]
    bw, bv = qb[..., :1], -qb[..., 1:]
    w = aw[..., 0] * bw[..., 0] - np.sum(av * bv, axis=-1)
    v = aw * bv + bw * av + np.cross(av, bv)
    return 2 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(w))


def abs_rel_errors(q, targets):
    """(pos errors (n, 2), rot errors (n, 2)) of configurations q against (abs/rel) targets, C kinematics."""
    p = kinematics.mujoco_ee_poses(NEXTAGE, q)
    ap, aq, rp, rq = map(np.asarray, ABS_REL(p[:, 0], p[:, 1]))
    tap, taq, trp, trq = targets
    pos = np.stack([np.linalg.norm(ap - tap, axis=-1), np.linalg.norm(rp - trp, axis=-1)], -1)
    rot = np.stack([angle(aq, taq), angle(rq, trq)], -1)
    return pos, rot


@pytest.fixture(scope="module")
def batch():
    """One compiled solve over: reachable targets from q_home, reachable targets from random starts, unreachable
    targets (far outside the workspace)."""
    rng = np.random.default_rng(2024)
    q_true = kinematics.random_configs(NEXTAGE, rng, N_REACH + N_START)
    p = kinematics.mujoco_ee_poses(NEXTAGE, q_true)
    targets = [np.asarray(t, np.float64) for t in ABS_REL(p[:, 0], p[:, 1])]
    far_pos = rng.normal(size=(N_FAR, 3))
    far_pos = 3.0 * far_pos / np.linalg.norm(far_pos, axis=-1, keepdims=True) + np.array([0, 0, 1.0])
    far = [far_pos, np.tile([1.0, 0, 0, 0], (N_FAR, 1)), np.tile([0, -0.8, 0], (N_FAR, 1)),
           np.tile([0.0, 1.0, 0, 0], (N_FAR, 1))]
    targets = [np.concatenate([t, f]) for t, f in zip(targets, far)]
    q0 = np.tile(NEXTAGE.q_home, (N_REACH + N_START + N_FAR, 1))
    q0[N_REACH:N_REACH + N_START] = kinematics.random_configs(NEXTAGE, rng, N_START, margin=0.0)
    q, info = SOLVE(q0, *targets)
    return dict(q0=q0, targets=targets, q=np.asarray(q), info=jax.tree_util.tree_map(np.asarray, info))


def test_success_from_home(batch):
    sl = slice(0, N_REACH)
    pos, rot = abs_rel_errors(batch["q"][sl], [t[sl] for t in batch["targets"]])
    ok = np.all(pos <= POS_OK, axis=-1) & np.all(rot <= ROT_OK, axis=-1)
    assert ok.mean() >= 0.98, f"success {ok.mean():.3f}"
    # the solver's own residuals agree with the C kinematics
    np.testing.assert_allclose(batch["info"].pos_err[sl][ok], pos[ok], atol=2e-5)
    np.testing.assert_allclose(batch["info"].rot_err[sl][ok], rot[ok], atol=2e-3)
    assert np.all(batch["info"].converged[sl] <= ok)  # "converged" is never claimed falsely


def test_success_from_random_starts(batch):
    sl = slice(N_REACH, N_REACH + N_START)
    pos, rot = abs_rel_errors(batch["q"][sl], [t[sl] for t in batch["targets"]])
    ok = np.all(pos <= POS_OK, axis=-1) & np.all(rot <= ROT_OK, axis=-1)
    assert ok.mean() >= 0.9


def test_limits_respected_and_other_joints_fixed(batch):
    q = batch["q"]
    assert np.all(np.isfinite(q))
    assert np.all(q >= NEXTAGE.q_low) and np.all(q <= NEXTAGE.q_high)
    others = [i for i in range(NEXTAGE.nq) if i not in NEXTAGE.arm_qpos_flat]
    np.testing.assert_array_equal(q[:, others], np.clip(batch["q0"][:, others], NEXTAGE.q_low[others], NEXTAGE.q_high[others]).astype(np.float32))


def test_unreachable_gives_finite_best_effort(batch):
    sl = slice(N_REACH + N_START, None)
    info = batch["info"]
    assert np.all(np.isfinite(batch["q"][sl]))
    assert np.all(np.isfinite(info.pos_err[sl])) and np.all(np.isfinite(info.rot_err[sl]))
    assert not np.any(info.converged[sl])
    pos, _ = abs_rel_errors(batch["q"][sl], [t[sl] for t in batch["targets"]])
    np.testing.assert_allclose(info.pos_err[sl], pos, atol=1e-4)  # reported residual is the real one
    # best effort: closer to the target than the start configuration
    pos0, _ = abs_rel_errors(batch["q0"][sl], [t[sl] for t in batch["targets"]])
    assert np.all(pos[:, 0] < pos0[:, 0])


def test_compaction_resumes_the_slow_lanes_exactly(batch):
    """Batched solves (the fixture's: the default config) run every lane ``compact_after`` iterations, then resume
    only the slowest lanes: those get exactly the uncompacted result; lanes beyond the slots stop at
    ``compact_after`` unconverged."""
    cfg = ik.IKConfig()
    k, n = cfg.compact_after, len(batch["q0"])
    assert k > 0
    qn, inn = jax.jit(lambda *a: ik.solve_bimanual(NEXTAGE, *a, cfg=ik.IKConfig(compact_after=0)))(batch["q0"], *batch["targets"])
    qc, ic = batch["q"], batch["info"]
    it_c, it_n = ic.iterations, np.asarray(inn.iterations)
    conv_c, conv_n = ic.converged, np.asarray(inn.converged)
    cut = (it_c == k) & ~conv_c

    def agrees(q, it, conv):
        """Lanes that follow the uncompacted solve (to rounding: the vmapped batch differs, so a lane that lands
        right at the tolerance may converge one iteration earlier or later; both converging is agreement)."""
        close = np.all(np.abs(q - np.asarray(qn)) <= 1e-4, axis=-1) & (it == it_n) & (conv == conv_n)
        return close | (conv & conv_n)

    assert np.all(agrees(qc, it_c, conv_c) | cut)
    assert cut.sum() <= n - int(np.ceil(cfg.compact_fraction * n))
    assert np.sum(~cut & (it_n > k)) > 0  # some resumed lane needed more than the first phase
    # too few slots for the slow lanes: exactly ceil(f·n) of them resume, the rest stop at k, unconverged, with
    # their true residuals; the resumed ones still follow the uncompacted solve
    few = ik.IKConfig(compact_fraction=0.05)
    qf, inf = jax.jit(lambda *a: ik.solve_bimanual(NEXTAGE, *a, cfg=few))(batch["q0"], *batch["targets"])
    qf, it_f, conv_f = np.asarray(qf), np.asarray(inf.iterations), np.asarray(inf.converged)
    slow = it_c > k  # lanes the default run resumed past the first phase (its first phase is the same)
    cut_f = (it_f == k) & ~conv_f
    n_keep = int(np.ceil(few.compact_fraction * n))
    assert np.sum(slow) > n_keep and np.sum(slow & ~cut_f) <= n_keep  # some slow lanes were cut
    pos, _ = abs_rel_errors(qf[cut_f], [t[cut_f] for t in batch["targets"]])
    np.testing.assert_allclose(np.asarray(inf.pos_err)[cut_f], pos, atol=2e-5)
    assert np.all(np.isfinite(qf)) and np.all(qf >= NEXTAGE.q_low) and np.all(qf <= NEXTAGE.q_high)
    resumed = ~cut_f & (it_f > k)
    assert resumed.any()
    assert np.all(agrees(qf, it_f, conv_f)[resumed])


def test_track_follows_a_moving_target():
    """Warm start at the configuration that produced the targets (handover workspace: q_home ± 0.4 rad), then
    move the targets by up to 4 mm and 0.01 rad: two warm-started iterations re-converge."""
    rng = np.random.default_rng(5)
    n = N_REACH + N_START + N_FAR  # same batch size as the solve (one compile per shape)
    q = np.tile(NEXTAGE.q_home, (n, 1))
    idx = list(NEXTAGE.arm_qpos_flat)
    q[:, idx] = np.clip(q[:, idx] + rng.uniform(-0.4, 0.4, size=(n, len(idx))), NEXTAGE.q_low[idx], NEXTAGE.q_high[idx])
    p = kinematics.mujoco_ee_poses(NEXTAGE, q)
    ap, aq, rp, rq = (np.asarray(t, np.float64) for t in ABS_REL(p[:, 0], p[:, 1]))
    ap = ap + rng.uniform(-0.004, 0.004, size=ap.shape)
    rp = rp + rng.uniform(-0.004, 0.004, size=rp.shape)
    small = np.concatenate([np.ones((n, 1)), rng.uniform(-0.005, 0.005, size=(n, 3))], -1)
    aq = np.array(QMUL(small, aq), np.float64)  # a copy: in x64 np.asarray would be a read-only view
    aq /= np.linalg.norm(aq, axis=-1, keepdims=True)
    q2, info = TRACK(q, ap, aq, rp, rq)
    q2 = np.asarray(q2)
    assert np.all(q2 >= NEXTAGE.q_low) and np.all(q2 <= NEXTAGE.q_high)
    pos, rot = abs_rel_errors(q2, [ap, aq, rp, rq])
    ok = np.all(pos <= POS_OK, axis=-1) & np.all(rot <= ROT_OK, axis=-1)
    assert ok.mean() >= 0.95, ok.mean()
    # the reported residuals are those of the returned configuration (checked with C kinematics)
    np.testing.assert_allclose(np.asarray(info.pos_err), pos, atol=2e-5)
    np.testing.assert_allclose(np.asarray(info.rot_err), rot, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(info.converged), ok)
    # the default chain evaluator and MJX's kinematics take the same steps (to float32 rounding)
    q3, info3 = TRACK_MJX(q, ap, aq, rp, rq)
    np.testing.assert_allclose(np.asarray(q3), q2, atol=1e-4)
    np.testing.assert_allclose(np.asarray(info3.pos_err), np.asarray(info.pos_err), atol=2e-5)


def test_robot_as_a_jit_argument_and_nan_target_under_jit():
    """A robot passed through jit (its limits traced) solves as when closed over, within the limits; a NaN
    target under jit reports an infinite residual and no convergence, never a converged NaN."""
    q0 = jnp.asarray(NEXTAGE.q_home)
    p = kinematics.ee_poses(NEXTAGE, q0)
    ap, aq, rp, rq = bimanual.absolute_relative(p[0], p[1])
    ap = ap + jnp.array([0.03, 0.0, 0.0])
    q_arg, _ = jax.jit(ik.solve_bimanual)(NEXTAGE, q0, ap, aq, rp, rq)
    q_closed, _ = jax.jit(lambda *a: ik.solve_bimanual(NEXTAGE, *a))(q0, ap, aq, rp, rq)
    np.testing.assert_allclose(np.asarray(q_arg), np.asarray(q_closed), atol=1e-5)
    assert np.all(np.asarray(q_arg) >= NEXTAGE.q_low) and np.all(np.asarray(q_arg) <= NEXTAGE.q_high)
    q_nan, info = jax.jit(lambda b: ik.track_bimanual(NEXTAGE, q0, ap, b, rp, rq))(aq * jnp.nan)
    assert not bool(info.converged) and np.all(np.isfinite(np.asarray(q_nan)))
    assert not np.all(np.isfinite(np.asarray(info.rot_err)))
    q_bad, _ = jax.jit(lambda q: ik.solve_bimanual(NEXTAGE, q, ap, aq, rp, rq))(q0.at[0].set(jnp.nan))
    assert np.all(np.isfinite(np.asarray(q_bad)))  # a NaN joint of q0 (unchecked under jit) starts from home


@pytest.mark.parametrize("x64", [False, True], ids=["float32", "float64"])
def test_solve_arm_baxter(x64):
    """Single-arm IK under an explicit jax.vmap (over q0 and targets), in float32 and with x64 enabled."""
    rng = np.random.default_rng(7)
    n = 24
    q_true = kinematics.random_configs(BAXTER, rng, n)
    p = kinematics.mujoco_ee_poses(BAXTER, q_true)[:, 0]
    q0 = np.tile(BAXTER.q_home, (n, 1))
    with jax.enable_x64(x64):
        robot = robots.load("baxter")
        dtype = jnp.float64 if x64 else jnp.float32
        assert robot.mjx_data.qpos.dtype == dtype
        cfg = ik.IKConfig(pos_tol=1e-9, rot_tol=1e-8) if x64 else ik.IKConfig()
        solve = jax.jit(jax.vmap(lambda q0, p, r: ik.solve_arm(robot, q0, p, r, cfg=cfg)))
        q, info = solve(q0, p[:, :3], p[:, 3:])
        assert q.dtype == dtype and info.pos_err.dtype == dtype
    q = np.asarray(q)
    assert np.all(np.isfinite(q))
    assert np.all(q >= BAXTER.q_low) and np.all(q <= BAXTER.q_high)
    got = kinematics.mujoco_ee_poses(BAXTER, q)[:, 0]
    pos = np.linalg.norm(got[:, :3] - p[:, :3], axis=-1)
    ok = (pos <= POS_OK) & (angle(got[:, 3:], p[:, 3:]) <= ROT_OK)
    assert ok.mean() >= 0.95
    conv = np.asarray(info.converged)
    assert conv.mean() >= 0.9
    if x64:  # converged lanes meet the float64 tolerance in C kinematics too
        assert pos[conv].max() <= 1e-8


# ------------------------------------------------------------------------------------------ validation

GOOD = dict(
    q0=NEXTAGE.q_home, abs_pos=np.zeros(3), abs_quat=np.array([1.0, 0, 0, 0]),
    rel_pos=np.zeros(3), rel_quat=np.array([1.0, 0, 0, 0]),
)


@pytest.mark.parametrize("name", list(GOOD))
def test_wrong_shape_names_argument(name):
    bad = dict(GOOD)
    bad[name] = np.zeros(GOOD[name].shape[-1] + 1)
    with pytest.raises(ValueError, match=name):
        ik.solve_bimanual(NEXTAGE, **bad)


@given(name=st.sampled_from(list(GOOD)), value=st.sampled_from([np.nan, np.inf, -np.inf]), pos=st.integers(0, 2))
def test_non_finite_names_argument(name, value, pos):
    bad = dict(GOOD)
    bad[name] = np.array(GOOD[name], dtype=np.float64)
    bad[name][pos] = value
    with pytest.raises(ValueError, match=name):
        ik.solve_bimanual(NEXTAGE, **bad)


def test_other_validation():
    with pytest.raises(ValueError, match="robot"):
        ik.solve_bimanual(BAXTER, BAXTER.q_home, *list(GOOD.values())[1:])
    with pytest.raises(ValueError, match="arm"):
        ik.solve_arm(BAXTER, BAXTER.q_home, np.zeros(3), np.array([1.0, 0, 0, 0]), arm=1)
    with pytest.raises(ValueError, match="do not broadcast"):
        ik.solve_bimanual(NEXTAGE, np.tile(NEXTAGE.q_home, (2, 1)), np.zeros((3, 3)), *list(GOOD.values())[2:])
    with pytest.raises(ValueError, match="pos"):
        ik.track_arm(BAXTER, BAXTER.q_home, np.full(3, np.nan), np.array([1.0, 0, 0, 0]))


@pytest.mark.parametrize("bad", [dict(compact_fraction=0.0), dict(compact_after=-1), dict(max_iters=0),
                                 dict(pos_tol=float("nan")), dict(restarts=1.5), dict(kinematics="fast")])
def test_bad_config_raises_naming_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        ik.IKConfig(**bad)


def test_turned_chest_seeds_from_the_table_frame():
    """A q0 whose non-arm joint (the Nextage's chest yaw) is turned: the seed table (built with the chest straight)
    is searched in its own frame, so reachable targets at that chest angle are solved as at chest 0 (before: 66 %
    success at 1.5 rad on 32 targets, the restarts forced onto seeds ranked in the wrong frame)."""
    rng = np.random.default_rng(8)
    q_true = kinematics.random_configs(NEXTAGE, rng, 8)
    q_true[:, 0] = 1.5  # chest yaw (limit ±2.84 rad); the IK keeps q0's chest
    p = kinematics.mujoco_ee_poses(NEXTAGE, q_true)
    targets = [np.asarray(t, np.float64) for t in ABS_REL(p[:, 0], p[:, 1])]
    q0 = np.tile(NEXTAGE.q_home, (8, 1))
    q0[:, 0] = 1.5
    q, info = SOLVE(q0, *targets)
    pos, rot = abs_rel_errors(np.asarray(q), targets)
    assert np.all((pos.max(-1) < POS_OK) & (rot.max(-1) < ROT_OK)), (pos, rot)
    np.testing.assert_array_equal(np.asarray(q)[:, 0], 1.5)


def test_compaction_gives_slots_to_lanes_that_can_converge(batch):
    """Unreachable lanes (never converging) ahead of a slow reachable one in a batched solve: the reachable lane
    still gets the remaining budget and converges as it does alone (before: the slots went to the first
    unconverged lanes by index, and it stopped after ``compact_after`` iterations, 8 mm off)."""
    cfg = ik.IKConfig()
    qn, inn = jax.jit(lambda *a: ik.solve_bimanual(NEXTAGE, *a, cfg=ik.IKConfig(compact_after=0)))(
        batch["q0"], *batch["targets"])
    it_n, conv_n = np.asarray(inn.iterations), np.asarray(inn.converged)
    slow = int(np.argmax(np.where(conv_n[:N_REACH + N_START], it_n[:N_REACH + N_START], -1)))
    assert it_n[slow] > cfg.compact_after and conv_n[slow]
    far = slice(N_REACH + N_START, N_REACH + N_START + 7)
    lanes = np.r_[np.arange(far.start, far.stop), slow]  # 7 unreachable, then the slow one; 2 slots of 8
    q, info = SOLVE(batch["q0"][lanes], *[t[lanes] for t in batch["targets"]])
    assert bool(np.asarray(info.converged)[-1]) and int(np.asarray(info.iterations)[-1]) > cfg.compact_after
    pos, rot = abs_rel_errors(np.asarray(q)[-1:], [t[slow:slow + 1] for t in batch["targets"]])
    assert pos.max() < POS_OK and rot.max() < ROT_OK


def test_non_numeric_input_names_argument():
    """Strings, None, ragged lists and unhashable robot names at the boundary: ValueError naming the argument
    (they were TypeErrors from inside NumPy or JAX)."""
    with pytest.raises(ValueError, match="abs_pos"):
        ik.solve_bimanual(NEXTAGE, NEXTAGE.q_home, ["a", "b", "c"], *list(GOOD.values())[2:])
    with pytest.raises(ValueError, match="rel_pos"):
        ik.solve_bimanual(NEXTAGE, NEXTAGE.q_home, np.zeros(3), GOOD["abs_quat"], [[0.0], [1.0, 2.0]], GOOD["rel_quat"])
    for q in (None, "abc"):
        with pytest.raises(ValueError, match="q"):
            kinematics.ee_poses(NEXTAGE, q)
    with pytest.raises(ValueError, match="pose_1 and pose_2"):
        bimanual.absolute_relative(np.zeros((2, 7)), np.zeros((3, 7)))
    with pytest.raises(ValueError, match="name"):
        robots.load(["nextage"])


@pytest.mark.parametrize("bad", [dict(lambda0=float("nan")), dict(lambda0=-5.0), dict(rot_weight="a"),
                                 dict(max_iters=True), dict(mu_min=10.0, mu_max=1.0)])
def test_bad_damping_config_names_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        ik.IKConfig(**bad)
