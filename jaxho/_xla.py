"""Fast-by-default XLA CPU flags (set before JAX initialises its backend).

Measured with jax 0.10 on CPU: MJX kinematics runs 200-14,000x slower under the default XLA CPU fusion
emitters. ``--xla_cpu_use_fusion_emitters=false`` restores normal speed. We add it to ``XLA_FLAGS`` when
jaxho is imported before JAX has created its CPU backend, unless

* the user already set the flag (their value wins), or
* ``JAXHO_NO_XLA_FLAGS=1`` is set, or
* the installed jaxlib does not accept the flag any more (XLA aborts on unknown flags, so we check first).

The check: jaxlib releases where the flag was verified (0.10.x) are accepted at once; for any other version
the flag's name must appear in jaxlib's libraries AND a one-off subprocess must start JAX's CPU backend with the
flag (jaxlib 0.11 still carries the name but rejects the flag). The probe's answer is cached per jaxlib version
in ``$XDG_CACHE_HOME/jaxho`` (default ``~/.cache/jaxho``).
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


VERIFIED = ("0.10.",)  # jaxlib versions on which the flag was checked to be accepted (and needed)


def _jaxlib_version() -> str:
    try:
        from importlib.metadata import version

        return version("jaxlib")
    except Exception:
        return "unknown"


def _cache_file(ver: str) -> str:
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(root, "jaxho", f"xla_flag_ok_{ver}.txt")


def _probe() -> bool:
    """Start a CPU backend with the flag in a subprocess: True when XLA accepts it."""
    import subprocess

    env = dict(os.environ, XLA_FLAGS=FLAG, JAXHO_NO_XLA_FLAGS="1", JAX_PLATFORMS="cpu")
    try:
        r = subprocess.run([sys.executable, "-c", "import jax; jax.numpy.zeros(1).block_until_ready()"], env=env,
                           capture_output=True, timeout=120)
    except Exception:
        return False
    return r.returncode == 0


def flag_accepted() -> bool:
    """Whether the installed jaxlib accepts ``FLAG`` (see the module docstring)."""
    ver = _jaxlib_version()
    if ver.startswith(VERIFIED):
        return True
    path = _cache_file(ver)
    try:  # a cached probe answer first: the library scan below reads ~350 MB
        with open(path) as fh:
            return fh.read().strip() == "1"
    except OSError:
        pass
    if not _jaxlib_knows_flag():
        return False
    ok = _probe()
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as fh:
            fh.write("1" if ok else "0")
    except OSError:
        pass
    return ok


def backend_initialised() -> bool:
    jax = sys.modules.get("jax")
    if jax is None:
        return False
    try:
        from jax._src import xla_bridge

        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # pragma: no cover - private API moved
        return True


def _cpu_default() -> bool:
    """Whether JAX (already started) computes on the CPU by default; the flag does not matter on a GPU."""
    try:
        return sys.modules["jax"].default_backend() == "cpu"
    except Exception:  # pragma: no cover
        return True


def apply() -> str:
    """Add the fast CPU flag to ``XLA_FLAGS`` if safe; returns a short status string."""
    if os.environ.get("JAXHO_NO_XLA_FLAGS") == "1":
        return "disabled by JAXHO_NO_XLA_FLAGS"
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" in flags:
        return "user-set"
    if backend_initialised():
        if flag_accepted() and _cpu_default():  # kinematics the flag would have sped up: say so, once
            import warnings

            warnings.warn("jaxho was imported after JAX created its backends, too late to add "
                          f"{FLAG} to XLA_FLAGS: MJX kinematics on CPU may run 200-14,000x slower. Import jaxho "
                          "before running any JAX computation (or set the flag yourself; JAXHO_NO_XLA_FLAGS=1 "
                          "silences this).", RuntimeWarning, stacklevel=2)
        return "too late: JAX backend already initialised (import jaxho before using jax)"
    if not flag_accepted():
        return f"flag not accepted by jaxlib {_jaxlib_version()}; not set"
    os.environ["XLA_FLAGS"] = (flags + " " + FLAG).strip()
    return "set"


STATUS = apply()
