"""Shared test settings: small hypothesis budgets (JAX compile time dominates), data paths."""

import os
from pathlib import Path

import jaxho  # noqa: F401  (sets the fast XLA CPU flags before JAX initialises)
from hypothesis import HealthCheck, settings

settings.register_profile(
    "jaxho", max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "jaxho"))

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
