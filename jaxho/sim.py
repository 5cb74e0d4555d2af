"""Closed-loop handover simulation: controller + Nextage + giver, metrics, and the two baselines.

* :func:`simulate` runs the controller's closed loop (one ``lax.scan``) on a recorded or synthetic landmark
  sequence and returns per-tick joint commands and gripper poses; :func:`metrics` scores one run against the
  ground-truth grasp poses (vmappable, so a thousand handovers are one call).
* Baselines: ``wait`` (no prediction: the robot starts when the giver has stopped, toward the pose computed
  from the last observation) and ``oracle`` (knows the final handover pose from the start of the motion).
* :func:`scene` builds a MuJoCo scene (Nextage, table, box, the giver's hands as mocap bodies) and
  :func:`replay` plays a run in it with MuJoCo's C library, counting robot-box contacts before the grasp, and
  optionally renders frames.

Grasp points: the box is held by the giver's hands; the robot's grippers should reach the D_a goal (hand
midpoint plus the approach offset toward the robot), with yaw β and distance s = box width + offset, i.e. the
per-arm poses of :func:`jaxho.bimanual.per_arm` of those absolute/relative targets. A handover succeeds when
both grippers are within 3 cm and 10° of their grasp points, and stay there, no later than ``success_window``
after the giver stops (``time_to_ready`` says when; negative = before the stop).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxho import bimanual, control, quat
from jaxho._checks import is_concrete, is_number
from jaxho.data import sensor, targets as tg

Array = jnp.ndarray


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Scoring settings: success tolerances, when success is checked, and the simulated tail after the stop."""

    pos_tol: float = 0.03
    rot_tol: float = float(np.deg2rad(10.0))
    success_window: float = 2.0
    tail: float = 2.5
    near_box: float = 0.10
    wait_tau: float = 1.5


def constant_model(y: Array) -> control.StreamingModel:
    """A streaming 'predictor' that always outputs ``y`` (84,): the oracle baseline (with the true target)."""
    return control.StreamingModel(params=y, carry0=jnp.zeros((), y.dtype), step_fn=lambda p, c, x: (c, p))


def with_constant(base: control.StreamingModel) -> control.StreamingModel:
    """Wrap a model so that it can also act as a constant one: params = (base params, y (84,), use_constant).

    Lets the predictor and the two baselines share one compiled closed loop (vmap over the three runs)."""

    def step(p, c, x):
        base_p, y_const, use_const = p
        c, y = base.step_fn(base_p, c, x)
        return c, jnp.where(use_const, y_const, y)

    return control.StreamingModel(params=None, carry0=base.carry0, step_fn=step)


def grasp_poses(ctrl: control.Controller, q0: Array, y84_true: Array) -> Array:
    """Per-arm grasp poses (2, 7) for the true D_a target (84,), in the controller's gripper convention."""
    q_grip, rel_quat, _, _ = ctrl.reference(q0)
    a = tg.decode_absolute(y84_true)
    aq = quat.mul(quat.from_yaw(a.beta), q_grip)
    rp = quat.rotate(quat.from_yaw(a.beta), jnp.stack([jnp.zeros_like(a.s), -a.s, jnp.zeros_like(a.s)]))
    return jnp.stack(bimanual.per_arm(a.dmp.goal, aq, rp, rel_quat))


def simulate(ctrl: control.Controller, q0: Array, landmarks: Array, length: Array, R: Array, t: Array,
             duration: float) -> dict:
    """The controller's closed loop over one handover (see :meth:`Controller.run`)."""
    return ctrl.run(q0, landmarks, length, R, t, duration)


#: Fewest ticks :func:`metrics` can score: the joint jerk is a third difference of q.
_MIN_TICKS = 4


def metrics(cfg: SimConfig, out: dict, grasp: Array, t_stop: Array, box_width: Array, dt: float) -> dict:
    """Scores of one run (vmappable): out from :func:`simulate`, grasp (2, 7), t_stop (), box_width ().

    Returns pos_err (2,) and rot_err (2,) at the stop, success (bool), t_ready − t_stop (s; +inf if never),
    clear (whenever the grippers' midpoint came within ``near_box`` of the grasp midpoint before ready, they
    were wider apart than the box), peak joint velocity (rad/s), peak and RMS
    joint jerk (rad/s³), number of switches. A run needs n >= 4 ticks (the jerk is a third difference of q);
    fewer → ValueError (shapes are static, so this holds under vmap and jit too).
    """
    for k in ("ee", "t", "q", "n_switches"):
        if jnp.ndim(out[k]) < 1 or jnp.shape(out[k])[0] < _MIN_TICKS:
            raise ValueError(f"out[{k!r}] must have at least {_MIN_TICKS} ticks (the jerk is a third difference), "
                             f"got shape {jnp.shape(out[k])}")
    ee = out["ee"]  # (n, 2, 7)
    t = out["t"]
    pe = jnp.linalg.norm(ee[..., :3] - grasp[:, :3], axis=-1)  # (n, 2)
    re = quat.angle_between(ee[..., 3:], grasp[:, 3:])
    ok = jnp.all((pe < cfg.pos_tol) & (re < cfg.rot_tol), axis=-1)  # (n,)
    # ready: from the first tick after which the grippers stay within tolerance
    stays = jnp.flip(jnp.cumprod(jnp.flip(ok).astype(jnp.int32))).astype(bool)  # ok from here to the end
    t_ready = jnp.min(jnp.where(stays, t, jnp.inf))
    # the first tick at or after the stop; half a tick of slack, as float32 ticks k·dt fall just short of it
    k_stop = jnp.clip(jnp.searchsorted(t, t_stop - 0.5 * dt), 0, t.shape[0] - 1)
    width = jnp.linalg.norm(ee[:, 0, :3] - ee[:, 1, :3], axis=-1)
    mid = 0.5 * (ee[:, 0, :3] + ee[:, 1, :3])
    near = jnp.linalg.norm(mid - 0.5 * (grasp[0, :3] + grasp[1, :3]), axis=-1) < cfg.near_box
    clear = jnp.all(jnp.where((t < t_ready) & near, width > box_width, True))
    q = out["q"]
    qd = jnp.diff(q, axis=0) / dt
    jerk = jnp.diff(q, 3, axis=0) / dt**3
    return {
        "pos_err_stop": pe[k_stop], "rot_err_stop": re[k_stop], "success": t_ready - t_stop <= cfg.success_window,
        "time_to_ready": t_ready - t_stop, "clear": clear, "peak_joint_velocity": jnp.max(jnp.abs(qd)),
        "peak_jerk": jnp.max(jnp.abs(jerk)), "rms_jerk": jnp.sqrt(jnp.mean(jerk**2)),
        "n_switches": out["n_switches"][-1],
    }


def last_observation(landmarks: Array, length: Array) -> Array:
    """The last sample of ``landmarks`` (L, 12) before ``length`` with every entry finite (a dropout at the end
    is skipped, as the controller's gate skips it); the sample at ``length − 1`` if none is. → (12,)"""
    k = control.last_finite(landmarks, length)
    return landmarks[jnp.where(k >= 0, k, jnp.maximum(length - 1, 0))]


def wait_inputs(landmarks: Array, length: Array, R: Array, t: Array, tcfg: tg.TargetConfig, tau: float):
    """The wait-then-move baseline's target: D_a from the last observed hands (robot frame, the last finite
    sample: :func:`last_observation`), duration ``tau``."""
    from jaxho.data.synthetic import to_robot_frame

    last = last_observation(landmarks, length)
    c = to_robot_frame(last.reshape(4, 3), R, t)
    hands = jnp.stack([c[1], c[3]])  # (left, right) hand points
    return tg.absolute_targets(tcfg, hands[None], jnp.asarray([tau], hands.dtype))[0]


def wait_landmarks(landmarks: Array, length: Array) -> Array:
    """Landmarks as the wait baseline's gate sees them: the giver appears only at the final sample, so the
    controller starts then. Samples before the last are NaN (held out); from the last one on, the last
    observation (:func:`last_observation`: a dropout at the end does not blind the baseline)."""
    L = landmarks.shape[0]
    i = jnp.arange(L)[:, None]
    last = last_observation(landmarks, length)
    return jnp.where(i < length - 1, jnp.nan, last)


def rest_tail(key: Array, sensor_cfg, final_clean: Array, n_samples: int, decimation: int = 2) -> Array:
    """What the tracker reports after the stop while the giver stands still: ``n_samples`` camera-frame samples
    (n_samples, 12) of the resting pose ``final_clean`` (12,) (noise-free camera-frame landmarks of the last
    sample, :data:`jaxho.data.sensor.LANDMARK_ORDER`), tracked under ``sensor_cfg`` at its rate and every
    ``decimation``-th frame kept (2: 30 → 15 Hz). The tracker's noise, glitches and dropouts as during the motion;
    no empty first frames (the tracker is already running). The elbows follow from wrist and hand
    (hand = wrist + HAND_RATIO · (wrist − elbow)). Pure and jittable (``sensor_cfg``, ``n_samples`` static)."""
    for name, v in (("n_samples", n_samples), ("decimation", decimation)):
        if not (is_number(v, integer=True) and v >= 1):
            raise ValueError(f"{name} must be an int >= 1, got {v!r}")
    if jnp.shape(final_clean) != (12,):
        raise ValueError(f"final_clean must have shape (12,), got {jnp.shape(final_clean)}")
    n_samples, decimation = int(n_samples), int(decimation)
    pts = jnp.asarray(final_clean).reshape(2, 2, 3)  # (arm, wrist/hand, 3)
    wrists, hands = pts[:, 0], pts[:, 1]
    elbows = wrists - (hands - wrists) / sensor.HAND_RATIO
    n_frames = max(2, n_samples * decimation)
    cfg = dataclasses.replace(sensor_cfg, empty_start_max=0)
    obs = sensor.observe(key, cfg, jnp.broadcast_to(wrists, (n_frames, 2, 3)),
                         jnp.broadcast_to(elbows, (n_frames, 2, 3)))
    return obs.landmarks[::decimation][:n_samples]


def with_tail(landmarks: Array, length: Array, tail: Array) -> tuple[Array, Array]:
    """``landmarks`` (L, 12) whose samples from ``length`` on are ``tail`` (n, 12): the extended sequence
    (L + n, 12) and its length ``length + n``."""
    if jnp.ndim(landmarks) != 2 or jnp.ndim(tail) != 2 or jnp.shape(tail)[1] != jnp.shape(landmarks)[1]:
        raise ValueError(f"landmarks (L, d) and tail (n, d) must be 2-d of one width, got {jnp.shape(landmarks)} "
                         f"and {jnp.shape(tail)}")
    L, n = landmarks.shape[0], tail.shape[0]
    if n == 0:
        return landmarks, length
    idx = jnp.arange(L + n)
    ext = jnp.concatenate([landmarks, jnp.zeros((n, landmarks.shape[1]), landmarks.dtype)])
    in_tail = ((idx >= length) & (idx < length + n))[:, None]
    return jnp.where(in_tail, tail[jnp.clip(idx - length, 0, n - 1)], ext), length + n


POLICIES = ("ours", "wait-then-move", "oracle")


def run_policies(ctrl: control.Controller, q0: Array, landmarks: Array, length: Array, R: Array, t: Array,
                 duration: float, model_params, y_wait: Array, y_true: Array, hold=False,
                 tail: Optional[Array] = None) -> dict:
    """One handover run the three ways of :data:`POLICIES` in one vmap: :meth:`Controller.run`'s outputs with a
    leading axis of 3. ``ctrl``'s model must be wrapped by :func:`with_constant` (``model_params``: its base
    model's). Ours: the predictor, gated; wait-then-move: starts at the giver's last sample toward ``y_wait``
    (gate open from its first sample); oracle: ``y_true`` from the start, gated, never settling (it keeps the true
    goal). ``hold`` (bool, may be traced): ours and the oracle keep seeing the giver at rest after the stop
    (wait-then-move needs only its one sample). ``tail`` (n, 12), e.g. :func:`rest_tail`: ours and the oracle
    see these samples after the stop (then, with ``hold``, the last finite one of them) instead of the last sample
    repeated; the stop time stays ``length``'s."""
    cfg = ctrl.cfg
    if is_concrete(length) and not 0 <= int(length) <= landmarks.shape[0]:
        raise ValueError(f"length must lie in [0, landmarks.shape[0] = {landmarks.shape[0]}], got {int(length)}")
    wait = wait_landmarks(landmarks, length)
    if tail is not None:
        if jnp.ndim(tail) != 2 or jnp.shape(tail)[1] != landmarks.shape[1]:
            raise ValueError(f"tail must have shape (n, {landmarks.shape[1]}), got {jnp.shape(tail)}")
        landmarks, seen = with_tail(landmarks, length, jnp.asarray(tail, landmarks.dtype))
        wait = jnp.concatenate([wait, jnp.broadcast_to(wait[-1], (tail.shape[0], wait.shape[1]))])
    else:
        seen = length
    lengths = jnp.stack([seen, jnp.asarray(length, jnp.asarray(seen).dtype), seen])
    seqs = jnp.stack([landmarks, wait, landmarks])
    consts = jnp.stack([jnp.zeros_like(y_true), y_wait, y_true])
    use = jnp.array([False, True, True])
    gates = jnp.array([cfg.speed_gate, -1.0, cfg.speed_gate])
    settles = jnp.array([True, True, False])
    holds = jnp.stack([jnp.asarray(hold), jnp.asarray(False), jnp.asarray(hold)])

    def one(seq, n, y, u, g, st, h):
        return ctrl.run(q0, seq, n, R, t, duration, speed_gate=g, model_params=(model_params, y, u), settle=st,
                        hold=h)

    return jax.vmap(one)(seqs, lengths, consts, use, gates, settles, holds)


# ------------------------------------------------------------------------------------------------ MuJoCo scene
def scene(box_size=(0.3, 0.2, 0.15)):
    """Nextage + table + a free-floating box welded to nothing (moved kinematically) + two mocap hands.

    Returns (MjModel, dict of ids). Built with MjSpec from the shipped ``nextage.xml`` (which has the table).
    """
    import mujoco

    from jaxho import robots

    spec = mujoco.MjSpec.from_file(robots.xml_path("nextage"))
    world = spec.worldbody
    hands = []
    for name in ("giver_left_hand", "giver_right_hand"):
        b = world.add_body(name=name, mocap=True, pos=[1.5, 0, 1.0])
        b.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.04, 0, 0], rgba=[0.9, 0.7, 0.6, 1], contype=0, conaffinity=0)
        hands.append(name)
    box = world.add_body(name="box", mocap=True, pos=[1.5, 0, 1.0])
    box.add_geom(name="box_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in box_size],
                 rgba=[0.8, 0.5, 0.2, 1], contype=2, conaffinity=2)
    m = spec.compile()
    ids = {"box": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "box"),
           "box_geom": mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "box_geom"),
           "hands": [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, h) for h in hands]}
    return m, ids


def replay(q: np.ndarray, hands: np.ndarray, hand_times: np.ndarray, ticks: np.ndarray, box_width: float,
           render_every: Optional[int] = None, size=(320, 240)):
    """Play joint commands q (n, nq) with the giver's hands (L, 2, 3) at hand_times (L,) in the MuJoCo scene.

    The box (width = hand distance) is carried between the hands. Returns (robot-box contact ticks (n,) bool,
    frames list): frames only when ``render_every`` is set and a GL backend is available.
    """
    import mujoco

    m, ids = scene((0.25, float(box_width), 0.15))
    d = mujoco.MjData(m)
    robot_geoms = set(np.nonzero(m.geom_bodyid > 0)[0]) - {ids["box_geom"]}
    contact = np.zeros(len(q), bool)
    frames = []
    renderer = None
    if render_every:
        try:
            renderer = mujoco.Renderer(m, size[1], size[0])
        except Exception:
            renderer = None
    mocap = {b: m.body_mocapid[b] for b in ids["hands"] + [ids["box"]]}
    for k, (qk, tk) in enumerate(zip(q, ticks)):
        i = int(np.clip(np.searchsorted(hand_times, tk, side="right") - 1, 0, len(hand_times) - 1))
        hl, hr = hands[i]
        d.qpos[: len(qk)] = qk
        d.mocap_pos[mocap[ids["hands"][0]]] = hl
        d.mocap_pos[mocap[ids["hands"][1]]] = hr
        mid = 0.5 * (hl + hr)
        dv = hr - hl
        yaw = np.arctan2(dv[1], dv[0]) - np.pi / 2
        d.mocap_pos[mocap[ids["box"]]] = mid
        d.mocap_quat[mocap[ids["box"]]] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        mujoco.mj_forward(m, d)
        for c in d.contact[: d.ncon]:
            pair = {int(c.geom1), int(c.geom2)}
            if ids["box_geom"] in pair and pair & robot_geoms and c.dist < 0:
                contact[k] = True
        if renderer is not None and k % render_every == 0:
            renderer.update_scene(d)
            frames.append(renderer.render().copy())
    return contact, frames


__all__ = ["SimConfig", "POLICIES", "constant_model", "grasp_poses", "simulate", "metrics", "wait_inputs",
           "wait_landmarks", "rest_tail", "with_tail", "run_policies", "scene", "replay", "with_constant"]
