import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, strategies as st
from hypothesis.extra.numpy import arrays

from jaxho import quat

finite = st.floats(-1.0, 1.0, allow_nan=False, width=32)
vec4 = arrays(np.float32, (4,), elements=finite).filter(lambda v: np.linalg.norm(v) > 0.1)
vec3 = arrays(np.float32, (3,), elements=st.floats(-3.0, 3.0, width=32))

_log = jax.jit(quat.log)
_exp = jax.jit(quat.exp)
_mul = jax.jit(quat.mul)
_slerp = jax.jit(quat.slerp)


def unit(v):
    return np.asarray(v / np.linalg.norm(v), np.float32)


@given(vec4)
def test_exp_log_identity(v):
    q = unit(v)
    q2 = np.asarray(_exp(_log(jnp.asarray(q))))
    np.testing.assert_allclose(q2, q, atol=2e-6)


@given(vec3.filter(lambda r: np.linalg.norm(r) < np.pi - 1e-3))
def test_log_exp_identity(r):
    np.testing.assert_allclose(np.asarray(_log(_exp(jnp.asarray(r)))), r, atol=2e-5)


@given(vec4, vec4)
def test_product_preserves_unit_norm_and_rotation_composition(a, b):
    a, b = unit(a), unit(b)
    ab = _mul(a, b)
    assert abs(float(jnp.linalg.norm(ab)) - 1) < 1e-5
    v = jnp.array([0.3, -1.2, 0.5])
    np.testing.assert_allclose(quat.rotate(ab, v), quat.rotate(a, quat.rotate(b, v)), atol=1e-5)
    np.testing.assert_allclose(quat.to_matrix(ab), quat.to_matrix(a) @ quat.to_matrix(b), atol=1e-5)


@given(vec4, vec4)
def test_slerp_endpoints_and_constant_speed(a, b):
    a, b = unit(a), unit(b)
    np.testing.assert_allclose(_slerp(a, b, 0.0), a, atol=1e-5)
    end = np.asarray(_slerp(a, b, 1.0))
    assert min(np.abs(end - b).max(), np.abs(end + b).max()) < 1e-4
    ts = jnp.linspace(0.0, 1.0, 11)
    qs = _slerp(jnp.broadcast_to(a, (11, 4)), jnp.broadcast_to(b, (11, 4)), ts)
    steps = np.asarray(quat.angle_between(qs[:-1], qs[1:]))
    total = float(quat.angle_between(jnp.asarray(a), jnp.asarray(b)))
    np.testing.assert_allclose(steps, total / 10, atol=2e-4)
    assert total <= np.pi + 1e-5  # shortest path on the double cover


@given(vec4)
def test_matrix_round_trip(v):
    q = unit(v)
    q2 = np.asarray(quat.from_matrix(quat.to_matrix(jnp.asarray(q))))
    assert min(np.abs(q2 - q).max(), np.abs(q2 + q).max()) < 1e-5


@given(vec3)
def test_axis_angle_round_trip(r):
    axis = unit(r) if np.linalg.norm(r) > 1e-3 else np.array([0, 0, 1.0], np.float32)
    angle = float(np.clip(np.linalg.norm(r), 0.0, np.pi - 1e-3))
    q = quat.from_axis_angle(jnp.asarray(axis), angle)
    ax2, an2 = quat.to_axis_angle(q)
    np.testing.assert_allclose(float(an2), angle, atol=1e-4)
    if angle > 1e-2:
        np.testing.assert_allclose(np.asarray(ax2), axis, atol=1e-3)


def test_gradients_finite_at_identity_and_pi():
    for q in [jnp.array([1.0, 0, 0, 0]), jnp.array([-1.0, 0, 0, 0]), jnp.array([0.0, 0, 0, 1]), jnp.array([0.0, 1, 0, 0])]:
        g = jax.grad(lambda q: jnp.sum(quat.log(q) ** 2))(q)
        assert np.all(np.isfinite(np.asarray(g))), q
        g2 = jax.grad(lambda q: jnp.sum(quat.to_rotvec(quat.normalize(q))))(q)
        assert np.all(np.isfinite(np.asarray(g2))), q
    for v in [jnp.zeros(3), jnp.array([np.pi, 0, 0]), jnp.array([1e-9, 0, 0])]:
        g = jax.jacfwd(quat.exp)(v)
        assert np.all(np.isfinite(np.asarray(g)))
        g = jax.grad(lambda v: jnp.sum(quat.exp(v)))(v)
        assert np.all(np.isfinite(np.asarray(g)))
    # near identity, d log / d v is the identity on the vector part
    J = jax.jacfwd(quat.log)(jnp.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(J[:, 1:], np.eye(3), atol=1e-6)
    np.testing.assert_allclose(quat.log(jnp.array([0.0, 0, 0, 1])), [0, 0, np.pi / 2], atol=1e-6)
    # the zero quaternion (degenerate input) logs like normalize(0), the identity, with a finite gradient
    z = jnp.zeros(4)
    np.testing.assert_array_equal(quat.log(z), quat.log(quat.normalize(z)))
    assert np.all(np.isfinite(np.asarray(jax.grad(lambda q: jnp.sum(quat.log(q)))(z))))
    # the angle between a quaternion and itself (a loss term's minimum): finite gradient, zero there
    a = quat.from_yaw(0.3)
    g = jax.grad(lambda q: quat.angle_between(q, a))(a)
    assert np.all(np.isfinite(np.asarray(g))), g


def test_canonical_and_rotvec_shortest_path():
    q = quat.from_axis_angle(jnp.array([0.0, 0, 1]), 1.9 * np.pi)  # w < 0
    r = quat.to_rotvec(q)
    np.testing.assert_allclose(np.asarray(r), [0, 0, -0.1 * np.pi], atol=1e-5)
    assert float(quat.canonical(q)[0]) >= 0


def test_xyzw_reorder():
    q = jnp.array([0.1, 0.2, 0.3, 0.9])
    np.testing.assert_allclose(quat.from_xyzw(quat.to_xyzw(q)), q)
    np.testing.assert_allclose(quat.from_xyzw(jnp.array([0.2, 0.3, 0.9, 0.1])), [0.1, 0.2, 0.3, 0.9])


def test_lists_accepted_and_wrong_widths_named():
    import pytest

    a, b = [0.5, 0.5, 0.5, 0.5], [0.0, 1.0, 0.0, 0.0]
    np.testing.assert_allclose(quat.mul(a, b), quat.mul(jnp.asarray(a), jnp.asarray(b)))
    np.testing.assert_allclose(quat.conj(a), [0.5, -0.5, -0.5, -0.5])
    np.testing.assert_allclose(quat.exp(quat.log(a)), a, atol=1e-6)
    np.testing.assert_allclose(quat.slerp(a, b, 0.0), a, atol=1e-6)
    for fn, args, name in [(quat.mul, ([1.0, 0, 0], b), "a"), (quat.mul, (a, np.zeros(5)), "b"),
                           (quat.conj, (np.zeros(3),), "q"), (quat.log, (np.zeros((2, 3)),), "q"),
                           (quat.exp, (np.zeros(4),), "v"), (quat.slerp, (a, [1.0], 0.5), "q1")]:
        with pytest.raises(ValueError, match=rf"^{name} must have shape"):
            fn(*args)
