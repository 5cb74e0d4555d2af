import dataclasses
import functools
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, example, given, strategies as st

from jaxho import dmp, quat
from jaxho import trajectory as tr

CFG = dmp.DMPConfig()
DT = 0.01
Y0 = np.array([0.3, 0.0, 1.0], np.float32)
Y1 = np.array([0.6, 0.2, 0.9], np.float32)
Q0 = np.asarray(quat.from_axis_angle(jnp.array([0.0, 0, 1]), 0.3))
Q1 = np.asarray(quat.from_axis_angle(jnp.array([1.0, 1, 0]) / np.sqrt(2), 2.0))


@functools.partial(jax.jit, static_argnums=(2,))
def _fit_roll_pos(y0, y1, n_out):
    demo = tr.minimum_jerk_at(y0, y1, 1.0, jnp.arange(101) * DT)
    p = dmp.fit_position(CFG, demo, DT)
    return p, dmp.rollout_position(CFG, p, 1.0 / (n_out - 1) * 1.0, 3 * (n_out - 1))


@functools.partial(jax.jit, static_argnums=(2,))
def _fit_roll_quat(q0, q1, n_out):
    demo = tr.slerp_minimum_jerk_at(q0, q1, 1.0, jnp.arange(101) * DT)
    p = dmp.fit_quaternion(CFG, demo, DT)
    return p, dmp.rollout_quaternion(CFG, p, 1.0 / (n_out - 1), 3 * (n_out - 1))


@pytest.mark.parametrize("n_out", [101, 16, 1001])
def test_position_reproduces_min_jerk_demo_at_any_output_step(n_out):
    p, r = _fit_roll_pos(Y0, Y1, n_out)
    t = jnp.arange(n_out) / (n_out - 1)
    ref = tr.minimum_jerk_at(Y0, Y1, 1.0, t)
    rmse = float(jnp.sqrt(jnp.mean(jnp.sum((r[:n_out] - ref) ** 2, -1))))
    assert rmse < 2e-3
    assert float(jnp.linalg.norm(r[-1] - Y1)) < 1e-3  # within 1 mm of the goal after 3τ
    assert p.weights.shape == (25, 3)


@pytest.mark.parametrize("n_out", [101, 16])
def test_quaternion_reproduces_slerp_demo_and_stays_unit(n_out):
    p, r = _fit_roll_quat(Q0, Q1, n_out)
    t = jnp.arange(n_out) / (n_out - 1)
    ref = tr.slerp_minimum_jerk_at(jnp.asarray(Q0), jnp.asarray(Q1), 1.0, t)
    ang = quat.angle_between(r[:n_out], ref)
    assert float(jnp.sqrt(jnp.mean(ang**2))) < 5e-3
    assert float(quat.angle_between(r[-1], jnp.asarray(Q1))) < 2e-3
    assert float(jnp.max(jnp.abs(jnp.linalg.norm(r, axis=-1) - 1.0))) < 1e-6


def test_fit_is_vmappable_over_demonstrations():
    key = jax.random.PRNGKey(0)
    goals = Y0 + 0.3 * jax.random.normal(key, (5, 3))
    demos = jax.vmap(lambda g: tr.minimum_jerk_at(jnp.asarray(Y0), g, 1.0, jnp.arange(101) * DT))(goals)
    ps = jax.vmap(lambda y: dmp.fit_position(CFG, y, DT))(demos)
    rolls = jax.vmap(lambda p: dmp.rollout_position(CFG, p, DT, 300))(ps)
    assert rolls.shape == (5, 301, 3)
    np.testing.assert_allclose(rolls[:, -1], goals, atol=1e-3)


# ---------------------------------------------------------------- switching continuity (Eqs. 8-9)
def _rand_pos_dmp(key, tau):
    k1, k2, k3 = jax.random.split(key, 3)
    return dmp.PositionDMP(
        start=jax.random.normal(k1, (3,)) * 0.3,
        goal=jax.random.normal(k2, (3,)) * 0.5,
        tau=jnp.asarray(tau, jnp.float32),
        weights=jax.random.normal(k3, (CFG.n_basis, 3)) * 0.3,
    )


def _rand_quat_dmp(key, tau):
    k1, k2, k3 = jax.random.split(key, 3)
    return dmp.QuaternionDMP(
        # goals within ~1 rad of each other (the far case: test_quaternion_switch_to_a_slower_dmp_far_...)
        start=quat.from_rotvec(jax.random.normal(k1, (3,)) * 0.4),
        goal=quat.from_rotvec(jax.random.normal(k2, (3,)) * 0.4),
        tau=jnp.asarray(tau, jnp.float32),
        weights=jax.random.normal(k3, (CFG.n_basis, 3)) * 0.1,
    )


@jax.jit
def _pos_switch_jumps(seed, t_switch, ratio):
    ka, kb = jax.random.split(jax.random.PRNGKey(seed))
    pa = _rand_pos_dmp(ka, 1.0)
    pb = _rand_pos_dmp(kb, ratio)
    s = dmp.init_position(CFG, pa)
    n = (t_switch / DT).astype(jnp.int32)
    s = jax.lax.fori_loop(0, n, lambda _, s: dmp.step_position(CFG, pa, s, DT), s)
    v0, a0 = dmp.position_derivatives(CFG, pa, s)
    sn = dmp.switch_position(CFG, pa, pb, s)
    v1, a1 = dmp.position_derivatives(CFG, pb, sn)
    vn, an = dmp.position_derivatives(CFG, pb, s)  # naive: parameters changed, state kept
    scale = 1.0 + jnp.linalg.norm(a0)
    return (jnp.linalg.norm(sn.y - s.y), jnp.linalg.norm(v1 - v0) / (1 + jnp.linalg.norm(v0)),
            jnp.linalg.norm(a1 - a0) / scale, jnp.linalg.norm(vn - v0) + jnp.linalg.norm(an - a0) / scale)


@jax.jit
def _quat_switch_jumps(seed, t_switch, ratio):
    ka, kb = jax.random.split(jax.random.PRNGKey(seed))
    pa = _rand_quat_dmp(ka, 1.0)
    pb = _rand_quat_dmp(kb, ratio)
    s = dmp.init_quaternion(CFG, pa)
    n = (t_switch / DT).astype(jnp.int32)
    s = jax.lax.fori_loop(0, n, lambda _, s: dmp.step_quaternion(CFG, pa, s, DT), s)
    w0, dw0 = dmp.quaternion_derivatives(CFG, pa, s)
    sn = dmp.switch_quaternion(CFG, pa, pb, s)
    w1, dw1 = dmp.quaternion_derivatives(CFG, pb, sn)
    wn, dwn = dmp.quaternion_derivatives(CFG, pb, s)
    scale = 1.0 + jnp.linalg.norm(dw0)
    return (quat.angle_between(sn.q, s.q), jnp.linalg.norm(w1 - w0) / (1 + jnp.linalg.norm(w0)),
            jnp.linalg.norm(dw1 - dw0) / scale, jnp.linalg.norm(wn - w0) + jnp.linalg.norm(dwn - dw0) / scale)


switch_args = dict(seed=st.integers(0, 10_000), t_switch=st.floats(0.05, 1.5), ratio=st.floats(0.5, 2.0))


@given(**switch_args)
def test_position_switch_is_continuous_and_naive_is_not(seed, t_switch, ratio):
    dy, dv, da, naive = map(float, _pos_switch_jumps(seed, t_switch, ratio))
    assert dy == 0.0 and dv < 1e-5 and da < 1e-4
    assert naive > 1e-2  # the test can fail: a plain parameter swap jumps


@given(**switch_args)
def test_quaternion_switch_is_continuous_and_naive_is_not(seed, t_switch, ratio):
    dq, dw, ddw, naive = map(float, _quat_switch_jumps(seed, t_switch, ratio))
    assert dq < 1e-6 and dw < 1e-5 and ddw < 5e-4
    assert naive > 1e-2


@jax.jit
def _quat_far_switch_jumps(seed, t_switch, ratio, angle):
    """A fast DMP turning by ``angle`` (up to ~172°) switched early to a slower one (τ × ratio) with a nearby goal:
    the filtered goal lags far behind, and Eq. 9 scales the lag by ratio². Returns the ω, ω̇ jumps and |v| of
    Eq. 9 (the new filtered goal's log relative to q; representable while |v| < π)."""
    k = jax.random.split(jax.random.PRNGKey(seed), 3)
    axis = jax.random.normal(k[0], (3,))
    goal = quat.from_axis_angle(axis / jnp.linalg.norm(axis), angle)
    pa = dmp.QuaternionDMP(start=quat.identity(), goal=goal, tau=jnp.asarray(0.5, jnp.float32),
                           weights=jnp.zeros((CFG.n_basis, 3)))
    pb = pa.replace(goal=quat.mul(quat.from_rotvec(0.2 * jax.random.normal(k[1], (3,))), goal), tau=0.5 * ratio)
    s = dmp.init_quaternion(CFG, pa)
    s = jax.lax.fori_loop(0, (t_switch / DT).astype(jnp.int32), lambda _, s: dmp.step_quaternion(CFG, pa, s, DT), s)
    w0, dw0 = dmp.quaternion_derivatives(CFG, pa, s)
    sn = dmp.switch_quaternion(CFG, pa, pb, s)
    w1, dw1 = dmp.quaternion_derivatives(CFG, pb, sn)
    v = (1 - ratio) * ratio * CFG.D / (2 * CFG.K) * s.eta + ratio**2 * quat.log(quat.mul(s.o, quat.conj(s.q)))
    scale = 1.0 + jnp.linalg.norm(dw0)
    return (jnp.linalg.norm(w1 - w0) / (1 + jnp.linalg.norm(w0)), jnp.linalg.norm(dw1 - dw0) / scale,
            jnp.linalg.norm(v))


@given(seed=st.integers(0, 10_000), t_switch=st.floats(0.03, 0.4), ratio=st.floats(1.0, 3.0),
       angle=st.floats(1.0, 3.0))
@example(seed=0, t_switch=0.1, ratio=2.0, angle=3.0)  # |v| = 1.62: ω̇ jumped by 628 rad/s² before
@example(seed=1, t_switch=0.05, ratio=2.5, angle=2.8)  # |v| = 2.90
def test_quaternion_switch_to_a_slower_dmp_far_from_its_goal_is_continuous(seed, t_switch, ratio, angle):
    """The filtered goal is a point of S³ (its sign kept): a switch whose new filtered goal lies more than half a
    turn from q (|v| > π/2) keeps ω̇ continuous too (it wrapped the short way: ω̇ jumped by up to 628 rad/s²)."""
    dw, ddw, v = map(float, _quat_far_switch_jumps(seed, t_switch, ratio, angle))
    assume(v < np.pi - 0.05)  # beyond a full turn of the spring, no quaternion can hold it
    assert dw < 1e-5 and ddw < 5e-4, (dw, ddw, v)


@jax.jit
def _scheduled(seed):
    keys = jax.random.split(jax.random.PRNGKey(seed), 4)
    p0 = _rand_pos_dmp(keys[0], 1.0)
    sched_params = jax.vmap(lambda k, t: _rand_pos_dmp(k, t))(keys[1:], jnp.array([0.8, 1.3, 1.0]))
    sched_params = sched_params.replace(start=jnp.broadcast_to(p0.start, (3, 3)))
    steps = jnp.array([30, 60, 90])
    sch = dmp.Schedule(params=sched_params, steps=steps)
    dt = 0.002
    y = dmp.rollout_position(CFG, p0, dt, 200, sch)
    naive = dmp.rollout_position(CFG, p0, dt, 200, None)
    return y, naive


def test_schedule_rollout_is_smooth_in_one_scan():
    y, _ = _scheduled(3)
    dt = 0.002
    acc = np.diff(np.asarray(y, np.float64), 2, axis=0) / dt**2
    jerk = np.linalg.norm(np.diff(acc, axis=0), axis=-1) / dt
    # jerk may change at a switch (third order system), but acceleration may not jump: bounded jerk
    typical = np.median(jerk) + 1e-6
    assert jerk.max() < 50 * typical
    # and the schedule really switched: the trajectory differs from the unswitched one
    _, naive = _scheduled(3)
    assert float(jnp.max(jnp.abs(y - naive))) > 1e-2


def test_vmapped_schedule_batch():
    ys, _ = jax.vmap(_scheduled)(jnp.arange(8))
    assert ys.shape == (8, 201, 3) and bool(jnp.all(jnp.isfinite(ys)))


def _rand_cart(key, tau):
    k = jax.random.split(key, 4)
    pos = dmp.PositionDMP(start=jax.random.normal(k[0], (3,)) * 0.2, goal=jax.random.normal(k[0], (3,)) * 0.3,
                          tau=jnp.asarray(tau), weights=jax.random.normal(k[1], (CFG.n_basis, 3)) * 0.2)
    rot = dmp.QuaternionDMP(start=quat.from_rotvec(jax.random.normal(k[3], (3,))),
                            goal=quat.from_rotvec(jax.random.normal(k[2], (3,)) * 1.5), tau=jnp.asarray(tau),
                            weights=jax.random.normal(k[3], (CFG.n_basis, 3)) * 0.2)
    return dmp.CartesianDMP(pos=pos, rot=rot)


_CFG_SUB = dataclasses.replace(CFG, max_dt=0.004)  # dt = 0.01 -> 3 sub-steps; 0.002 -> 1
_CFG_ONE = dataclasses.replace(CFG, max_dt=0.01)  # dt = 0.01 -> 1 sub-step: for tests of batching, not integration
_SWITCH_STEPS = (7, 8, 19)  # two switches on consecutive steps


@jax.jit
def _cart_problem(seed):
    keys = jax.random.split(jax.random.PRNGKey(seed), 4)
    return _rand_cart(keys[0], 1.2), jax.vmap(_rand_cart)(keys[1:], jnp.array([0.7, 1.9, 1.1]))


@functools.partial(jax.jit, static_argnums=(0, 3, 4))
def _cart_scanned(cfg, p0, sp, dt, n_steps):
    return dmp.rollout_cartesian(cfg, p0, dt, n_steps, dmp.Schedule(params=sp, steps=jnp.array(_SWITCH_STEPS)))


def _ref_step(cfg, p, ps, qs_, sw, dt):
    """One output step of the public API: optional switch to ``sw`` = (old, new), then step_* by dt.

    Run eagerly, op by op, as a user's Python loop would: 2.5x faster here than compiling it (with and without the
    switch) for each (cfg, dt) of the test, and the reference shares no compiled code with the scanned rollout."""
    if sw is not None:
        old, p = sw
        ps = dmp.switch_position(cfg, old.pos, p.pos, ps)
        qs_ = dmp.switch_quaternion(cfg, old.rot, p.rot, qs_)
    return dmp.step_position(cfg, p.pos, ps, dt), dmp.step_quaternion(cfg, p.rot, qs_, dt)


def _cart_reference(p0, sp, dt, n_steps, cfg=_CFG_SUB):
    """A Python loop of the public ``step_*`` / ``switch_*`` functions over the same schedule."""
    ps, qs_ = dmp.init_position(cfg, p0.pos), dmp.init_quaternion(cfg, p0.rot)
    cur, ys, qs, active = p0, [ps.y], [qs_.q], 0
    for k in range(n_steps):
        idx = sum(int(k >= s) for s in _SWITCH_STEPS)
        sw = None
        if idx != active:
            new = jax.tree_util.tree_map(lambda a: a[idx - 1], sp)
            sw, cur, active = (cur, new), new, idx
        ps, qs_ = _ref_step(cfg, cur, ps, qs_, sw, dt)
        ys.append(ps.y)
        qs.append(qs_.q)
    return np.stack(ys), np.stack(qs)


@pytest.mark.parametrize("dt,integrator", [(0.002, "rk4"), (0.01, "rk4"), (0.01, "heun")])
def test_scanned_cartesian_rollout_matches_public_step_and_switch(dt, integrator):
    """The scanned rollout (phases and forcing up front, component-tuple quaternions) is the public step/switch
    semantics, switches on consecutive steps and sub-stepping included, for each integrator."""
    cfg = dataclasses.replace(_CFG_SUB, integrator=integrator)
    p0, sp = _cart_problem(0)
    y, q = _cart_scanned(cfg, p0, sp, dt, 25)
    y_ref, q_ref = _cart_reference(p0, sp, dt, 25, cfg)
    assert y.shape == (26, 3) and q.shape == (26, 4)
    np.testing.assert_allclose(np.asarray(y), np.asarray(y_ref), atol=2e-5)
    np.testing.assert_allclose(np.asarray(q), np.asarray(q_ref), atol=2e-5)
    assert float(jnp.max(jnp.abs(y - y[0]))) > 1e-3  # it moved


_HEUN = dataclasses.replace(CFG, integrator="heun", max_dt=0.01)
_HEUN_SCHED_STEPS = (20, 45, 70)


def _heun_problem(cfg):
    p0, sp = _cart_problem(4)
    return dmp.rollout_cartesian(cfg, p0, DT, 120, dmp.Schedule(params=sp, steps=jnp.array(_HEUN_SCHED_STEPS)))


@functools.partial(jax.jit, static_argnums=(0,))
def _heun_accuracy(cfg):
    """Demo reproduction (position, orientation) at 100 Hz output, unit norm, and a 3-switch rollout of
    :func:`_cart_problem` (seed 4) at cfg's step."""
    t = jnp.arange(101) * DT
    y = tr.minimum_jerk_at(jnp.asarray(Y0), jnp.asarray(Y1), 1.0, t)
    q = tr.slerp_minimum_jerk_at(jnp.asarray(Q0), jnp.asarray(Q1), 1.0, t)
    p = dmp.CartesianDMP(pos=dmp.fit_position(cfg, y, DT), rot=dmp.fit_quaternion(cfg, q, DT))
    yr, qr = dmp.rollout_cartesian(cfg, p, DT, 300)
    ys, qs_ = _heun_problem(cfg)
    return (jnp.sqrt(jnp.mean(jnp.sum((yr[:101] - y) ** 2, -1))), jnp.linalg.norm(yr[-1] - y[-1]),
            jnp.sqrt(jnp.mean(quat.angle_between(qr[:101], q) ** 2)), quat.angle_between(qr[-1], q[-1]),
            jnp.max(jnp.abs(jnp.linalg.norm(jnp.concatenate([qr, qs_]), axis=-1) - 1.0)), ys, qs_)


def test_heun_integrator_meets_the_accuracy_spec_and_is_second_order():
    rmse, goal, ang_rms, ang_goal, unit, ys, qs_ = _heun_accuracy(_HEUN)
    assert float(rmse) < 2e-3 and float(goal) < 1e-3  # the position spec at a 10 ms step
    assert float(ang_rms) < 5e-3 and float(ang_goal) < 2e-3 and float(unit) < 1e-6
    ys_ref, qs_ref = jax.jit(_heun_problem, static_argnums=0)(dataclasses.replace(CFG, max_dt=0.001))  # RK4, 1 ms

    def dev(y, q):
        return float(jnp.max(jnp.linalg.norm(y - ys_ref, axis=-1))), float(jnp.max(quat.angle_between(q, qs_ref)))

    d, d_q = dev(ys, qs_)
    assert d < 2e-3 and d_q < 5e-3 and float(jnp.max(jnp.abs(ys - ys[0]))) > 0.05  # near RK4, and it moved
    # second order: halving the step cuts the deviation from the reference about 4× (RK4 would be ~16×, a
    # first-order slip ~2×), so a wrong stage or weight fails here
    d_half, d_q_half = dev(*jax.jit(_heun_problem, static_argnums=0)(dataclasses.replace(_HEUN, max_dt=0.005)))
    assert 2.8 < d / d_half < 6.0 and 2.8 < d_q / d_q_half < 6.0, (d / d_half, d_q / d_q_half)
    with pytest.raises(ValueError, match="integrator"):
        dmp.DMPConfig(integrator="euler")


def test_per_lane_switch_steps_under_vmap_match_single_rollouts():
    """With a schedule shared by all lanes the switch is a real branch; with per-lane switch steps it becomes a
    select under vmap. Both must give each lane's own rollout."""
    p0, sp = _cart_problem(2)
    steps = jnp.array([[2, 5, 9], [4, 6, 7]])
    run = lambda st: dmp.rollout_cartesian(_CFG_ONE, p0, 0.01, 10, dmp.Schedule(params=sp, steps=st))  # noqa: E731
    y_b, q_b = jax.jit(jax.vmap(run))(steps)
    for k in range(2):
        y_k, q_k = jax.jit(run)(steps[k])
        np.testing.assert_allclose(np.asarray(y_b[k]), np.asarray(y_k), atol=1e-6)
        np.testing.assert_allclose(np.asarray(q_b[k]), np.asarray(q_k), atol=1e-6)
    assert float(jnp.max(jnp.abs(y_b[0] - y_b[1]))) > 1e-4  # the lanes really switch at different steps


def test_scan_unroll_changes_speed_not_results():
    p0, sp = _cart_problem(1)  # position parts only: the unroll is of the scan that both parts share
    sched = dmp.Schedule(params=sp.pos, steps=jnp.array([3, 4, 8]))
    y1 = dmp.rollout_position(_CFG_ONE, p0.pos, 0.01, 11, sched)
    y3 = dmp.rollout_position(dataclasses.replace(_CFG_ONE, unroll=3), p0.pos, 0.01, 11, sched)  # 11 % 3 != 0
    np.testing.assert_allclose(np.asarray(y3), np.asarray(y1), atol=1e-6)
    assert float(jnp.max(jnp.abs(y1 - y1[0]))) > 1e-4
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="unroll"):
            dmp.DMPConfig(unroll=bad)


def test_materialize_changes_speed_not_results():
    # batched over lanes (the materialisation only survives XLA's simplifier for batched components)
    probs = jax.vmap(_cart_problem)(jnp.arange(3))
    sched_steps = jnp.array(_SWITCH_STEPS)

    def run(cfg):
        one = lambda p0, sp: dmp.rollout_cartesian(cfg, p0, 0.01, 12, dmp.Schedule(params=sp, steps=sched_steps))
        return jax.jit(jax.vmap(one))(*probs)

    y_on, q_on = run(dataclasses.replace(_CFG_ONE, materialize=True))
    y_off, q_off = run(dataclasses.replace(_CFG_ONE, materialize=False))
    np.testing.assert_allclose(np.asarray(q_on), np.asarray(q_off), atol=1e-6)
    np.testing.assert_allclose(np.asarray(y_on), np.asarray(y_off), atol=1e-6)
    assert float(jnp.max(jnp.abs(q_on - q_on[:, :1]))) > 1e-3  # the orientations really move
    assert dataclasses.replace(CFG, materialize=None).materialized() == (jax.default_backend() == "cpu")
    for bad in (1, "yes"):
        with pytest.raises(ValueError, match="materialize"):
            dmp.DMPConfig(materialize=bad)


def test_switch_branch_or_select_same_results():
    p0, sp = _cart_problem(3)
    sched = dmp.Schedule(params=sp, steps=jnp.array(_SWITCH_STEPS))
    run = lambda b: jax.jit(lambda p: dmp.rollout_cartesian(dataclasses.replace(_CFG_ONE, branch=b), p, 0.01, 21,  # noqa: E731
                                                            sched))(p0)
    (y_b, q_b), (y_s, q_s) = run(True), run(False)
    np.testing.assert_allclose(np.asarray(y_s), np.asarray(y_b), atol=1e-6)
    np.testing.assert_allclose(np.asarray(q_s), np.asarray(q_b), atol=1e-6)
    y_n, _ = jax.jit(lambda p: dmp.rollout_cartesian(_CFG_ONE, p, 0.01, 21))(p0)
    assert float(jnp.max(jnp.abs(y_s - y_n))) > 1e-3  # the schedule really switched
    assert dataclasses.replace(CFG, branch=None).branched() == (jax.default_backend() == "cpu")
    with pytest.raises(ValueError, match="branch"):
        dmp.DMPConfig(branch=1)


def test_batched_equals_vmap_with_a_partial_last_chunk():
    probs = jax.vmap(_cart_problem)(jnp.arange(5))
    steps = jnp.array(_SWITCH_STEPS)
    one = lambda p0, sp: dmp.rollout_cartesian(_CFG_ONE, p0, 0.01, 9, dmp.Schedule(params=sp, steps=steps))
    y_v, q_v = jax.jit(jax.vmap(one))(*probs)
    y_c, q_c = jax.jit(dmp.batched(one, chunk=2))(*probs)  # chunks of 2, 2 and 1 lanes
    np.testing.assert_allclose(np.asarray(y_c), np.asarray(y_v), atol=1e-6)
    np.testing.assert_allclose(np.asarray(q_c), np.asarray(q_v), atol=1e-6)
    assert float(jnp.max(jnp.abs(y_v[0] - y_v[1]))) > 1e-4  # the lanes differ
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="chunk"):
            dmp.batched(one, chunk=bad)
    with pytest.raises(ValueError, match="leading"):
        dmp.batched(one)(probs[0], jax.tree.map(lambda a: a[:3], probs[1]))


# ---------------------------------------------------------------- bad input at the boundary
def test_bad_input_raises_naming_the_argument():
    good = np.asarray(tr.minimum_jerk(Y0, Y1, 1.0, DT))
    with pytest.raises(ValueError, match="y"):
        dmp.fit_position(CFG, good[:2], DT)
    with pytest.raises(ValueError, match="y"):
        dmp.fit_position(CFG, good[:, :2], DT)
    bad = good.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="y"):
        dmp.fit_position(CFG, bad, DT)
    with pytest.raises(ValueError, match="dt"):
        dmp.fit_position(CFG, good, -0.01)
    p = dmp.fit_position(CFG, good, DT)
    with pytest.raises(ValueError, match="tau"):
        dmp.rollout_position(CFG, p.replace(tau=jnp.asarray(0.0)), DT, 10)
    with pytest.raises(ValueError, match="weights"):
        dmp.rollout_position(CFG, p.replace(weights=p.weights[:3]), DT, 10)
    with pytest.raises(ValueError, match="goal"):
        dmp.rollout_position(CFG, p.replace(goal=jnp.array([np.inf, 0, 0])), DT, 10)
    qd = np.asarray(tr.slerp_minimum_jerk(Q0, Q1, 1.0, DT))
    with pytest.raises(ValueError, match="q"):
        dmp.fit_quaternion(CFG, qd * 1.5, DT)
    pq = dmp.fit_quaternion(CFG, qd, DT)
    with pytest.raises(ValueError, match="start"):
        dmp.rollout_quaternion(CFG, pq.replace(start=jnp.array([2.0, 0, 0, 0])), DT, 10)
    with pytest.raises(ValueError, match="K"):
        dmp.DMPConfig(K=-1.0)


def test_step_and_switch_validate_at_the_boundary():
    p = dmp.fit_position(CFG, np.asarray(tr.minimum_jerk(Y0, Y1, 1.0, DT)), DT)
    pq = dmp.fit_quaternion(CFG, np.asarray(tr.slerp_minimum_jerk(Q0, Q1, 1.0, DT)), DT)
    s, sq = dmp.init_position(CFG, p), dmp.init_quaternion(CFG, pq)
    for bad, match in [(p.replace(tau=jnp.asarray(0.0)), "p.tau"), (p.replace(tau=jnp.asarray(-1.0)), "p.tau"),
                       (p.replace(goal=jnp.array([np.nan, 0, 0])), "p.goal"),
                       (p.replace(weights=p.weights[:10]), "p.weights")]:
        with pytest.raises(ValueError, match=match):
            dmp.step_position(CFG, bad, s, DT)
    with pytest.raises(ValueError, match="p_new.tau"):
        dmp.switch_position(CFG, p, p.replace(tau=jnp.asarray(0.0)), s)
    with pytest.raises(ValueError, match="p_old.goal"):
        dmp.switch_position(CFG, p.replace(goal=jnp.array([0, np.inf, 0])), p, s)
    with pytest.raises(ValueError, match="state.y"):
        dmp.step_position(CFG, p, s.replace(y=jnp.array([np.nan, 0, 0])), DT)
    with pytest.raises(ValueError, match="p.goal"):
        dmp.step_quaternion(CFG, pq.replace(goal=2 * pq.goal), sq, DT)
    with pytest.raises(ValueError, match="p_new.tau"):
        dmp.switch_quaternion(CFG, pq, pq.replace(tau=jnp.asarray(-2.0)), sq)
    with pytest.raises(ValueError, match="state.eta"):
        dmp.step_quaternion(CFG, pq, sq.replace(eta=jnp.full(3, np.nan)), DT)
    with pytest.raises(ValueError, match="p.tau must be one scalar"):
        dmp.rollout_position(CFG, p.replace(tau=jnp.ones(3)), DT, 5)
    with pytest.raises(ValueError, match="n_steps"):
        dmp.rollout_position(CFG, p, DT, 2.7)
    # plain Python floats are parameters too (rollout and step took them; switch indexed the ratio)
    pf = p.replace(tau=1.0)
    np.testing.assert_allclose(dmp.switch_position(CFG, pf, pf.replace(tau=1.3), s).z,
                               dmp.switch_position(CFG, p, p.replace(tau=jnp.asarray(1.3)), s).z, rtol=1e-6)


def test_parameters_as_lists_or_ints_bools_and_strings_refused_and_stiffness():
    """Lists and integer arrays are parameters like float arrays; a bool or string (dt, tau, n_steps, config
    fields) is refused by name; a τ too short for the integration sub-step is a ValueError, not a NaN; schedule
    sets are validated like the initial one; a batch of DMPs must go through vmap."""
    p = dmp.fit_position(CFG, np.asarray(tr.minimum_jerk(Y0, Y1, 1.0, DT)), DT)
    ref = np.asarray(dmp.rollout_position(CFG, p, DT, 4))
    as_lists = dmp.PositionDMP(start=np.asarray(p.start).tolist(), goal=np.asarray(p.goal).tolist(), tau=1.0,
                               weights=np.asarray(p.weights).tolist())
    np.testing.assert_allclose(np.asarray(dmp.rollout_position(CFG, as_lists.replace(tau=float(p.tau)), DT, 4)),
                               ref, atol=1e-6)
    ints = p.replace(start=jnp.zeros(3, jnp.int32), goal=jnp.ones(3, jnp.int32))
    y = dmp.rollout_position(CFG, ints, DT, 4)
    assert jnp.issubdtype(y.dtype, jnp.floating) and np.all(np.isfinite(np.asarray(y)))
    for kw, match in ((dict(dt=True), "dt"), (dict(dt="0.01"), "dt"), (dict(n_steps=True), "n_steps"),
                      (dict(p=p.replace(tau=True)), "tau")):
        args = dict(p=p, dt=DT, n_steps=4) | kw
        with pytest.raises(ValueError, match=match):
            dmp.rollout_position(CFG, args["p"], args["dt"], args["n_steps"])
    for kw in (dict(K=True), dict(K="100"), dict(n_basis="25"), dict(ridge=float("nan")), dict(ridge=-1.0)):
        with pytest.raises(ValueError, match=next(iter(kw))):
            dmp.DMPConfig(**kw)
    short = p.replace(tau=jnp.asarray(0.01))  # √K·h/τ = 5 at max_dt 0.005: RK4 would diverge
    with pytest.raises(ValueError, match="too short"):
        dmp.rollout_position(CFG, short, DT, 4)
    with pytest.raises(ValueError, match="too short"):
        dmp.step_position(CFG, short, dmp.init_position(CFG, short), DT)
    fine = dataclasses.replace(CFG, max_dt=0.002)  # the remedy the message names
    assert np.all(np.isfinite(np.asarray(dmp.rollout_position(fine, short, DT, 4))))
    stack = lambda q: jax.tree.map(lambda a: jnp.asarray(a)[None], q)  # noqa: E731
    for sp, steps, match in ((p.replace(tau=jnp.asarray(-1.0)), [2], "schedule.params.tau"),
                             (p.replace(goal=jnp.array([np.nan, 0.0, 0.0])), [2], "schedule.params.goal"),
                             (short, [2], "schedule.params.tau"), (p, [0], "schedule.steps")):
        with pytest.raises(ValueError, match=match):
            dmp.rollout_position(CFG, p, DT, 4, dmp.Schedule(params=stack(sp), steps=jnp.asarray(steps)))
    two = jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * 2), p)
    with pytest.raises(ValueError, match="jax.vmap"):
        dmp.switch_position(CFG, two, two, jax.vmap(lambda q: dmp.init_position(CFG, q))(two))
    # forcing broadcasts a batch lane by lane
    w = jnp.stack([p.weights, 2 * p.weights])
    x = jnp.array([0.5, 0.2])
    np.testing.assert_allclose(np.asarray(dmp.forcing(CFG, w, x)),
                               np.stack([np.asarray(dmp.forcing(CFG, w[i], x[i])) for i in range(2)]), atol=1e-6)
    np.testing.assert_allclose(np.asarray(tr.minimum_jerk_at([0.0, 0, 0], [1.0, 1, 1], 1.0, jnp.array([1.0]))),
                               [[1.0, 1.0, 1.0]])
    with pytest.raises(ValueError, match="T must"):
        tr.minimum_jerk(Y0, Y1, True, DT)


def test_traced_dt_warns_and_is_exact_up_to_max_dt():
    """A traced dt cannot be counted into sub-steps: one sub-step, a warning; equal to eager for dt ≤ max_dt."""
    p = dmp.fit_position(CFG, np.asarray(tr.minimum_jerk(Y0, Y1, 1.0, DT)), DT)
    roll = jax.jit(lambda p, dt: dmp.rollout_position(CFG, p, dt, 20))
    with pytest.warns(UserWarning, match="dt is traced") as rec:
        got = roll(p, CFG.max_dt)
    assert rec[0].filename == __file__  # the warning points at the caller's line, not into jaxho
    np.testing.assert_allclose(got, dmp.rollout_position(CFG, p, CFG.max_dt, 20), atol=1e-6)
    with pytest.warns(UserWarning, match="dt is traced"):
        jax.jit(lambda p, s, dt: dmp.step_position(CFG, p, s, dt))(p, dmp.init_position(CFG, p), DT)


def test_float64_mode_in_subprocess():
    code = textwrap.dedent(
        """
        import jax; jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp, numpy as np
        from jaxho import dmp, quat, trajectory as tr
        cfg = dmp.DMPConfig()
        y = tr.minimum_jerk(np.array([0.3, 0, 1.0]), np.array([0.6, 0.2, 0.9]), 1.0, 0.01)
        q = tr.slerp_minimum_jerk(quat.identity(), quat.from_yaw(1.0), 1.0, 0.01)
        assert y.dtype == jnp.float64 and q.dtype == jnp.float64

        @jax.jit  # one compile instead of op-by-op dispatch (10 s instead of 24 s here)
        def fit_and_roll(y, q):
            p = dmp.fit_position(cfg, y, 0.01)
            r = dmp.rollout_position(cfg, p, 0.01, 300)
            pq = dmp.fit_quaternion(cfg, q, 0.01)
            rq = dmp.rollout_quaternion(cfg, pq, 0.01, 300)
            s = dmp.switch_quaternion(cfg, pq, pq.replace(goal=quat.from_yaw(-0.5)), dmp.init_quaternion(cfg, pq))
            # a float32 position part beside a float64 orientation part: each part keeps its own dtype
            p32 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), p).replace(tau=pq.tau)
            yc, qc = dmp.rollout_cartesian(cfg, dmp.CartesianDMP(pos=p32, rot=pq), 0.01, 20)
            return r, rq, s, yc, qc

        r, rq, s, yc, qc = fit_and_roll(y, q)
        assert r.dtype == jnp.float64 and float(jnp.linalg.norm(r[-1] - y[-1])) < 1e-3
        assert rq.dtype == jnp.float64 and float(quat.angle_between(rq[-1], q[-1])) < 2e-3
        assert s.o.dtype == jnp.float64
        assert yc.dtype == jnp.float32 and qc.dtype == jnp.float64
        # a NumPy float64 dt (np.diff of a time grid) keeps float32 DMPs and trajectories float32 (it failed with
        # a scan carry-type error, and promoted a step's state)
        f32 = jnp.float32
        p32 = dmp.PositionDMP(start=jnp.zeros(3, f32), goal=jnp.ones(3, f32), tau=f32(1), weights=jnp.zeros((25, 3), f32))
        assert dmp.rollout_position(cfg, p32, np.float64(0.01), 3).dtype == f32
        assert dmp.step_position(cfg, p32, dmp.init_position(cfg, p32), np.float64(0.01)).y.dtype == f32
        assert dmp.fit_position(cfg, jnp.asarray(y, f32), np.float64(0.01)).weights.dtype == f32
        assert tr.minimum_jerk(jnp.zeros(3, f32), jnp.ones(3, f32), np.float64(1.0), np.float64(0.1)).dtype == f32
        assert tr.minimum_jerk_at(jnp.zeros(3, f32), jnp.ones(3, f32), np.float64(1.0), jnp.ones(2, f32)).dtype == f32
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-2000:]


def test_more_boundary_checks():
    """The wrong kind of state, a batched phase, a schedule whose steps do not match its parameter sets, unequal τ
    in a Cartesian DMP, a non-positive duration: ValueErrors naming the argument (they were an AttributeError, a
    silent (3, 3) output, a set ignored or clamped, a silently wrong orientation, NaN rows)."""
    from jaxho import trajectory as tr

    p = dmp.fit_position(CFG, tr.minimum_jerk(jnp.zeros(3), jnp.ones(3), 1.0, DT), DT)
    pq = dmp.fit_quaternion(CFG, tr.slerp_minimum_jerk(quat.identity(), quat.from_yaw(1.0), 1.0, DT), DT)
    with pytest.raises(ValueError, match="PositionState"):
        dmp.step_position(CFG, p, dmp.init_quaternion(CFG, pq), DT)
    with pytest.raises(ValueError, match="QuaternionState"):
        dmp.step_quaternion(CFG, pq, dmp.init_position(CFG, p), DT)
    with pytest.raises(ValueError, match="state.x"):
        dmp.step_position(CFG, p, dmp.init_position(CFG, p).replace(x=jnp.ones(3)), DT)
    two = jax.tree.map(lambda a, b: jnp.stack([a, b]), p, p.replace(goal=p.goal + 0.1))
    for steps in ([20], [10, 20, 30]):
        with pytest.raises(ValueError, match="schedule.steps"):
            dmp.rollout_position(CFG, p, DT, 40, dmp.Schedule(params=two, steps=jnp.array(steps)))
    with pytest.raises(ValueError, match="p.rot.tau"):
        dmp.rollout_cartesian(CFG, dmp.CartesianDMP(pos=p, rot=pq.replace(tau=2 * pq.tau)), DT, 10)
    for T in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="T"):
            tr.minimum_jerk_at(jnp.zeros(3), jnp.ones(3), T, jnp.array([0.0, 0.1]))
        with pytest.raises(ValueError, match="T"):
            tr.slerp_minimum_jerk_at(quat.identity(), quat.from_yaw(1.0), T, jnp.array([0.0, 0.1]))
