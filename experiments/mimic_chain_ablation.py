"""Architecture A's error budget: its components on the held-out rallies with true vs predicted upstream inputs.

    python experiments/mimic_chain_ablation.py [DATA.npz] [CHECKPOINT_DIR]

Reads the pair cache and the architecture-A checkpoint that ``experiments/mimic_tables.py`` wrote
(defaults: the newest ``runs/mimic/data_full_*.npz`` and ``runs/mimic/full/A``) and prints Table-2 errors
when wrist-RNN1 / the arm-RNN get the labels' wv, J and θ1..θ4 (forward kinematics of the recorded joints)
instead of the upstream networks' predictions.
"""
import sys
from pathlib import Path

import jaxho  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np

from jaxho import robots
from jaxho.mimic import metrics, retarget, train
from jaxho.mimic import networks as N
R = robots.load("baxter")
ROOT = Path(__file__).resolve().parents[1]
data = sys.argv[1] if len(sys.argv) > 1 else str(max((ROOT / "runs" / "mimic").glob("data_full_*.npz"), key=lambda p: p.stat().st_mtime))
ck = sys.argv[2] if len(sys.argv) > 2 else str(ROOT / "runs" / "mimic" / "full")
z = np.load(data)
x = jnp.asarray(z["test.x"]); th = jnp.asarray(z["test.theta"]); hp = jnp.asarray(z["test.hand_pos"]); hq = jnp.asarray(z["test.hand_quat"])
m = train.load_mapping(Path(ck) / "A")
wv_t, J_t = jax.jit(lambda t: train.fk_labels(R, t))(th)
def run(name, feats):
    c = m.cfg(name); return jax.vmap(lambda f: N.apply(c, m.nets[name], N.windows(f, c.n_steps)))(feats)
wv_p = run("wv", N.component_inputs("wv", x))
arm_p = run("arm", N.component_inputs("arm", x, wv=wv_p))
lo, hi = jnp.asarray(R.q_low), jnp.asarray(R.q_high)
ee = jax.jit(jax.vmap(jax.vmap(lambda t: retarget.ee_pose(R, jnp.clip(t, lo, hi)))))
def rep(lbl, arm, wrist):
    e = ee(jnp.concatenate([arm, wrist], -1)); s = metrics.summary(hp, hq, e[..., :3], e[..., 3:])
    print(f"{lbl:40s} pos {s['pos']:.4f} quat {s['quat']:.3f} angle {s['angle_mean']:.3f} arm MAE {float(jnp.mean(jnp.abs(arm-th[...,:4]))):.3f} wrist MAE {float(jnp.mean(jnp.abs(wrist-th[...,4:]))):.3f}")
rep("A as is", arm_p, run("wrist1", jnp.concatenate([wv_p, arm_p], -1)))
rep("wrist1 fed true wv, true arm", th[..., :4], run("wrist1", jnp.concatenate([wv_t, th[..., :4]], -1)))
rep("predicted arm, wrist1 fed true wv/arm", arm_p, run("wrist1", jnp.concatenate([wv_t, th[..., :4]], -1)))
rep("true arm, wrist1 fed pred wv/arm", th[..., :4], run("wrist1", jnp.concatenate([wv_p, arm_p], -1)))
rep("arm from true J", run("arm", J_t), run("wrist1", jnp.concatenate([wv_p, arm_p], -1)))
print("wv MAE (m)", float(jnp.mean(jnp.abs(wv_p - wv_t))), "J err (m)", float(jnp.mean(jnp.linalg.norm(x[..., 0:3] - wv_p - J_t, axis=-1))))
