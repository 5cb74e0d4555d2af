"""Hierarchical training of the pose-mapping components (Sec. 4.2), vmapped over networks, and checkpoints.

Training data per component, from a :class:`~jaxho.mimic.demos.Pairs` set and Baxter's forward kinematics
of the *recorded* joints θ (what the paper computes "using Baxter robot-wrist forward kinematics"):

    wv-RNN      (Q_R, Q_H, Q_T) from the Vive          → wv = p_ee(θ) − J(θ)            (m)
    arm-RNN     J(θ), the w1 origin by FK                → θ1..θ4                          (rad)
    wrist-RNN1  (wv(θ), θ1..θ4)                          → θ5..θ7
    wrist-RNN2  (Q_R, Q_H, Q_T)                          → θ5..θ7
    single RNN / ANN: the 28-vector                      → θ1..θ7

So every component is trained on its own targets (hierarchically: the lower components' *targets* are the
upper components' inputs); at inference the chain runs on predictions (:func:`jaxho.mimic.networks.predict`).

Vectorised training: components with the same layer sizes are trained *together* as one stacked pytree — each
is initialised at its own size and zero-padded to the widest (zero inputs and zero extra rows/columns get zero
gradients, so they stay inert), losses are masked to each lane's own outputs — and one optimiser step is
``jax.vmap``-ed over the
stack; a jitted "epoch" is a ``lax.scan`` over ``log_every`` steps that samples its own mini-batches of
15-sample windows in-graph. Each lane is an independent network with its own data set, Adam state and
gradient clipping, exactly as if trained alone.

Loss: mean squared error of the standardised outputs. Training error (Table 1): mean absolute error in
natural units (rad; m for wv) over a fixed sample of training windows.

Checkpoints (``save_mapping`` / ``load_mapping``): orbax, or one msgpack file for shipping, with the configs as
JSON next to the parameters.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxho import checkpoint
from jaxho._checks import finite_at_least
from jaxho.mimic import networks, retarget
from jaxho.mimic.demos import Pairs
from jaxho.robots import Robot

__all__ = ["TrainConfig", "fk_labels", "component_data", "train_stack", "train_components", "save_mapping",
           "load_mapping", "training_error"]


@flax.struct.dataclass
class TrainConfig:
    """Static optimisation settings: Adam with cosine decay from ``lr`` to ``lr * lr_end``, global-norm clipping."""

    n_steps: int = flax.struct.field(pytree_node=False, default=2000)
    batch: int = flax.struct.field(pytree_node=False, default=64)
    lr: float = flax.struct.field(pytree_node=False, default=2e-3)
    lr_end: float = flax.struct.field(pytree_node=False, default=0.05)
    clip: float = flax.struct.field(pytree_node=False, default=1.0)
    log_every: int = flax.struct.field(pytree_node=False, default=250)
    n_eval: int = flax.struct.field(pytree_node=False, default=2048)

    def validate(self) -> "TrainConfig":
        for name in ("n_steps", "batch", "log_every", "n_eval"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"tcfg.{name} must be a positive int, got {v!r}")
        for name in ("lr", "lr_end", "clip"):
            finite_at_least(f"tcfg.{name}", getattr(self, name), 0.0, strict=name != "lr_end")
        return self


def fk_labels(robot: Robot, theta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(wv, J) of recorded joints theta (..., 7) → (..., 3) each (Eq. 6, world frame). Pure; jit outside."""
    shape = theta.shape[:-1]
    flat = theta.reshape(-1, 7)
    wv, J = jax.vmap(lambda t: retarget.wrist_vector(robot, t))(flat)
    return wv.reshape(shape + (3,)), J.reshape(shape + (3,))


def component_data(name: str, pairs: Pairs, wv: jax.Array, J: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(inputs (n, T, d_in), targets (n, T, d_out)) of component ``name`` (module docstring)."""
    th = pairs.theta
    x = pairs.x
    if name == "wv":
        return networks.component_inputs("wv", x), wv
    if name == "arm":
        return J, th[..., :4]
    if name == "wrist1":
        return jnp.concatenate([wv, th[..., :4]], -1), th[..., 4:]
    if name == "wrist2":
        return networks.component_inputs("wrist2", x), th[..., 4:]
    if name in ("single_rnn", "single_ann"):
        return x, th
    raise ValueError(f"name must be one of {sorted(networks.COMPONENTS)}, got {name!r}")


def _gather(xs, ys, i, t, n_steps):
    """Windows of one lane: xs (n, T, d), ys (n, T, o), i, t (B,) → (B, n_steps, d), (B, o)."""
    tt = jnp.maximum(t[:, None] + jnp.arange(-n_steps + 1, 1)[None, :], 0)
    return xs[i[:, None], tt], ys[i, t]


def _pad(a, width):
    return jnp.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, width - a.shape[-1])])


def training_error(cfg, params, xs, ys, key, n_eval):
    """Mean absolute error (natural units) over ``n_eval`` random windows of xs (n, T, d) / ys (n, T, o)."""
    n, T = xs.shape[:2]
    ki, kt = jax.random.split(key)
    i = jax.random.randint(ki, (n_eval,), 0, n)
    t = jax.random.randint(kt, (n_eval,), 0, T)
    xb, yb = _gather(xs, ys, i, t, cfg.n_steps)
    if cfg.kind == "ann":
        xb = xb[:, -1]
    return jnp.mean(jnp.abs(networks.apply(cfg, params, xb) - yb), 0)


def train_stack(key: jax.Array, cfgs: list, data: list, tcfg: TrainConfig = TrainConfig(), verbose: bool = False):
    """Train several networks of one kind and size together (vmapped over the stack).

    cfgs: list of :class:`~jaxho.mimic.networks.NetConfig` (same kind, hidden, n_layers, n_steps);
    data: list of (inputs (n, T, d_k), targets (n, T, o_k)), the same n and T for all.
    Returns (list of trained params, each sliced to its own sizes, dict with "loss" (n_logs, K) history,
    "train_mae" list of (o_k,) arrays, "seconds", "compile_seconds").
    """
    tcfg.validate()
    if len(cfgs) != len(data) or not cfgs:
        raise ValueError(f"cfgs and data must be non-empty lists of equal length, got {len(cfgs)}, {len(data)}")
    base = cfgs[0]
    for c in cfgs:
        c.validate()
        if (c.kind, c.hidden, c.n_layers, c.n_steps, c.dtype) != (base.kind, base.hidden, base.n_layers,
                                                                 base.n_steps, base.dtype):
            raise ValueError("cfgs must share kind, hidden, n_layers, n_steps and dtype to be stacked")
    shapes = {(x.shape[:2], y.shape[:2]) for x, y in data}
    if len(shapes) != 1:
        raise ValueError(f"data sets must share (n, T); got {shapes}")
    for c, (x, y) in zip(cfgs, data):
        if x.shape[-1] != c.n_in or y.shape[-1] != c.n_out:
            raise ValueError(f"data widths {x.shape[-1]}/{y.shape[-1]} do not match config {c.n_in}/{c.n_out}")
        if not (bool(jnp.all(jnp.isfinite(x))) and bool(jnp.all(jnp.isfinite(y)))):
            raise ValueError("data contains non-finite values")
    dt = networks._DTYPES[base.dtype]
    d_max = max(c.n_in for c in cfgs)
    o_max = max(c.n_out for c in cfgs)
    big = base.replace(n_in=d_max, n_out=o_max)
    K = len(cfgs)
    xs = jnp.stack([_pad(jnp.asarray(x, dt), d_max) for x, _ in data])  # (K, n, T, d_max)
    ys = jnp.stack([_pad(jnp.asarray(y, dt), o_max) for _, y in data])  # (K, n, T, o_max)
    out_mask = jnp.stack([(jnp.arange(o_max) < c.n_out).astype(dt) for c in cfgs])  # (K, o_max)

    def scaler(x, w):
        s = networks.fit_scaler(x.reshape(-1, x.shape[-1]))
        valid = jnp.arange(x.shape[-1]) < w
        return networks.Scaler(jnp.where(valid, s.mean, 0.0), jnp.where(valid, s.std, 1.0))

    k_init, k_ep = jax.random.split(key)
    params = []
    for k, c in enumerate(cfgs):  # lane k: initialised at its own size, then zero-padded
        p = networks.init(jax.random.fold_in(k_init, k), c)
        p = _pad_params(p, c, d_max, o_max).replace(x_scale=scaler(xs[k], c.n_in), y_scale=scaler(ys[k], c.n_out))
        params.append(p)
    params = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *params)
    sched = optax.cosine_decay_schedule(tcfg.lr, tcfg.n_steps, alpha=tcfg.lr_end)
    opt = optax.chain(optax.clip_by_global_norm(tcfg.clip), optax.adam(sched))
    opt_state = jax.vmap(opt.init)(params)
    n, T = xs.shape[1:3]

    def loss_fn(p, xb, yb, mask):
        if big.kind == "ann":
            xb = xb[:, -1]
        z = networks.apply_normalized(big, p, xb)
        err = (z - p.y_scale.norm(yb)) * mask
        return jnp.sum(err * err) / (xb.shape[0] * jnp.sum(mask))

    def lane_step(p, s, x, y, mask, key):
        ki, kt = jax.random.split(key)
        i = jax.random.randint(ki, (tcfg.batch,), 0, n)
        t = jax.random.randint(kt, (tcfg.batch,), 0, T)
        xb, yb = _gather(x, y, i, t, big.n_steps)
        loss, g = jax.value_and_grad(loss_fn)(p, xb, yb, mask)
        g = g.replace(x_scale=jax.tree_util.tree_map(jnp.zeros_like, g.x_scale),
                      y_scale=jax.tree_util.tree_map(jnp.zeros_like, g.y_scale))
        upd, s = opt.update(g, s, p)
        p = optax.apply_updates(p, upd)
        return p, s, loss

    @jax.jit
    def epoch(params, opt_state, xs, ys, key):
        def body(carry, k):
            p, s = carry
            lane_keys = jax.vmap(lambda i: jax.random.fold_in(k, i))(jnp.arange(K))
            p, s, loss = jax.vmap(lane_step)(p, s, xs, ys, out_mask, lane_keys)
            return (p, s), loss

        (params, opt_state), losses = jax.lax.scan(body, (params, opt_state), jax.random.split(key, tcfg.log_every))
        return params, opt_state, losses.mean(0)

    history = []
    t0 = time.perf_counter()
    t_compile = None
    n_epochs = -(-tcfg.n_steps // tcfg.log_every)
    for e in range(n_epochs):
        k_ep, k = jax.random.split(k_ep)
        params, opt_state, loss = epoch(params, opt_state, xs, ys, k)
        loss = np.asarray(loss)
        if t_compile is None:
            t_compile = time.perf_counter() - t0
        history.append(loss)
        if verbose:
            print(f"  step {(e + 1) * tcfg.log_every:6d}  loss " + " ".join(f"{v:.4g}" for v in loss), flush=True)
    seconds = time.perf_counter() - t0
    out, maes = [], []
    k_eval = jax.random.PRNGKey(12345)
    for k, c in enumerate(cfgs):
        p = jax.tree_util.tree_map(lambda a: a[k], params)
        p = _slice(p, c)
        out.append(p)
        x, y = data[k]
        maes.append(np.asarray(jax.jit(training_error, static_argnums=(0, 5))(c, p, jnp.asarray(x, dt),
                                                                             jnp.asarray(y, dt), k_eval, tcfg.n_eval)))
    return out, {"loss": np.stack(history), "train_mae": maes, "seconds": seconds, "compile_seconds": t_compile}


def _pad_params(p, c: networks.NetConfig, d_max: int, o_max: int):
    """Params of c zero-padded to d_max inputs and o_max outputs (the extra rows/columns are inert)."""
    pr = lambda a, n: jnp.pad(a, [(0, n - a.shape[0])] + [(0, 0)] * (a.ndim - 1))  # noqa: E731
    w_out = jnp.pad(p.w_out, [(0, 0), (0, o_max - c.n_out)])
    b_out = jnp.pad(p.b_out, [(0, o_max - c.n_out)])
    xs = networks.Scaler(jnp.pad(p.x_scale.mean, (0, d_max - c.n_in)),
                         jnp.pad(p.x_scale.std, (0, d_max - c.n_in), constant_values=1.0))
    ys = networks.Scaler(jnp.pad(p.y_scale.mean, (0, o_max - c.n_out)),
                         jnp.pad(p.y_scale.std, (0, o_max - c.n_out), constant_values=1.0))
    if c.kind == "ann":
        dense = ((pr(p.dense[0][0], d_max), p.dense[0][1]),) + tuple(p.dense[1:])
        return networks.ANNParams(dense=dense, w_out=w_out, b_out=b_out, x_scale=xs, y_scale=ys)
    first = (pr(p.lstm[0][0], d_max),) + tuple(p.lstm[0][1:])
    return networks.RNNParams(lstm=(first,) + tuple(p.lstm[1:]), w_out=w_out, b_out=b_out, x_scale=xs, y_scale=ys)


def _slice(p, c: networks.NetConfig):
    """Params of a padded network cut to c.n_in inputs and c.n_out outputs."""
    xs = networks.Scaler(p.x_scale.mean[: c.n_in], p.x_scale.std[: c.n_in])
    ys = networks.Scaler(p.y_scale.mean[: c.n_out], p.y_scale.std[: c.n_out])
    w_out, b_out = p.w_out[:, : c.n_out], p.b_out[: c.n_out]
    if c.kind == "ann":
        dense = ((p.dense[0][0][: c.n_in], p.dense[0][1]),) + tuple(p.dense[1:])
        return networks.ANNParams(dense=dense, w_out=w_out, b_out=b_out, x_scale=xs, y_scale=ys)
    first = (p.lstm[0][0][: c.n_in],) + tuple(p.lstm[0][1:])
    return networks.RNNParams(lstm=(first,) + tuple(p.lstm[1:]), w_out=w_out, b_out=b_out, x_scale=xs, y_scale=ys)


def train_components(key: jax.Array, robot: Robot, jobs: dict, tcfg: TrainConfig = TrainConfig(),
                     net_overrides: dict | None = None, verbose: bool = False):
    """Train named components on named pair sets.

    jobs: {label: (component name, Pairs)}, e.g. {"hyb/wv": ("wv", hybrid), "lfd/wv": ("wv", lfd)}.
    All RNN jobs are trained in one vmapped stack, ANN jobs in another. Returns ({label: params},
    {label: NetConfig}, {label: info}) with info holding "train_mae" (o,), "seconds" (of its stack).
    """
    net_overrides = net_overrides or {}
    cache: dict = {}
    fk = jax.jit(lambda th: fk_labels(robot, th))
    prepared = {}
    for label, (name, pairs) in jobs.items():
        if id(pairs) not in cache:
            cache[id(pairs)] = fk(pairs.theta)
        wv, J = cache[id(pairs)]
        prepared[label] = (networks.component_config(name, **net_overrides), component_data(name, pairs, wv, J))
    params, cfgs, infos = {}, {}, {}
    for kind in ("rnn", "ann"):
        labels = [lb for lb, (c, _) in prepared.items() if c.kind == kind]
        if not labels:
            continue
        if verbose:
            print(f"training {kind} stack: {labels}", flush=True)
        key, k = jax.random.split(key)
        ps, info = train_stack(k, [prepared[lb][0] for lb in labels], [prepared[lb][1] for lb in labels], tcfg,
                               verbose=verbose)
        for j, lb in enumerate(labels):
            params[lb] = ps[j]
            cfgs[lb] = prepared[lb][0]
            infos[lb] = {"train_mae": info["train_mae"][j], "seconds": info["seconds"],
                         "compile_seconds": info["compile_seconds"], "loss": info["loss"][:, j]}
    return params, cfgs, infos


# ----------------------------------------------------------------------------------------------- checkpoints


def save_mapping(path: str | os.PathLike, m: networks.Mapping, extra: dict | None = None,
                 portable: bool = False) -> Path:
    """Write a :class:`~jaxho.mimic.networks.Mapping` to directory ``path``: the parameters + mapping.json.

    The parameters go to an orbax checkpoint (``params/``), or with ``portable=True`` to one flax msgpack file
    (``params.msgpack``, its SHA-256 in mapping.json): the shipped form, a single small file.
    """
    path = Path(path).absolute()
    path.mkdir(parents=True, exist_ok=True)
    meta = {"format": "jaxho-mimic-v1", "arch": m.arch, "cfgs": {n: c.to_dict() for n, c in m.cfgs},
            "extra": extra or {}}
    if portable:
        meta["params_sha256"] = checkpoint.write_params(path / _MSGPACK, m.nets)
    else:
        import orbax.checkpoint as ocp

        host = jax.tree_util.tree_map(lambda a: np.asarray(a), m.nets)
        ckpt = ocp.StandardCheckpointer()
        ckpt.save(path / "params", host, force=True)
        ckpt.wait_until_finished()
    (path / "mapping.json").write_text(json.dumps(meta, indent=1))  # last: it describes complete parameters
    return path


_MSGPACK = "params.msgpack"


def load_mapping(path: str | os.PathLike) -> networks.Mapping:
    """Rebuild a Mapping written by :func:`save_mapping` (configs from JSON, parameters from either form).

    Raises ValueError naming the file when it is missing, not a jaxho mimic checkpoint, corrupt, or does not
    match its configs.
    """
    path = Path(path).absolute()
    mfile = path / "mapping.json"
    if not mfile.exists():
        raise ValueError(f"path: {mfile} not found")
    try:
        meta = json.loads(mfile.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"path: {mfile} is not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != "jaxho-mimic-v1" or meta.get("arch") not in networks.ARCHS:
        raise ValueError(f"path: {mfile} is not a jaxho-mimic-v1 checkpoint")
    want, got = networks.ARCHS[meta["arch"]], meta.get("cfgs")
    if not isinstance(got, dict) or set(got) != set(want):
        raise ValueError(f"path: {mfile}: cfgs must hold one config for each of {sorted(want)} (architecture "
                         f"{meta['arch']!r}), got {sorted(got) if isinstance(got, dict) else got!r}")
    try:
        cfgs = tuple((n, networks.NetConfig(**c).validate()) for n, c in meta["cfgs"].items())
        abstract = {n: jax.eval_shape(lambda c=c: networks.init(jax.random.PRNGKey(0), c)) for n, c in cfgs}
    except (TypeError, ValueError, AttributeError) as e:
        raise ValueError(f"path: {mfile}: invalid component config ({type(e).__name__}: {e})") from None
    if (path / _MSGPACK).exists():
        # the checksum is required here (every portable mapping has one): a missing one fails like a wrong one
        nets = checkpoint.read_params(path / _MSGPACK, abstract, meta.get("params_sha256", ""), mfile)
    elif (path / "params").is_dir():
        import orbax.checkpoint as ocp

        try:
            nets = ocp.StandardCheckpointer().restore(path / "params", abstract)
        except Exception as e:  # orbax raises many types for a damaged folder
            raise ValueError(f"path: {path / 'params'}: cannot restore ({type(e).__name__}: {e})") from None
        checkpoint.check_params_finite(nets, f"path: {path / 'params'}")
    else:
        raise ValueError(f"path: {path} has mapping.json but neither {_MSGPACK} nor params/")
    # device arrays: restored numpy weights would be copied in on every jitted stream_step (+30 % per sample)
    nets = jax.tree_util.tree_map(lambda a, t: jnp.asarray(a, t.dtype), nets, abstract)
    return networks.Mapping(nets=nets, arch=meta["arch"], cfgs=cfgs)
