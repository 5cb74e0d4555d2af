"""Speed guard for the XLA CPU flag (jaxho/_xla.py): one MJX forward kinematics must stay under 1 ms on CPU.

Without ``--xla_cpu_use_fusion_emitters=false`` (jax 0.10) one Nextage FK takes ~11 ms; with it ~0.06 ms. The
test fails if a later jax/XLA ignores, renames or rejects the flag and the slowdown returns. On a noisy shared
machine it takes the best of several medians of many calls, after compiling.
"""

from __future__ import annotations

import time

import jax
import numpy as np
import pytest

from jaxho import _xla, kinematics, robots

FK_BUDGET_S = 1e-3


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="CPU timing guard")
def test_one_fk_under_1ms_on_cpu():
    robot = robots.load("nextage")
    fk = jax.jit(lambda q: kinematics.ee_poses(robot, q))
    q = jax.device_put(np.asarray(robot.q_home, np.float32))
    fk(q).block_until_ready()  # compile
    medians = []
    for _ in range(5):
        ts = []
        for _ in range(100):
            t = time.perf_counter()
            fk(q).block_until_ready()
            ts.append(time.perf_counter() - t)
        medians.append(float(np.median(ts)))
        if medians[-1] < FK_BUDGET_S / 4:  # clearly fast: no need for more rounds
            break
    best = min(medians)
    assert best < FK_BUDGET_S, (
        f"one MJX forward kinematics takes {best * 1e3:.2f} ms (budget 1 ms); XLA flag status: {_xla.STATUS!r}, "
        "see jaxho/_xla.py"
    )
