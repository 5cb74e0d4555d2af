"""Error measures of the pose-mapping paper (Eqs. 12-14) and Table 3's task metrics (jaxho.mimic.metrics)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jaxho  # noqa: F401
from jaxho import quat
from jaxho.mimic import metrics

UNIT = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1).map(
    lambda v: np.asarray(v) / np.linalg.norm(v))
ANGLE = jax.jit(metrics.angle)
DIST = jax.jit(metrics.quat_distance)


@settings(max_examples=60, deadline=None)
@given(UNIT, UNIT, UNIT)
def test_angle_is_a_bi_invariant_metric_on_rotations(a, b, c):
    a, b, c = (jnp.asarray(v, jnp.float32) for v in (a, b, c))
    ab = float(ANGLE(a, b))
    assert 0.0 <= ab <= np.pi + 1e-5
    np.testing.assert_allclose(ab, float(ANGLE(b, a)), atol=1e-5)  # symmetric
    np.testing.assert_allclose(ab, float(ANGLE(-a, b)), atol=1e-5)  # double cover
    np.testing.assert_allclose(ab, float(ANGLE(quat.mul(c, a), quat.mul(c, b))), atol=2e-4)  # left-invariant
    np.testing.assert_allclose(ab, float(ANGLE(quat.mul(a, c), quat.mul(b, c))), atol=2e-4)  # right-invariant
    assert float(ANGLE(a, c)) <= ab + float(ANGLE(b, c)) + 2e-4  # triangle inequality
    assert float(ANGLE(a, a)) < 2e-3


def test_angle_gradient_is_finite_at_equal_orientations():
    q = jnp.asarray([0.5, 0.5, 0.5, 0.5], jnp.float32)
    for other in (q, -q):  # NaN before: the norm of a zero vector part
        g = jax.grad(lambda a: metrics.angle(a, other))(q)
        assert bool(jnp.all(jnp.isfinite(g)))


@settings(max_examples=60, deadline=None)
@given(UNIT, UNIT)
def test_quaternion_distance_is_2_sin_quarter_angle(a, b):
    a, b = jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)
    d = float(DIST(a, b))
    np.testing.assert_allclose(d, 2 * np.sin(float(ANGLE(a, b)) / 4), atol=2e-5)
    np.testing.assert_allclose(d, float(DIST(a, -b)), atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.integers(2, 30))
def test_position_error_of_a_constant_offset(dx, dy, dz, n):
    p = np.random.default_rng(n).normal(size=(n, 3))
    off = np.array([dx, dy, dz])
    np.testing.assert_allclose(float(metrics.position_error(p, p + off)), np.linalg.norm(off), rtol=1e-5, atol=1e-6)


def test_eq12_is_rms_and_eq13_uses_its_square_root():
    p = np.zeros((2, 3))
    r = np.array([[3.0, 0, 0], [0, 4.0, 0]])
    np.testing.assert_allclose(float(metrics.position_error(p, r)), np.sqrt((9 + 16) / 2), rtol=1e-6)
    q = jnp.asarray([[1.0, 0, 0, 0]] * 2)
    q2 = jnp.stack([quat.from_axis_angle(jnp.array([0.0, 0, 1]), jnp.asarray(0.4)), quat.identity()])
    expect = np.sqrt((2 * np.sin(0.4 / 4) + 0.0) / 2)
    np.testing.assert_allclose(float(metrics.quaternion_error(q, q2)), expect, rtol=1e-5)
    with pytest.raises(ValueError, match="p_r"):
        metrics.position_error(p, np.zeros((2, 4)))
    for bad in (r[:1], np.zeros(3), np.zeros((3, 3))):  # broadcast or mismatched: an error, not a number
        with pytest.raises(ValueError, match="same shape"):
            metrics.position_error(p, bad)
    with pytest.raises(ValueError, match="same shape"):
        metrics.quaternion_error(q, q2[:1])
    with pytest.raises(ValueError, match="same shape"):
        metrics.summary(p, q, r[:1], q2[:1])


def test_task_metrics_on_a_known_path():
    dt = 0.01
    t = np.arange(0, 5, dt)
    # rest until 1 s, constant 0.5 m/s along x for 2 s, rest: 1 m travelled
    x = np.clip(t - 1.0, 0, 2.0) * 0.5
    p = np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)
    m = metrics.task_metrics(p, dt)
    assert abs(m["St"] - 1.0) <= 2 * dt and abs(m["Et"] - 3.0) <= 2 * dt
    np.testing.assert_allclose(m["Tt"], m["Et"] - m["St"])
    np.testing.assert_allclose(m["Td"], 1.0, atol=0.01)
    jitter = p + np.random.default_rng(0).normal(scale=0.002, size=p.shape) * (np.abs(t - 2) < 1)[:, None]
    assert metrics.task_metrics(jitter, dt)["Td"] > m["Td"]  # jitter adds distance
    still = metrics.task_metrics(np.zeros((10, 3)), dt)
    assert np.isnan(still["St"]) and still["Td"] == 0.0
    with pytest.raises(ValueError, match="dt"):
        metrics.task_metrics(p, 0.0)
    # a stop threshold above every speed of the mission: it ends where it starts, no IndexError
    slow = np.stack([0.1 * t, np.zeros_like(t), np.zeros_like(t)], -1)
    m = metrics.task_metrics(slow, dt, v_start=0.05, v_stop=0.2)
    assert m["Tt"] == 0.0 and m["St"] == m["Et"] and m["Td"] == 0.0
    for kw in (dict(v_start=float("nan")), dict(v_stop=-1.0), dict(min_duration=True)):
        with pytest.raises(ValueError, match=next(iter(kw))):
            metrics.task_metrics(p, dt, **kw)
