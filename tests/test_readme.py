"""The README's "Using the pieces" block runs as printed, and its results mean what its comments say."""

from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def _block() -> str:
    text = README.read_text()
    start = text.index("```python\n", text.index("## Using the pieces")) + len("```python\n")
    return text[start:text.index("```\n", start)]


def test_using_the_pieces_block_runs():
    ns: dict = {}
    exec(compile(_block(), str(README), "exec"), ns)  # noqa: S102  (our own README)
    assert ns["y"].shape == (301, 3) and ns["ys"].shape == (8, 101, 3)
    np.testing.assert_allclose(ns["y"][-1], ns["demo_xyz"][-1], atol=2e-3)  # converges to the demo's goal
    assert ns["poses"].shape == (2, 7) and bool(ns["info"].converged)
    assert ns["point"].shape == (3,) and np.all(np.isfinite(ns["point"]))
    robot, q_cmd = ns["robot"], np.asarray(ns["q_cmd"])
    assert q_cmd.shape == robot.q_home.shape and np.all(np.isfinite(q_cmd))
    assert np.all(q_cmd >= robot.q_low) and np.all(q_cmd <= robot.q_high)
