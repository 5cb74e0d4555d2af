"""Closed-loop controller tests on the Nextage with an oracle predictor (one shared compiled run)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from jaxho import bimanual, control, ik, kinematics, robots, sim
from jaxho.data import sensor, synthetic, targets as tg

DURATION = 4.0
OFF = 0.08  # m: the goal error of the wrong prediction in the settle runs
GLITCH = 0.10  # m: a tracker glitch of the left arm on the last sample before the stop
N_TAIL = 12  # tracked samples of the resting giver after the stop (sim.rest_tail)
QUIET = sensor.SensorConfig(glitch_rate=0.0, dropout_rate=0.0)
GRASP = jax.jit(sim.grasp_poses, static_argnums=0)  # one compiled call per controller, not op-by-op dispatch


@pytest.fixture(scope="module")
def setup():
    robot = robots.load("nextage")
    ds = synthetic.generate(jax.random.PRNGKey(3), synthetic.SceneConfig(), 2)
    tau = (ds.lengths - 1) / ds.rate_hz
    y_true = tg.absolute_targets(tg.TargetConfig(), ds.final_hands, tau)
    ctrl = control.Controller(robot, sim.constant_model(y_true[0]))
    q0 = jnp.asarray(robot.q_home)
    lm = ds.landmarks
    # second run: motion 1 with extra dropouts (every 4th sample NaN) and its own oracle
    drop = (jnp.arange(lm.shape[1]) % 4 == 2)[:, None]
    lm = lm.at[1].set(jnp.where(drop, jnp.nan, lm[1]))
    # runs 2 and 3: motion 0 with a prediction whose goal is 8 cm off, settling on the resting hands on / off
    a = tg.decode_absolute(y_true[0])
    y_off = tg.encode_absolute(a.replace(dmp=a.dmp.replace(goal=a.dmp.goal + jnp.array([0.0, OFF, 0.0]))))
    # runs 4 and 5: as run 2, with a 10 cm glitch of the left arm on the last sample; after the stop the last
    # sample is held (4) or the tracker's samples of the resting giver arrive (5, sim.rest_tail)
    L0 = int(ds.lengths[0])
    glitched = lm[0].at[L0 - 1, :6].add(jnp.tile(jnp.array([GLITCH, 0.0, 0.0], lm.dtype), 2))
    final_cam = synthetic.to_camera_frame(ds.clean[0, L0 - 1], ds.R[0], ds.t[0])
    tail = sim.rest_tail(jax.random.key(11), QUIET, final_cam, N_TAIL)
    tailed, L_tail = sim.with_tail(glitched, ds.lengths[0], tail)
    runs = [0, 1, 0, 0, 0, 0]
    lm, L, R, t = (x[jnp.array(runs)] for x in (lm, ds.lengths, ds.R, ds.t))
    lm = lm.at[4].set(glitched).at[5].set(tailed[: lm.shape[1]])
    L = L.at[5].set(L_tail)
    ys = jnp.stack([y_true[0], y_true[1], y_off, y_off, y_off, y_off])
    settle = jnp.array([True, True, True, False, True, True])
    hold = jnp.array([False, True, True, True, True, True])  # after the stop: no samples (run 0), the resting giver

    @jax.jit
    def loop(lm, L, R, t, y, st, h):
        def one(lm, L, R, t, y, st, h):
            out = ctrl.run(q0, lm, L, R, t, DURATION, model_params=y, settle=st, hold=h)
            out["goal"] = out.pop("final").plan.abs_pos.goal
            return out
        return jax.vmap(one)(lm, L, R, t, y, st, h)

    out = jax.block_until_ready(loop(lm, L, R, t, ys, settle, hold))
    s0 = ctrl.init(q0, ds.R[0], ds.t[0])  # one (eager, ~5 s) init shared by the tests that tick by hand
    return dict(robot=robot, ds=ds, y=y_true, ctrl=ctrl, q0=q0, out=out, s0=s0, tail=tail, final_cam=final_cam)


def _run(out, b):
    return jax.tree_util.tree_map(lambda a: np.asarray(a[b]), out)


@pytest.mark.parametrize("b", [0, 1])
def test_oracle_closed_loop_reaches_grasp_poses(setup, b):
    out = _run(setup["out"], b)
    grasp = np.asarray(GRASP(setup["ctrl"], setup["q0"], setup["y"][b]))
    ee = out["ee"][-1]
    assert np.all(np.linalg.norm(ee[:, :3] - grasp[:, :3], axis=-1) < 0.03)
    ang = np.asarray(jax.vmap(lambda a, c: 2 * jnp.arccos(jnp.clip(jnp.abs(jnp.dot(a, c)), 0, 1)))(ee[:, 3:], grasp[:, 3:]))
    assert np.all(ang < np.deg2rad(10))
    # the MuJoCo C forward kinematics agree with the reported gripper poses
    m = setup["robot"].mj_model
    import mujoco

    d = mujoco.MjData(m)
    d.qpos[:] = out["q"][-1]
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site_xpos[list(setup["robot"].ee_sites)], ee[:, :3], atol=1e-4)


@pytest.mark.parametrize("b", [0, 1])
def test_commands_finite_and_within_limits(setup, b):
    out = _run(setup["out"], b)
    q = out["q"]
    r = setup["robot"]
    cfg = setup["ctrl"].cfg
    assert np.all(np.isfinite(q))
    assert np.all(q >= np.asarray(r.q_low) - 1e-6) and np.all(q <= np.asarray(r.q_high) + 1e-6)
    _assert_rate_limits(np.asarray(setup["q0"]), q, cfg)


def _assert_rate_limits(q_start, q, cfg):
    """Commands q (n, nq) after a start at rest at q_start (nq,) keep the velocity and acceleration limits."""
    qd = np.diff(np.concatenate([q_start[None], q]), axis=0) / cfg.control_dt
    assert np.abs(qd).max() <= cfg.v_max * (1 + 1e-4)
    qdd = np.diff(np.concatenate([np.zeros((1, q.shape[1])), qd]), axis=0) / cfg.control_dt
    assert np.abs(qdd).max() <= cfg.a_max * (1 + 1e-3)


def test_robot_waits_for_the_giver_then_replans_every_sample(setup):
    out = _run(setup["out"], 0)
    started = out["started"]
    k0 = int(np.argmax(started))
    assert k0 > 0, "the gate must stay closed until the hands move"
    np.testing.assert_allclose(out["q"][:k0], np.broadcast_to(np.asarray(setup["q0"]), out["q"][:k0].shape), atol=1e-6)
    n_samples = int(setup["ds"].lengths[0])
    assert 0 < int(out["n_switches"][-1]) < n_samples


def test_planned_absolute_motion_is_smooth(setup):
    out = _run(setup["out"], 0)
    y = out["abs_pos"].astype(np.float64)
    dt = setup["ctrl"].cfg.control_dt
    acc = np.diff(y, 2, axis=0) / dt**2
    jump = np.linalg.norm(np.diff(acc, axis=0), axis=-1)
    assert jump.max() < 0.5  # m/s² per tick: switches never jolt the plan (a naive swap jumps by whole m/s²)


def test_python_step_with_none_and_bad_sample(setup):
    ctrl, q0, ds = setup["ctrl"], setup["q0"], setup["ds"]
    with pytest.raises(ValueError, match="sample"):
        control.Controller.check_sample(np.zeros(11))
    with pytest.raises(ValueError, match="inf"):
        control.Controller.check_sample(np.full(12, np.inf))
    assert control.Controller.check_sample(np.full((4, 3), np.nan)).shape == (12,)
    for bad in (np.ones(12, bool), np.ones(12, complex), np.array(["0.1"] * 12)):  # not silently cast
        with pytest.raises(ValueError, match="sample must be an array of real numbers"):
            control.Controller.check_sample(bad)
    with pytest.raises(ValueError, match="q0"):
        ctrl.init(q0[:3], ds.R[0], ds.t[0])
    with pytest.raises(ValueError, match="q0"):  # was "q contains NaN", from the kinematics inside
        ctrl.init(q0.at[2].set(jnp.nan), ds.R[0], ds.t[0])
    for R, t, match in ((ds.R[0][:2], ds.t[0], "R must have shape"), (ds.R[0], ds.t[0][:2], "t must have shape"),
                        (ds.R[0].at[0, 0].set(jnp.nan), ds.t[0], "R contains NaN"),
                        (jnp.zeros((3, 3)), ds.t[0], "R must be a rotation"),
                        (2.0 * ds.R[0], ds.t[0], "R must be a rotation"),
                        (-ds.R[0], ds.t[0], "R must be a rotation")):  # det −1: a reflection
        with pytest.raises(ValueError, match=match):  # rejected before the (eager, slow) rest of init
            ctrl.init(q0, R, t)
    with pytest.raises(ValueError, match="speed_gate"):
        ctrl.init(q0, ds.R[0], ds.t[0], speed_gate=jnp.asarray(np.nan))
    lm0 = ds.landmarks[0]
    for lm_, L_, match in ((lm0, lm0.shape[0] + 1, "length must lie"), (lm0[:, :11], 5, "landmarks must have")):
        with pytest.raises(ValueError, match=match):  # before anything compiles
            ctrl.run(q0, lm_, L_, ds.R[0], ds.t[0], DURATION)
    s0 = setup["s0"]
    for bad in (np.zeros(13), np.zeros((2, 6)), np.zeros((12, 1))):  # static: caught under jit as well
        with pytest.raises(ValueError, match="sample must have shape"):
            ctrl.step(s0, bad, 0.01)
    for kw, match in ((dict(ik_iters=0), "ik_iters"), (dict(tau_range=(4.0, 0.4)), "tau_range"),
                      (dict(s_range=(0.8, 0.15)), "s_range"), (dict(goal_low=(1.0, 0.0, 2.0)), "goal_low"),
                      (dict(beta_max=-1.0), "beta_max"), (dict(speed_gate=float("nan")), "speed_gate"),
                      (dict(ik_iters=True), "ik_iters"), (dict(reseed_ticks=True), "reseed_ticks"),
                      (dict(control_dt=True), "control_dt"), (dict(v_max=True), "v_max"),
                      (dict(speed_gate=True), "speed_gate"), (dict(control_dt=None), "control_dt"),
                      (dict(control_dt="0.01"), "control_dt"), (dict(speed_smoothing="0.5"), "speed_smoothing"),
                      (dict(tau_range=(True, 2.0)), "tau_range"), (dict(goal_low=("a", 0.0, 1.0)), "goal_low")):
        with pytest.raises(ValueError, match=match):
            control.ControllerConfig(**kw)
    # run(): the duration and length are checked by name before anything compiles
    for kw, match in ((dict(duration=-1.0), "duration"), (dict(duration=0.0), "duration"),
                      (dict(duration=0.004), "duration"), (dict(duration=float("nan")), "duration"),
                      (dict(duration=float("inf")), "duration"), (dict(duration=True), "duration"),
                      (dict(length=3.7), "length"), (dict(length=True), "length")):
        args = dict(duration=DURATION, length=ds.lengths[0]) | kw
        with pytest.raises(ValueError, match=match):
            ctrl.run(q0, ds.landmarks[0], args["length"], ds.R[0], ds.t[0], args["duration"])
    # init(): integer q0, R, t are taken as floats of the default dtype (the plans' dtype)
    s_int = ctrl.init([0] * q0.shape[0], np.eye(3, dtype=int), [0, 0, 1])
    assert s_int.q.dtype == s_int.tcam.dtype == s_int.gate.dtype == jnp.result_type(float)
    np.testing.assert_allclose(float(s_int.gate), control.ControllerConfig().speed_gate, rtol=1e-6)
    with pytest.raises(ValueError, match="speed_gate"):
        ctrl.init(q0, ds.R[0], ds.t[0], speed_gate=True)

    # step() is tick() with the sample's presence made static: a None becomes an all-NaN sample, has=False
    seen = []

    class Spy(control.Controller):
        def tick(self, s, sample, has, t):
            assert sample.dtype == t.dtype == s.q.dtype
            seen.append((np.asarray(sample), bool(has), float(t)))
            return s, s.q

    spy = Spy(setup["robot"], sim.constant_model(setup["y"][0]))
    spy.step(s0, None, 0.01)
    spy.step(s0, ds.landmarks[0, 3], 0.02)
    assert seen[0][0].shape == (12,) and np.all(np.isnan(seen[0][0])) and not seen[0][1]
    np.testing.assert_allclose([seen[0][2], seen[1][2]], [0.01, 0.02], rtol=1e-6)
    np.testing.assert_array_equal(seen[1][0], np.asarray(ds.landmarks[0, 3]))
    assert seen[1][1]

    # the real-time form: parameters outside the state, the rest packed into flat buffers. Loaded parameters
    # are committed to a device (here: put there), so the tick's outputs are too; the state from init must be
    # committed with them, or the second call compiles the tick again (a 7-18 s stall at tick 2)
    y = jax.device_put(setup["y"][0], jax.devices()[0])
    params, packed = ctrl.pack(ctrl.init(q0, ds.R[0], ds.t[0], model_params=y))
    assert params.committed and all(b.committed for b in packed.bufs)
    tp = jax.jit(ctrl.tick_packed)
    t1, t2 = jnp.asarray(0.01, q0.dtype), jnp.asarray(0.02, q0.dtype)
    x = jnp.asarray(ds.landmarks[0, 3], q0.dtype)
    p1, q1 = tp(params, packed, jnp.full_like(x, jnp.nan), jnp.asarray(False), t1)
    np.testing.assert_allclose(np.asarray(q1), np.asarray(q0), atol=1e-6)  # no sample before the start: hold
    p2, q2 = tp(params, p1, x, jnp.asarray(True), t2)
    assert tp._cache_size() == 1, "the second real-time tick compiled again"
    # the same command and state as the plain tick (parameters in the state, nothing packed)
    s_ref, q_ref = jax.jit(ctrl.tick)(p1.unpack().replace(model_params=params), x, jnp.asarray(True), t2)
    np.testing.assert_allclose(np.asarray(q2), np.asarray(q_ref), atol=1e-6)
    s2 = p2.unpack()
    assert s2.model_params is None
    for a, b in zip(jax.tree_util.tree_leaves(s_ref.replace(model_params=None)), jax.tree_util.tree_leaves(s2)):
        np.testing.assert_allclose(np.asarray(b, np.float64), np.asarray(a, np.float64), atol=1e-6)
    assert int(s2.n_switches) == int(s_ref.n_switches)
    # a finite coordinate beyond MAX_COORD (3e38 overflows the hands' speed) is a dropout, exactly as NaN: it
    # opened the gate and, held, drove the goal to the workspace corner
    state = p1.unpack().replace(model_params=params)
    s_far, q_far = jax.jit(ctrl.tick)(state, x.at[4].set(3e38), jnp.asarray(True), t2)
    s_nan, q_nan = jax.jit(ctrl.tick)(state, x.at[4].set(jnp.nan), jnp.asarray(True), t2)
    np.testing.assert_array_equal(np.asarray(q_far), np.asarray(q_nan))
    for a, b in zip(jax.tree_util.tree_leaves(s_far), jax.tree_util.tree_leaves(s_nan)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # the README's donated form takes a Python int t, a float64 NumPy sample and a 0/1 flag as they come
    tick = jax.jit(ctrl.tick_packed, donate_argnums=1)
    p3, q3 = tick(params, ctrl.pack(ctrl.init(q0, ds.R[0], ds.t[0], model_params=y))[1],
                  np.full(12, np.nan), 0, 0)
    p3, q3b = tick(params, p3, np.asarray(ds.landmarks[0, 3], np.float64), 1, 1)
    assert np.all(np.isfinite(np.asarray(q3b)))


def test_limit_margin_keeps_commands_inside_the_limits(setup):
    """ControllerConfig.limit_margin: commands pushed outwards stop that far inside the limits (mid-range for a
    narrower range); a joint that starts inside the margin never moves further out; 0 reaches the limits."""
    robot, m = setup["robot"], 0.1
    lo, hi = np.asarray(robot.q_low), np.asarray(robot.q_high)
    for margin in (m, 0.0):
        ctrl = control.Controller(robot, sim.constant_model(setup["y"][0]), control.ControllerConfig(limit_margin=margin))
        limit = jax.jit(ctrl.limit)
        stop = np.minimum(margin, 0.5 * (hi - lo))
        np.testing.assert_allclose(np.stack(ctrl.command_limits()), np.stack([lo + stop, hi - stop]))
        for push, bound in ((hi + 1.0, hi - stop), (lo - 1.0, lo + stop)):
            q, qd = jnp.asarray(robot.q_home), jnp.zeros(robot.nq)
            for _ in range(400):  # 4 s at ≤ 2 rad/s: every joint arrives
                q, qd = limit(q, qd, jnp.asarray(push))
            np.testing.assert_allclose(np.asarray(q), bound, atol=1e-5)
            # within the float64 limits exactly, also in float32 (the cast rounded some bounds outwards)
            assert np.all(np.asarray(q, np.float64) <= hi) and np.all(np.asarray(q, np.float64) >= lo)
        if margin:  # a start inside the margin band: no step outwards, inwards at the rate limits
            q0 = jnp.asarray(hi - 0.02)
            q1, _ = limit(q0, jnp.zeros(robot.nq), jnp.asarray(hi + 1.0))
            assert np.all(np.asarray(q1) <= np.asarray(q0) + 1e-7)
            q2, _ = limit(q0, jnp.zeros(robot.nq), jnp.asarray(lo))
            assert np.all(np.asarray(q2) < np.asarray(q0)) and np.all(np.asarray(q0 - q2) <= 20.0 * 0.01**2 + 1e-6)
    with pytest.raises(ValueError, match="limit_margin"):
        control.ControllerConfig(limit_margin=-0.1)


def test_braking_speed_stops_exactly_at_the_limit():
    a, dt = 20.0, 0.01
    d = jnp.concatenate([jnp.linspace(0.0, 0.05, 501), jnp.geomspace(0.05, 3.0, 200)])
    v = control.braking_speed(d, a, dt)
    assert float(control.braking_speed(jnp.asarray(-0.1), a, dt)) == 0.0
    assert np.all(np.diff(np.asarray(v)) >= -1e-6)  # monotone in d (and continuous: no step above a dt / 10)
    assert np.max(np.diff(np.asarray(v)[:501])) < 0.1 * a * dt  # d steps of 0.1 mm: dv ≤ 1e-4 / dt
    assert np.all(np.asarray(v) * dt <= np.asarray(d) + 1e-7)  # never past the limit in one tick
    nxt = control.braking_speed(d - v * dt, a, dt)  # the next tick's cap: exactly a dt lower, or 0 at the limit
    np.testing.assert_allclose(np.asarray(nxt), np.maximum(np.asarray(v) - a * dt, 0.0), atol=2e-4)
    np.testing.assert_allclose(np.asarray(v)[-1], np.sqrt(2 * a * 3.0), rtol=0.02)


@pytest.fixture(scope="module")
def limit_rollout(setup):
    ctrl = setup["ctrl"]

    @jax.jit
    def roll(q0, targets):
        def body(c, q_des):
            q, qd = ctrl.limit(*c, q_des)
            return (q, qd), q
        return jax.lax.scan(body, (q0, jnp.zeros_like(q0)), targets)[1]
    return roll


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), outside=st.floats(0.0, 0.4), far=st.booleans())
def test_limit_keeps_rate_limits_from_any_start(setup, limit_rollout, seed, outside, far):
    """Property: from rest anywhere (inside the limits or up to 0.4 rad beyond them), against any targets (jumps of
    metres of joint angle, NaN ticks), commands keep |v| ≤ v_max and |a| ≤ a_max, never move further outside,
    and stay inside once inside (the braking speed caps the approach to a limit, so no stop there is abrupt)."""
    robot, cfg = setup["robot"], setup["ctrl"].cfg
    lo, hi = np.asarray(robot.q_low), np.asarray(robot.q_high)
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(lo, hi) + rng.choice([-1.0, 0.0, 1.0], robot.nq) * outside
    span = 3.0 if far else 0.5
    targets = rng.uniform(lo - span, hi + span, (120, robot.nq))
    targets[rng.random(120) < 0.1] = np.nan
    q = np.asarray(limit_rollout(jnp.asarray(q0, jnp.float32), jnp.asarray(targets, jnp.float32)), np.float64)
    _assert_rate_limits(q0, q, cfg)
    beyond = np.maximum(np.maximum(lo - q, q - hi), 0.0)  # (n, nq) distance outside the limits
    start = np.maximum(np.maximum(lo - q0, q0 - hi), 0.0)
    assert np.all(np.diff(np.concatenate([start[None], beyond]), axis=0) <= 1e-5)


def test_reseed_frees_an_arm_stuck_at_the_straight_elbow(setup):
    """ControllerConfig.reseed_ticks (on by default): a far goal stretches both arms onto their straight-elbow
    limit, then the goal comes back to the start pose. The plain warm-started tracker stays there, centimetres
    off; the controller re-seeds and reaches the goal, never faster than the rate limits."""
    robot, q0, ctrl, home = setup["robot"], setup["q0"], setup["ctrl"], setup["s0"]
    cfg = ctrl.cfg
    assert cfg.reseed_ticks > 0
    ap, aq, rp, rq = ctrl.targets(home, home.rel_quat)  # the start pose, held: no sample ever arrives

    @jax.jit
    def trap_and_run():
        n = 150  # far goal for n tracker ticks, then the start pose for n more
        far = jnp.arange(2 * n) < n
        tgt = (jnp.where(far[:, None], ap + jnp.array([0.5, 0.0, 0.0]), ap), jnp.broadcast_to(aq, (2 * n, 4)),
               jnp.where(far[:, None], rp + jnp.array([0.0, -0.4, 0.0]), rp), jnp.broadcast_to(rq, (2 * n, 4)))

        def track(q, tgt):
            q, info = ik.track_bimanual(robot, q, *tgt, n_iters=cfg.ik_iters, cfg=cfg.ik)
            return q, (q, jnp.max(info.pos_err))

        _, (q_plain, err) = jax.lax.scan(track, q0, tgt)
        q_far = q_plain[n - 1]
        nan = jnp.full((12,), jnp.nan, q0.dtype)
        body = lambda s, k: ctrl.tick(s, nan, jnp.asarray(False), k * cfg.control_dt)
        s, qs = jax.lax.scan(body, home.replace(q=q_far, q_ik=q_far, q_alt=q_far), jnp.arange(250))
        got = bimanual.absolute_relative(*kinematics.ee_poses(robot, qs[-1]))  # in the jit: eagerly 16 s
        return q_far, err[-1], s.n_reseeds, qs, got[0], got[2]

    q_far, plain_err, n_reseeds, qs, got_abs, got_rel = (np.asarray(a) for a in trap_and_run())
    assert plain_err > 0.02, "the scenario must trap the plain tracker"
    assert int(n_reseeds) >= 1
    assert np.all(np.isfinite(qs))
    np.testing.assert_allclose(got_abs, np.asarray(ap), atol=2e-3)
    np.testing.assert_allclose(got_rel, np.asarray(rp), atol=2e-3)
    _assert_rate_limits(q_far, qs, cfg)
    for bad in (dict(reseed_ticks=-1), dict(reseed_search=0), dict(reseed_dist=0.0), dict(reseed_tol=float("nan"))):
        with pytest.raises(ValueError, match=next(iter(bad))):
            control.ControllerConfig(**bad)


def test_metrics_on_a_perfect_and_a_late_run():
    n, dt = 200, 0.01
    t = np.arange(n) * dt
    grasp = np.array([[0.4, 0.2, 1.0, 1, 0, 0, 0], [0.4, -0.2, 1.0, 1, 0, 0, 0]], np.float32)
    ee = np.broadcast_to(grasp, (n, 2, 7)).copy()
    late = ee.copy()
    late[:150, :, 0] += 0.1  # arrives at t = 1.5 s
    for e, expect in ((ee, 0.0), (late, 1.5)):
        out = {"ee": jnp.asarray(e), "t": jnp.asarray(t), "q": jnp.zeros((n, 15)), "n_switches": jnp.zeros(n, jnp.int32)}
        m = sim.metrics(sim.SimConfig(), out, jnp.asarray(grasp), jnp.asarray(0.5), jnp.asarray(0.3), dt)
        assert bool(m["success"])
        np.testing.assert_allclose(float(m["time_to_ready"]), expect - 0.5, atol=1e-6)
        assert bool(m["clear"])


def test_metrics_take_the_tick_of_the_stop():
    """pos_err_stop is the error at the first tick at or after t_stop, also when float32 ticks k·dt fall a hair
    short of it (t = 20 · 0.01 < float32(0.2) = 3/15): the same tick in float32 and float64."""
    n, dt = 80, 0.01
    grasp = np.array([[0.4, 0.2, 1.0, 1, 0, 0, 0], [0.4, -0.2, 1.0, 1, 0, 0, 0]], np.float32)
    ee = np.broadcast_to(grasp, (n, 2, 7)).copy()
    ee[:, :, 0] += 1e-3 * np.arange(n)[:, None]  # 1 mm further each tick
    for dtype in (np.float32, jnp.result_type(float)):  # float64 too under x64
        dtype = np.dtype(dtype).type
        out = {"ee": jnp.asarray(ee.astype(dtype)), "t": jnp.asarray(np.arange(n, dtype=dtype) * dtype(dt)),
               "q": jnp.zeros((n, 15)), "n_switches": jnp.zeros(n, jnp.int32)}
        for m_stop in (3, 4, 9):
            m = sim.metrics(sim.SimConfig(), out, jnp.asarray(grasp), jnp.asarray(m_stop / 15.0, dtype), 0.3, dt)
            k = int(np.ceil(m_stop / 15.0 / dt - 1e-9))
            np.testing.assert_allclose(np.asarray(m["pos_err_stop"]), 1e-3 * k, atol=1e-6)


@pytest.mark.parametrize("n", [0, 3])
def test_metrics_need_four_ticks(n):
    """An empty (or 3-tick) run has no jerk: a clear error instead of a reduction over an empty array."""
    out = {"ee": jnp.zeros((n, 2, 7)), "t": jnp.zeros(n), "q": jnp.zeros((n, 15)),
           "n_switches": jnp.zeros(n, jnp.int32)}
    with pytest.raises(ValueError, match="at least 4 ticks"):
        sim.metrics(sim.SimConfig(), out, jnp.zeros((2, 7)), jnp.asarray(0.5), jnp.asarray(0.3), 0.01)


def test_separate_arm_mode_with_oracle_reaches_grasp(setup):
    """Mode 'separate' (Eqs. 12-13, 164 outputs): two arm DMPs end on the abs/rel oracle's grasp poses, here from
    arm goals 8 cm off that settling corrects (the settled goals go through the same decoding as predictions)."""
    ds, robot, q0 = setup["ds"], setup["robot"], setup["q0"]
    tau = (ds.lengths - 1) / ds.rate_hz
    y164 = tg.separate_targets(tg.TargetConfig(), ds.final_hands, tau)
    p = tg.decode_separate(y164[0])
    y_off = tg.encode_separate(p.replace(goal=p.goal + jnp.array([0.0, OFF, 0.0])))
    cfg = control.ControllerConfig(mode="separate")
    ctrl = control.Controller(robot, sim.constant_model(y164[0]), cfg)
    out = jax.jit(lambda y: ctrl.run(q0, ds.landmarks[0], ds.lengths[0], ds.R[0], ds.t[0], DURATION,
                                     model_params=y, hold=True))(y_off)
    grasp = np.asarray(GRASP(setup["ctrl"], q0, setup["y"][0]))
    ee = np.asarray(out["ee"][-1])
    assert np.all(np.isfinite(np.asarray(out["q"])))
    assert np.all(np.linalg.norm(ee[..., :3] - grasp[:, :3], axis=-1) < 0.03)
    with pytest.raises(ValueError, match="mode"):
        control.ControllerConfig(mode="both")


def test_sample_schedule_delivers_each_sample_once_at_its_first_tick():
    cfg = control.ControllerConfig()
    per = cfg.sensor_dt / cfg.control_dt
    arrive = control.sample_schedule(cfg, 100, 20)
    got = {int(i): k for k, i in enumerate(arrive) if i >= 0}
    expect = {i: int(np.ceil(i * per - 1e-9)) for i in range(20) if np.ceil(i * per - 1e-9) < 100}
    assert got == expect and len(got) == int(np.sum(arrive >= 0))  # each sample once, none lost before the end
    for i, k in got.items():  # the first tick at or after the sample's time (15 Hz into 100 Hz: 0, 7, 14, 20, ...)
        assert k * cfg.control_dt >= i * cfg.sensor_dt - 1e-9 > (k - 1) * cfg.control_dt


def test_settle_on_resting_hands_corrects_a_wrong_final_prediction(setup):
    """ControllerConfig.settle: with a prediction 8 cm off, the grippers still end at the grasp once the giver's
    hands rest (the goal becomes theirs); with settling off they stop where the prediction says. Without samples
    after the stop (run 0) the gate stays open and nothing settles."""
    grasp = np.asarray(GRASP(setup["ctrl"], setup["q0"], setup["y"][0]))
    on, off = _run(setup["out"], 2), _run(setup["out"], 3)
    err = lambda o: np.linalg.norm(o["ee"][-1][:, :3] - grasp[:, :3], axis=-1)  # noqa: E731
    assert np.all(err(on) < 0.03), err(on)
    assert np.all(err(off) > 0.5 * OFF), err(off)
    true_goal = np.asarray(tg.decode_absolute(setup["y"][0]).dmp.goal)
    assert np.linalg.norm(on["goal"] - true_goal) < 0.02 < OFF - 0.02 < np.linalg.norm(off["goal"] - true_goal)
    assert on["n_switches"][-1] == off["n_switches"][-1]  # settling is not a published prediction
    acc = np.diff(on["abs_pos"].astype(np.float64), 2, axis=0) / setup["ctrl"].cfg.control_dt ** 2
    assert np.linalg.norm(np.diff(acc, axis=0), axis=-1).max() < 0.5  # the settling switches do not jolt the plan
    _assert_rate_limits(np.asarray(setup["q0"]), on["q"], setup["ctrl"].cfg)
    assert not on["publishing"][-1] and _run(setup["out"], 0)["publishing"][-1]
    with pytest.raises(ValueError, match="settle"):
        control.ControllerConfig(settle=1)


def test_rest_tail_recovers_from_a_glitch_on_the_last_sample(setup):
    """A glitch on the last sample before the stop: held, it stays in the settled goal (half the 10 cm jump: the
    goal is the hands' midpoint); when the tracker goes on reporting the resting giver (sim.rest_tail), the
    settled goal comes back to the true one."""
    true_goal = np.asarray(tg.decode_absolute(setup["y"][0]).dmp.goal)
    held, tailed = _run(setup["out"], 4), _run(setup["out"], 5)
    assert np.linalg.norm(held["goal"] - true_goal) > 0.5 * GLITCH - 0.02
    assert np.linalg.norm(tailed["goal"] - true_goal) < 0.02
    assert not tailed["publishing"][-1]  # the gate closed on the resting hands
    _assert_rate_limits(np.asarray(setup["q0"]), tailed["q"], setup["ctrl"].cfg)


def test_rest_tail_and_with_tail(setup):
    tail, final = np.asarray(setup["tail"]), np.asarray(setup["final_cam"])
    assert tail.shape == (N_TAIL, 12) and np.all(np.isfinite(tail))  # no empty first frames, no dropouts here
    err = np.linalg.norm((tail - final).reshape(N_TAIL, 4, 3), axis=-1)
    assert err.max() < 0.02 and err.mean() > 1e-5  # tracker noise at rest: small, not zero
    lm, L = setup["ds"].landmarks[1], setup["ds"].lengths[1]
    ext, n = sim.with_tail(lm, L, jnp.asarray(tail))
    n0 = int(L)
    assert ext.shape == (lm.shape[0] + N_TAIL, 12) and int(n) == n0 + N_TAIL
    np.testing.assert_array_equal(np.asarray(ext[:n0]), np.asarray(lm[:n0]))
    np.testing.assert_array_equal(np.asarray(ext[n0:n0 + N_TAIL]), tail)
    # ZED preset: its glitches reach the tail too, and no sample is NaN
    zed = np.asarray(sim.rest_tail(jax.random.key(0), sensor.SensorConfig.zed(glitch_rate=0.5), final, 8))
    assert np.all(np.isfinite(zed)) and np.linalg.norm((zed - final).reshape(8, 4, 3), axis=-1).max() > 0.05
    for bad in (0, True, 2.5):
        with pytest.raises(ValueError, match="n_samples"):
            sim.rest_tail(jax.random.key(0), QUIET, final, bad)
    with pytest.raises(ValueError, match="final_clean"):
        sim.rest_tail(jax.random.key(0), QUIET, final[:9], 4)
    same, n_same = sim.with_tail(lm, L, jnp.zeros((0, 12)))  # an empty tail changes nothing
    assert same is lm and int(n_same) == n0
    with pytest.raises(ValueError, match="tail"):
        sim.with_tail(lm, L, jnp.zeros((3, 6)))
    with pytest.raises(ValueError, match="tail"):
        sim.run_policies(setup["ctrl"], setup["q0"], lm, L, setup["ds"].R[1], setup["ds"].t[1], 1.0, None,
                         setup["y"][1], setup["y"][1], tail=jnp.zeros((3, 6)))
    with pytest.raises(ValueError, match="length must lie in"):
        sim.run_policies(setup["ctrl"], setup["q0"], lm, lm.shape[0] + 1, setup["ds"].R[1], setup["ds"].t[1], 1.0,
                         None, setup["y"][1], setup["y"][1])


def test_tracker_stats_gate_speed_is_the_controllers(setup):
    """jaxho.data.tracker_stats.gate_speed (NumPy, for choosing speed_gate from a recording) computes the speed
    the controller's gate sees, dropouts included."""
    from jaxho.data import tracker_stats

    ctrl, s0 = setup["ctrl"], setup["s0"]
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(0, 0.01, (40, 12)), axis=0) + np.tile([0.4, 0.2, 1.0], 4)
    x[[5, 6, 20]] = np.nan  # dropouts: held
    x[12, 4] = np.nan

    @jax.jit
    def speeds(xs):
        def body(s, x):
            s, _ = ctrl._sense(s, x, jnp.asarray(True))
            return s, s.speed
        return jax.lax.scan(body, s0, xs)[1]

    ref = np.asarray(speeds(jnp.asarray(x, s0.hands_ema.dtype)))
    got = tracker_stats.gate_speed(x, ctrl.cfg.speed_smoothing, ctrl.cfg.sensor_dt)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-6)
    still = np.tile(x[0], (300, 1)) + rng.normal(0, 0.002, (300, 12))
    gate = tracker_stats.suggest_speed_gate(still)
    assert gate >= 0.02 and np.mean(tracker_stats.gate_speed(still) > gate) < 0.002
    with pytest.raises(ValueError, match="landmarks"):
        tracker_stats.gate_speed(np.zeros((5, 6)))


def test_speed_reopen_keeps_a_closed_gate_closed_under_rest_noise(setup):
    """ControllerConfig.speed_reopen: after the start, a gate closed on resting hands re-opens only above the
    hysteresis level, so rest noise between the two levels no longer flickers it; a real move still re-opens it.
    Without it (the default) the same noise re-opens the gate."""
    import dataclasses

    ctrl, s0 = setup["ctrl"], setup["s0"]
    rng = np.random.default_rng(1)
    rest = np.tile([0.4, 0.2, 1.0], 4)
    quiet = rest + rng.normal(0, 1e-4, (6, 12))  # gate speed far below 0.02: the gate closes
    noisy = rest + rng.normal(0, 0.004, (20, 12))  # ~0.03-0.06 m/s: between the gate and the hysteresis level
    move = rest + np.linspace(0, 0.3, 5)[:, None] * np.tile([1.0, 0, 0], 4)  # 0.3 m in 5 samples: a real move
    xs = jnp.asarray(np.concatenate([quiet, noisy, move]), s0.hands_ema.dtype)
    start = s0.replace(started=jnp.asarray(True), publishing=jnp.asarray(True))

    def gate(c):
        @jax.jit
        def run(xs):
            def body(s, x):
                s, _ = c._sense(s, x, jnp.asarray(True))
                return s, (s.publishing, s.speed)
            return jax.lax.scan(body, start, xs)[1]
        return [np.asarray(a) for a in run(xs)]

    pub0, speed = gate(ctrl)
    hyst = control.Controller(setup["robot"], ctrl.model, dataclasses.replace(ctrl.cfg, speed_reopen=0.08))
    pub1, _ = gate(hyst)
    q, n = slice(2, 6), slice(6, 26)
    assert not pub0[q].any() and not pub1[q].any()  # both closed on the quiet rest
    assert speed[n].max() < 0.08 and (speed[n] > 0.02).any(), speed[n]  # the noise lies between the levels
    assert pub0[n].any() and not pub1[n].any()  # the noise re-opens the plain gate only
    assert pub1[-1] and pub0[-1]  # a real move re-opens both
    for bad in (-0.1, True, float("nan"), "0.08"):
        with pytest.raises(ValueError, match="speed_reopen"):
            control.ControllerConfig(speed_reopen=bad)


def test_wait_baseline_sees_only_the_last_sample(setup):
    """sim.wait_landmarks / wait_inputs (the wait-then-move policy of sim.run_policies): the giver appears only at
    its last sample, held afterwards, and the target follows the hands of that sample alone."""
    ds = setup["ds"]
    lm, L, R, t = ds.landmarks[0], ds.lengths[0], ds.R[0], ds.t[0]
    n = int(L)
    w = np.asarray(sim.wait_landmarks(lm, L))
    assert w.shape == lm.shape and np.all(np.isnan(w[:n - 1]))
    np.testing.assert_array_equal(w[n - 1:], np.broadcast_to(np.asarray(lm[n - 1]), w[n - 1:].shape))
    goal = lambda x: np.asarray(tg.decode_absolute(sim.wait_inputs(x, L, R, t, tg.TargetConfig(), 1.0)).dmp.goal)  # noqa: E731
    g = goal(lm)
    # earlier samples do not matter; moving the last one by d (camera frame) moves the goal by Rᵀd (robot frame)
    np.testing.assert_allclose(goal(lm.at[: n - 1].add(0.3)), g, atol=1e-6)
    d = jnp.array([0.05, -0.02, 0.03], lm.dtype)
    np.testing.assert_allclose(goal(lm.at[n - 1].add(jnp.tile(d, 4))), g + np.asarray(R.T @ d), atol=1e-5)
    # a dropout at the end (11 of the benchmark's 1,000 motions end in one) does not blind the baseline: it
    # aims at, and its gate sees, the last finite sample (here n − 2, after making it finite)
    prev = np.asarray(lm[n - 2])
    if not np.all(np.isfinite(prev)):
        lm = lm.at[n - 2].set(lm[n - 1])
        prev = np.asarray(lm[n - 2])
    dropped = lm.at[n - 1, 4].set(jnp.nan)
    np.testing.assert_array_equal(np.asarray(sim.last_observation(dropped, L)), prev)
    np.testing.assert_array_equal(np.asarray(sim.wait_landmarks(dropped, L))[n - 1:],
                                  np.broadcast_to(prev, w[n - 1:].shape))
    np.testing.assert_allclose(goal(dropped), goal(lm.at[n - 1].set(lm[n - 2])), atol=1e-6)
    assert np.all(np.isfinite(goal(dropped)))
