"""The pose-mapping networks of the paper (Sec. 3.3, 4.3) and the two hierarchical architectures.

Components (every RNN: ``n_layers`` = 5 stacked LSTM layers of ``hidden`` = 101 units over a window of
``n_steps`` = 15 samples, then a linear layer on the last step's state — many-to-one):

    wv-RNN      (Q_R, Q_H, Q_T)  (12) → wv = (x_wv, y_wv, z_wv)            (3)
    arm-RNN     J = P_R − wv      (3) → θ1..θ4 (s0, s1, e0, e1)           (4)     Eq. 6
    wrist-RNN1  (wv, θ1..θ4)      (7) → θ5..θ7 (w0, w1, w2)               (3)     architecture A
    wrist-RNN2  (Q_R, Q_H, Q_T)  (12) → θ5..θ7                            (3)     architecture B
    single RNN  x                (28) → θ1..θ7                            (7)
    single ANN  x                (28) → θ1..θ7   (5 dense tanh layers × 101, one sample, no history)

    architecture A = wv-RNN → arm-RNN → wrist-RNN1,   architecture B = wv-RNN → arm-RNN + wrist-RNN2.

Inputs and outputs are standardised inside the network with per-feature mean/std (:class:`Scaler`) fitted on
the training data, so parameters work in natural units at the boundary (m, rad, quaternion components).

Parameters are ``flax.struct`` pytrees (:class:`RNNParams`, :class:`ANNParams`, :class:`Mapping`); the layer
sizes live in a static :class:`NetConfig`. The recurrence uses :func:`jaxho.models.lstm_layer` (one fused
gate matmul per step, hand-written backward pass). Everything is pure and un-jitted.

Dtype: a network computes in its parameters' dtype (:attr:`NetConfig.dtype`, float32 by default and in the
shipped mapping): inputs are cast to it, and :func:`apply`, :func:`predict`, :func:`stream_init` and
:func:`stream_step` return joint targets of that dtype, also under ``jax_enable_x64`` with float64 inputs. For
float64 targets train the networks with ``dtype="float64"``.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxho._checks import MAX_COORD, is_concrete, tracked_ok
from jaxho.mimic.tracking import N_INPUT, SLICES, reference_hemisphere
from jaxho.models import lstm_layer

__all__ = [
    "NetConfig", "Scaler", "RNNParams", "ANNParams", "Mapping", "StreamState", "COMPONENTS", "ARCHS",
    "component_config", "init", "apply", "windows", "component_inputs", "predict", "stream_init",
    "stream_step", "fit_scaler", "n_params",
]

_DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


@flax.struct.dataclass
class NetConfig:
    """Static sizes of one network. kind: "rnn" or "ann"; dtype: "float32" or "float64"."""

    kind: str = flax.struct.field(pytree_node=False, default="rnn")
    n_in: int = flax.struct.field(pytree_node=False, default=N_INPUT)
    n_out: int = flax.struct.field(pytree_node=False, default=7)
    hidden: int = flax.struct.field(pytree_node=False, default=101)
    n_layers: int = flax.struct.field(pytree_node=False, default=5)
    n_steps: int = flax.struct.field(pytree_node=False, default=15)
    dtype: str = flax.struct.field(pytree_node=False, default="float32")

    def validate(self) -> "NetConfig":
        if self.kind not in ("rnn", "ann"):
            raise ValueError(f"config.kind must be 'rnn' or 'ann', got {self.kind!r}")
        for name in ("n_in", "n_out", "hidden", "n_layers", "n_steps"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"config.{name} must be a positive int, got {v!r}")
        if self.dtype not in _DTYPES:
            raise ValueError(f"config.dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}")
        return self

    def to_dict(self) -> dict:
        return dict(kind=self.kind, n_in=int(self.n_in), n_out=int(self.n_out), hidden=int(self.hidden),
                    n_layers=int(self.n_layers), n_steps=int(self.n_steps), dtype=self.dtype)


@flax.struct.dataclass
class Scaler:
    """Per-feature standardisation: mean, std (d,)."""

    mean: jax.Array
    std: jax.Array

    def norm(self, x):
        return (x - self.mean) / self.std

    def denorm(self, z):
        return z * self.std + self.mean


@flax.struct.dataclass
class RNNParams:
    """lstm: per layer (w_x (d_in, 4H), w_h (H, 4H), b (4H,)); w_out (H, n_out), b_out (n_out,)."""

    lstm: tuple
    w_out: jax.Array
    b_out: jax.Array
    x_scale: Scaler
    y_scale: Scaler


@flax.struct.dataclass
class ANNParams:
    """dense: per hidden layer (w (d_in, H), b (H,)); w_out (H, n_out), b_out (n_out,)."""

    dense: tuple
    w_out: jax.Array
    b_out: jax.Array
    x_scale: Scaler
    y_scale: Scaler


# Component name → (inputs, outputs); inputs name pieces built by component_inputs.
COMPONENTS: dict[str, tuple[int, int]] = {
    "wv": (12, 3), "arm": (3, 4), "wrist1": (7, 3), "wrist2": (12, 3), "single_rnn": (28, 7), "single_ann": (28, 7),
}
#: Architecture → its components (in evaluation order).
ARCHS: dict[str, tuple[str, ...]] = {
    "A": ("wv", "arm", "wrist1"), "B": ("wv", "arm", "wrist2"), "single_rnn": ("single_rnn",),
    "single_ann": ("single_ann",),
}


def component_config(name: str, **overrides) -> NetConfig:
    """Config of component ``name`` (a key of :data:`COMPONENTS`); overrides e.g. hidden, n_layers, n_steps."""
    if name not in COMPONENTS:
        raise ValueError(f"name must be one of {sorted(COMPONENTS)}, got {name!r}")
    n_in, n_out = COMPONENTS[name]
    kind = "ann" if name == "single_ann" else "rnn"
    return NetConfig(kind=kind, n_in=n_in, n_out=n_out, **overrides).validate()


def init(key: jax.Array, cfg: NetConfig, x_scale: Scaler | None = None, y_scale: Scaler | None = None):
    """Fresh parameters for ``cfg``: LSTM w_x LeCun-normal, w_h orthogonal, forget bias 1; ANN LeCun-normal."""
    cfg.validate()
    dt = _DTYPES[cfg.dtype]
    H = cfg.hidden
    ident = lambda d: Scaler(jnp.zeros((d,), dt), jnp.ones((d,), dt))  # noqa: E731
    x_scale = x_scale if x_scale is not None else ident(cfg.n_in)
    y_scale = y_scale if y_scale is not None else ident(cfg.n_out)
    keys = jax.random.split(key, cfg.n_layers + 1)
    lecun = jax.nn.initializers.lecun_normal()
    w_out = lecun(keys[-1], (H, cfg.n_out), dt)
    b_out = jnp.zeros((cfg.n_out,), dt)
    if cfg.kind == "ann":
        dense = tuple(
            (lecun(keys[k], (cfg.n_in if k == 0 else H, H), dt), jnp.zeros((H,), dt)) for k in range(cfg.n_layers))
        return ANNParams(dense=dense, w_out=w_out, b_out=b_out, x_scale=x_scale, y_scale=y_scale)
    ortho = jax.nn.initializers.orthogonal(column_axis=-1)
    layers = []
    for k in range(cfg.n_layers):
        k1, k2 = jax.random.split(keys[k])
        d_in = cfg.n_in if k == 0 else H
        b = jnp.zeros((4 * H,), dt).at[H:2 * H].set(1.0)
        layers.append((lecun(k1, (d_in, 4 * H), dt), ortho(k2, (H, 4 * H), dt), b))
    return RNNParams(lstm=tuple(layers), w_out=w_out, b_out=b_out, x_scale=x_scale, y_scale=y_scale)


def n_params(params) -> int:
    """Trainable parameter count (scalers excluded)."""
    p = params.replace(x_scale=None, y_scale=None)
    return int(sum(np.prod(a.shape) for a in jax.tree_util.tree_leaves(p)))


def apply_normalized(cfg: NetConfig, params, x: jax.Array) -> jax.Array:
    """Standardised output. RNN: x (B, T, n_in) → (B, n_out) from the last step; ANN: x (B, n_in) → (B, n_out)."""
    dt = params.w_out.dtype
    z = params.x_scale.norm(jnp.asarray(x, dt))
    if cfg.kind == "ann":
        for w, b in params.dense:
            z = jnp.tanh(z @ w + b)
        return z @ params.w_out + params.b_out
    hs = jnp.swapaxes(z, 0, 1)  # (T, B, d) time-major
    zero = jnp.zeros((hs.shape[1], cfg.hidden), dt)
    for w_x, w_h, b in params.lstm:
        hs = lstm_layer(w_x, w_h, b, hs, zero, zero)
    return hs[-1] @ params.w_out + params.b_out


def apply(cfg: NetConfig, params, x: jax.Array) -> jax.Array:
    """Output in natural units, in the parameters' dtype (x is cast to it); shapes as :func:`apply_normalized`."""
    return params.y_scale.denorm(apply_normalized(cfg, params, x))


def fit_scaler(x: jax.Array, min_std: float = 1e-3) -> Scaler:
    """Scaler of the features of x (N, d) (std floored at ``min_std``)."""
    x = jnp.asarray(x)
    return Scaler(mean=x.mean(0), std=jnp.maximum(x.std(0), min_std))


def windows(x: jax.Array, n_steps: int) -> jax.Array:
    """Sliding windows of one trajectory: x (T, d) → (T, n_steps, d); row t holds samples t−n+1..t, the
    start padded with sample 0 (what a streaming filter sees before its history fills)."""
    T = x.shape[0]
    idx = jnp.arange(T)[:, None] + jnp.arange(-n_steps + 1, 1)[None, :]
    return x[jnp.maximum(idx, 0)]


def _q12(x):
    s = SLICES
    return jnp.concatenate([x[..., s["Q_R"]], x[..., s["Q_H"]], x[..., s["Q_T"]]], -1)


def component_inputs(name: str, x: jax.Array, wv: jax.Array | None = None, theta_arm: jax.Array | None = None):
    """Input features of component ``name`` from tracking x (..., 28) (and, where used, wv (..., 3) and
    θ1..θ4 (..., 4)): wv/wrist2 → (Q_R, Q_H, Q_T); arm → J = P_R − wv (Eq. 6); wrist1 → (wv, θ1..θ4)."""
    if name in ("wv", "wrist2"):
        return _q12(x)
    if name == "arm":
        return x[..., SLICES["P_R"]] - wv
    if name == "wrist1":
        return jnp.concatenate([wv, theta_arm], -1)
    if name in ("single_rnn", "single_ann"):
        return x
    raise ValueError(f"name must be one of {sorted(COMPONENTS)}, got {name!r}")


@flax.struct.dataclass
class Mapping:
    """A trained human→robot mapping: architecture ``arch`` (a key of :data:`ARCHS`), its components'
    parameters ``nets`` (dict name → params) and configs ``cfgs`` (static tuple of (name, NetConfig))."""

    nets: dict
    arch: str = flax.struct.field(pytree_node=False)
    cfgs: tuple = flax.struct.field(pytree_node=False)

    def cfg(self, name: str) -> NetConfig:
        return dict(self.cfgs)[name]


def _rnn_traj(m: Mapping, name: str, feats: jax.Array) -> jax.Array:
    cfg = m.cfg(name)
    return apply(cfg, m.nets[name], windows(feats, cfg.n_steps))


def _check_x(name: str, x, lead: int):
    """Shape check; device quaternions into the reference hemisphere (:func:`tracking.reference_hemisphere`)."""
    x = jnp.asarray(x)
    if x.ndim != lead + 1 or x.shape[-1] != N_INPUT or (lead and x.shape[0] < 1):
        want = f"(T, {N_INPUT}) with T >= 1" if lead else f"({N_INPUT},)"
        raise ValueError(f"{name} must have shape {want}, got {x.shape}")
    return reference_hemisphere(x)


def hold_last_good(x: jax.Array) -> jax.Array:
    """Tracker dropouts gated out of x (T, 28): a sample with any non-finite entry (or one beyond ``MAX_COORD``,
    :func:`jaxho._checks.tracked_ok`: a finite float64 beyond float32's range became inf in the float32 networks
    and NaN joint targets) is replaced by the last sample that had none (leading bad samples by the first good one), as :func:`stream_step` does one sample at
    a time; unchanged where every sample is good (and left as is if none is)."""
    ok = tracked_ok(x)
    idx = jnp.arange(x.shape[0])
    k = jax.lax.cummax(jnp.where(ok, idx, -1))
    return x[jnp.where(k >= 0, k, jnp.argmax(ok))]


def predict(m: Mapping, x: jax.Array) -> jax.Array:
    """Joint targets θ1..θ7 along one trajectory: x (T, 28) → (T, 7) (each row from samples ≤ t only, from the
    first good sample on; rows before it take that first good sample, which an online loop waits for:
    :func:`stream_init` refuses a bad first sample).

    Samples with NaN or inf (tracker dropouts) are replaced by the last good one (:func:`hold_last_good`), so a
    dropout never turns into a NaN joint target; quaternions of either sign are accepted. θ is the networks'
    raw output: clip it to the robot's joint limits before commanding it (:func:`jaxho.mimic.demo.score` does).
    θ has the networks' parameter dtype, not x's (module docstring: Dtype)."""
    if m.arch not in ARCHS:
        raise ValueError(f"arch must be one of {sorted(ARCHS)}, got {m.arch!r}")
    x = hold_last_good(_check_x("x", x, 1))
    if m.arch == "single_ann":
        return apply(m.cfg("single_ann"), m.nets["single_ann"], x)
    if m.arch == "single_rnn":
        return _rnn_traj(m, "single_rnn", x)
    wv = _rnn_traj(m, "wv", component_inputs("wv", x))
    th_arm = _rnn_traj(m, "arm", component_inputs("arm", x, wv=wv))
    wrist = "wrist1" if m.arch == "A" else "wrist2"
    th_wrist = _rnn_traj(m, wrist, component_inputs(wrist, x, wv=wv, theta_arm=th_arm))
    return jnp.concatenate([th_arm, th_wrist], -1)


# ----------------------------------------------------------------------------------------------- streaming


@flax.struct.dataclass
class StreamState:
    """Per-component input histories for one-sample-at-a-time inference: name → (n_steps, n_in) buffer;
    ``last`` (28,) the last good tracking sample (the dropout gate's hold)."""

    buf: dict
    last: jax.Array


def stream_init(m: Mapping, x0: jax.Array) -> tuple[StreamState, jax.Array]:
    """Consume the first sample x0 (28,): every history filled with it (as :func:`windows` pads) →
    (state, θ_0 (7,)); continue with :func:`stream_step` from the second sample on."""
    x0 = _check_x("x0", x0, 0)
    if is_concrete(x0) and not bool(tracked_ok(np.asarray(x0), np)):
        raise ValueError(f"x0 must be finite with every entry below {MAX_COORD:g} in magnitude: start the stream "
                         "at the first sample the tracker delivered whole")
    st = {}
    for name in ARCHS[m.arch]:
        cfg = m.cfg(name)
        if cfg.kind == "rnn":
            st[name] = jnp.zeros((cfg.n_steps, cfg.n_in), m.nets[name].w_out.dtype)
    th, state = _stream(m, StreamState(buf=st, last=x0), x0, fill=True)
    return state, th


def _push(buf, v, fill):
    if fill:
        return jnp.broadcast_to(v, buf.shape).astype(buf.dtype)
    return jnp.concatenate([buf[1:], v[None].astype(buf.dtype)], 0)


def _stream(m: Mapping, state: StreamState, x_t, fill=False):
    b = dict(state.buf)

    def run(name, feats):
        b[name] = _push(b[name], feats, fill)
        return apply(m.cfg(name), m.nets[name], b[name][None])[0]

    if m.arch == "single_ann":
        th = apply(m.cfg("single_ann"), m.nets["single_ann"], x_t[None])[0]
    elif m.arch == "single_rnn":
        th = run("single_rnn", x_t)
    else:
        wv = run("wv", component_inputs("wv", x_t))
        th_arm = run("arm", component_inputs("arm", x_t, wv=wv))
        wrist = "wrist1" if m.arch == "A" else "wrist2"
        th = jnp.concatenate([th_arm, run(wrist, component_inputs(wrist, x_t, wv=wv, theta_arm=th_arm))], -1)
    return th, StreamState(buf=b, last=x_t.astype(state.last.dtype))


def stream_step(m: Mapping, state: StreamState, x_t: jax.Array) -> tuple[StreamState, jax.Array]:
    """One tracking sample x_t (28,) → (new state, θ (7,)); equals the row of :func:`predict` at that time.
    A sample with NaN or inf (a tracker dropout) is replaced by the last good one. θ has the networks' parameter
    dtype (module docstring: Dtype)."""
    x_t = _check_x("x_t", x_t, 0)
    x_t = jnp.where(tracked_ok(x_t), x_t, state.last.astype(x_t.dtype))
    th, state = _stream(m, state, x_t)
    return state, th

