"""Fast-by-default XLA CPU flags (set before JAX initialises its backend).

Measured with jax 0.10 on CPU: MJX kinematics runs 200-14,000x slower under the default XLA CPU fusion
emitters. ``--xla_cpu_use_fusion_emitters=false`` restores normal speed. We add it to ``XLA_FLAGS`` when
jaxho is imported before JAX has created its CPU backend, unless

* the user already set the flag (their value wins), or
* ``JAXHO_NO_XLA_FLAGS=1`` is set, or
* the installed jaxlib does not know the flag any more (XLA aborts on unknown flags, so we check first).
"""

from __future__ import annotations

import os
import sys

FLAG = "--xla_cpu_use_fusion_emitters=false"
_FLAG_NAME = FLAG.split("=")[0].lstrip("-").encode()


def _jaxlib_knows_flag() -> bool:
    """True when a jaxlib shared library contains the flag's name (cheap: mmap + find)."""
    import importlib.util
    import mmap

    spec = importlib.util.find_spec("jaxlib")
    if spec is None or not spec.submodule_search_locations:
        return False
    root = list(spec.submodule_search_locations)[0]
    for dirpath, _, files in os.walk(root):
        for name in files:
            if ".so" not in name:
                continue
            path = os.path.join(dirpath, name)
            try:
                if os.path.getsize(path) < 10_000_000:
                    continue
                with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                    if mm.find(_FLAG_NAME) != -1:
                        return True
            except OSError:
                continue
    return False


def backend_initialised() -> bool:
    jax = sys.modules.get("jax")
    if jax is None:
        return False
    try:
        from jax._src import xla_bridge

        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # pragma: no cover - private API moved
        return True


def apply() -> str:
    """Add the fast CPU flag to ``XLA_FLAGS`` if safe; returns a short status string."""
    if os.environ.get("JAXHO_NO_XLA_FLAGS") == "1":
        return "disabled by JAXHO_NO_XLA_FLAGS"
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" in flags:
        return "user-set"
    if backend_initialised():
        return "too late: JAX backend already initialised (import jaxho before using jax)"
    if not _jaxlib_knows_flag():
        return "flag unknown to this jaxlib; not set"
    os.environ["XLA_FLAGS"] = (flags + " " + FLAG).strip()
    return "set"


STATUS = apply()
