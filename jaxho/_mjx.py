"""``mujoco.mjx``, imported without its notices about the optional Warp backend.

Importing ``mujoco.mjx`` without NVIDIA Warp installed prints ``Failed to import warp: ...`` and
``Failed to import mujoco_warp: ...`` to stdout. jaxho uses only the JAX implementation, so those two lines are
dropped; anything else the import prints is passed through.
"""

from __future__ import annotations

import contextlib
import io
import sys

_buf = io.StringIO()
with contextlib.redirect_stdout(_buf):
    from mujoco import mjx  # noqa: E402
for _line in _buf.getvalue().splitlines():
    if not (_line.startswith("Failed to import warp") or _line.startswith("Failed to import mujoco_warp")):
        print(_line, file=sys.stdout)
del _buf

__all__ = ["mjx"]
