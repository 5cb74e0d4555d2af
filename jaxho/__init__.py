"""jaxho: dynamic bimanual human-to-robot handovers and human-to-robot pose mapping in JAX."""

from jaxho import _xla  # noqa: F401  (must run before JAX initialises its backend)

__version__ = "0.1.0"
