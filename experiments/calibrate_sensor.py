"""Measure the synthetic tracker (defaults and the ZED / NuiTrack presets) the way sensor_noise.md measures
the real ones, and print it next to the measured rows.

Jitter: 256 synthetic handovers at 30 Hz (tracker without glitches or dropouts), Savitzky–Golay residual by speed
class (`jaxho.data.tracker_stats`). Events: a still pair of arms tracked for 200,000 frames, glitch and dropout
share of frames, events per 1,000 frames and lengths, per arm (left, right = the handing hand of the real data).
Gate: the controller's speed gate input on the same still arms (what opens the gate at rest).

    python experiments/calibrate_sensor.py [--out experiments/results/calibrate_sensor.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import at_least, machine_info  # noqa: E402

from jaxho import control  # noqa: E402
from jaxho.data import sensor, synthetic, tracker_stats  # noqa: E402

# sensor_noise.md, cm 3-D, (low, high) over the giver's hand and wrist rows of each tracker.
MEASURED_JITTER = {
    "zed": {"still": (0.23, 0.26), "slow": (0.35, 0.35), "mid": (0.57, 0.60), "fast": (1.46, 1.54)},
    "nuitrack": {"still": (0.03, 0.06), "slow": (0.30, 0.35), "mid": (0.58, 0.90), "fast": (0.87, 1.01)},
}
MEASURED_EVENTS = {
    "zed": "glitches 1-6 frames: handing (right) hand 0.1 % of frames, 0.7 events / 1,000; other hand 0.6 %; no NaN",
    "nuitrack": "no glitches; dropouts (confidence 0) of the active arm 0.4-1.2 % of frames; a few empty first frames",
}
PRESETS = {"default": sensor.SensorConfig(), "zed": sensor.SensorConfig.zed(),
           "nuitrack": sensor.SensorConfig.nuitrack()}


def _camera(x, R, t):
    return synthetic.to_camera_frame(x.reshape(x.shape[0], 6), R, t).reshape(x.shape)


def jitter(cfg: sensor.SensorConfig, n: int, seed: int = 0) -> dict:
    quiet = dataclasses.replace(cfg, glitch_rate=0.0, dropout_rate=0.0, empty_start_max=0)
    scene = synthetic.SceneConfig(sensor=quiet)

    @jax.jit
    def run(key):
        k_scene, k_sensor = jax.random.split(key)
        sp = jax.vmap(lambda k: synthetic.scene_paths(k, scene))(jax.random.split(k_scene, n))
        w, e, h = (jax.vmap(_camera)(a, sp.R, sp.t) for a in (sp.wrists, sp.elbows, sp.hands))
        obs = jax.vmap(lambda k, w_, e_: sensor.observe(k, quiet, w_, e_))(jax.random.split(k_sensor, n), w, e)
        clean = jnp.stack([w[:, :, 0], h[:, :, 0], w[:, :, 1], h[:, :, 1]], axis=2)
        return clean, obs.landmarks.reshape(clean.shape)

    clean, tracked = (np.asarray(a) for a in run(jax.random.key(seed)))
    table = tracker_stats.jitter_by_speed(clean, tracked, cfg.rate_hz)
    return {c: dict(zip(sensor.LANDMARK_ORDER, v)) for c, v in table.items()}


def _still(cfg: sensor.SensorConfig, n_frames: int, seed: int):
    w = jnp.broadcast_to(jnp.array([[-0.15, 0.1, 1.5], [0.15, 0.1, 1.5]]), (n_frames, 2, 3))
    return jax.jit(lambda k: sensor.observe(k, cfg, w, w + jnp.array([0.0, 0.05, 0.26])))(jax.random.key(seed))


def events(cfg: sensor.SensorConfig, n_frames: int, seed: int = 1) -> dict:
    obs = _still(cfg, n_frames, seed)
    lm = np.asarray(obs.landmarks).reshape(n_frames, 2, 2, 3)
    nan = np.isnan(lm).any(axis=(-1, -2))
    glitch = np.asarray(obs.glitch)
    return {arm: {"glitch": tracker_stats.event_stats(glitch[:, a]), "nan": tracker_stats.event_stats(nan[:, a])}
            for a, arm in enumerate(("left", "right"))}


def rest_gate_speed(cfg: sensor.SensorConfig, n_frames: int, seed: int = 2) -> dict:
    """The controller's gate speed (``tracker_stats.gate_speed``) on still arms tracked without events at 15 Hz:
    what the gate sees at rest, and the gate ``tracker_stats.suggest_speed_gate`` picks from it."""
    c = control.ControllerConfig()
    quiet = dataclasses.replace(cfg, glitch_rate=0.0, dropout_rate=0.0, empty_start_max=0)
    lm = np.asarray(_still(quiet, n_frames, seed).landmarks)[::round(quiet.rate_hz * c.sensor_dt)]
    speed = tracker_stats.gate_speed(lm, c.speed_smoothing, c.sensor_dt)
    q = {f"p{p}": float(np.quantile(speed, p / 100)) for p in (50, 90, 99, 99.9)}
    return {**q, "share_above_default_gate": float((speed > c.speed_gate).mean()), "default_gate": c.speed_gate,
            "suggested_gate": tracker_stats.suggest_speed_gate(lm, c.speed_smoothing, c.sensor_dt)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--motions", type=at_least(1), default=256)
    ap.add_argument("--frames", type=at_least(100), default=200_000)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "calibrate_sensor.json"))
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    result = {"machine": machine_info(), "measured_jitter_cm": MEASURED_JITTER, "measured_events": MEASURED_EVENTS,
              "presets": {}}
    for name, cfg in PRESETS.items():
        print(f"[{time.perf_counter() - t0:5.1f} s] {name}: jitter ...", flush=True)
        jit_table = jitter(cfg, args.motions)
        print(f"[{time.perf_counter() - t0:5.1f} s] {name}: events ...", flush=True)
        ev = events(cfg, args.frames)
        gate = rest_gate_speed(cfg, args.frames)
        result["presets"][name] = {"config": dataclasses.asdict(cfg), "jitter_cm": jit_table, "events": ev,
                                   "rest_gate_speed_m_s": gate}
        print(f"  {name}: 3-D jitter (cm), left wrist / left hand / right wrist / right hand")
        for c, row in jit_table.items():
            ref = MEASURED_JITTER.get(name, {}).get(c)
            vals = " ".join("   -  " if v is None else f"{v:6.3f}" for v in row.values())
            print(f"    {c:5s} {vals}" + (f"   measured {ref[0]:.2f}-{ref[1]:.2f}" if ref else ""))
        for arm, st in ev.items():
            g, m = st["glitch"], st["nan"]
            print(f"    {arm:5s} arm: glitches {g['percent_frames']:.3f} % of frames, {g['events_per_1000']:.2f} "
                  f"/ 1,000, length {g['min_length']:.0f}-{g['max_length']:.0f} (mean {g['mean_length']:.2f}); "
                  f"NaN {m['percent_frames']:.3f} % of frames")
        print(f"    gate speed at rest (m/s): median {gate['p50']:.4f}, p99 {gate['p99']:.4f}, p99.9 {gate['p99.9']:.4f}; "
              f"{gate['share_above_default_gate']:.1%} of rest samples above the default gate "
              f"({gate['default_gate']} m/s); suggested gate {gate['suggested_gate']:.3f} m/s")
        if name in MEASURED_EVENTS:
            print(f"    measured: {MEASURED_EVENTS[name]}")
    result["wall_s"] = time.perf_counter() - t0
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out} ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
