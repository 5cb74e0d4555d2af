"""The real-motion placement used by `jaxho demo --data` and experiments/closed_loop_real.py."""

import numpy as np
import pytest

from jaxho import sim
from jaxho.data import real, targets as tg
from jaxho.data.synthetic import to_robot_frame
from jaxho.demo import real_scene


class _Oracle:
    """Stands in for a HandoverPredictor: always predicts the true handover point."""

    def __init__(self, point):
        self.point = np.asarray(point, np.float64)

    def predict_all(self, x):
        return np.repeat(self.point[None], len(x), 0)


def test_real_scene_places_the_handover_point_in_front_of_the_robot():
    rng = np.random.default_rng(0)
    L = 12
    start = np.array([3.0, -1.0, 1.0])
    point = np.array([1.2, 0.5, 1.1])
    path = start + np.linspace(0, 1, L)[:, None] * (point - start)  # the giver walks toward the point
    x = np.concatenate([path + rng.normal(0, 0.05, (L, 3)) for _ in range(4)], 1).astype(np.float32)
    task = real.HandoverTask(names=("m0",), inputs=(x,), targets=point[None], handover_frame=np.array([L - 1]),
                             giver_hand=np.array([15]), receiver_hand=np.array([8]))
    lm, R, t, y_seq, y_true, hands, bw = real_scene(task, 0, _Oracle(point), spot=[0.4, 0.1, 1.0])
    assert lm.shape == (L, 12) and y_seq.shape == (L, 84) and y_true.shape == (84,) and hands.shape == (L, 2, 3)
    # Eq. 1 with (R, t) maps the true point onto the reachable spot, and the giver approaches from +x
    c = to_robot_frame(np.concatenate([point] * 4)[None], R, t)[0].reshape(4, 3)
    np.testing.assert_allclose(c[0], [0.4, 0.1, 1.0], atol=1e-5)
    # the default spot is deterministic per motion and inside the synthetic handover region
    a, b = real_scene(task, 0, _Oracle(point))[1:3], real_scene(task, 0, _Oracle(point))[1:3]
    np.testing.assert_array_equal(a[1], b[1])
    c0 = to_robot_frame(lm[:1], R, t)[0].reshape(4, 3).mean(0)
    assert c0[0] > 1.0 and abs(c0[1] - 0.1) < 0.3
    # an oracle predictor gives the true D_a goal at every sample
    goal = slice(3, 6)
    np.testing.assert_allclose(y_seq[:, goal], np.repeat(y_true[None, goal], L, 0), atol=1e-5)
    assert bw > 0
    # the replay's box rides on the handing hand and its centre reaches the true point (the spot) at the end
    np.testing.assert_allclose(hands[-1].mean(0), [0.4, 0.1, 1.0], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(hands[:, 1] - hands[:, 0], axis=1), bw, rtol=1e-6)
    hand_robot = to_robot_frame(lm, R, t).reshape(L, 4, 3)[:, 3]
    moved = hands.mean(1) - hand_robot
    np.testing.assert_allclose(moved, np.repeat(moved[-1:], L, 0), atol=1e-5)  # carried rigidly
    # the plans' τ: wait-then-move's by default (causal), the motion's duration on request, a given value else
    tau_at = tg.absolute_layout(tg.TargetConfig().dmp.n_basis).slice("tau").start
    np.testing.assert_allclose(y_seq[:, tau_at], sim.SimConfig().wait_tau, rtol=1e-6)
    for tau, want in ((None, (L - 1) / 15.0), (0.8, 0.8)):
        y_seq, y_true = real_scene(task, 0, _Oracle(point), tau=tau)[3:5]
        np.testing.assert_allclose(np.append(y_seq[:, tau_at], y_true[tau_at]), want, rtol=1e-6)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="tau"):
            real_scene(task, 0, _Oracle(point), tau=bad)


def test_render_strip_with_a_stand_in_renderer(tmp_path, monkeypatch):
    """The frame-strip path of `jaxho demo` (needs a GL backend there) with a stand-in mujoco.Renderer."""
    import mujoco

    from jaxho import demo, robots

    calls = []

    class FakeRenderer:
        def __init__(self, model, height, width):
            self.shape = (height, width, 3)

        def update_scene(self, data):
            calls.append(float(data.qpos[3]))

        def render(self):
            return np.full(self.shape, 128, np.uint8)

    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setattr(mujoco, "Renderer", FakeRenderer)
    robot = robots.load("nextage")
    n = 12
    q = np.repeat(np.asarray(robot.q_home, np.float64)[None], n, 0)
    q[:, 3] += np.linspace(0, 0.3, n)  # the robot moves: each frame shows a new configuration
    out = {"q": q, "t": np.arange(n) * 0.01}
    hands = np.repeat(np.array([[[1.5, 0.15, 1.0], [1.5, -0.15, 1.0]]]), 3, 0)
    paths = demo._render(tmp_path, out, hands, 0.3)
    assert paths and (tmp_path / "handover_frames.png").is_file()
    assert len(calls) == 6 and calls == sorted(calls) and calls[0] < calls[-1]
