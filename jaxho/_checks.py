"""Boundary checks shared by the public functions (Python level, before jit; traced values are only
shape-checked). Each raises ``ValueError`` naming the argument."""

from __future__ import annotations

import dataclasses
import math
import zipfile

import jax
import jax.numpy as jnp
import numpy as np


MAX_COORD = 100.0  # metres: a tracked keypoint with a coordinate this far out is a tracker fault (a dropout)


def tracked_ok(x, xp=jnp):
    """Tracker values ``(..., k)`` → ``(...)`` bool: all k finite and within :data:`MAX_COORD` in magnitude (NaN
    and inf fail the comparison too); ``xp`` is ``jnp`` or ``np``. The one test of a usable sample shared by the
    predictors, the controller and the pose mapping."""
    with np.errstate(invalid="ignore"):
        return xp.all(xp.abs(x) < MAX_COORD, axis=-1)


def inward(lo, hi, dtype):
    """float64 bounds ``lo``, ``hi`` cast to ``dtype`` and rounded one ulp inwards where the cast rounded them
    outwards, so a value clipped to them lies within the float64 bounds exactly (float32 commands at a joint
    limit were up to 1.2e-7 rad outside it). Traced bounds (a robot passed through jit) go one ulp inwards
    (within either way); concrete ones come back as NumPy arrays."""
    dt = np.dtype(dtype)
    if not (is_concrete(lo) and is_concrete(hi)):
        lo, hi = jnp.asarray(lo, dt), jnp.asarray(hi, dt)
        return jnp.nextafter(lo, jnp.asarray(jnp.inf, dt)), jnp.nextafter(hi, jnp.asarray(-jnp.inf, dt))
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    lo_c, hi_c = lo.astype(dt), hi.astype(dt)
    lo_c = np.where(lo_c.astype(np.float64) < lo, np.nextafter(lo_c, dt.type(np.inf)), lo_c)
    hi_c = np.where(hi_c.astype(np.float64) > hi, np.nextafter(hi_c, dt.type(-np.inf)), hi_c)
    return lo_c, hi_c


def is_concrete(x) -> bool:
    """True unless ``x`` is a tracer (inside jit/vmap), where values cannot be checked."""
    return not isinstance(x, jax.core.Tracer)


def check_finite(name: str, x) -> None:
    """``name contains NaN or inf`` for a concrete ``x`` with a non-finite entry."""
    if is_concrete(x) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name} contains NaN or inf")


def _real(name: str, x, asarray, kinds: str):
    if x is None:
        raise ValueError(f"{name} is required, got None")
    try:
        a = asarray(x)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be an array of real numbers ({err})") from None
    if a.dtype.kind not in kinds:
        raise ValueError(f"{name} must be an array of real numbers, got dtype {a.dtype}")
    return a


def as_real_array(name: str, x):
    """``x`` as a JAX array of real numbers (lists, NumPy arrays, scalars and tracers accepted); ValueError naming
    ``name`` for None, strings, ragged lists and non-real dtypes (they were TypeErrors from deep inside JAX)."""
    return _real(name, x, jnp.asarray, "biuf")


def real_numpy(name: str, x) -> np.ndarray:
    """``x`` as a NumPy array of real numbers (ints or floats, dtype kept) for host-side boundaries (tracker
    samples, prefixes); ValueError naming ``name`` for None, strings, ragged lists, bools and complex numbers
    (NumPy dropped an imaginary part with only a warning and read True as 1)."""
    return _real(name, x, np.asarray, "iuf")


def check_last(name: str, x, n: int, what: str = ""):
    """``x`` as an array (lists and NumPy arrays accepted) whose last axis has length ``n``; ``what`` describes
    that axis in the message."""
    x = as_real_array(name, x)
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


def is_number(v, integer: bool = False) -> bool:
    """True for a real scalar (Python, NumPy or concrete 0-d JAX; an integer one if ``integer``), False for a
    bool (True would pass as 1), a string or anything else."""
    if isinstance(v, (bool, np.bool_, str, bytes)) or not is_concrete(v):
        return False
    try:
        a = np.asarray(v)
    except (TypeError, ValueError):
        return False
    return a.ndim == 0 and a.dtype.kind in ("iu" if integer else "iuf")


def tuple_fields(cfg) -> None:
    """Fields of a frozen config dataclass whose annotation admits a tuple (``tuple[...]``, also in a union such as
    ``float | tuple[float, float]``) and that hold a list or a 1-d NumPy array are stored as tuples of Python
    scalars instead, so the config stays hashable (a jit static argument) and compares equal to the same config
    written with tuples."""
    for f in dataclasses.fields(cfg):
        kind = f.type if isinstance(f.type, str) else str(f.type)
        v = getattr(cfg, f.name)
        if "tuple" in kind and (isinstance(v, list) or (isinstance(v, np.ndarray) and v.ndim == 1)):
            object.__setattr__(cfg, f.name, tuple(np.asarray(v).tolist() if isinstance(v, np.ndarray) else v))


def finite_at_least(name: str, v, low: float, *, strict: bool = False) -> float:
    """``v`` as a float when it is a finite real number ≥ ``low`` (> ``low`` if ``strict``; bools and strings are
    not numbers); else ValueError naming ``name``."""
    if not (is_number(v) and math.isfinite(v) and (v > low if strict else v >= low)):
        raise ValueError(f"{name} must be a finite number {'>' if strict else '>='} {low:g}, got {v!r}")
    return float(v)


def check_field_types(cfg) -> None:
    """Every field of a config dataclass annotated ``float``, ``int`` or ``bool`` holds a real number, an integer
    or a bool, and every element of one annotated ``tuple[float, ...]`` a real number (``dropout_nan="no"``,
    ``rate_hz="30"`` or ``tau_range=(True, 2.0)`` are refused with the field's name)."""
    for f in dataclasses.fields(cfg):
        full = f.type if isinstance(f.type, str) else str(f.type)
        if full.replace(" ", "").startswith("tuple[float"):
            v = getattr(cfg, f.name)
            if not all(is_number(e) for e in np.ravel(np.asarray(v, object))):
                raise ValueError(f"{f.name} must hold real numbers, got {v!r}")
            continue
        v, kind = getattr(cfg, f.name), f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        if kind == "bool" and not isinstance(v, (bool, np.bool_)):
            raise ValueError(f"{f.name} must be a bool, got {v!r}")
        if kind == "int" and not is_number(v, integer=True):
            raise ValueError(f"{f.name} must be an int, got {v!r}")
        if kind == "float" and not is_number(v):
            raise ValueError(f"{f.name} must be a real number, got {v!r}")


#: Figure formats the commands write (matplotlib's Agg backend): an --out or --plot file must end in one.
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


def seed_arg(offset: int = 0):
    """argparse ``type`` for a PRNG seed: an int in [0, 2**31 − 1 − offset] (a command that adds ``offset`` to it
    still fits the 32-bit seed JAX and NumPy take), refused with argparse's message otherwise."""
    import argparse

    top = 2**31 - 1 - offset

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not 0 <= v <= top:
            raise argparse.ArgumentTypeError(f"must lie in [0, {top}], got {v}")
        return v

    return parse


def ensure_out_dir(path):
    """Create the output folder ``path`` (and its parents) before a command does any work and return it as a
    ``pathlib.Path``; ValueError naming ``--out`` when it is a file, lies under one, or cannot be created."""
    from pathlib import Path

    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise ValueError(f"--out: {path} is not a folder (a file of that name, or a file above it, exists)") from None
    except OSError as e:
        raise ValueError(f"--out: cannot create the folder {path} ({e.strerror or e})") from None
    return p


def fresh_output(out, subs: tuple[str, ...]) -> None:
    """Check, before any work and without creating anything, that ``out`` can be a command's output folder (not
    a file) and holds none of the finished results ``subs`` (a command never overwrites one); ValueError naming
    ``--out`` otherwise. Create it with :func:`ensure_out_dir` once the other arguments are good."""
    from pathlib import Path

    p = Path(out)
    if p.exists() and not p.is_dir():
        raise ValueError(f"--out: {out} is a file; give a folder")
    for sub in subs:
        if (p / sub).exists():
            raise ValueError(f"--out: {p / sub} exists; give another --out or remove it")


def replace_from_flags(cfg, flags: dict | None = None, **changes):
    """``dataclasses.replace(cfg, **changes)`` for command-line overrides: a field's ValueError (messages start
    with the field's name) is re-raised naming its flag, ``--field-name: ...``, or ``--{flags[field]}`` for a
    field whose flag has another name."""
    try:
        return dataclasses.replace(cfg, **changes)
    except ValueError as e:
        field = str(e).split()[0]
        raise ValueError(f"--{(flags or {}).get(field, field.replace('_', '-'))}: {e}") from None


def dict_differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """``"key old -> new"`` for every (nested, dotted) key whose value differs between two JSON-like dicts (a key
    ending in ``motions``, a digest, is named without its values): says why a saved run is not this one."""
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += dict_differences(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}" if k.endswith("motions") else f"{prefix}{k} {va!r} -> {vb!r}")
    return out


def run_key(**fields) -> dict:
    """What identifies a training run for resuming it: ``fields`` (JSON-able) plus the precision mode and the
    jaxho version, normalised through JSON so that it compares equal to a stored copy. A saved run is continued
    only under an equal key (the train commands' resume guards)."""
    import json

    from jaxho import __version__

    return json.loads(json.dumps({**fields, "x64": bool(jax.config.jax_enable_x64), "jaxho": __version__}))
