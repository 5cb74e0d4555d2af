"""Boundary checks shared by the public functions (Python level, before jit; traced values are only
shape-checked). Each raises ``ValueError`` naming the argument."""

from __future__ import annotations

import zipfile

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(x) -> bool:
    """True unless ``x`` is a tracer (inside jit/vmap), where values cannot be checked."""
    return not isinstance(x, jax.core.Tracer)


def check_finite(name: str, x) -> None:
    """``name contains NaN or inf`` for a concrete ``x`` with a non-finite entry."""
    if is_concrete(x) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name} contains NaN or inf")


def check_last(name: str, x, n: int, what: str = ""):
    """``x`` as an array (lists and NumPy arrays accepted) whose last axis has length ``n``; ``what`` describes
    that axis in the message."""
    x = jnp.asarray(x)
    if x.ndim == 0 or x.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}){what}, got {x.shape}")
    return x


def read_npz(path, name: str) -> dict:
    """Every array of the .npz file at ``path``; a missing, truncated or foreign file →
    ``ValueError("{name}: cannot read {path} as an .npz archive (...)")``."""
    try:
        z = np.load(path, allow_pickle=False)
        if not hasattr(z, "files"):
            raise ValueError("a single .npy array, not an .npz archive")
        with z:
            return {k: z[k] for k in z.files}
    except (OSError, EOFError, zipfile.BadZipFile, ValueError, TypeError, AttributeError) as e:
        raise ValueError(f"{name}: cannot read {path} as an .npz archive ({type(e).__name__}: {e})") from e
