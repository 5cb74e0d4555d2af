"""Robot models: the MJCF files reproduce the kinematic tables (checked with an independent URDF-convention
forward kinematics in numpy), and ``robots.load`` returns the documented bundle."""

from __future__ import annotations

import numpy as np
import mujoco
import pytest

from jaxho import robots

# Rows of shared/robots/nextage_open.md and baxter.md: (joint, origin xyz, origin rpy, axis, limits).
NEXTAGE_CHEST = ("CHEST_JOINT0", (0, 0, 0), (0, 0, 0), (0, 0, 1), (-2.84489, 2.84489))
NEXTAGE_ARMS = {
    "LARM": [
        ("LARM_JOINT0", (0, 0.145, 0.370296), (-0.261799, 0, 0), (0, 0, 1), (-1.53589, 1.53589)),
        ("LARM_JOINT1", (0, 0, 0), (0, 0, 0), (0, 1, 0), (-2.44346, 1.0472)),
        ("LARM_JOINT2", (0, 0.095, -0.25), (0, 0, 0), (0, 1, 0), (-2.75762, 0)),
        ("LARM_JOINT3", (-0.03, 0, 0), (0, 0, 0), (0, 0, 1), (-1.8326, 2.87979)),
        ("LARM_JOINT4", (0, 0, -0.235), (0, 0, 0), (0, 1, 0), (-1.74533, 1.74533)),
        ("LARM_JOINT5", (-0.047, 0, -0.09), (0, 0, 0), (1, 0, 0), (-2.84489, 2.84489)),
    ],
    "RARM": [
        ("RARM_JOINT0", (0, -0.145, 0.370296), (0.261799, 0, 0), (0, 0, 1), (-1.53589, 1.53589)),
        ("RARM_JOINT1", (0, 0, 0), (0, 0, 0), (0, 1, 0), (-2.44346, 1.0472)),
        ("RARM_JOINT2", (0, -0.095, -0.25), (0, 0, 0), (0, 1, 0), (-2.75762, 0)),
        ("RARM_JOINT3", (-0.03, 0, 0), (0, 0, 0), (0, 0, 1), (-2.87979, 1.8326)),
        ("RARM_JOINT4", (0, 0, -0.235), (0, 0, 0), (0, 1, 0), (-1.74533, 1.74533)),
        ("RARM_JOINT5", (-0.047, 0, -0.09), (0, 0, 0), (1, 0, 0), (-2.84489, 2.84489)),
    ],
}
NEXTAGE_HEAD = [
    ("HEAD_JOINT0", (0, 0, 0.5695), (0, 0, 0), (0, 0, 1), (-1.22173, 1.22173)),
    ("HEAD_JOINT1", (0, 0, 0), (0, 0, 0), (0, 1, 0), (-0.349066, 1.22173)),
]
H = 1.57079632679
BAXTER_MOUNT = ((0.024645, -0.219645, 0.118588), (0, 0, -0.7854))
BAXTER_ARM = [
    ("right_s0", (0.055695, 0, 0.011038), (0, 0, 0), (0, 0, 1), (-1.70167993878, 1.70167993878)),
    ("right_s1", (0.069, 0, 0.27035), (-H, 0, 0), (0, 0, 1), (-2.147, 1.047)),
    ("right_e0", (0.102, 0, 0), (H, 0, H), (0, 0, 1), (-3.05417993878, 3.05417993878)),
    ("right_e1", (0.069, 0, 0.26242), (-H, -H, 0), (0, 0, 1), (-0.05, 2.618)),
    ("right_w0", (0.10359, 0, 0), (H, 0, H), (0, 0, 1), (-3.059, 3.059)),
    ("right_w1", (0.01, 0, 0.2707), (-H, -H, 0), (0, 0, 1), (-1.57079632679, 2.094)),
    ("right_w2", (0.115975, 0, 0), (H, 0, H), (0, 0, 1), (-3.059, 3.059)),
]
NEXTAGE_WAIST_Z = 0.97  # mounting documented in nextage.xml
BAXTER_BASE_Z = 0.93  # mounting documented in baxter.xml


def rpy_matrix(r, p, y):
    """URDF fixed-axis roll-pitch-yaw: Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def axis_angle_matrix(axis, angle):
    k = np.asarray(axis, float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def urdf_chain(p, R, rows, angles):
    """Walk a URDF chain from frame (p, R); returns the frame after each joint."""
    frames = []
    for (_, xyz, rpy, axis, _), a in zip(rows, angles):
        p = p + R @ np.asarray(xyz, float)
        R = R @ rpy_matrix(*rpy) @ axis_angle_matrix(axis, a)
        frames.append((p, R))
    return frames


def mj_frames(m, q, joint_names):
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    out = []
    for j in joint_names:
        b = m.jnt_bodyid[m.joint(j).id]
        out.append((d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy()))
    return out, d


@pytest.fixture(scope="module")
def nextage():
    return robots.load("nextage")


@pytest.fixture(scope="module")
def baxter():
    return robots.load("baxter")


def test_unknown_name_raises():
    with pytest.raises(ValueError, match="name"):
        robots.load("atlas")


@pytest.mark.parametrize("name", robots.NAMES)
def test_bundle_fields(name):
    r = robots.load(name)
    assert robots.load(name) is r  # cached
    assert isinstance(r.mj_model, mujoco.MjModel)
    assert r.mjx_model is not None and r.mjx_data is not None
    nq = r.mj_model.nq
    for a in (r.q_home, r.q_low, r.q_high):
        assert a.shape == (nq,)
    assert np.all(r.q_low < r.q_high)
    assert np.all((r.q_home >= r.q_low) & (r.q_home <= r.q_high))
    assert len(r.ee_sites) == len(r.arm_qpos) == len(r.arm_dofs) == r.n_arms
    for site, qpos in zip(r.ee_sites, r.arm_qpos):
        assert r.mj_model.site_bodyid[site] > 0
        assert all(isinstance(i, int) for i in qpos)
    flat = r.arm_qpos_flat
    assert len(set(flat)) == len(flat)


def test_nextage_joint_table(nextage):
    m = nextage.mj_model
    assert m.nq == 15
    rows = [NEXTAGE_CHEST] + NEXTAGE_HEAD + NEXTAGE_ARMS["LARM"] + NEXTAGE_ARMS["RARM"]
    for name, _, _, axis, (lo, hi) in rows:
        j = m.joint(name)
        assert m.jnt_type[j.id] == mujoco.mjtJoint.mjJNT_HINGE
        np.testing.assert_allclose(m.jnt_range[j.id], (lo, hi), atol=1e-9)
        np.testing.assert_allclose(m.jnt_axis[j.id], axis, atol=1e-12)
        np.testing.assert_allclose(m.jnt_pos[j.id], 0.0, atol=1e-12)
    assert nextage.arm_qpos == tuple(
        tuple(int(m.jnt_qposadr[m.joint(row[0]).id]) for row in NEXTAGE_ARMS[arm]) for arm in ("LARM", "RARM")
    )


@pytest.mark.parametrize("seed", range(5))
def test_nextage_frames_match_urdf(nextage, seed):
    """Every joint frame of the model equals the URDF-convention chain at random configurations."""
    m = nextage.mj_model
    rng = np.random.default_rng(seed)
    q = rng.uniform(nextage.q_low, nextage.q_high)
    names = [r[0] for r in [NEXTAGE_CHEST] + NEXTAGE_HEAD + NEXTAGE_ARMS["LARM"] + NEXTAGE_ARMS["RARM"]]
    angles = {n: q[m.jnt_qposadr[m.joint(n).id]] for n in names}
    base = np.array([0.0, 0.0, NEXTAGE_WAIST_Z])
    (chest,) = urdf_chain(base, np.eye(3), [NEXTAGE_CHEST], [angles["CHEST_JOINT0"]])
    expected = [chest]
    expected += urdf_chain(*chest, NEXTAGE_HEAD, [angles[r[0]] for r in NEXTAGE_HEAD])
    for arm in ("LARM", "RARM"):
        expected += urdf_chain(*chest, NEXTAGE_ARMS[arm], [angles[r[0]] for r in NEXTAGE_ARMS[arm]])
    got, _ = mj_frames(m, q, names)
    for (pe, Re), (pg, Rg) in zip(expected, got):
        np.testing.assert_allclose(pg, pe, atol=1e-9)
        np.testing.assert_allclose(Rg, Re, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_baxter_frames_match_urdf(baxter, seed):
    m = baxter.mj_model
    assert m.nq == 7
    for name, _, _, axis, (lo, hi) in BAXTER_ARM:
        j = m.joint(name)
        np.testing.assert_allclose(m.jnt_range[j.id], (lo, hi), atol=1e-9)
        np.testing.assert_allclose(m.jnt_axis[j.id], axis, atol=1e-12)
    q = np.random.default_rng(seed).uniform(baxter.q_low, baxter.q_high)
    xyz, rpy = BAXTER_MOUNT
    p0 = np.array([0.0, 0.0, BAXTER_BASE_Z]) + np.asarray(xyz)
    R0 = rpy_matrix(*rpy)
    expected = urdf_chain(p0, R0, BAXTER_ARM, q)
    got, d = mj_frames(m, q, [r[0] for r in BAXTER_ARM])
    for (pe, Re), (pg, Rg) in zip(expected, got):
        np.testing.assert_allclose(pg, pe, atol=1e-9)
        np.testing.assert_allclose(Rg, Re, atol=1e-9)
    # end effector: right_hand (0.11355) + right_endpoint (0.025) along the wrist's z
    pw, Rw = expected[-1]
    np.testing.assert_allclose(d.site_xpos[baxter.ee_sites[0]], pw + Rw @ np.array([0, 0, 0.13855]), atol=1e-9)
    np.testing.assert_allclose(d.site_xmat[baxter.ee_sites[0]].reshape(3, 3), Rw, atol=1e-9)


def test_nextage_ee_site_offset(nextage):
    """Both tool points lie on -z of JOINT5_Link, 0.1-0.15 m beyond JOINT5, with the link's orientation."""
    m = nextage.mj_model
    offsets = []
    for arm, site in zip(("LARM", "RARM"), nextage.ee_sites):
        assert m.site_bodyid[site] == m.body(f"{arm}_JOINT5_Link").id
        pos = m.site_pos[site]
        np.testing.assert_allclose(pos[:2], 0.0, atol=1e-12)
        assert 0.1 <= -pos[2] <= 0.15
        np.testing.assert_allclose(m.site_quat[site], [1, 0, 0, 0], atol=1e-12)
        offsets.append(pos)
    np.testing.assert_array_equal(offsets[0], offsets[1])


def test_nextage_arm_order_and_scene(nextage):
    """Arm 0 is the robot's left (+y, the robot faces +x); home has both hands in front above the table."""
    m = nextage.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = nextage.q_home
    mujoco.mj_kinematics(m, d)
    left, right = (d.site_xpos[s] for s in nextage.ee_sites)
    assert left[1] > 0.05 and right[1] < -0.05
    np.testing.assert_allclose(left[[0, 2]], right[[0, 2]], atol=1e-3)  # mirror-symmetric home
    top = m.geom("table_top")
    table_height = m.geom_pos[top.id][2] + m.geom_size[top.id][2]
    assert 0.7 <= table_height <= 0.8
    near_edge = m.geom_pos[top.id][0] - m.geom_size[top.id][0]
    assert left[0] > near_edge  # hands over the table
    assert left[2] > table_height + 0.1
    assert 0.3 < left[0] < 0.7  # in front of the torso, within reach
    assert m.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE
    # elbows bent at home
    for arm in nextage.arm_qpos:
        assert nextage.q_home[arm[2]] < -1.0
