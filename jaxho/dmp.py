"""Third-order Cartesian DMPs with smooth goal switching (handover paper, Eqs. 4-9, and DESIGN.md).

Position part (in R³)::

    τ ż = K (o − y) − D z + K f(x)        τ ẏ = z        τ ȯ = H (g − o)        τ ẋ = −α_x x

Orientation part (unit quaternions, Eqs. 4-6)::

    τ η̇ = K 2 log(o ∗ q̄) − D η + K f_o(x)     τ q̇ = ½ η ∗ q     τ ω_o = H 2 log(g ∗ ō)

with D = 2√K, H = √K (critical damping: a triple pole at −√K/τ) and the forcing term of Eq. 7,
``f(x) = x Σ ψ_i(x) w_i / Σ ψ_i(x)``, ψ_i = exp(−h_i (x − c_i)²). ``o`` is a filtered goal, so a goal jump moves
y, ẏ and ÿ (q, ω, ω̇) continuously. ``log`` is always taken on the shortest-path representative.

Integration: the phase and the filtered goal have closed forms and are propagated exactly; (y, z) and
(q, η) use an explicit Runge-Kutta scheme (``cfg.integrator``: classical RK4 by default, or Heun's second-order
method; on the quaternion group as a Runge-Kutta-Munthe-Kaas step) with ``ceil(dt / cfg.max_dt)`` sub-steps,
so accuracy does not depend on the output step. The count needs ``dt``'s value: keep ``dt`` a Python float under
``jit`` (close over it or mark it static); a traced ``dt`` integrates with one sub-step per step and warns.

Every function here is pure and un-jitted; the caller owns ``jit``/``vmap``. Public entry points validate
concrete inputs and raise ``ValueError`` naming the argument; traced inputs (under ``jit``/``vmap``) are only
shape-checked.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import operator
import warnings
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxho import _quat_soa as qs
from jaxho._checks import check_field_types, check_finite as _check_finite, finite_at_least, is_concrete as _concrete
from jaxho import quat

Array = jnp.ndarray


# ----------------------------------------------------------------------------------------------------------
# Configuration, parameters, state
# ----------------------------------------------------------------------------------------------------------
class _Tableau(NamedTuple):
    """An explicit Runge-Kutta scheme whose stage i ≥ 1 starts from y₀ + a[i−1]·h·k[i−1] at time c[i]·h.

    The update is y₀ + (h · scale) · Σ m[i] k[i]. ``rows``: forcing rows per sub-step before the end row (the
    distinct stage times in [0, 1), equally spaced), so stage i reads row ``round(c[i] · rows)``.
    """

    a: tuple
    c: tuple
    m: tuple
    scale: float
    rows: int

    def row(self, i: int) -> int:
        return int(round(self.c[i] * self.rows))

    @property
    def goal_times(self) -> tuple:
        """The distinct stage times after 0, where the filtered goal is needed (ascending; the last is 1)."""
        return tuple(sorted(set(self.c[1:])))


_TABLEAUS = {
    "rk4": _Tableau(a=(0.5, 0.5, 1.0), c=(0.0, 0.5, 0.5, 1.0), m=(1, 2, 2, 1), scale=1.0 / 6.0, rows=2),
    "heun": _Tableau(a=(1.0,), c=(0.0, 1.0), m=(1, 1), scale=0.5, rows=1),
}


def _combine(ms: tuple, vals: list):
    """Σ m_i v_i in order (m = 1 without a multiply), for arrays or component tuples alike."""
    acc = None
    for m, v in zip(ms, vals):
        t = v if m == 1 else m * v
        acc = t if acc is None else acc + t
    return acc


def _goal_decay(eo, c: float):
    """Decay of the filtered goal over c·h, from eo = exp(−H·½h/τ) (stage times 0, ½, 1 only)."""
    if c == 0.5:
        return eo
    if c == 1.0:
        return eo * eo
    raise ValueError(f"no goal-filter decay for stage time {c}")


@dataclasses.dataclass(frozen=True)
class DMPConfig:
    """Static DMP configuration (hashable, so it can be a static ``jit`` argument).

    Attributes:
        n_basis: number N of Gaussian basis functions (25 in the paper).
        K: spring gain; D = 2√K and H = √K follow (critical damping).
        alpha_x: phase decay, τ ẋ = −α_x x.
        width: basis width factor; h_i = width / (c_{i+1} − c_i)².
        max_dt: largest integration sub-step in seconds.
        integrator: ``"rk4"`` (default; classical RK4 / RKMK4, four stages) or ``"heun"`` (Heun's second-order
            method, two stages, forcing only at the sub-step ends: about half the arithmetic and half the basis
            evaluations). Measured in ``experiments/bench_dmp.py`` (1 s random switching rollouts, 10 ms
            sub-steps, against RK4 at 1 ms): RK4 ~1 µm, Heun ~0.2 mm RMS (0.5 mm max) and ~0.2 mrad; a fitted
            1 s minimum-jerk demonstration is reproduced to 0.06 mm by both (the fit dominates).
        ridge: relative Tikhonov regularisation of the weight fit.
        unroll: ``lax.scan`` unroll of the rollouts, a speed knob with the same results (on CPU 1 is fastest:
            4 makes single rollouts 1.4× slower; ``experiments/bench_dmp.py --unroll`` compares values).
        materialize: compute the shared intermediates of the scanned quaternion sub-step once
            (:func:`jaxho._quat_soa.materialize`) instead of letting XLA recompute them in every consumer: a speed
            knob with the same results (to rounding). ``None`` (default): on for the CPU backend, where it makes
            batched rollouts ~1.15× faster (a flat vmap of thousands of lanes is slower: use :func:`batched`);
            off elsewhere (on a GPU every boundary is a kernel launch).
            ``experiments/bench_dmp.py --materialize`` compares the settings.
        branch: how a rollout applies a schedule's switch inside its scan: ``True`` — a ``lax.cond`` (a real
            branch when the schedule is shared by all lanes; measured on CPU 1.58× faster at batch 1); ``False``
            — the switched state is computed every step and selected (no branch: on a GPU a branch inside a
            loop waits for its predicate on the host every step, so small batches there ran ~2× slower);
            ``None`` (default): a branch on the CPU backend, a select elsewhere. Same results either way.
    """

    n_basis: int = 25
    K: float = 100.0
    alpha_x: float = 3.0
    width: float = 1.0
    max_dt: float = 0.005
    ridge: float = 1e-8
    unroll: int = 1
    materialize: Optional[bool] = None
    integrator: str = "rk4"
    branch: Optional[bool] = None

    def __post_init__(self):
        check_field_types(self)  # a bool or string where a number belongs is refused by name
        if not (math.isfinite(self.ridge) and self.ridge >= 0):
            raise ValueError(f"ridge must be a finite number >= 0, got {self.ridge!r}")
        for name in ("materialize", "branch"):
            v = getattr(self, name)
            if v is not None and not isinstance(v, bool):
                raise ValueError(f"{name} must be None, True or False, got {v!r}")
        if self.integrator not in _TABLEAUS:
            raise ValueError(f"integrator must be one of {sorted(_TABLEAUS)}, got {self.integrator!r}")
        if int(self.n_basis) < 2:
            raise ValueError(f"n_basis must be >= 2, got {self.n_basis}")
        if isinstance(self.unroll, bool) or not isinstance(self.unroll, numbers.Integral) or self.unroll < 1:
            raise ValueError(f"unroll must be an int >= 1, got {self.unroll!r}")
        for name in ("K", "alpha_x", "width", "max_dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite positive number, got {v}")

    @property
    def tableau(self) -> "_Tableau":
        return _TABLEAUS[self.integrator]

    def materialized(self) -> bool:
        """``materialize`` resolved for the default backend (see above)."""
        return jax.default_backend() == "cpu" if self.materialize is None else self.materialize

    def branched(self) -> bool:
        """``branch`` resolved for the default backend (see above)."""
        return jax.default_backend() == "cpu" if self.branch is None else self.branch

    @property
    def D(self) -> float:
        return 2.0 * math.sqrt(self.K)

    @property
    def H(self) -> float:
        return math.sqrt(self.K)

    def centers(self) -> np.ndarray:
        """Basis centres c_i, equally spaced in time over [0, τ]: (n_basis,)."""
        return np.exp(-self.alpha_x * np.linspace(0.0, 1.0, self.n_basis))

    def widths(self) -> np.ndarray:
        """Basis widths h_i: (n_basis,)."""
        c = self.centers()
        d = np.diff(c)
        h = self.width / d**2
        return np.append(h, h[-1])


@struct.dataclass
class PositionDMP:
    """Parameters of a position DMP: start (3,), goal (3,), tau (), weights (n_basis, 3). Batch dims lead."""

    start: Array
    goal: Array
    tau: Array
    weights: Array


@struct.dataclass
class QuaternionDMP:
    """Parameters of a unit-quaternion DMP: start (4,), goal (4,), tau (), weights (n_basis, 3)."""

    start: Array
    goal: Array
    tau: Array
    weights: Array


@struct.dataclass
class PositionState:
    """Integration state: y (3,) position, z (3,) scaled velocity τẏ, o (3,) filtered goal, x () phase."""

    y: Array
    z: Array
    o: Array
    x: Array


@struct.dataclass
class QuaternionState:
    """Integration state: q (4,) orientation, eta (3,) scaled angular velocity τω, o (4,) filtered goal, x ().

    o is a point of S³, not only a rotation: the spring term is 2 log(o ∗ q̄) without the shortest-path flip, so
    after a switch (Eq. 9) the filtered goal may lie up to a full turn from q (a switch to a slower DMP scales the
    lag by r²) and ω̇ stays continuous. The integrators keep o's sign continuous; states from
    :func:`init_quaternion`, the steps and the switches are consistent (a hand-made state with o = −q would mean
    a full turn to go)."""

    q: Array
    eta: Array
    o: Array
    x: Array


@struct.dataclass
class Schedule:
    """A switching schedule: ``params`` (a stacked DMP pytree, leading dim S) takes over at output step
    ``steps`` (S,) int, ascending, each ≥ 1. Steps beyond the rollout never take over."""

    params: object
    steps: Array


# ----------------------------------------------------------------------------------------------------------
# Validation (Python boundary)
# ----------------------------------------------------------------------------------------------------------
def _check_shape(name: str, x, tail: tuple[int, ...]) -> None:
    shape = jnp.shape(x)
    if len(shape) < len(tail) or tuple(shape[len(shape) - len(tail):]) != tail:
        raise ValueError(f"{name} must have shape (..., {', '.join(map(str, tail))}), got {shape}")


def _check_dt(dt):
    """``dt`` checked (a finite real scalar > 0, seconds) and, when concrete, as a Python float: a weakly typed
    step, so a NumPy or JAX float64 ``dt`` under x64 keeps float32 DMPs float32 (it made float32 scans fail with
    a carry-type error). A traced ``dt`` is returned as it is."""
    if _concrete(dt):
        return finite_at_least("dt", dt, 0.0, strict=True)
    return dt


def _check_unit(name: str, q) -> None:
    if _concrete(q):
        n = np.linalg.norm(np.asarray(q, dtype=np.float64), axis=-1)
        if not np.all(np.abs(n - 1.0) < 1e-3):
            raise ValueError(f"{name} must hold unit quaternions (w, x, y, z); norms found {n}")


def _floats(p):
    """``p`` with every field an array; lists become arrays, integer ones float (the default float type)."""
    def conv(a):
        a = jnp.asarray(a)
        return a if jnp.issubdtype(a.dtype, jnp.inexact) else a.astype(jnp.result_type(float))

    for f in ("start", "goal", "tau", "weights"):
        v = getattr(p, f)
        if _concrete(v) and np.asarray(v).dtype.kind not in "iuf":
            raise ValueError(f"DMP parameter {f} must hold real numbers, got {v!r}")
    return p.replace(start=conv(p.start), goal=conv(p.goal), tau=conv(p.tau), weights=conv(p.weights))


#: Largest √K·h/τ at which the explicit integrators stay stable on the critically damped triple pole −√K/τ
#: (RK4's real-axis bound is 2.79, Heun's 2; kept below both).
_STIFF_LIMIT = {"rk4": 2.5, "heun": 1.8}


def _check_stiffness(cfg: DMPConfig, tau, dt, name: str) -> None:
    """A concrete τ too short for the integration sub-step dt / ceil(dt / max_dt): ValueError, not a blow-up."""
    if not (_concrete(tau) and _concrete(dt)) or np.size(tau) == 0:
        return
    h = float(dt) / _n_sub(cfg, dt)
    t_min = float(np.min(np.asarray(tau, np.float64)))
    if math.sqrt(cfg.K) * h / t_min > _STIFF_LIMIT[cfg.integrator]:
        raise ValueError(f"{name} = {t_min:g} s is too short for the integration sub-step {h:g} s (√K·h/τ = "
                         f"{math.sqrt(cfg.K) * h / t_min:.2f} > {_STIFF_LIMIT[cfg.integrator]} diverges): lower "
                         f"DMPConfig.max_dt below {_STIFF_LIMIT[cfg.integrator] * t_min / math.sqrt(cfg.K):.3g} s")


def _check_single(p, name: str) -> None:
    """Stepping, switching and rolling out take one DMP (batch with jax.vmap or :func:`batched`)."""
    if jnp.ndim(p.start) != 1 or jnp.ndim(p.tau) != 0:
        raise ValueError(f"{name} must be one DMP (start (d,), tau ()), got start {jnp.shape(p.start)}, tau "
                         f"{jnp.shape(p.tau)}; map over a batch with jax.vmap or dmp.batched")


def _check_schedule(cfg: DMPConfig, schedule: "Schedule", dt, parts, quaternion: tuple) -> "Schedule":
    """Validated ``schedule``: its stacked parameter sets (each part ``parts(params)``) as :func:`_check_params`
    checks one DMP, their τ short enough for the integration step, and ``steps`` 1-D integers ≥ 1, ascending."""
    sets = parts(schedule.params)
    checked = [_check_params(cfg, sp, "schedule.params", q) for sp, q in zip(sets, quaternion)]
    for sp in checked:
        _check_stiffness(cfg, sp.tau, dt, "schedule.params.tau")
    steps = schedule.steps
    if _concrete(steps):
        st = np.asarray(steps)
        if st.ndim != 1 or st.dtype.kind not in "iu" or np.any(st < 1) or np.any(np.diff(st) < 0):
            raise ValueError(f"schedule.steps must be ascending integers >= 1 (S,), got {steps!r}")
        n_sets = jnp.shape(checked[0].tau)[:1]
        if n_sets != st.shape:
            raise ValueError(f"schedule.steps must hold one step per parameter set ({n_sets[0] if n_sets else 0} "
                             f"in schedule.params), got {st.shape[0]}")
    if len(checked) == 1:
        return schedule.replace(params=checked[0])
    return schedule.replace(params=schedule.params.replace(pos=checked[0], rot=checked[1]))


def _check_params(cfg: DMPConfig, p, name: str, quaternion: bool):
    """Validated ``p`` (its fields as float arrays, :func:`_floats`)."""
    n = 4 if quaternion else 3
    p = _floats(p)  # refuses bools and strings by field
    _check_shape(f"{name}.start", p.start, (n,))
    _check_shape(f"{name}.goal", p.goal, (n,))
    _check_shape(f"{name}.weights", p.weights, (cfg.n_basis, 3))
    batch = jnp.shape(p.start)[:-1]
    if jnp.ndim(p.tau) > len(batch):
        raise ValueError(f"{name}.tau must be one scalar per DMP (shape {batch}), got shape {jnp.shape(p.tau)}")
    for f in ("start", "goal", "tau", "weights"):
        _check_finite(f"{name}.{f}", getattr(p, f))
    if _concrete(p.tau) and not np.all(np.asarray(p.tau) > 0):
        raise ValueError(f"{name}.tau must be > 0, got {p.tau}")
    if quaternion:
        _check_unit(f"{name}.start", p.start)
        _check_unit(f"{name}.goal", p.goal)
    return p


def _caller_level() -> int:
    """``warnings.warn`` stacklevel of the first frame outside this module (so a warning names the user's line)."""
    import sys

    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename == __file__:
        frame, level = frame.f_back, level + 1
    return level


def _n_sub(cfg: DMPConfig, dt) -> int:
    """Sub-steps per step of ``dt``: ``ceil(dt / cfg.max_dt)``. A traced ``dt`` (a jit argument) has no value to
    count with, so it gets one sub-step (exact only for dt ≤ ``cfg.max_dt``) and a warning at trace time."""
    try:
        return max(1, int(math.ceil(float(dt) / cfg.max_dt - 1e-9)))
    except (TypeError, jax.errors.ConcretizationTypeError):
        warnings.warn(
            f"dt is traced (a jit or vmap argument), so its number of integration sub-steps ceil(dt / max_dt) "
            f"cannot be counted: integrating with one sub-step of dt, which differs from the eager result when "
            f"dt > cfg.max_dt = {cfg.max_dt} (and diverges at a few tenths of a second). Pass dt as a Python "
            f"float (close over it or mark it static) to sub-step.", stacklevel=_caller_level())
        return 1


# ----------------------------------------------------------------------------------------------------------
# Forcing term (Eq. 7)
# ----------------------------------------------------------------------------------------------------------
def basis(cfg: DMPConfig, x: Array) -> Array:
    """Normalised, phase-scaled basis ``x ψ_i(x) / Σ ψ`` : (*batch,) -> (*batch, n_basis).

    Computed as a softmax of log ψ, so it never underflows at small x.
    """
    x = jnp.asarray(x)
    c = jnp.asarray(cfg.centers(), dtype=x.dtype)
    h = jnp.asarray(cfg.widths(), dtype=x.dtype)
    logpsi = -h * (x[..., None] - c) ** 2
    e = jnp.exp(logpsi - jax.lax.stop_gradient(jnp.max(logpsi, axis=-1, keepdims=True)))
    return x[..., None] * e / jnp.sum(e, axis=-1, keepdims=True)


def forcing(cfg: DMPConfig, weights: Array, x: Array) -> Array:
    """Forcing term f(x) of Eq. 7: weights (n_basis, 3), x () -> (3,); leading batch dims of x and weights
    broadcast (each lane with its own weights)."""
    b = basis(cfg, x)
    if b.ndim == 1 and jnp.ndim(weights) == 2:
        return b @ weights
    return jnp.sum(b[..., :, None] * weights, axis=-2)  # batches of x and of weights broadcast, lane by lane


# ----------------------------------------------------------------------------------------------------------
# Initial states
# ----------------------------------------------------------------------------------------------------------
def init_position(cfg: DMPConfig, p: PositionDMP) -> PositionState:
    """State at rest on the start: y = o = start, z = 0, x = 1."""
    p = _check_params(cfg, p, "p", quaternion=False)
    y = jnp.asarray(p.start)
    return PositionState(y=y, z=jnp.zeros_like(y), o=y, x=jnp.ones(y.shape[:-1], y.dtype))


def init_quaternion(cfg: DMPConfig, p: QuaternionDMP) -> QuaternionState:
    """State at rest on the start: q = o = start (normalised), η = 0, x = 1."""
    p = _check_params(cfg, p, "p", quaternion=True)
    q = quat.normalize(jnp.asarray(p.start))
    return QuaternionState(q=q, eta=jnp.zeros(q.shape[:-1] + (3,), q.dtype), o=q, x=jnp.ones(q.shape[:-1], q.dtype))


# ----------------------------------------------------------------------------------------------------------
# Integration
# ----------------------------------------------------------------------------------------------------------
def _stage_phases(cfg: DMPConfig, x, tau, h):
    """Phases at the stage times of a sub-step (closed form; RK4: t, t + h/2, t + h; Heun: t, t + h) and their
    basis rows, shared by position and orientation."""
    rows = cfg.tableau.rows
    a = jnp.exp(-cfg.alpha_x * (h / rows) / tau)
    xs = [x]
    for _ in range(rows):
        xs.append(xs[-1] * a)
    return tuple(xs), tuple(basis(cfg, xi) for xi in xs)


def _pos_step(cfg: DMPConfig, h, tau, g, eo):
    """Runge-Kutta sub-step (``cfg.integrator``) of the position DMP with the forcing rows given:
    (y, z, o), f_0 … f_rows -> (y, z, o)."""
    K, D = cfg.K, cfg.D
    tb = cfg.tableau

    def deriv(y, z, o, f):
        return z / tau, (K * (o - y) - D * z + K * f) / tau

    def sub(c, *f):
        y, z, o0 = c
        o_at = {ci: g + (o0 - g) * _goal_decay(eo, ci) for ci in tb.goal_times}
        ks = [deriv(y, z, o0, f[0])]
        for i, a in enumerate(tb.a, start=1):
            dy, dz = ks[-1]
            ks.append(deriv(y + a * h * dy, z + a * h * dz, o_at[tb.c[i]], f[tb.row(i)]))
        w = h * tb.scale
        return (y + w * _combine(tb.m, [k[0] for k in ks]), z + w * _combine(tb.m, [k[1] for k in ks]), o_at[1.0])

    return sub


def _pos_switch(cfg: DMPConfig, c, r, f_p, f_n):
    y, z, o = c
    return y, r * z, y + r * r * (o - y + f_p) + (1.0 - r) * r * (cfg.D / cfg.K) * z - f_n


def _quat_step(cfg: DMPConfig, h, tau, g, eo):
    """RKMK sub-step (``cfg.integrator``) of the quaternion DMP on component tuples:
    (q, η, o), f_0 … f_rows -> (q, η, o).

    The scanned rollouts use this form; :func:`_quat_substep` is the same step on packed ``(…, 4)`` arrays, kept
    for :func:`step_quaternion` because it is faster unbatched (a jitted switch + 3 controller steps: 0.31 vs
    0.53 ms on the 2-core dev VM). ``tests/test_dmp.py`` checks the two against each other.
    """
    K, D = cfg.K, cfg.D
    tb = cfg.tableau
    gbar = qs.conj(g)
    M = qs.materialize if cfg.materialized() else (lambda t: t)

    def accel(err, eta, f):
        return tuple((K * e - D * w + K * fi) / tau for e, w, fi in zip(err, eta, f))

    def sub(c, *f):
        q0, eta0, o0 = c
        f = [qs.unpack(fi) for fi in f]
        og = qs.mul(o0, gbar)
        sign = qs.sign_w(og)  # the goal's sign nearest o: the filtered goal stays continuous on S³
        sg = qs.scale(sign, g)
        lg = M(qs.log(qs.scale(sign, og)))  # shortest path toward the goal: log(canonical(o ḡ))
        o_at = {ci: M(qs.mul(qs.exp(qs.scale(_goal_decay(eo, ci), lg)), sg)) for ci in tb.goal_times}
        q0bar = qs.conj(q0)

        def deriv(theta, eta, o, f):
            # error of q = exp(θ/2) q0: o q̄ = (o q̄0) exp(−θ/2)
            oq = M(qs.mul(M(qs.mul(o, q0bar)), M(qs.exp(qs.scale(-0.5, theta)))))
            err = qs.scale(2.0, qs.log(oq))  # lifted: o carries its sign (see QuaternionState)
            om = qs.scale(1.0 / tau, eta)
            cr = qs.cross(theta, om)
            dth = tuple(w - 0.5 * a + (1.0 / 12.0) * b for w, a, b in zip(om, cr, qs.cross(theta, cr)))
            return M(dth), M(accel(err, eta, f))

        err0 = qs.scale(2.0, qs.log(qs.mul(o0, q0bar)))
        ks = [(M(qs.scale(1.0 / tau, eta0)), M(accel(err0, eta0, f[0])))]  # first stage: θ = 0, q = q0
        for i, a in enumerate(tb.a, start=1):
            dth, de = ks[-1]
            ks.append(deriv(qs.scale(a * h, dth), qs.axpy(a * h, de, eta0), o_at[tb.c[i]], f[tb.row(i)]))
        w = h * tb.scale
        theta = tuple(w * _combine(tb.m, [k[0][j] for k in ks]) for j in range(3))
        eta = tuple(e + w * _combine(tb.m, [k[1][j] for k in ks]) for j, e in enumerate(eta0))
        q = qs.normalize(qs.mul(qs.exp(qs.scale(0.5, theta)), q0))
        return q, eta, qs.normalize(o_at[1.0])

    return sub


def _quat_switch(cfg: DMPConfig, c, r, f_p, f_n):
    q, eta, o = c
    f_p, f_n = qs.unpack(f_p), qs.unpack(f_n)
    lo = qs.log(qs.mul(o, qs.conj(q)))  # lifted, as the integrators' error term
    k = (1.0 - r) * r * cfg.D / (2.0 * cfg.K)
    v = tuple(k * e + r * r * (l + 0.5 * a) - 0.5 * b for e, l, a, b in zip(eta, lo, f_p, f_n))
    return q, qs.scale(r, eta), qs.mul(qs.exp(v), q)


def _pos_substep(cfg: DMPConfig, p: PositionDMP, s: PositionState, h, stages=None) -> PositionState:
    """One sub-step of length h (:func:`_pos_step`); phase and filtered goal propagated in closed form."""
    xs, bs = stages if stages is not None else _stage_phases(cfg, s.x, p.tau, h)
    sub = _pos_step(cfg, h, p.tau, p.goal, jnp.exp(-cfg.H * 0.5 * h / p.tau))
    y, z, o = sub((s.y, s.z, s.o), *(b @ p.weights for b in bs))
    return PositionState(y=y, z=z, o=o, x=xs[-1])


def _dexpinv(theta: Array, omega: Array) -> Array:
    """Inverse right-trivialised differential of exp on so(3), to third order (enough for RK4)."""
    c = jnp.cross(theta, omega)
    return omega - 0.5 * c + (1.0 / 12.0) * jnp.cross(theta, c)


def _quat_goal_filter(o: Array, g: Array, decays) -> tuple:
    """Closed form of τ ω_o = H 2 log(g ∗ ō): o(t+s) = exp(e^{−Hs/τ} log(o ∗ ḡ)) ∗ g, for several decays; g
    taken with the sign nearest o, so o moves continuously on S³ (its sign is part of the state)."""
    og = quat.mul(o, quat.conj(g))
    sg = jnp.where(og[..., :1] < 0, -g, g)
    lg = quat.log(quat.canonical(og))
    return tuple(quat.mul(quat.exp(d * lg), sg) for d in decays)


def _quat_substep(cfg: DMPConfig, p: QuaternionDMP, s: QuaternionState, h, stages=None) -> QuaternionState:
    """One RKMK sub-step on S³ × R³; phase and filtered goal in closed form (packed twin of :func:`_quat_step`)."""
    tau = p.tau
    K, D, H = cfg.K, cfg.D, cfg.H
    tb = cfg.tableau
    xs, bs = stages if stages is not None else _stage_phases(cfg, s.x, tau, h)
    eo_half = jnp.exp(-H * 0.5 * h / tau)
    f = [b @ p.weights for b in bs]
    g = quat.normalize(p.goal)
    o0 = s.o
    decays = tuple(_goal_decay(eo_half, ci) for ci in tb.goal_times)
    o_at = dict(zip(tb.goal_times, _quat_goal_filter(o0, g, decays)))
    q0 = s.q

    def deriv(theta, eta, o, f):
        q = quat.mul(quat.from_rotvec(theta), q0)
        err = 2.0 * quat.log(quat.mul(o, quat.conj(q)))  # lifted (QuaternionState)
        return _dexpinv(theta, eta / tau), (K * err - D * eta + K * f) / tau

    th0 = jnp.zeros_like(s.eta)
    err0 = 2.0 * quat.log(quat.mul(o0, quat.conj(q0)))  # first stage: θ = 0, q = q0
    ks = [(s.eta / tau, (K * err0 - D * s.eta + K * f[0]) / tau)]
    for i, a in enumerate(tb.a, start=1):
        dth, de = ks[-1]
        ks.append(deriv(th0 + a * h * dth, s.eta + a * h * de, o_at[tb.c[i]], f[tb.row(i)]))
    w = h * tb.scale
    theta = w * _combine(tb.m, [k[0] for k in ks])
    eta = s.eta + w * _combine(tb.m, [k[1] for k in ks])
    q = quat.normalize(quat.mul(quat.from_rotvec(theta), q0))
    return QuaternionState(q=q, eta=eta, o=quat.normalize(o_at[1.0]), x=xs[-1])


def _integrate(substep, cfg, p, state, dt):
    n = _n_sub(cfg, dt)
    h = dt / n
    if n <= 4:  # unrolled: no loop to re-trace when called eagerly
        for _ in range(n):
            state = substep(cfg, p, state, h)
        return state
    return jax.lax.fori_loop(0, n, lambda _, s: substep(cfg, p, s, h), state)


def _check_state(name: str, state, n: int) -> None:
    kind = QuaternionState if n == 4 else PositionState
    if not isinstance(state, kind):
        raise ValueError(f"{name} must be a {kind.__name__} (from init_{'quaternion' if n == 4 else 'position'} "
                         f"or a step), got {type(state).__name__}")
    if jnp.ndim(state.x) != 0:
        raise ValueError(f"{name}.x must be the scalar phase of one DMP, got shape {jnp.shape(state.x)}")
    for f in ("q", "eta", "o") if n == 4 else ("y", "z", "o"):
        _check_shape(f"{name}.{f}", getattr(state, f), (3 if f == "eta" else n,))
        _check_finite(f"{name}.{f}", getattr(state, f))
    _check_finite(f"{name}.x", state.x)


def step_position(cfg: DMPConfig, p: PositionDMP, state: PositionState, dt) -> PositionState:
    """Advance a position DMP by ``dt`` seconds (``ceil(dt / cfg.max_dt)`` sub-steps of ``cfg.integrator``)."""
    dt = _check_dt(dt)
    p = _check_params(cfg, p, "p", quaternion=False)
    _check_single(p, "p")
    _check_stiffness(cfg, p.tau, dt, "p.tau")
    _check_state("state", state, 3)
    return _integrate(_pos_substep, cfg, p, state, dt)


def step_quaternion(cfg: DMPConfig, p: QuaternionDMP, state: QuaternionState, dt) -> QuaternionState:
    """Advance a quaternion DMP by ``dt`` seconds (RKMK sub-steps of ``cfg.integrator``); q stays unit-norm."""
    dt = _check_dt(dt)
    p = _check_params(cfg, p, "p", quaternion=True)
    _check_single(p, "p")
    _check_stiffness(cfg, p.tau, dt, "p.tau")
    _check_state("state", state, 4)
    return _integrate(_quat_substep, cfg, p, state, dt)


# ----------------------------------------------------------------------------------------------------------
# Derivatives of the motion (for continuity checks and the controller)
# ----------------------------------------------------------------------------------------------------------
def position_derivatives(cfg: DMPConfig, p: PositionDMP, s: PositionState) -> tuple[Array, Array]:
    """(ẏ, ÿ) of the position DMP at state ``s``: each (3,)."""
    f = forcing(cfg, p.weights, s.x)
    return s.z / p.tau, (cfg.K * (s.o - s.y) - cfg.D * s.z + cfg.K * f) / p.tau**2


def quaternion_derivatives(cfg: DMPConfig, p: QuaternionDMP, s: QuaternionState) -> tuple[Array, Array]:
    """(ω, ω̇) of the quaternion DMP at state ``s``: each (3,)."""
    f = forcing(cfg, p.weights, s.x)
    err = 2.0 * quat.log(quat.mul(s.o, quat.conj(s.q)))  # lifted (QuaternionState)
    return s.eta / p.tau, (cfg.K * err - cfg.D * s.eta + cfg.K * f) / p.tau**2


# ----------------------------------------------------------------------------------------------------------
# Goal switching (Eqs. 8-9 and the positional counterpart)
# ----------------------------------------------------------------------------------------------------------
def switch_position(cfg: DMPConfig, p_old: PositionDMP, p_new: PositionDMP, state: PositionState) -> PositionState:
    """State for DMP ``p_new`` at the current phase so that y, ẏ, ÿ are continuous (DESIGN.md).

    y_n = y, z_n = r z_p, o_n = y + r² (o_p − y + f_p) + (1 − r) r (D/K) z_p − f_n, r = τ_n/τ_p.
    """
    p_old = _check_params(cfg, p_old, "p_old", quaternion=False)
    p_new = _check_params(cfg, p_new, "p_new", quaternion=False)
    _check_single(p_old, "p_old")
    _check_single(p_new, "p_new")
    _check_state("state", state, 3)
    r = (jnp.asarray(p_new.tau) / jnp.asarray(p_old.tau))[..., None]
    f_p = forcing(cfg, p_old.weights, state.x)
    f_n = forcing(cfg, p_new.weights, state.x)
    y, z, o = _pos_switch(cfg, (state.y, state.z, state.o), r, f_p, f_n)
    return PositionState(y=y, z=z, o=o, x=state.x)


def switch_quaternion(cfg: DMPConfig, p_old: QuaternionDMP, p_new: QuaternionDMP, state: QuaternionState) -> QuaternionState:
    """Eqs. 8-9: q_n = q_p, η_n = r η_p,
    o_n = exp(v) ∗ q_n, v = (1 − r) r D η_p / (2K) + r² (log(o_p ∗ q̄_p) + f_p/2) − f_n/2, r = τ_n/τ_p.

    q, ω and ω̇ stay continuous while |v| < π: o_n may lie up to a full turn of the spring from q (the filtered
    goal is a point of S³, :class:`QuaternionState`), which covers a switch to a DMP up to ~3× slower even when
    the filtered goal lags 90° behind. Beyond (|v| ≥ π, a lag the slower DMP would have to wind up by more than
    a turn) no quaternion holds it and ω̇ jumps; the motion still converges to the new goal."""
    p_old = _check_params(cfg, p_old, "p_old", quaternion=True)
    p_new = _check_params(cfg, p_new, "p_new", quaternion=True)
    _check_single(p_old, "p_old")
    _check_single(p_new, "p_new")
    _check_state("state", state, 4)
    r = jnp.asarray(p_new.tau) / jnp.asarray(p_old.tau)
    f_p = forcing(cfg, p_old.weights, state.x)
    f_n = forcing(cfg, p_new.weights, state.x)
    _, eta, o = _quat_switch(cfg, (qs.unpack(state.q), qs.unpack(state.eta), qs.unpack(state.o)), r, f_p, f_n)
    return QuaternionState(q=state.q, eta=qs.pack(eta), o=qs.pack(o), x=state.x)


# ----------------------------------------------------------------------------------------------------------
# Rollouts (optionally with a switching schedule, inside one lax.scan)
# ----------------------------------------------------------------------------------------------------------
# The rollouts below run one ``lax.scan`` over output steps whose body only integrates: everything that does not
# depend on the integration state — which parameter set is active at each step, the phase at every RK stage
# (closed form), the forcing terms of Eq. 7 at those phases, goals, τ ratios, goal-filter decays — is computed up
# front in a few large vectorised operations. The body calls the same sub-step and switch functions as
# ``step_*`` / ``switch_*`` (``_pos_step``, ``_pos_switch``, ``_quat_switch``), except for the quaternion
# sub-step, which runs on component tuples here (``_quat_step``) and packed in ``step_quaternion``.


def _plan(cfg: DMPConfig, p_tau, x0, dt, n_steps: int, schedule, sched_tau):
    """Per-step quantities of a (switching) rollout that do not depend on the integration state.

    Args: p_tau () τ of the initial parameter set (it sets the phase), x0 () the start phase, ``schedule`` as in
        :func:`rollout_position`, ``sched_tau(params)`` (S,) the τ of the stacked schedule sets.
    Returns: (n sub-steps, h sub-step length, seg (n_steps,) index of the active set (0 = initial), prev
        (n_steps,) that of the step before, b (R n · n_steps + 1, N) the basis rows (:func:`basis`) at the
        distinct stage phases, R = ``cfg.tableau.rows`` (RK4: 2, stage times 0 and ½; Heun: 1): row R n·k + m is
        stage phase m of step k, and the end of step k is row R n·(k + 1), shared with the start of step k + 1
        (the phase is continuous across steps and switches)).
    """
    n = _n_sub(cfg, dt)
    h = dt / n
    k = jnp.arange(n_steps)
    taus = jnp.reshape(p_tau, (1,))
    if schedule is None:
        seg = jnp.zeros((n_steps,), jnp.int32)
    else:
        steps = jnp.asarray(schedule.steps)
        if steps.ndim != 1:
            raise ValueError(f"schedule.steps must be 1-D (S,), got shape {steps.shape}")
        seg = jnp.sum(steps[None, :] <= k[:, None], axis=1).astype(jnp.int32)
        taus = jnp.concatenate([taus, sched_tau(schedule.params)])
    prev = jnp.concatenate([jnp.zeros((1,), jnp.int32), seg])[:n_steps]
    rate = cfg.alpha_x / taus[seg]  # phase decay rate during each step
    start = x0 * jnp.exp(-(n * h) * (jnp.cumsum(rate) - rate))  # phase at the start of each step
    R = cfg.tableau.rows
    m = jnp.arange(R * n, dtype=rate.dtype)
    phases = (start[:, None] * jnp.exp(-(h / R) * rate[:, None] * m)).reshape(-1)
    end = x0 * jnp.exp(-(n * h) * jnp.sum(rate))  # phase at the end of the last step
    return n, h, seg, prev, basis(cfg, jnp.concatenate([phases, jnp.reshape(end, (1,))]))


def _substeps(n: int, R: int, body, carry, f):
    """Run ``body(carry, f_0, …, f_R)`` for the n sub-steps of one output step; f (R n + 1, d)."""
    if n <= 4:
        for i in range(n):
            carry = body(carry, *(f[R * i + j] for j in range(R + 1)))
        return carry
    take = lambda i: jax.lax.dynamic_index_in_dim(f, i, keepdims=False)  # noqa: E731
    return jax.lax.fori_loop(0, n, lambda i, c: body(c, *(take(R * i + j) for j in range(R + 1))), carry)


class _Part(NamedTuple):
    """One DMP of a shared-phase rollout: its parameters, initial carry and the functions that integrate it."""

    p: object  # PositionDMP | QuaternionDMP
    carry: tuple
    step: Callable  # (cfg, h, tau, goal, decay) -> sub-step function
    switch: Callable  # (cfg, carry, r, f_prev, f_new) -> carry
    select: Callable  # stacked schedule params -> this part's stacked params
    goal: Callable  # params -> goal as integrated (normalised for quaternions)
    goal_carry: Callable  # packed goal -> the form the sub-step takes
    out: Callable  # carry -> output row


def _rollout_parts(cfg: DMPConfig, parts: list, x0, dt, n_steps: int, schedule) -> list:
    """Rollout of DMP parts sharing one phase (set by the first part's τ): per part (n_steps + 1, …) outputs."""
    try:
        if isinstance(n_steps, (bool, np.bool_)):
            raise TypeError
        n_steps = operator.index(n_steps)
    except TypeError:
        raise ValueError(f"n_steps must be an integer, got {n_steps!r}") from None
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    dt = _check_dt(dt)
    for pt in parts:
        _check_stiffness(cfg, pt.p.tau, dt, "p.tau")
    dims = np.cumsum([0] + [int(pt.p.weights.shape[-1]) for pt in parts])
    n, h, seg, prev, b = _plan(cfg, parts[0].p.tau, x0, dt, n_steps, schedule, lambda sp: parts[0].select(sp).tau)
    sps = [None if schedule is None else pt.select(schedule.params) for pt in parts]  # each part's stacked sets
    ws = jnp.concatenate([pt.p.weights for pt in parts], axis=-1)[None]  # (S + 1, N, d), all parts' columns
    if schedule is not None:
        ws = jnp.concatenate([ws, jnp.concatenate([sp.weights for sp in sps], axis=-1)])
    dtypes = [jax.tree.leaves(pt.carry)[0].dtype for pt in parts]  # parts may differ (f32 position, f64 rotation)
    per = []
    for pt, sp, dt_ in zip(parts, sps, dtypes):
        taus, goals = jnp.reshape(pt.p.tau, (1,)), pt.goal(pt.p)[None]
        if sp is not None:
            taus, goals = jnp.concatenate([taus, sp.tau]), jnp.concatenate([goals, pt.goal(sp)])
        tau_k = taus[seg]
        r = tau_k / taus[prev]  # τ_new / τ_old at a switch
        per.append(tuple(a.astype(dt_) for a in (tau_k, r, goals[seg], jnp.exp(-cfg.H * 0.5 * h / tau_k))))

    # forcing of every parameter set at every stage phase in one contraction, then the active set's rows
    f_all = jnp.einsum("jn,snd->jsd", b, ws)  # (R n · n_steps + 1, S + 1, d) at the distinct stage phases
    R = cfg.tableau.rows
    f_in = f_all[:-1].reshape((n_steps, R * n) + f_all.shape[1:])  # stage phases 0 … Rn − 1 of each step
    f_end = f_all[R * n :: R * n]  # (n_steps, S + 1, d) the end of each step
    f = jnp.concatenate(
        [jnp.take_along_axis(f_in, seg[:, None, None, None], axis=2)[:, :, 0],
         jnp.take_along_axis(f_end, seg[:, None, None], axis=1)],
        axis=1,
    )  # (n_steps, Rn + 1, d) of the active set
    f_prev = jnp.take_along_axis(f_in[:, 0], prev[:, None, None], axis=1)[:, 0]

    branch = cfg.branched()

    def body(carries, x):
        do_k, f_k, fp_k, per_k = x
        new = []
        for i, (pt, c, (tau, r, g, eo)) in enumerate(zip(parts, carries, per_k)):
            fi = f_k[:, dims[i]:dims[i + 1]].astype(dtypes[i])
            if schedule is not None:
                switched = lambda c, pt=pt, r=r, i=i, fi=fi: pt.switch(  # noqa: E731
                    cfg, c, r, fp_k[dims[i]:dims[i + 1]].astype(dtypes[i]), fi[0])
                if branch:
                    # a real branch when the schedule is shared by all lanes (do_k unbatched); a select under
                    # vmap when every lane has its own switch steps. The forcing rows are sliced inside the
                    # branch (passed as cond operands instead, a single rollout ran 1.5× slower)
                    c = jax.lax.cond(do_k, switched, lambda c: c, c)
                else:
                    c = jax.tree.map(lambda a, b: jnp.where(do_k, a, b), switched(c), c)
            new.append(_substeps(n, R, pt.step(cfg, h, tau, pt.goal_carry(g), eo), c, fi))
        return new, [pt.out(c) for pt, c in zip(parts, new)]

    c0 = [pt.carry for pt in parts]
    _, traj = jax.lax.scan(body, c0, (seg != prev, f, f_prev, per), length=n_steps, unroll=cfg.unroll)
    return [jnp.concatenate([pt.out(c)[None], tr], axis=0) for pt, c, tr in zip(parts, c0, traj)]


def _pos_part(p: PositionDMP, s: PositionState, select=lambda sp: sp) -> _Part:
    return _Part(p=p, carry=(s.y, s.z, s.o), step=_pos_step, switch=_pos_switch, select=select,
                 goal=lambda q: q.goal, goal_carry=lambda g: g, out=lambda c: c[0])


def _quat_part(p: QuaternionDMP, s: QuaternionState, select=lambda sp: sp) -> _Part:
    return _Part(p=p, carry=(qs.unpack(s.q), qs.unpack(s.eta), qs.unpack(s.o)), step=_quat_step,
                 switch=_quat_switch, select=select, goal=lambda q: quat.normalize(q.goal), goal_carry=qs.unpack,
                 out=lambda c: qs.pack(c[0]))


@struct.dataclass
class CartesianDMP:
    """A Cartesian DMP: position and orientation parts sharing one phase (their ``tau`` must be equal)."""

    pos: PositionDMP
    rot: QuaternionDMP


@struct.dataclass
class CartesianState:
    pos: PositionState
    rot: QuaternionState


def rollout_cartesian(cfg: DMPConfig, p: CartesianDMP, dt, n_steps: int, schedule: Optional[Schedule] = None):
    """Position (n_steps + 1, 3) and orientation (n_steps + 1, 4) of a Cartesian DMP with one shared phase and
    basis evaluation (set by ``p.pos.tau``); ``schedule.params`` is a stacked :class:`CartesianDMP`."""
    p = p.replace(pos=_check_params(cfg, p.pos, "p.pos", quaternion=False),
                  rot=_check_params(cfg, p.rot, "p.rot", quaternion=True))
    _check_single(p.pos, "p.pos")
    _check_single(p.rot, "p.rot")
    if _concrete(p.pos.tau) and _concrete(p.rot.tau) and not np.allclose(np.asarray(p.pos.tau),
                                                                          np.asarray(p.rot.tau), rtol=1e-6):
        raise ValueError(f"p.rot.tau must equal p.pos.tau (one shared phase), got {p.rot.tau} and {p.pos.tau}")
    if schedule is not None:
        schedule = _check_schedule(cfg, schedule, dt, lambda sp: (sp.pos, sp.rot), (False, True))
    parts = [_pos_part(p.pos, init_position(cfg, p.pos), lambda sp: sp.pos),
             _quat_part(p.rot, init_quaternion(cfg, p.rot), lambda sp: sp.rot)]
    y, q = _rollout_parts(cfg, parts, jnp.ones_like(p.pos.tau), dt, n_steps, schedule)
    return y, q


def integrate_position(cfg: DMPConfig, p: PositionDMP, state: PositionState, dt, n_steps: int) -> Array:
    """Positions from an arbitrary state (e.g. right after a switch): (n_steps + 1, 3)."""
    return _rollout_parts(cfg, [_pos_part(p, state)], state.x, dt, n_steps, None)[0]


def integrate_quaternion(cfg: DMPConfig, p: QuaternionDMP, state: QuaternionState, dt, n_steps: int) -> Array:
    """Orientations from an arbitrary state: (n_steps + 1, 4)."""
    return _rollout_parts(cfg, [_quat_part(p, state)], state.x, dt, n_steps, None)[0]


def rollout_position(cfg: DMPConfig, p: PositionDMP, dt, n_steps: int, schedule: Optional[Schedule] = None) -> Array:
    """Positions at t = 0, dt, …, n_steps·dt: (n_steps + 1, 3).

    With ``schedule``, the DMP ``schedule.params[j]`` takes over at output step ``schedule.steps[j]`` (the switch
    is applied at time steps[j]·dt, before integrating on), all inside one ``lax.scan``.
    """
    p = _check_params(cfg, p, "p", quaternion=False)
    _check_single(p, "p")
    if schedule is not None:
        schedule = _check_schedule(cfg, schedule, dt, lambda sp: (sp,), (False,))
    return _rollout_parts(cfg, [_pos_part(p, init_position(cfg, p))], jnp.ones_like(p.tau), dt, n_steps, schedule)[0]


def rollout_quaternion(cfg: DMPConfig, p: QuaternionDMP, dt, n_steps: int, schedule: Optional[Schedule] = None) -> Array:
    """Orientations at t = 0, dt, …, n_steps·dt: (n_steps + 1, 4), unit-norm; ``schedule`` as in
    :func:`rollout_position`."""
    p = _check_params(cfg, p, "p", quaternion=True)
    _check_single(p, "p")
    if schedule is not None:
        schedule = _check_schedule(cfg, schedule, dt, lambda sp: (sp,), (True,))
    return _rollout_parts(cfg, [_quat_part(p, init_quaternion(cfg, p))], jnp.ones_like(p.tau), dt, n_steps,
                          schedule)[0]


def batched(fn: Callable, chunk: int = 128) -> Callable:
    """``fn`` mapped over the leading axis of all its arguments, ``chunk`` lanes at a time.

    Inside a chunk the lanes are vmapped; the chunks run one after another (``jax.lax.map`` with
    ``batch_size``; a last partial chunk is vmapped on its own). Same results as ``jax.vmap(fn)``; on CPU it keeps
    the rollout's working set in cache, so thousands of rollouts run faster than one flat vmap (measured on the
    2-core dev VM, 4,096 Cartesian rollouts: 1.6× faster at ``chunk`` = 128; BENCHMARKS.md). Shared arguments
    (e.g. a schedule's ``steps`` common to all lanes) belong in ``fn``'s closure. Pure; jit the result.

    Example: ``jax.jit(dmp.batched(lambda p: dmp.rollout_cartesian(cfg, p, 0.01, 100)))(params)`` with
    ``params`` a :class:`CartesianDMP` whose leaves have a leading batch axis (B, …).
    """
    if isinstance(chunk, bool) or not isinstance(chunk, numbers.Integral) or chunk < 1:
        raise ValueError(f"chunk must be an int >= 1, got {chunk!r}")

    def run(*args):
        leaves = jax.tree.leaves(args)
        if not leaves or any(jnp.ndim(a) == 0 for a in leaves):
            raise ValueError("batched: every argument leaf needs a leading batch axis")
        size = jnp.shape(leaves[0])[0]
        if any(jnp.shape(a)[0] != size for a in leaves):
            raise ValueError(f"batched: leading axes differ: {sorted({int(jnp.shape(a)[0]) for a in leaves})}")
        return jax.lax.map(lambda a: fn(*a), args, batch_size=min(int(chunk), int(size)))

    return run


# ----------------------------------------------------------------------------------------------------------
# Fitting (one linear least-squares solve)
# ----------------------------------------------------------------------------------------------------------
def _check_demo(name: str, a, n: int) -> None:
    shape = jnp.shape(a)
    if len(shape) != 2 or shape[1] != n:
        raise ValueError(f"{name} must have shape (T, {n}), got {shape}")
    if shape[0] < 3:
        raise ValueError(f"{name} needs at least 3 samples, got {shape[0]}")
    _check_finite(name, a)


def _solve_weights(cfg: DMPConfig, x: Array, f_target: Array) -> Array:
    phi = basis(cfg, x)  # (T, N)
    A = phi.T @ phi
    lam = cfg.ridge * (jnp.trace(A) / cfg.n_basis + 1e-12)
    return jnp.linalg.solve(A + lam * jnp.eye(cfg.n_basis, dtype=A.dtype), phi.T @ f_target)


def _time_grid(T: int, dt, dtype):
    t = jnp.arange(T, dtype=dtype) * dt
    tau = jnp.asarray((T - 1) * dt, dtype)
    return t, tau


def fit_position(cfg: DMPConfig, y: Array, dt) -> PositionDMP:
    """Fit a position DMP to a demonstration y (T, 3) sampled every ``dt`` seconds; τ = (T−1)·dt.

    Velocities/accelerations by central differences; the filtered goal o(t) = g + (y₀ − g) e^{−Ht/τ} is known in
    closed form, so the forcing target is f = (τ² ÿ + D τ ẏ)/K − (o − y), fitted in one regularised solve.
    Vmappable over demonstrations.
    """
    _check_demo("y", y, 3)
    dt = _check_dt(dt)
    y = jnp.asarray(y)
    if not jnp.issubdtype(y.dtype, jnp.floating):
        y = y.astype(jnp.result_type(float))
    T = y.shape[0]
    t, tau = _time_grid(T, dt, y.dtype)
    yd = jnp.gradient(y, dt, axis=0)
    ydd = jnp.gradient(yd, dt, axis=0)
    g, y0 = y[-1], y[0]
    o = g + (y0 - g) * jnp.exp(-cfg.H * t / tau)[:, None]
    f_target = (tau**2 * ydd + cfg.D * tau * yd) / cfg.K - (o - y)
    x = jnp.exp(-cfg.alpha_x * t / tau)
    w = _solve_weights(cfg, x, f_target)
    return PositionDMP(start=y0, goal=g, tau=tau, weights=w)


def angular_velocity(q: Array, dt) -> Array:
    """Spatial angular velocity of a unit-quaternion trajectory q (T, 4) by central differences: (T, 3)."""
    q = quat.normalize(q)
    # make the sequence sign-continuous first
    dots = jnp.sum(q[1:] * q[:-1], axis=-1)
    flips = jnp.concatenate([jnp.ones((1,), q.dtype), jnp.cumprod(jnp.where(dots < 0, -1.0, 1.0).astype(q.dtype))])
    q = q * flips[:, None]
    inner = quat.to_rotvec(quat.mul(q[2:], quat.conj(q[:-2]))) / (2 * dt)
    first = quat.to_rotvec(quat.mul(q[1:2], quat.conj(q[:1]))) / dt
    last = quat.to_rotvec(quat.mul(q[-1:], quat.conj(q[-2:-1]))) / dt
    return jnp.concatenate([first, inner, last], axis=0)


def fit_quaternion(cfg: DMPConfig, q: Array, dt) -> QuaternionDMP:
    """Fit a quaternion DMP (Eqs. 4-7) to q (T, 4) (w, x, y, z), unit norm, sampled every ``dt``; τ = (T−1)·dt."""
    _check_demo("q", q, 4)
    dt = _check_dt(dt)
    _check_unit("q", q)
    q = jnp.asarray(q)
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.result_type(float))
    q = quat.normalize(q)
    T = q.shape[0]
    t, tau = _time_grid(T, dt, q.dtype)
    omega = angular_velocity(q, dt)
    eta = tau * omega
    eta_d = jnp.gradient(eta, dt, axis=0)
    g, q0 = q[-1], q[0]
    decay = jnp.exp(-cfg.H * t / tau)[:, None]
    o = quat.mul(quat.exp(decay * quat.log(quat.canonical(quat.mul(q0, quat.conj(g))))[None]), g)
    err = 2.0 * quat.log(quat.canonical(quat.mul(o, quat.conj(q))))
    f_target = (tau * eta_d + cfg.D * eta) / cfg.K - err
    x = jnp.exp(-cfg.alpha_x * t / tau)
    w = _solve_weights(cfg, x, f_target)
    return QuaternionDMP(start=q0, goal=g, tau=tau, weights=w)


__all__ = [
    "DMPConfig", "CartesianDMP", "CartesianState", "rollout_cartesian", "PositionDMP", "QuaternionDMP", "PositionState", "QuaternionState", "Schedule",
    "basis", "forcing", "init_position", "init_quaternion", "step_position", "step_quaternion",
    "position_derivatives", "quaternion_derivatives", "switch_position", "switch_quaternion",
    "rollout_position", "rollout_quaternion", "integrate_position", "integrate_quaternion", "fit_position", "fit_quaternion", "angular_velocity",
]
