"""Shared test settings: small hypothesis budgets (JAX compile time dominates), data paths."""

import os
from pathlib import Path

# The suite's time is XLA compile time. LLVM at -O0 compiles the suite's programs ~1.5x faster on CPU (measured:
# test_dmp.py + test_control.py 498 -> 342 s on the 2-core VM) and they are small enough to run fast anyway; the
# values do not change beyond rounding. JAXHO_TEST_FULL_OPT=1 runs the suite at XLA's default optimisation.
if os.environ.get("JAXHO_TEST_FULL_OPT") != "1" and "xla_backend_optimization_level" not in os.environ.get(
        "XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import jaxho  # noqa: E402,F401  (sets the fast XLA CPU flags before JAX initialises)
from hypothesis import HealthCheck, settings  # noqa: E402

settings.register_profile(
    "jaxho", max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "jaxho"))

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
