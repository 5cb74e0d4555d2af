"""Pack a pytree into one flat buffer per dtype, exactly, for cheap jitted calls at batch 1.

A jitted call pays a fixed host cost for every array it takes and returns (~5 µs each on a 2-core CPU). The
controller's state has ~50 small arrays, so passing it in and out of one control tick costs ~0.45 ms on its
own, more than the tick's arithmetic. Packed, the same state is a handful of 1-D buffers (one per dtype: no
value is converted, so unpacking gives back the same bits)::

    layout = packing.layout_of(state)          # static: tree structure, shapes, dtypes (hashable)
    bufs = packing.pack(layout, state)         # tuple of 1-D arrays, one per dtype
    state = packing.unpack(layout, bufs)       # the same pytree

:class:`Packed` carries the buffers with the layout as static pytree metadata, so it goes through ``jit``,
``vmap`` (batched buffers: one leading axis per buffer) and ``lax.scan`` like any pytree.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = ["Layout", "Packed", "layout_of", "pack", "unpack"]


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static description of a packed pytree (hashable: the static metadata of :class:`Packed`).

    treedef: the tree structure; shapes, dtypes: per leaf (in leaf order); group, offset: per leaf, the buffer
    (index into ``buffer_dtypes``) and the start of its values there; sizes: the length of each buffer.
    """

    treedef: Any
    shapes: tuple
    dtypes: tuple
    group: tuple
    offset: tuple
    buffer_dtypes: tuple
    sizes: tuple


@struct.dataclass
class Packed:
    """A packed pytree: ``bufs`` (one 1-D array per dtype of ``layout.buffer_dtypes``) and its static layout."""

    bufs: tuple
    layout: Layout = struct.field(pytree_node=False)

    def unpack(self) -> Any:
        return unpack(self.layout, self.bufs)


def _dtype(a) -> np.dtype:
    """The dtype a leaf has as a JAX array (float64 numpy leaves are float32 unless x64 is on)."""
    return np.dtype(jax.dtypes.canonicalize_dtype(a.dtype))


def layout_of(tree: Any) -> Layout:
    """The :class:`Layout` of ``tree`` (arrays or ``jax.ShapeDtypeStruct`` leaves; only shapes and dtypes are
    read, so ``jax.eval_shape`` output works)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    shapes = tuple(tuple(int(d) for d in np.shape(a)) for a in leaves)
    dtypes = tuple(_dtype(a) for a in leaves)
    buffer_dtypes = tuple(dict.fromkeys(dtypes))  # first-seen order
    group, offset, sizes = [], [], [0] * len(buffer_dtypes)
    for shape, dt in zip(shapes, dtypes):
        g = buffer_dtypes.index(dt)
        group.append(g)
        offset.append(sizes[g])
        sizes[g] += math.prod(shape)
    return Layout(treedef=treedef, shapes=shapes, dtypes=dtypes, group=tuple(group), offset=tuple(offset),
                  buffer_dtypes=buffer_dtypes, sizes=tuple(sizes))


def pack(layout: Layout, tree: Any) -> tuple:
    """``tree`` (of ``layout``'s structure, shapes and dtypes) → tuple of 1-D buffers. Jittable."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    if treedef != layout.treedef:
        raise ValueError(f"tree does not match the layout: structure {treedef} != {layout.treedef}")
    parts = [[] for _ in layout.buffer_dtypes]
    for a, shape, dt, g in zip(leaves, layout.shapes, layout.dtypes, layout.group):
        if tuple(np.shape(a)) != shape or _dtype(a) != dt:
            raise ValueError(f"tree leaf {np.shape(a)} {a.dtype} does not match the layout's {shape} {dt}")
        parts[g].append(jnp.ravel(jnp.asarray(a, dt)))
    return tuple(jnp.concatenate(p) if len(p) > 1 else p[0] for p in parts)


def unpack(layout: Layout, bufs: tuple) -> Any:
    """Inverse of :func:`pack`: 1-D buffers → the pytree. Jittable."""
    if len(bufs) != len(layout.sizes) or any(np.shape(b) != (n,) for b, n in zip(bufs, layout.sizes)):
        raise ValueError(f"bufs must be {len(layout.sizes)} 1-D arrays of lengths {layout.sizes}, got "
                         f"{[np.shape(b) for b in bufs]}")
    leaves = [jax.lax.slice(bufs[g], (o,), (o + math.prod(shape),)).reshape(shape)
              for shape, g, o in zip(layout.shapes, layout.group, layout.offset)]
    return jax.tree_util.tree_unflatten(layout.treedef, leaves)
