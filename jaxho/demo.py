"""``jaxho demo``: one simulated bimanual handover, end to end.

A synthetic giver (built-in seed) walks toward the Nextage holding a box; the shipped absolute/relative LSTM
(``checkpoints/synthetic_absrel_lstm``) predicts the receiving trajectory after every 15 Hz sample; the
controller switches its DMPs at every prediction and drives both arms through the dual-arm IK. The same motion
is also run with the two baselines (wait-then-move, oracle). After the giver stops, the tracker goes on reporting
the resting giver (:func:`jaxho.sim.rest_tail`), and the speed gate, once closed on the resting hands, re-opens
only above the tracker's rest noise (``ControllerConfig.speed_reopen`` from
:func:`jaxho.data.tracker_stats.suggest_speed_gate`; ``--sensor`` picks the tracker model). Prints the metrics, writes a Fig. 5-style PNG and,
where a GL backend exists (``MUJOCO_GL=egl`` or ``osmesa``), a strip of rendered frames.

``--data PATH --motion N`` replays a real giver motion of the dynamic-handover dataset instead: the scene is
moved rigidly so the true handover point lies in the robot's workspace, the goal comes from the real-data
predictor (``checkpoints/dynamic_handover_lstm``), β and s from defaults.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from jaxho._checks import ensure_out_dir, seed_arg, tracked_ok
from jaxho.shipped import CHECKPOINTS

CKPT = CHECKPOINTS
#: jaxho.data.sensor.PRESETS, repeated so that ``--help`` does not import JAX (a test keeps the two equal)
SENSORS = ("default", "zed", "nuitrack")


def _models(path):
    import jax.numpy as jnp

    from jaxho.synthetic_predictor import load_synthetic_predictor

    pred = load_synthetic_predictor(path)
    return pred, pred.streaming_model(), jnp


def precomputed_model(y_seq):
    """A StreamingModel replaying precomputed predictions y_seq (L, 84), one per sample."""
    import jax.numpy as jnp

    from jaxho import control

    def step(p, c, x):
        return c + 1, p[jnp.clip(c, 0, p.shape[0] - 1)]

    return control.StreamingModel(params=jnp.asarray(y_seq), carry0=jnp.zeros((), jnp.int32), step_fn=step)


def real_motion(data_path: str, motion: int, predictor_path: Path):
    """A real giver motion placed in front of the robot: (landmarks (L, 12) 'camera' frame, R, t, y84 per sample,
    true y84, hands (L, 2, 3) robot frame, box width)."""
    from jaxho import predict
    from jaxho.data import real

    task = real.load_task(data_path)
    if not 0 <= motion < len(task.targets):
        raise ValueError(f"motion (--motion) must be in [0, {len(task.targets)}), got {motion}")
    return real_scene(task, motion, predict.load_predictor(predictor_path))


def real_scene(task, motion: int, predictor, spot=None, tau: float | None = 1.5):
    """:func:`real_motion` for motion ``motion`` of a loaded :class:`jaxho.data.real.HandoverTask`, with the goals
    from ``predictor`` (a :class:`jaxho.predict.HandoverPredictor`) after every sample.

    The motion is moved rigidly (a yaw and a shift) so that the giver comes from +x and the true handover point
    lands on ``spot`` (robot frame, (3,)); by default a spot drawn for this motion index (deterministic) from the
    synthetic scenes' handover region, so the robot has to move from its home pose. ``tau``: the plans' τ (s)
    for the predicted and the true goal, since the real-data predictors give only the goal; by default the
    wait-then-move baseline's (:attr:`jaxho.sim.SimConfig.wait_tau`). None: the motion's duration up to the
    handover (at least 0.5 s), which a causal controller cannot know; long motions then converge late
    (BENCHMARKS.md, "Real giver motions").
    """
    import jax.numpy as jnp

    from jaxho.data import targets as tg
    from jaxho.data.sensor import hold_last_valid
    from jaxho.data.synthetic import SceneConfig

    if spot is None:
        sc, rng = SceneConfig(), np.random.default_rng(motion)
        spot = np.array([rng.uniform(*sc.goal_x), rng.uniform(*sc.goal_y), rng.uniform(*sc.goal_z)])
    spot = np.asarray(spot, np.float64)
    if spot.shape != (3,) or not np.all(np.isfinite(spot)):
        raise ValueError(f"spot must be a finite (3,) position, got {spot!r}")

    x = np.asarray(task.inputs[motion], np.float64)  # (L, 12) world frame, keypoints 7, 8, 14, 15
    point = np.asarray(task.targets[motion], np.float64)
    # rigid placement: the giver comes from +x toward the robot, handover point at a reachable spot
    start = x[0].reshape(4, 3).mean(0)
    d = start[:2] - point[:2]
    yaw = np.arctan2(d[1], d[0])
    c, s = np.cos(-yaw), np.sin(-yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    to_robot = lambda p: (p - point) @ Rz.T + spot  # world -> robot frame
    # Eq. 1 with the dataset's world frame as the 'camera' frame: c = Rᵀ l − Rᵀ t  <=>  R = Rzᵀ, t = point − Rzᵀ spot
    R = Rz.T
    t = point - Rz.T @ spot
    preds = predictor.predict_all(x)  # (L, 3) world frame, after every sample
    tcfg = tg.TargetConfig()
    half = 0.5 * 0.3  # default box half-width: s = 0.3 + offset
    L = len(x)
    hands_pred = np.stack([to_robot(preds) + [0, -half, 0], to_robot(preds) + [0, half, 0]], 1)  # (left, right)
    if tau is not None and not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be a positive number of seconds, got {tau!r}")
    tau = np.full(L, max(0.5, (L - 1) / 15.0) if tau is None else float(tau))
    true_hands = np.stack([to_robot(point) + [0, -half, 0], to_robot(point) + [0, half, 0]])
    # one compiled call for the L predicted targets and the true one (op-by-op dispatch is ~10x slower here)
    y_all = np.asarray(tg.absolute_targets(
        tcfg, jnp.asarray(np.concatenate([hands_pred, true_hands[None]])), jnp.asarray(np.append(tau, tau[0]))))
    y_seq, y_true = y_all[:-1], y_all[-1]
    # the replay's box: one-handed real givers hand over with keypoint 15, so the box rides rigidly on that hand
    # and reaches the handover point at the handover frame (between the two hands it lay ~0.5 m off the point and
    # the robot never touched it); the replay's "hands" are the box's two sides, as the robot grasps them
    hand = x.reshape(L, 4, 3)[:, 3]
    hand = np.where(tracked_ok(hand, np)[:, None], hand, np.nan)  # the predictors' gate: NaN and beyond MAX_COORD
    hand = np.asarray(hold_last_valid(hand), np.float64)  # dropouts hold the last tracked sample (the first before)
    if np.all(np.isfinite(hand)):
        centre = to_robot(hand + (point - hand[-1]))
    else:  # the hand was never tracked
        centre = np.repeat(to_robot(point)[None], L, 0)
    hands = np.stack([centre + [0, -half, 0], centre + [0, half, 0]], 1)  # (L, 2, 3): the robot's left, right
    return x, R, t, y_seq, y_true, hands, 2 * half


def run(seed: int = 7, data: str | None = None, motion: int = 0, model_path: Path = CKPT / "synthetic_absrel_lstm",
        out_dir: Path = Path("."), render: bool = True, sensor: str = "default") -> dict:
    import jax
    import jax.numpy as jnp

    from jaxho import control, robots, sim
    from jaxho.data import sensor as sensor_model, synthetic, targets as tg
    from jaxho.data.tracker_stats import suggest_speed_gate

    t_start = time.perf_counter()
    if data is None:  # the predictor first: a bad checkpoint is refused before any other work
        try:
            _, model, _ = _models(model_path)
        except ValueError as e:
            raise ValueError(f"--model {model_path}: {e}") from e
    robot = robots.load("nextage")
    q0 = jnp.asarray(robot.q_home)
    scfg = sim.SimConfig()
    # the app owns the jit boundary: every set-up and scoring call below is one compiled call, not op-by-op
    # dispatch (eagerly, generate + targets + grasp + metrics took ~30 s of the demo on a 2-core CPU; generate and
    # the targets jit themselves)
    if data is None:
        scene = synthetic.SceneConfig(sensor=sensor_model.preset(sensor))
        ds = synthetic.generate(jax.random.PRNGKey(seed), scene, 1)
        lm, L, R, t = ds.landmarks[0], ds.lengths[0], ds.R[0], ds.t[0]
        tau = (ds.lengths - 1) / ds.rate_hz
        y_true = tg.absolute_targets(tg.TargetConfig(), ds.final_hands, tau)[0]
        hands = np.asarray(ds.clean[0]).reshape(-1, 4, 3)[: int(L), [1, 3]]  # past the stop clean is 0-padded;
        # the replay holds the last sample instead
        box_width = float(ds.box_width[0])
        source = (f"synthetic motion (seed {seed}" + ("" if sensor == "default" else f", {sensor} tracker")
                  + f"), predictor {model_path}")
    else:
        x, R, t, y_seq, y_true, hands, box_width = real_motion(data, motion, CKPT / "dynamic_handover_lstm")
        lm, L = jnp.asarray(x), jnp.asarray(len(x))
        R, t, y_true = jnp.asarray(R), jnp.asarray(t), jnp.asarray(y_true)
        model = precomputed_model(y_seq)
        source = f"real motion {motion} of {data}, predictor {CKPT / 'dynamic_handover_lstm'}"
    n_samples = int(L)
    t_stop = (n_samples - 1) / 15.0
    duration = t_stop + scfg.tail
    tail, reopen = None, control.ControllerConfig().speed_reopen
    if data is None:
        # after the stop the tracker goes on reporting the resting giver (samples for the simulated time, rounded
        # up to whole seconds); once closed on the resting hands, the gate re-opens only above the tracker's rest
        # noise
        final_cam = synthetic.to_camera_frame(ds.clean[0, n_samples - 1], R, t)
        rest = jax.jit(sim.rest_tail, static_argnums=(1, 3))
        tail = rest(jax.random.PRNGKey(seed + 1), scene.sensor, final_cam, int(np.ceil(duration)) * 15 + 1)
        quiet = dataclasses.replace(scene.sensor, glitch_rate=0.0, dropout_rate=0.0)
        reopen = suggest_speed_gate(np.asarray(rest(jax.random.PRNGKey(seed + 2), quiet, final_cam, 900)))
    ccfg = control.ControllerConfig(speed_reopen=reopen)
    tcfg = tg.TargetConfig()
    names = sim.POLICIES
    ctrl = control.Controller(robot, sim.with_constant(model), ccfg)
    y_wait = jax.jit(sim.wait_inputs, static_argnums=(4, 5))(lm, L, R, t, tcfg, scfg.wait_tau)
    print(f"jaxho demo: {source}, {n_samples} samples at 15 Hz, control at {1 / ccfg.control_dt:.0f} Hz; "
          f"speed gate {ccfg.speed_gate:.3f} m/s (re-opening above "
          f"{max(ccfg.speed_gate, ccfg.speed_reopen):.3f}{', the tracker at rest' if data is None else ''}); "
          f"ours, wait-then-move and oracle in one vmapped closed loop (compiling ...)", flush=True)
    t0 = time.perf_counter()

    @jax.jit
    def closed_loop(lm, L, R, t, y_wait, y_true, tail):
        # a synthetic giver rests after the stop, still seen by the tracker (sim.rest_tail, then the last of those
        # samples held); a real motion ends at the handover frame, with the hands still moving
        out = sim.run_policies(ctrl, q0, lm, L, R, t, duration, model.params, y_wait, y_true, hold=data is None,
                               tail=tail)
        out.pop("final")
        return out

    outs_b = jax.block_until_ready(closed_loop(lm, L, R, t, y_wait, y_true, tail))
    wall = time.perf_counter() - t0
    grasp = jax.jit(lambda q, y: sim.grasp_poses(ctrl, q, y))(q0, y_true)
    score = jax.jit(lambda out, g, ts, bw: sim.metrics(scfg, out, g, ts, bw, ccfg.control_dt))
    results, outs = {"closed_loop_wall_s_incl_compile": wall}, {}
    for b, name in enumerate(names):
        out = jax.tree_util.tree_map(lambda a: a[b], outs_b)
        m = {k: np.asarray(v).tolist() for k, v in score(out, grasp, t_stop, box_width).items()}
        results[name], outs[name] = m, out
        print(f"  {name:15s} success={m['success']} pos_err@stop={np.round(m['pos_err_stop'], 3)} m "
              f"rot_err@stop={np.round(np.rad2deg(m['rot_err_stop']), 1)} deg ready={m['time_to_ready']:+.2f} s "
              f"after stop, switches={m['n_switches']}, peak |q̇|={m['peak_joint_velocity']:.2f} rad/s", flush=True)
    print(f"  closed loops: {wall:.1f} s including compilation")
    saved = results["wait-then-move"]["time_to_ready"] - results["ours"]["time_to_ready"]
    results["time_saved_vs_wait_s"] = saved if np.isfinite(saved) else None
    print("  time saved against wait-then-move: " + (f"{saved:.2f} s" if np.isfinite(saved) else "n/a (a run never got ready)"))
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / "handover_demo.png"
    _plot(png, outs, y_true, t_stop)
    results["png"] = str(png)
    print(f"  wrote {png}")
    if render:
        results["frames"] = _render(out_dir, outs["ours"], hands, box_width)
    results["total_wall_s"] = time.perf_counter() - t_start
    (out_dir / "handover_demo.json").write_text(json.dumps(_json_safe(results), indent=1, default=str, allow_nan=False))
    print(f"  wrote {out_dir / 'handover_demo.json'} (metrics; angles in radians)")
    return results


def _json_safe(x):
    """``x`` with every non-finite float as None (JSON has no Infinity: "never got ready" is null)."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _plot(path, outs, y_true, t_stop):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxho.data import targets as tg

    goal = np.asarray(tg.decode_absolute(y_true).dmp.goal)
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    styles = {"ours": ("k", "-"), "wait-then-move": ("tab:red", "-."), "oracle": ("tab:green", ":")}
    for name, out in outs.items():
        t = np.asarray(out["t"])
        ee = np.asarray(out["ee"])
        mid = 0.5 * (ee[:, 0, :3] + ee[:, 1, :3])
        c, ls = styles[name]
        for d in range(3):
            axes[d].plot(t, mid[:, d], ls, color=c, lw=1.8 if name == "ours" else 1.2, label=f"{name} (executed)")
            if name == "ours":
                axes[d].plot(t, np.asarray(out["abs_pos"])[:, d], "--", color="0.5", lw=0.8, label="planned (DMP)")
    for d, nm in enumerate("xyz"):
        axes[d].axhline(goal[d], color="b", ls=":", lw=1, label="ground-truth goal")
        axes[d].axvline(t_stop, color="0.7", lw=0.8)
        axes[d].set_ylabel(f"{nm} [m]")
    axes[0].legend(fontsize=7, loc="best")
    axes[0].set_title("Absolute gripper position (giver stops at the grey line)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _render(out_dir, out, hands, box_width):
    import os

    from jaxho import sim

    q = np.asarray(out["q"])
    ticks = np.asarray(out["t"])
    hand_times = np.arange(len(hands)) / 15.0
    if not os.environ.get("MUJOCO_GL"):
        print("  no GL backend selected (set MUJOCO_GL=egl or osmesa to render frames); contacts only")
        contact, _ = sim.replay(q, hands, hand_times, ticks, box_width)
        print(f"  MuJoCo replay: robot-box contact in {int(contact.sum())} of {len(contact)} ticks")
        return []
    try:
        contact, frames = sim.replay(q, hands, hand_times, ticks, box_width, render_every=max(1, len(q) // 6))
    except Exception as e:  # no usable GL context
        print(f"  rendering unavailable ({type(e).__name__}: {e}); skipped")
        return []
    print(f"  MuJoCo replay: robot-box contact in {int(contact.sum())} of {len(contact)} ticks")
    if not frames:
        print("  renderer could not start; no frames")
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    strip = np.concatenate(frames, axis=1)
    path = out_dir / "handover_frames.png"
    plt.imsave(path, strip)
    print(f"  wrote {path}")
    return [str(path)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="jaxho demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=seed_arg(2), default=None, help="synthetic motion seed (default 7)")
    ap.add_argument("--data", default=None, help="handovers_dev.npz or the dataset's whole_motions folder")
    ap.add_argument("--motion", type=int, default=0, help="motion index with --data")
    ap.add_argument("--model", default=None, help="synthetic abs/rel LSTM checkpoint (default: the shipped "
                    "synthetic_absrel_lstm); real motions (--data) are predicted by the shipped real-data LSTM")
    ap.add_argument("--out", default=".", help="output folder for the PNG/JSON")
    ap.add_argument("--no-render", action="store_true")
    ap.add_argument("--sensor", default="default", choices=SENSORS,
                    help="tracker model of the synthetic giver (jaxho.data.sensor.PRESETS)")
    args = ap.parse_args(argv)
    if args.data is not None and not Path(args.data).exists():
        ap.error(f"--data: no such file or folder: {args.data}")
    if args.data is not None and (args.model is not None or args.seed is not None):
        ap.error("--model and --seed pick the synthetic giver's predictor and motion: a real motion (--data) is "
                 "predicted by the shipped real-data LSTM")
    args.seed = 7 if args.seed is None else args.seed
    args.model = str(CKPT / "synthetic_absrel_lstm") if args.model is None else args.model
    if not (Path(args.model) / "config.json").is_file():
        ap.error(f"--model: {args.model} is not a model folder (config.json + parameters, see jaxho.checkpoint)")
    if args.data is not None and args.sensor != "default":
        ap.error("--sensor picks the tracker model of the synthetic giver: real motions (--data) bring their own")
    if args.data is None and args.motion != 0:
        ap.error("--motion picks a motion of --data: pass --data too (without it the giver is synthetic, see --seed)")
    try:
        out = ensure_out_dir(args.out)  # before the minutes of work, not after
    except ValueError as e:
        ap.error(str(e))
    try:
        res = run(args.seed, args.data, args.motion, Path(args.model), out, render=not args.no_render,
                  sensor=args.sensor)
    except ValueError as e:  # bad --data / --motion / --model content (CheckpointError is one)
        print(f"jaxho demo: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"jaxho demo: error: writing to --out {args.out}: {e}", file=sys.stderr)
        return 2
    print(f"done in {res['total_wall_s']:.1f} s")
    return 0
