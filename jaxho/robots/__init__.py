"""Robot models (MJCF written for jaxho from the tables in ``shared/robots/``) and ``load(name)``.

``load("nextage")``: Kawada Nextage Open, 15 joints (chest yaw, 2 head, 2 x 6 arm); arm 0 is the robot's left
(LARM), arm 1 its right (RARM). ``load("baxter")``: the right arm of a Rethink Baxter, 7 joints, one arm.
Model conventions (frames, base height, the end-effector tool offset) are written at the top of each XML file,
the one place that defines them.

The returned :class:`Robot` is a ``flax.struct`` dataclass: the MJX model and the joint-limit / home arrays are
pytree leaves, names and indices are static tuples of ints, so a robot can be closed over or passed to a jitted
function. Loads are cached per (name, float64 mode): repeated loads are free and return the same object.
"""

from __future__ import annotations

import functools
import os
from typing import Any

import flax.struct
import jax
import mujoco
import numpy as np

NAMES = ("nextage", "baxter")

_DIR = os.path.dirname(os.path.abspath(__file__))

# Per robot: XML file, end-effector sites (arm order) and joints of each arm, home posture (rad) per arm.
# Nextage home: the robot's initial posture (upper arms down, elbows bent 100 deg, hands in front of the torso
# at about 1.04 m, 0.45 m in front of the waist axis, above the table). Baxter home: its "neutral" posture.
_SPECS: dict[str, dict[str, Any]] = {
    "nextage": dict(
        xml="nextage.xml",
        sites=("larm_ee", "rarm_ee"),
        arms=(
            tuple(f"LARM_JOINT{i}" for i in range(6)),
            tuple(f"RARM_JOINT{i}" for i in range(6)),
        ),
        arm_names=("left", "right"),
        home=(
            (0.0105, 0.0, -1.7453, -0.2653, 0.1641, -0.0559),
            (-0.0105, 0.0, -1.7453, 0.2653, 0.1641, 0.0559),
        ),
    ),
    "baxter": dict(
        xml="baxter.xml",
        sites=("right_ee",),
        arms=(("right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2"),),
        arm_names=("right",),
        home=((0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0),),
    ),
}


@flax.struct.dataclass
class Robot:
    """A loaded robot (see module docstring).

    Fields (nq = number of joint positions; Nextage 15, Baxter 7):
      mj_model:   ``mujoco.MjModel`` (static; C MuJoCo reference and simulation).
      mjx_model:  ``mujoco.mjx.Model`` of the same model (pytree).
      mjx_data:   an ``mjx.Data`` template (``qpos0``) that kinematics fills in (pytree).
      q_home, q_low, q_high: ``(nq,)`` float64 numpy arrays; home posture and joint limits.
      name:       ``"nextage"`` or ``"baxter"``.
      ee_sites:   site id per arm (arm 0 = the robot's left, arm 1 = its right; Baxter: its right arm).
      arm_qpos:   per arm, qpos indices of its joints (proximal to distal).
      arm_dofs:   per arm, dof (qvel) indices of the same joints.
      arm_jnts:   per arm, joint ids of the same joints.
      arm_names:  ``("left", "right")`` or ``("right",)``.
      joint_names: name of every joint, in qpos order.
    """

    mjx_model: Any
    mjx_data: Any
    q_home: np.ndarray
    q_low: np.ndarray
    q_high: np.ndarray
    mj_model: mujoco.MjModel = flax.struct.field(pytree_node=False)
    name: str = flax.struct.field(pytree_node=False)
    ee_sites: tuple[int, ...] = flax.struct.field(pytree_node=False)
    arm_qpos: tuple[tuple[int, ...], ...] = flax.struct.field(pytree_node=False)
    arm_dofs: tuple[tuple[int, ...], ...] = flax.struct.field(pytree_node=False)
    arm_jnts: tuple[tuple[int, ...], ...] = flax.struct.field(pytree_node=False)
    arm_names: tuple[str, ...] = flax.struct.field(pytree_node=False)
    joint_names: tuple[str, ...] = flax.struct.field(pytree_node=False)

    @property
    def n_arms(self) -> int:
        return len(self.ee_sites)

    @property
    def nq(self) -> int:
        return int(self.mj_model.nq)

    @property
    def arm_dof(self) -> int:
        """Joints per arm (all arms of a robot have the same number)."""
        return len(self.arm_qpos[0])

    @property
    def arm_qpos_flat(self) -> tuple[int, ...]:
        """All arm qpos indices, arm 0 first: the IK's unknowns."""
        return tuple(i for arm in self.arm_qpos for i in arm)


def xml_path(name: str) -> str:
    """Path of the MJCF file of robot ``name``."""
    _check_name(name)
    return os.path.join(_DIR, _SPECS[name]["xml"])


def _check_name(name: str) -> None:
    if not isinstance(name, str) or name not in _SPECS:
        raise ValueError(f"name: unknown robot {name!r}; expected one of {NAMES}")


def load(name: str) -> Robot:
    """Load robot ``name`` ("nextage" or "baxter"); cached, so repeated calls are cheap.

    The MJX arrays take the floating dtype active at the first call in each float64 mode
    (``jax_enable_x64`` on or off), so the cache is keyed by that mode as well.
    """
    _check_name(name)
    return _load_cached(name, bool(jax.config.jax_enable_x64))


@functools.lru_cache(maxsize=None)
def _load_cached(name: str, x64: bool) -> Robot:
    del x64  # cache key only
    from jaxho._mjx import mjx  # imported lazily (mjx is slow to import)

    spec = _SPECS[name]
    mj_model = mujoco.MjModel.from_xml_path(xml_path(name))
    ee_sites = tuple(int(mj_model.site(s).id) for s in spec["sites"])
    arm_jnts = tuple(tuple(int(mj_model.joint(j).id) for j in arm) for arm in spec["arms"])
    arm_qpos = tuple(tuple(int(mj_model.jnt_qposadr[j]) for j in arm) for arm in arm_jnts)
    arm_dofs = tuple(tuple(int(mj_model.jnt_dofadr[j]) for j in arm) for arm in arm_jnts)
    joint_names = tuple(mj_model.joint(j).name for j in range(mj_model.njnt))

    q_low = np.array(mj_model.jnt_range[:, 0], dtype=np.float64)
    q_high = np.array(mj_model.jnt_range[:, 1], dtype=np.float64)
    q_home = np.clip(np.array(mj_model.qpos0, dtype=np.float64), q_low, q_high)
    for idx, values in zip(arm_qpos, spec["home"]):
        q_home[list(idx)] = values
    if not np.all((q_home >= q_low) & (q_home <= q_high)):
        raise AssertionError(f"{name}: q_home outside the joint limits")

    mjx_model = mjx.put_model(mj_model)
    mjx_data = mjx.make_data(mjx_model)
    return Robot(
        mjx_model=mjx_model,
        mjx_data=mjx_data,
        q_home=q_home,
        q_low=q_low,
        q_high=q_high,
        mj_model=mj_model,
        name=name,
        ee_sites=ee_sites,
        arm_qpos=arm_qpos,
        arm_dofs=arm_dofs,
        arm_jnts=arm_jnts,
        arm_names=tuple(spec["arm_names"]),
        joint_names=joint_names,
    )


__all__ = ["NAMES", "Robot", "load", "xml_path"]
