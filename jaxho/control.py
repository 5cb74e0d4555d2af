"""The real-time handover controller (Sections III-C/E and IV-C of the handover paper).

One pure step function per control tick::

    (ControllerState, landmark sample (12,) | None, t) -> (ControllerState, joint command (nq,))

1. a new 15 Hz sample is taken into the robot frame (Eq. 1: c = Rᵀ l − Rᵀ t); NaN samples (tracker dropouts)
   are held out: the last good sample is used instead;
2. a speed gate on the (low-passed) hand speed starts publishing predictions above ``speed_gate`` (0.02 m/s)
   and stops below it (``speed_reopen``: once closed after the start, it re-opens only above that speed);
3. the streaming predictor turns every sample into D_a parameters (absolute position DMP, β, s);
4. every published prediction switches the running DMPs (Eqs. 8-9 and the positional formula): absolute
   position, absolute orientation (goal yaw(β) ∗ q_grip), relative position (goal (0, −s, 0) in the object's yaw
   frame); the relative orientation stays constant; once the hands rest (the gate closed after the start), each
   sample settles the goal on the observed hands instead (``ControllerConfig.settle``);
5. the DMPs are integrated to the next tick, the absolute/relative poses go through a warm-started dual-arm IK
   (re-seeded from q_home when it stalls in a local minimum), and the joint command respects position, velocity
   and acceleration limits. A non-finite IK result is never sent: the previous command is held.

The whole closed loop over a recorded landmark sequence is one jittable function (:func:`run`), so ``vmap``
runs a thousand handovers at once.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxho import bimanual, dmp, ik, kinematics, packing, quat
from jaxho._checks import check_field_types, check_finite, finite_at_least, inward, is_concrete, is_number, real_numpy, tracked_ok
from jaxho.data import targets as tg

Array = jnp.ndarray


def braking_speed(d: Array, a: float, dt: float) -> Array:
    """Largest speed toward a limit ``d`` ≥ 0 away from which ticks of ``dt`` can still stop exactly at it,
    the speed falling by at most ``a dt`` a tick (and to 0 at the limit): speeds v, v − a dt, …, r with
    0 < r ≤ a dt over m ticks cover dt (m r + a dt m (m − 1) / 2) = d, so m = ⌈(√(1 + 8 d / (a dt²)) − 1) / 2⌉
    and v = (m − 1) a dt + r. After a tick at this speed the next one's is exactly a dt lower; continuous in
    d; ≈ √(2 a d) far from the limit. d < 0 (beyond it) → 0."""
    d = jnp.maximum(d, 0.0)
    m = jnp.maximum(jnp.ceil(0.5 * (jnp.sqrt(1.0 + 8.0 * d / (a * dt * dt)) - 1.0)), 1.0)
    r = (d / dt - 0.5 * a * dt * m * (m - 1.0)) / m
    return (m - 1.0) * a * dt + r


def last_finite(landmarks: Array, length: Array) -> Array:
    """Index of the last sample of ``landmarks`` (L, 12) before ``length`` with every entry finite; −1 if none."""
    idx = jnp.arange(landmarks.shape[0])
    return jnp.max(jnp.where(jnp.all(jnp.isfinite(landmarks), -1) & (idx < length), idx, -1))


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Static controller settings.

    control_dt: control period (s); sensor_dt: landmark period (s, 15 Hz); speed_gate: publish threshold on the
    hand speed (m/s); speed_reopen: hysteresis (m/s): once the motion has started and the gate has closed, it
    opens again only above max(gate, speed_reopen) (0: at the gate itself; set it above a noisy tracker's
    speed at rest, :func:`jaxho.data.tracker_stats.suggest_speed_gate`, so that its noise cannot re-open a gate
    closed on resting hands); speed_smoothing: EMA factor of the hand positions used for the gate (0 = raw);
    ik_iters: warm-started IK iterations per tick; v_max (rad/s), a_max (rad/s²): joint limits;
    tau_range, s_range: clamps on predicted τ and s; goal_low/goal_high: workspace box for predicted goals;
    limit_margin: joint commands stay this far (rad) inside the joint limits (0: up to the limits). A limit can
    be a near-singular configuration (the Nextage's elbow range ends at the straight arm): a far goal stretches
    the arm onto it, and the warm-started tracker alone can stay there when the goal comes back within reach
    (``experiments/closed_loop_real.py --diagnose``; 0.15 rad frees those arms but shortens the reach; the
    re-seeding below frees them without).
    reseed_ticks: re-seeding of a stalled tracker (0: off). A tick stalls when the IK position residual
    (absolute or relative, after the tick's warm-started iterations) exceeds ``reseed_dist`` (m): the tracker is
    in a local minimum, typically a limit at a singular configuration. After ``reseed_ticks`` stalled ticks in a
    row a second IK iterate starts from q_home (arm joints) and is tracked alongside for up to ``reseed_search``
    ticks; once its residual is below ``reseed_dist`` and half the stalled one, the commands follow it (at the
    velocity and acceleration limits) until they are within ``reseed_tol`` (rad) of it, then tracking goes on
    from the command.
    settle: once the motion has started and the gate has closed (the giver's hands at rest), every sample
    switches the running plan to the end point of the observed hands (low-passed): the D_a goal, yaw β and
    distance s of :func:`jaxho.data.targets.handover_goal` ("separate": both arm goals), keeping the last
    prediction's shape (weights, τ). When the hands stop, where they are is better than any prediction of it;
    when they move again the gate reopens and predictions take over. False: the last prediction stays the goal
    (the paper's controller).
    """

    control_dt: float = 0.01
    sensor_dt: float = 1.0 / 15.0
    speed_gate: float = 0.02
    speed_reopen: float = 0.0
    speed_smoothing: float = 0.6
    ik_iters: int = 2
    v_max: float = 2.0
    a_max: float = 20.0
    mode: str = "absrel"
    tau_range: tuple[float, float] = (0.4, 4.0)
    s_range: tuple[float, float] = (0.15, 0.8)
    beta_max: float = 1.2
    goal_low: tuple[float, float, float] = (0.15, -0.5, 0.7)
    goal_high: tuple[float, float, float] = (0.8, 0.5, 1.4)
    limit_margin: float = 0.0
    reseed_ticks: int = 10
    reseed_dist: float = 0.01
    reseed_tol: float = 1e-3
    reseed_search: int = 30
    settle: bool = True
    dmp: dmp.DMPConfig = dmp.DMPConfig(max_dt=0.01)
    ik: ik.IKConfig = ik.IKConfig()
    targets: tg.TargetConfig = tg.TargetConfig()

    def __post_init__(self):
        check_field_types(self)  # a bool or a string where a number belongs (ranges too) is refused by name
        for name in ("control_dt", "sensor_dt", "v_max", "a_max", "reseed_dist", "reseed_tol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not (np.isfinite(self.limit_margin) and self.limit_margin >= 0):
            raise ValueError(f"limit_margin must be a finite number >= 0, got {self.limit_margin!r}")
        for name, low in (("reseed_ticks", 0), ("reseed_search", 1)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
        if not 0.0 <= self.speed_smoothing < 1.0:
            raise ValueError(f"speed_smoothing must be in [0, 1), got {self.speed_smoothing!r}")
        if self.sensor_dt < self.control_dt:
            raise ValueError("sensor_dt must be >= control_dt")
        if not isinstance(self.settle, (bool, np.bool_)):
            raise ValueError(f"settle must be a bool, got {self.settle!r}")
        if not isinstance(self.ik_iters, (int, np.integer)) or self.ik_iters < 1:
            raise ValueError(f"ik_iters must be an int >= 1, got {self.ik_iters!r}")
        if not np.isfinite(self.speed_gate):
            raise ValueError(f"speed_gate must be a finite number (m/s; < 0 opens at once), got {self.speed_gate!r}")
        finite_at_least("speed_reopen", self.speed_reopen, 0.0)  # m/s
        if not (np.isfinite(self.beta_max) and self.beta_max >= 0):
            raise ValueError(f"beta_max must be a finite number >= 0, got {self.beta_max!r}")
        for name, n in (("tau_range", 2), ("s_range", 2), ("goal_low", 3), ("goal_high", 3)):
            v = np.asarray(getattr(self, name), np.float64)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be {n} finite numbers, got {getattr(self, name)!r}")
        for name in ("tau_range", "s_range"):
            lo_, hi_ = getattr(self, name)
            if not 0 < lo_ <= hi_:
                raise ValueError(f"{name} must be (low, high) with 0 < low <= high, got {getattr(self, name)!r}")
        if not np.all(np.asarray(self.goal_low) <= np.asarray(self.goal_high)):
            raise ValueError(f"goal_low must be <= goal_high in every axis, got {self.goal_low} and {self.goal_high}")
        if self.mode not in ("absrel", "separate"):
            raise ValueError(f"mode must be 'absrel' (84 outputs) or 'separate' (164 outputs), got {self.mode!r}")

    @property
    def n_out(self) -> int:
        n = self.dmp.n_basis
        return 3 * n + 9 if self.mode == "absrel" else 2 * (3 * n + 7)


@struct.dataclass
class StreamingModel:
    """A streaming predictor: ``step_fn(params, carry, x (12,)) -> (carry, y (84,))`` with y un-standardised."""

    params: Any
    carry0: Any
    step_fn: Callable = struct.field(pytree_node=False)


@struct.dataclass
class Plan:
    """The running receiving motion. Mode "absrel": absolute position DMP (``abs_pos``), absolute orientation
    (``abs_rot``) and relative position in the object's yaw frame (``rel_pos``). Mode "separate" (Eqs. 12-13):
    ``abs_pos`` / ``rel_pos`` hold arm 0's / arm 1's world-frame position DMPs, ``abs_rot`` the common
    orientation (both grippers end at the absolute orientation)."""

    abs_pos: dmp.PositionDMP
    abs_rot: dmp.QuaternionDMP
    rel_pos: dmp.PositionDMP


@struct.dataclass
class PlanState:
    abs_pos: dmp.PositionState
    abs_rot: dmp.QuaternionState
    rel_pos: dmp.PositionState


@struct.dataclass
class ControllerState:
    """Everything the controller carries between ticks (a pytree; nothing is hidden in Python objects).

    t: time (s); q, qd: last joint command and its velocity (nq,); last_good: last finite robot-frame sample (12,);
    have_good: any finite sample yet; hands_ema: low-passed hand points (6,); speed: gate speed (m/s);
    publishing: gate open; started: motion started; carry: predictor state; plan/plan_state: running DMPs;
    n_switches: published predictions after the first; last_pred: last prediction (84,); settle: the
    ``ControllerConfig.settle`` switch of this run.
    Re-seeding (``ControllerConfig.reseed_ticks``): q_ik: the IK iterate the commands follow while ``reseeded``;
    q_alt: the iterate started from q_home while ``search`` (ticks left) > 0; stall: stalled ticks in a row;
    n_reseeds: re-seeds so far.
    """

    t: Array
    q: Array
    qd: Array
    last_good: Array
    have_good: Array
    hands_ema: Array
    speed: Array
    publishing: Array
    started: Array
    carry: Any
    plan: Plan
    plan_state: PlanState
    n_switches: Array
    last_pred: Array
    R: Array
    tcam: Array
    q_grip: Array
    rel_quat: Array
    gate: Array
    settle: Array
    model_params: Any
    q_ik: Array
    q_alt: Array
    stall: Array
    search: Array
    reseeded: Array
    n_reseeds: Array


def sample_schedule(cfg: ControllerConfig, n_ticks: int, n_samples: int) -> np.ndarray:
    """(n_ticks,) int32: the index of the sample that arrives at each control tick, −1 for none. Sample i
    (taken at i · sensor_dt) arrives at the first tick at or after that time (the schedule of
    :meth:`Controller.run`; a real-time replay uses the same one)."""
    arrive = np.full(n_ticks, -1, np.int32)
    per = cfg.sensor_dt / cfg.control_dt
    for i in range(n_samples):
        k = int(np.ceil(i * per - 1e-9))
        if k < n_ticks:
            arrive[k] = i
    return arrive


def _commit_together(tree):
    """``tree`` with every array committed to one device when any of them is (the first committed one's; no-op
    under tracing and when none is). A jitted tick's outputs are all committed once one input is (the loaded
    model's parameters are), and a state that goes from partly uncommitted to committed between two calls
    compiles the tick a second time (7-18 s on the 2-core dev VM), so a real-time loop's second tick stalled."""
    leaves = jax.tree_util.tree_leaves(tree)
    if not all(is_concrete(x) for x in leaves):
        return tree
    dev = next((next(iter(x.devices())) for x in leaves if isinstance(x, jax.Array) and x.committed), None)
    return tree if dev is None else jax.device_put(tree, dev)


@functools.partial(jax.jit, static_argnums=0)
def _generic_motions(tcfg: tg.TargetConfig) -> tuple[dmp.QuaternionDMP, dmp.PositionDMP]:
    """The controller's generic absolute-orientation and relative-position DMPs (their goals get replaced).

    One compiled call, cached per configuration: the DMP fits are hundreds of small ops (~15 s of op-by-op
    dispatch on a 2-core CPU).
    """
    d0 = float(np.linalg.norm(np.asarray(tcfg.robot.rel_pos)))
    f = jnp.result_type(float)
    tau = jnp.asarray(1.5, f)
    rot = tg.absolute_orientation_dmp(tcfg, jnp.asarray(0.3, f), tau)
    rel = tg.minimum_jerk_dmp(tcfg, jnp.array([0.0, -d0, 0.0], f), jnp.array([0.0, -d0 - 0.1, 0.0], f), tau)
    return rot, rel


class Controller:
    """Builds the pure ``init``/``step``/``run`` functions for one robot, predictor and configuration.

    robot: a Nextage bundle from :func:`jaxho.robots.load`; model: a :class:`StreamingModel`; R, t: camera
    extrinsics (3, 3), (3,) of Eq. 1. The grippers' orientation convention q_grip and the constant relative
    orientation are read off the robot's start configuration ``q0`` (arms in front, grippers level).
    """

    def __init__(self, robot, model: StreamingModel, cfg: ControllerConfig = ControllerConfig()):
        self.robot = robot
        self.model = model
        self.cfg = cfg
        # generic constructed motions (Section III-E), computed once; predictions replace their goals
        self._generic_rot, self._generic_rel = _generic_motions(dataclasses.replace(cfg.targets, dmp=cfg.dmp))

    # ------------------------------------------------------------------------------------------ set-up
    def reference(self, q0: Array):
        """(q_grip (4,), rel_quat (4,), abs_pos0 (3,), rel_pos0 (3,)) of the start configuration q0."""
        poses = kinematics.ee_poses(self.robot, q0, self.cfg.ik.kinematics)
        ap, aq, rp, rq = bimanual.absolute_relative(poses[0], poses[1])
        return aq, rq, ap, rp

    def _plan_from(self, y84: Array, start_abs: Array, start_rel: Array, q_grip: Array) -> Plan:
        """Decode and sanitise a prediction into the three running DMPs (never NaN, always in the workspace)."""
        cfg = self.cfg
        y84 = jnp.where(jnp.isfinite(y84), y84, 0.0)
        if cfg.mode == "separate":
            return self._plan_separate(y84, start_abs, start_rel, q_grip)
        a = tg.decode_absolute(y84, cfg.dmp.n_basis)
        tau = jnp.clip(a.dmp.tau, *cfg.tau_range)
        goal = jnp.clip(a.dmp.goal, jnp.asarray(cfg.goal_low), jnp.asarray(cfg.goal_high))
        beta = jnp.clip(a.beta, -cfg.beta_max, cfg.beta_max)
        s = jnp.clip(a.s, *cfg.s_range)
        abs_pos = dmp.PositionDMP(start=start_abs, goal=goal, tau=tau, weights=a.dmp.weights)
        rot_goal = quat.mul(quat.from_yaw(beta), q_grip)
        rot = self._generic_rot.replace(start=q_grip, goal=rot_goal, tau=tau)
        rel_goal = jnp.stack([jnp.zeros_like(s), -s, jnp.zeros_like(s)])
        rel = self._generic_rel.replace(start=start_rel, goal=rel_goal, tau=tau)
        return Plan(abs_pos=abs_pos, abs_rot=rot, rel_pos=rel)

    def _plan_separate(self, y164: Array, start_0: Array, start_1: Array, q_grip: Array) -> Plan:
        """Two arm DMPs from a D_s prediction; the orientation goal from the yaw of the predicted goals."""
        cfg = self.cfg
        p = tg.decode_separate(y164, cfg.dmp.n_basis)
        lo, hi = jnp.asarray(cfg.goal_low), jnp.asarray(cfg.goal_high)
        goals = jnp.clip(p.goal, lo - 0.3 * jnp.array([0.0, 1, 0]), hi + 0.3 * jnp.array([0.0, 1, 0]))
        tau = jnp.clip(p.tau, *cfg.tau_range)
        d = goals[0] - goals[1]  # arm 0 holds the giver's right hand: d plays right − left
        beta = jnp.clip(jnp.arctan2(-d[0], d[1]), -cfg.beta_max, cfg.beta_max)
        arm = lambda i, start: dmp.PositionDMP(start=start, goal=goals[i], tau=tau[i], weights=p.weights[i])
        rot = self._generic_rot.replace(start=q_grip, goal=quat.mul(quat.from_yaw(beta), q_grip), tau=tau.mean())
        return Plan(abs_pos=arm(0, start_0), abs_rot=rot, rel_pos=arm(1, start_1))

    def init(self, q0: Array, R: Array, t: Array, speed_gate=None, model_params=None, settle=None) -> ControllerState:
        """Controller state at rest at configuration q0 (nq,), camera extrinsics R (3, 3), t (3,) of Eq. 1.

        ``speed_gate`` (default ``cfg.speed_gate``; −1 opens the gate at the first good sample) and
        ``model_params`` (default the model's) live in the state, so runs with different ones vmap together;
        so does ``settle`` (default ``cfg.settle``; a False here turns it off for this run, a True cannot turn on
        what the configuration leaves out)."""
        cfg = self.cfg
        q0 = jnp.asarray(q0, jnp.result_type(float))  # the state's dtype: that of the plan templates
        if q0.shape != (self.robot.mj_model.nq,):
            raise ValueError(f"q0 must have shape ({self.robot.mj_model.nq},), got {q0.shape}")
        check_finite("q0", q0)
        for name, v, shape in (("R", R, (3, 3)), ("t", t, (3,)), ("speed_gate", speed_gate, ())):
            if v is None:
                continue
            if jnp.shape(v) != shape:
                raise ValueError(f"{name} must have shape {shape}, got {jnp.shape(v)}")
            if is_concrete(v) and np.asarray(v).dtype == bool:
                raise ValueError(f"{name} must hold numbers, got a bool")
            check_finite(name, v)
        if is_concrete(R):  # Eq. 1 needs a rotation: a zero or scaled R maps every sample to one point
            Rn = np.asarray(R, np.float64)
            if np.abs(Rn.T @ Rn - np.eye(3)).max() > 1e-3 or np.linalg.det(Rn) <= 0:
                raise ValueError(f"R must be a rotation matrix (RᵀR = I, det R = +1), got {Rn.tolist()}")
        q_grip, _, ap, rp = self.reference(q0)
        dtype = q0.dtype
        d0 = jnp.linalg.norm(rp)
        rel_yaw = jnp.stack([jnp.zeros_like(d0), -d0, jnp.zeros_like(d0)])
        if cfg.mode == "separate":  # the two DMPs hold the arms' world positions
            poses = kinematics.ee_poses(self.robot, q0, self.cfg.ik.kinematics)
            ap, rel_yaw = poses[0, :3], poses[1, :3]
        plan = Plan(
            abs_pos=dmp.PositionDMP(start=ap, goal=ap, tau=jnp.asarray(1.0, dtype), weights=jnp.zeros((cfg.dmp.n_basis, 3), dtype)),
            abs_rot=self._generic_rot.replace(start=q_grip, goal=q_grip, tau=jnp.asarray(1.0, dtype),
                                              weights=jnp.zeros((cfg.dmp.n_basis, 3), dtype)),
            rel_pos=dmp.PositionDMP(start=rel_yaw, goal=rel_yaw, tau=jnp.asarray(1.0, dtype),
                                    weights=jnp.zeros((cfg.dmp.n_basis, 3), dtype)),
        )
        ps = PlanState(abs_pos=dmp.init_position(cfg.dmp, plan.abs_pos), abs_rot=dmp.init_quaternion(cfg.dmp, plan.abs_rot),
                       rel_pos=dmp.init_position(cfg.dmp, plan.rel_pos))
        z = jnp.zeros((), dtype)
        return _commit_together(ControllerState(
            t=z, q=q0, qd=jnp.zeros_like(q0), last_good=jnp.zeros((12,), dtype), have_good=jnp.asarray(False),
            hands_ema=jnp.zeros((6,), dtype), speed=z, publishing=jnp.asarray(False), started=jnp.asarray(False),
            carry=self.model.carry0, plan=plan, plan_state=ps, n_switches=jnp.zeros((), jnp.int32),
            last_pred=jnp.zeros((cfg.n_out,), dtype),
            R=jnp.asarray(R, dtype), tcam=jnp.asarray(t, dtype), q_grip=q_grip, rel_quat=self.reference(q0)[1],
            gate=jnp.asarray(cfg.speed_gate if speed_gate is None else speed_gate, dtype),
            settle=jnp.asarray(cfg.settle if settle is None else settle, bool),
            model_params=self.model.params if model_params is None else model_params,
            q_ik=q0, q_alt=q0, stall=jnp.zeros((), jnp.int32), search=jnp.zeros((), jnp.int32),
            reseeded=jnp.asarray(False), n_reseeds=jnp.zeros((), jnp.int32),
        ))

    # ------------------------------------------------------------------------------------------ one tick
    def _sense(self, s: ControllerState, sample_robot: Array, has: Array) -> ControllerState:
        """Take a robot-frame sample (NaN allowed) into the gate and the predictor (only when ``has``)."""
        cfg = self.cfg
        # a coordinate beyond MAX_COORD (or one that overflowed) is a tracker fault like NaN: never a good sample
        valid = has & tracked_ok(sample_robot)
        x = jnp.where(valid, sample_robot, s.last_good)
        hands = x[jnp.array([3, 4, 5, 9, 10, 11])]
        a = cfg.speed_smoothing
        ema = jnp.where(s.have_good, a * s.hands_ema + (1 - a) * hands, hands)
        disp = jnp.linalg.norm((ema - s.hands_ema).reshape(2, 3), axis=-1).mean()
        speed = jnp.where(valid & s.have_good, disp / cfg.sensor_dt, jnp.where(valid, 0.0, s.speed))
        closed = s.started & ~s.publishing  # closed after the start: re-open only above the hysteresis level
        threshold = jnp.where(closed, jnp.maximum(s.gate, cfg.speed_reopen), s.gate) if cfg.speed_reopen else s.gate
        publishing = jnp.where(valid, speed > threshold, s.publishing)
        take = has & (valid | s.have_good)  # before any good sample there is nothing to feed (held sample otherwise)
        carry, y = self.model.step_fn(s.model_params, s.carry, x)
        sel = lambda new, old: jax.tree_util.tree_map(lambda n, o: jnp.where(take, n, o), new, old)
        return s.replace(
            last_good=jnp.where(valid, sample_robot, s.last_good), have_good=s.have_good | valid,
            hands_ema=jnp.where(valid, ema, s.hands_ema), speed=speed, publishing=publishing,
            carry=sel(carry, s.carry), last_pred=jnp.where(take, y, s.last_pred),
        ), take

    def _settled(self, y: Array, hands: Array) -> Array:
        """Prediction ``y`` with its end point replaced by that of the (left, right) hands (6,) (see
        ``ControllerConfig.settle``)."""
        cfg = self.cfg
        hands = hands.reshape(2, 3)
        y = jnp.where(jnp.isfinite(y), y, 0.0)
        if cfg.mode == "separate":
            p = tg.decode_separate(y, cfg.dmp.n_basis)
            return tg.encode_separate(p.replace(goal=tg.arm_goals(cfg.targets, hands)))
        a = tg.decode_absolute(y, cfg.dmp.n_basis)
        goal, beta, dist = tg.handover_goal(cfg.targets, hands)
        return tg.encode_absolute(a.replace(dmp=a.dmp.replace(goal=goal), beta=beta, s=dist))

    def _replan(self, s: ControllerState, q_grip: Array, rest: Array) -> ControllerState:
        """Switch the running DMPs to the last prediction (or start them with it); with ``rest``, to the
        observed hands' end point instead (``ControllerConfig.settle``; not counted as a switch)."""
        cfg = self.cfg
        ps = s.plan_state
        y = jnp.where(rest, self._settled(s.last_pred, s.hands_ema), s.last_pred) if cfg.settle else s.last_pred
        new = self._plan_from(y, ps.abs_pos.y, ps.rel_pos.y, q_grip)
        # before the start, the new DMPs begin at rest on the current pose with phase 1
        started = s.started
        fresh = PlanState(
            abs_pos=dmp.init_position(cfg.dmp, new.abs_pos), abs_rot=dmp.init_quaternion(cfg.dmp, new.abs_rot.replace(start=ps.abs_rot.q)),
            rel_pos=dmp.init_position(cfg.dmp, new.rel_pos))
        switched = PlanState(
            abs_pos=dmp.switch_position(cfg.dmp, s.plan.abs_pos, new.abs_pos, ps.abs_pos),
            abs_rot=dmp.switch_quaternion(cfg.dmp, s.plan.abs_rot, new.abs_rot, ps.abs_rot),
            rel_pos=dmp.switch_position(cfg.dmp, s.plan.rel_pos, new.rel_pos, ps.rel_pos))
        nps = jax.tree_util.tree_map(lambda a, b: jnp.where(started, a, b), switched, fresh)
        return s.replace(plan=new, plan_state=nps, started=jnp.asarray(True),
                         n_switches=s.n_switches + (started & ~rest).astype(jnp.int32))

    def targets(self, s: ControllerState, rel_quat: Array):
        """Absolute/relative IK targets of the current plan state: (abs_pos, abs_quat, rel_pos, rel_quat)."""
        ps = s.plan_state
        q_abs = ps.abs_rot.q
        if self.cfg.mode == "separate":
            y0, y1 = ps.abs_pos.y, ps.rel_pos.y
            return 0.5 * (y0 + y1), q_abs, y1 - y0, rel_quat
        # the relative position lives in the object's yaw frame: rotate it with the absolute yaw so far
        yaw = quat.mul(q_abs, quat.conj(s.plan.abs_rot.start))
        return ps.abs_pos.y, q_abs, quat.rotate(yaw, ps.rel_pos.y), rel_quat

    def step(self, s: ControllerState, sample: Optional[Array], t) -> tuple[ControllerState, Array]:
        """One control tick: ``sample`` is the camera-frame (12,) landmark vector that arrived since the last tick
        (NaN entries = dropout) or None; ``t`` the tick's time stamp, kept in the state for logging (the plans
        advance by ``cfg.control_dt`` per call, whatever ``t`` says). Returns the new state and the joint command (nq,).
        Jittable (``sample=None`` is static); validate inputs with :meth:`check_sample` outside jit."""
        has = jnp.asarray(sample is not None)
        if sample is None:
            sample = jnp.full((12,), jnp.nan, s.q.dtype)
        return self.tick(s, jnp.asarray(sample, s.q.dtype), has, jnp.asarray(t, s.q.dtype))

    @staticmethod
    def check_sample(sample) -> np.ndarray:
        """Boundary check of a landmark sample: shape (12,) or (4, 3) of real numbers; NaN allowed (dropout), inf
        is not. (Inside the loop a coordinate beyond ``MAX_COORD`` metres counts as a dropout too.)"""
        a = real_numpy("sample", sample).astype(np.float64)
        if a.shape not in ((12,), (4, 3)):
            raise ValueError(f"sample must have shape (12,) or (4, 3), got {a.shape}")
        if np.isinf(a).any():
            raise ValueError("sample contains inf (use NaN for a dropout)")
        return a.reshape(12)

    def tick(self, s: ControllerState, sample: Array, has: Array, t: Array) -> tuple[ControllerState, Array]:
        """:meth:`step` with the sample's presence as a traced flag ``has`` (for ``lax.scan``)."""
        cfg = self.cfg
        if jnp.shape(sample) not in ((12,), (4, 3)):  # static, so checked under jit too
            raise ValueError(f"sample must have shape (12,) or (4, 3), got {jnp.shape(sample)}")
        # the state's dtypes whatever the caller passes (a Python int t, a float32 t under x64, an int flag):
        # the new state must match the old one's types, for a scan carry and for a packed layout
        sample, t, has = jnp.asarray(sample, s.q.dtype), jnp.asarray(t, s.q.dtype), jnp.asarray(has, bool)
        q_grip, rel_quat = s.q_grip, s.rel_quat
        c = (sample.reshape(4, 3) - s.tcam) @ s.R  # Eq. 1: c = Rᵀ l − Rᵀ t, row-vector form
        s, took = self._sense(s, c.reshape(12), has)
        rest = s.started & ~s.publishing & s.settle if cfg.settle else jnp.asarray(False)
        s = jax.lax.cond(took & (s.publishing | rest), lambda s: self._replan(s, q_grip, rest), lambda s: s, s)
        # integrate the running DMPs to this tick (only once started)
        ps = s.plan_state
        adv = PlanState(
            abs_pos=dmp.step_position(cfg.dmp, s.plan.abs_pos, ps.abs_pos, cfg.control_dt),
            abs_rot=dmp.step_quaternion(cfg.dmp, s.plan.abs_rot, ps.abs_rot, cfg.control_dt),
            rel_pos=dmp.step_position(cfg.dmp, s.plan.rel_pos, ps.rel_pos, cfg.control_dt))
        ps = jax.tree_util.tree_map(lambda a, b: jnp.where(s.started, a, b), adv, ps)
        s = s.replace(plan_state=ps)
        tgt = self.targets(s, rel_quat)
        if not cfg.reseed_ticks:
            q_des, _ = ik.track_bimanual(self.robot, s.q, *tgt, n_iters=cfg.ik_iters, cfg=cfg.ik)
            q_cmd, qd = self.limit(s.q, s.qd, q_des)
            return s.replace(t=t, q=q_cmd, qd=qd), q_cmd
        # the tracked iterate and the searching one in one batched call (one compiled IK, not two)
        base = jnp.where(s.reseeded, s.q_ik, s.q)
        qq, info = ik.track_bimanual(self.robot, jnp.stack([base, s.q_alt]), *tgt, n_iters=cfg.ik_iters, cfg=cfg.ik)
        err = jnp.max(info.pos_err, axis=-1)
        q_des, s = self._reseed(s, qq[0], err[0], qq[1], err[1])
        q_cmd, qd = self.limit(s.q, s.qd, q_des)
        caught = jnp.max(jnp.abs(q_cmd - q_des)) < cfg.reseed_tol  # back to tracking from the command
        return s.replace(t=t, q=q_cmd, qd=qd, q_ik=q_des, reseeded=s.reseeded & ~caught), q_cmd

    def _reseed(self, s: ControllerState, q_des: Array, err: Array, q_alt: Array, err_alt: Array
                ) -> tuple[Array, ControllerState]:
        """Stall detection and the search from q_home (``ControllerConfig.reseed_ticks``). q_des, err: this
        tick's tracked IK configuration and its position residual (m); q_alt, err_alt: the same for the searching
        iterate (ignored when not searching). Returns the configuration to command (the searched one once it
        beats the stalled one) and the updated state."""
        cfg = self.cfg
        stall = jnp.where(err > cfg.reseed_dist, s.stall + 1, 0)
        searching = s.search > 0
        q_alt = jnp.where(searching, q_alt, s.q_alt)
        adopt = searching & (err_alt < jnp.minimum(0.5 * err, cfg.reseed_dist))
        begin = (stall >= cfg.reseed_ticks) & ~searching
        arm = jnp.asarray(self.robot.arm_qpos_flat)
        home = s.q.at[arm].set(jnp.asarray(self.robot.q_home, s.q.dtype)[arm])
        s = s.replace(
            q_alt=jnp.where(begin, home, q_alt), stall=jnp.where(begin | adopt, 0, stall),
            search=jnp.where(adopt, 0, jnp.where(begin, cfg.reseed_search, jnp.maximum(s.search - 1, 0))),
            reseeded=s.reseeded | adopt, n_reseeds=s.n_reseeds + adopt.astype(jnp.int32))
        return jnp.where(adopt, q_alt, q_des), s

    def split_params(self, s: ControllerState) -> tuple[Any, ControllerState]:
        """(model parameters, the state without them) for :meth:`tick_params`."""
        return s.model_params, s.replace(model_params=None)

    def tick_params(self, params, s: ControllerState, sample: Array, has: Array, t: Array) -> tuple[ControllerState, Array]:
        """:meth:`tick` for the real-time loop: the model parameters come in as an argument and the state
        (from :meth:`split_params`) carries none, so a jitted call does not copy ~0.4 M parameters in and out
        every tick (measured on the 2-core dev VM: 0.96 → 0.77 ms median per tick). Same numbers as :meth:`tick`."""
        s2, q = self.tick(s.replace(model_params=params), sample, has, t)
        return s2.replace(model_params=None), q

    def pack(self, s: ControllerState) -> tuple[Any, packing.Packed]:
        """(model parameters, the rest of the state packed into one flat buffer per dtype) for
        :meth:`tick_packed`; ``packed.unpack()`` gives back the state of :meth:`split_params`."""
        params, light = self.split_params(s)
        layout = packing.layout_of(light)
        return _commit_together((params, packing.Packed(packing.pack(layout, light), layout)))

    def tick_packed(self, params, p: packing.Packed, sample: Array, has: Array, t: Array) -> tuple[packing.Packed, Array]:
        """:meth:`tick_params` on a packed state (from :meth:`pack`): the fastest real-time form. A jitted tick
        pays a host cost per array passed in and out; the state has ~50, its packed form 3 (float, bool, int;
        measured interleaved on the 2-core dev VM: 1.47× faster than :meth:`tick_params`,
        ``experiments/closed_loop_eval.py --latency-only``). Same numbers as :meth:`tick`."""
        s2, q = self.tick_params(params, p.unpack(), sample, has, t)
        return packing.Packed(packing.pack(p.layout, s2), p.layout), q

    def command_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) (nq,) where the joint commands stop: the joint limits less ``cfg.limit_margin`` (the
        mid-range where a range is narrower than twice the margin)."""
        lo, hi = np.asarray(self.robot.q_low, np.float64), np.asarray(self.robot.q_high, np.float64)
        m = np.minimum(self.cfg.limit_margin, 0.5 * (hi - lo))
        return lo + m, hi - m

    def limit(self, q: Array, qd: Array, q_des: Array) -> tuple[Array, Array]:
        """Joint position (less ``cfg.limit_margin``), velocity and acceleration limits; a non-finite target holds
        the last command.

        Toward a position limit the speed is capped so that the joint can still stop exactly there at
        ``a_max`` (:func:`braking_speed`). A joint outside the limits (a start there) moves inwards within the
        speed and acceleration limits, never further out.
        """
        cfg = self.cfg
        dt, a = cfg.control_dt, cfg.a_max
        q_des = jnp.where(jnp.all(jnp.isfinite(q_des)), q_des, q)
        v = jnp.clip((q_des - q) / dt, -cfg.v_max, cfg.v_max)
        v = jnp.clip(v, qd - a * dt, qd + a * dt)
        lo, hi = (jnp.asarray(x) for x in inward(*self.command_limits(), q.dtype))
        v = jnp.clip(v, -braking_speed(q - lo, a, dt), braking_speed(hi - q, a, dt))
        q_new = jnp.clip(q + v * dt, jnp.minimum(lo, q), jnp.maximum(hi, q))  # rounding only
        return q_new, (q_new - q) / dt

    # ------------------------------------------------------------------------------------------ closed loop
    def run(self, q0: Array, landmarks: Array, length: Array, R: Array, tcam: Array, duration: float,
            speed_gate=None, model_params=None, settle=None, hold=False):
        """Closed loop over one recorded handover, as one ``lax.scan`` (jit/vmap it yourself).

        landmarks: (L, 12) camera-frame samples at ``sensor_dt`` (NaN = dropout; samples at index ≥ length are
        ignored, unless ``hold``); duration: simulated time (s, static); speed_gate, model_params, settle: see :meth:`init`;
        hold: (bool, may be traced) after the last sample the giver stands still: the last finite sample keeps
        arriving at ``sensor_dt``, as a tracker watching a person at rest delivers it (default: nothing arrives). Returns a dict of per-tick arrays: t (n,), q (n, nq),
        abs_pos (n, 3), publishing (n,), n_switches (n,), and the final state.
        """
        cfg = self.cfg
        finite_at_least("duration", duration, cfg.control_dt)  # seconds, at least one control tick
        if is_concrete(length) and not is_number(length, integer=True):
            raise ValueError(f"length must be an integer number of samples, got {length!r}")
        n = int(round(duration / cfg.control_dt))
        if jnp.ndim(landmarks) != 2 or jnp.shape(landmarks)[1] != 12:
            raise ValueError(f"landmarks must have shape (L, 12), got {jnp.shape(landmarks)}")
        L = int(landmarks.shape[0])
        if is_concrete(length) and not 0 <= int(length) <= L:
            raise ValueError(f"length must lie in [0, landmarks.shape[0] = {L}], got {int(length)}")
        arrive = sample_schedule(cfg, n, max(L, int(np.ceil(duration / cfg.sensor_dt)) + 1))
        s0 = self.init(q0, R, tcam, speed_gate, model_params, settle)
        last = last_finite(landmarks, length)

        def body(s, xs):
            k, i = xs
            has = (i >= 0) & ((i < length) | (jnp.asarray(hold) & (last >= 0)))
            x = landmarks[jnp.clip(jnp.where(i < length, i, last), 0, L - 1)]
            s, qc = self.tick(s, x, has, k * cfg.control_dt)
            return s, {"t": k * cfg.control_dt, "q": qc, "ee": kinematics.ee_poses(self.robot, qc, cfg.ik.kinematics),
                       "abs_pos": s.plan_state.abs_pos.y, "publishing": s.publishing, "n_switches": s.n_switches,
                       "started": s.started, "n_reseeds": s.n_reseeds}

        s, out = jax.lax.scan(body, s0, (jnp.arange(n), jnp.asarray(arrive)))
        out["final"] = s
        return out


__all__ = ["ControllerConfig", "StreamingModel", "Plan", "PlanState", "ControllerState", "Controller", "sample_schedule"]
