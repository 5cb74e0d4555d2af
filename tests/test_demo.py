"""README command 1 end to end: `jaxho demo` on its built-in default (a synthetic handover, the shipped LSTM).

The default run is what a new user sees first; CI runs only the test command, so this keeps the demo's whole
path (shipped checkpoint, the three policies of `sim.run_policies` in one closed loop, scoring, plot, JSON)
under test. No frame strip: that path needs a GL backend (see test_demo_scene.py for it with a stand-in).
"""

import json
import math

import numpy as np
import pytest

from jaxho import control, demo, sim


REPLAYED = {}  # what the demo handed to the MuJoCo replay (contacts only: no GL backend selected)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    replay = sim.replay

    def spy(q, hands, hand_times, ticks, box_width, **kw):
        REPLAYED.update(q=np.asarray(q), hands=np.asarray(hands), hand_times=np.asarray(hand_times))
        return replay(q, hands, hand_times, ticks, box_width, **kw)

    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("MUJOCO_GL", raising=False)
        mp.setattr(sim, "replay", spy)
        assert demo.main(["--out", str(out)]) == 0
    return out, json.loads((out / "handover_demo.json").read_text())


def test_replay_gets_the_observed_hands_only(result):
    """The MuJoCo replay gets the giver's hands of the observed samples (it holds the last one after the stop),
    not the zero padding of the synthetic batch past its length: no hand at the origin."""
    hands = REPLAYED["hands"]
    assert hands.ndim == 3 and hands.shape[1:] == (2, 3) and len(hands) == len(REPLAYED["hand_times"])
    assert np.all(np.linalg.norm(hands, axis=-1) > 0.1)
    assert len(hands) * (1 / 15) < REPLAYED["q"].shape[0] * 0.01  # the run goes on past the last sample


def test_writes_the_plot_and_the_results(result):
    out, res = result
    png = out / "handover_demo.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(sim.POLICIES) <= set(res)
    assert res["png"] == str(png) and res["total_wall_s"] > 0


@pytest.mark.parametrize("name", sim.POLICIES)
def test_every_policy_moves_finitely_within_the_joint_speed_limit(result, name):
    m = result[1][name]
    for key in ("pos_err_stop", "rot_err_stop", "peak_joint_velocity", "peak_jerk", "rms_jerk"):
        assert np.all(np.isfinite(m[key])), (name, key, m[key])
    assert m["peak_joint_velocity"] <= control.ControllerConfig().v_max * (1 + 1e-4)
    assert m["clear"], f"{name}: the grippers closed in on the box narrower than the box"


def test_oracle_and_ours_succeed_and_ours_is_not_later_than_waiting(result):
    res = result[1]
    cfg = sim.SimConfig()
    # the oracle knows the goal from the start: at the stop it is already there
    assert res["oracle"]["success"] and max(res["oracle"]["pos_err_stop"]) < cfg.pos_tol
    assert res["ours"]["success"], res["ours"]
    assert res["ours"]["time_to_ready"] <= cfg.success_window
    # the point of the predictor: ready no later than the robot that waits for the giver to stop
    saved = res["time_saved_vs_wait_s"]
    assert saved is not None and math.isfinite(saved) and saved >= 0.0
    assert saved == pytest.approx(res["wait-then-move"]["time_to_ready"] - res["ours"]["time_to_ready"])


def test_bad_arguments_are_refused_before_any_work(tmp_path, capsys):
    for argv, match in ((["--motion", "3"], "--motion picks a motion of --data"),
                        (["--model", str(tmp_path)], "--model: "),
                        (["--data", str(tmp_path / "missing.npz")], "--data: no such file"),
                        (["--data", str(tmp_path), "--sensor", "zed"], "--sensor picks the tracker model"),
                        (["--sensor", "kinect"], "invalid choice: 'kinect'"),
                        (["--data", str(tmp_path), "--seed", "3"], "--model and --seed pick"),
                        (["--seed", str(10**20)], "argument --seed"),
                        (["--out", __file__], "--out: ")):
        with pytest.raises(SystemExit) as e:
            demo.main(["--out", str(tmp_path), "--no-render"] + argv)
        assert e.value.code == 2 and match in capsys.readouterr().err
    from jaxho.shipped import CHECKPOINTS

    # a real-data predictor is no synthetic predictor: the message names --model, nothing compiled
    assert demo.main(["--model", str(CHECKPOINTS / "dynamic_handover_lstm"), "--out", str(tmp_path)]) == 2
    assert "--model" in capsys.readouterr().err


def test_results_json_is_strict_json(result):
    """handover_demo.json parses as strict JSON (no Infinity/NaN: a run that never got ready has null)."""
    out, res = result
    json.loads((out / "handover_demo.json").read_text(), parse_constant=lambda c: pytest.fail(f"JSON has {c}"))
    assert demo._json_safe({"a": [1.0, float("inf")], "b": float("nan"), "c": "x"}) == {"a": [1.0, None],
                                                                                          "b": None, "c": "x"}


def test_sensor_choices_are_the_sensor_presets():
    from jaxho.data import sensor

    assert demo.SENSORS == sensor.PRESETS
