"""jaxho.packing: a pytree as one flat buffer per dtype, bit-exact both ways."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st

from jaxho import packing

DTYPES = (np.float32, np.int32, np.bool_)
shapes = st.lists(st.integers(0, 3), max_size=3).map(tuple)
leaves = st.tuples(shapes, st.sampled_from(DTYPES), st.integers(0, 2**31 - 1))


def _leaf(shape, dtype, seed):
    rng = np.random.default_rng(seed)
    if dtype is np.bool_:
        return rng.random(shape) < 0.5
    if dtype is np.int32:
        return rng.integers(-2**31, 2**31 - 1, shape, dtype=np.int32)
    # arbitrary bit patterns: NaNs, infinities and denormals must come back unchanged
    return rng.integers(0, 2**32, shape, dtype=np.uint64).astype(np.uint32).view(np.float32)


def _bits(a):
    a = np.asarray(a)
    return a.view(np.uint32) if a.dtype == np.float32 else a


@given(st.lists(leaves, min_size=1, max_size=6))
def test_pack_unpack_is_bit_exact(specs):
    tree = {"a": [jnp.asarray(_leaf(*s)) for s in specs[::2]], "b": tuple(jnp.asarray(_leaf(*s)) for s in specs[1::2])}
    layout = packing.layout_of(tree)
    bufs = packing.pack(layout, tree)
    # one 1-D buffer per distinct dtype, holding every value
    assert len(bufs) == len({np.dtype(s[1]) for s in specs})
    assert sum(b.size for b in bufs) == sum(int(np.prod(s[0])) for s in specs)
    back = packing.unpack(layout, bufs)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(tree)
    for x, y in zip(jax.tree_util.tree_leaves(tree), jax.tree_util.tree_leaves(back)):
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_array_equal(_bits(y), _bits(x))


def test_packed_goes_through_jit_vmap_and_scan():
    tree = {"q": jnp.arange(6.0).reshape(2, 3), "n": jnp.asarray(3, jnp.int32), "on": jnp.asarray(True)}
    layout = packing.layout_of(tree)
    p = packing.Packed(packing.pack(layout, tree), layout)

    @jax.jit
    def step(p, k):
        s = p.unpack()
        s = {"q": s["q"] + k, "n": s["n"] + 1, "on": ~s["on"]}
        return packing.Packed(packing.pack(p.layout, s), p.layout), s["q"][0, 0]

    p2, firsts = jax.lax.scan(step, p, jnp.arange(4.0))
    s = p2.unpack()
    np.testing.assert_array_equal(np.asarray(s["q"]), np.arange(6.0).reshape(2, 3) + 6.0)
    assert int(s["n"]) == 7 and bool(s["on"])
    np.testing.assert_array_equal(np.asarray(firsts), [0.0, 1.0, 3.0, 6.0])
    # vmap: every buffer gets the batch axis; a lane unpacks to that lane's tree
    pb = jax.vmap(lambda k: step(p, k)[0])(jnp.arange(3.0))
    assert all(b.shape[0] == 3 for b in pb.bufs)
    lane = packing.Packed(tuple(b[2] for b in pb.bufs), layout).unpack()
    np.testing.assert_array_equal(np.asarray(lane["q"]), np.arange(6.0).reshape(2, 3) + 2.0)
    # numpy float64 leaves are packed as the float JAX uses (float32 unless x64 is on)
    lay64 = packing.layout_of({"x": np.zeros(2)})
    assert lay64.dtypes == (np.dtype(jnp.zeros(2).dtype),)


def test_mismatch_is_a_clear_error():
    layout = packing.layout_of({"a": jnp.zeros(3), "b": jnp.zeros((), jnp.int32)})
    with pytest.raises(ValueError, match="structure"):
        packing.pack(layout, {"a": jnp.zeros(3)})
    with pytest.raises(ValueError, match="layout"):
        packing.pack(layout, {"a": jnp.zeros(4), "b": jnp.zeros((), jnp.int32)})
    with pytest.raises(ValueError, match="layout"):
        packing.pack(layout, {"a": jnp.zeros(3), "b": jnp.zeros(())})
    with pytest.raises(ValueError, match="bufs"):
        packing.unpack(layout, (jnp.zeros(3),))
