"""Where the shipped checkpoints are: ``checkpoints/`` of a source checkout, or inside an installed wheel.

The repository keeps them in the top-level ``checkpoints/`` folder; ``pip install .`` copies that folder into
the package as ``jaxho/_checkpoints`` (see ``pyproject.toml``), so ``jaxho demo`` finds its model either way.
"""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def checkpoints_dir() -> Path:
    """The folder holding the shipped checkpoints (the installed copy first, then the source checkout's)."""
    for base in (_HERE / "_checkpoints", _HERE.parent / "checkpoints"):
        if base.is_dir():
            return base
    return _HERE.parent / "checkpoints"  # absent: loaders then raise a clear error naming this path


CHECKPOINTS = checkpoints_dir()

__all__ = ["CHECKPOINTS", "checkpoints_dir"]
