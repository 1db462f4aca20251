"""The generated MJCF reproduces the Panda's published modified-DH kinematics."""

import mujoco
import numpy as np
import pytest

from ilosa.orientation import mat_to_quat, quat_error, quat_to_mat
from sim_bridge.kinematics import JOINT_LOWER, JOINT_UPPER
from sim_bridge.panda_mjcf import panda_mjcf

# Oracle typed in from the specification (a, d, alpha), independent of sim_bridge.kinematics.
DH = [(0, 0.333, 0), (0, 0, -np.pi / 2), (0, 0.316, np.pi / 2), (0.0825, 0, np.pi / 2),
      (-0.0825, 0.384, -np.pi / 2), (0, 0, np.pi / 2), (0.088, 0, np.pi / 2)]


def dh_fk(q):
    def rx(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])

    def rz(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])

    def tr(x, z):
        t = np.eye(4)
        t[0, 3], t[2, 3] = x, z
        return t

    t = np.eye(4)
    for (a, d, al), qi in zip(DH, q):
        t = t @ rx(al) @ tr(a, 0) @ rz(qi) @ tr(0, d)
    return t @ tr(0, 0.107)


@pytest.fixture(scope="module")
def arm():
    m = mujoco.MjModel.from_xml_string(panda_mjcf())
    return m, mujoco.MjData(m), m.site("flange").id


def test_ready_pose_flange_matches_published_position(arm):
    m, d, fl = arm
    d.qpos[:7] = [0, -np.pi / 4, 0, -3 * np.pi / 4, 0, np.pi / 2, np.pi / 4]
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site_xpos[fl], [0.3069, 0.0, 0.5903], atol=1e-4)


def test_flange_pose_equals_dh_forward_kinematics(arm):
    m, d, fl = arm
    rng = np.random.default_rng(7)
    for _ in range(20):
        q = rng.uniform(JOINT_LOWER, JOINT_UPPER)
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        t = dh_fk(q)
        np.testing.assert_allclose(d.site_xpos[fl], t[:3, 3], atol=1e-9)
        np.testing.assert_allclose(d.site_xmat[fl].reshape(3, 3), t[:3, :3], atol=1e-9)


def test_tcp_is_flange_turned_by_minus_45_deg_and_offset(arm):
    m, d, _ = arm
    tcp = m.site("tcp").id
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.4])
    d.qpos[:7] = q
    mujoco.mj_kinematics(m, d)
    c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
    hand = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0.1034], [0, 0, 0, 1]])
    t = dh_fk(q) @ hand
    np.testing.assert_allclose(d.site_xpos[tcp], t[:3, 3], atol=1e-9)
    np.testing.assert_allclose(d.site_xmat[tcp].reshape(3, 3), t[:3, :3], atol=1e-9)


def test_model_limits_masses_and_motors(arm):
    m, _, _ = arm
    np.testing.assert_allclose(m.jnt_range[:7, 0], JOINT_LOWER)
    np.testing.assert_allclose(m.jnt_range[:7, 1], JOINT_UPPER)
    masses = [m.body(f"link{i}").mass[0] for i in range(1, 8)]
    np.testing.assert_allclose(masses, [4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74], rtol=1e-5)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], [87, 87, 87, 87, 12, 12, 12])
    np.testing.assert_allclose(m.dof_armature[:7], 0.1)
    assert m.opt.timestep == pytest.approx(0.001)


def test_quaternion_helpers_agree_with_mujoco():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, q)
        np.testing.assert_allclose(quat_to_mat(q), mat.reshape(3, 3), atol=1e-12)
        back = mat_to_quat(mat.reshape(3, 3))
        assert abs(abs(back @ q) - 1) < 1e-12
        p = rng.normal(size=4)
        p /= np.linalg.norm(p)
        # quat_error is the base-frame rotation vector r with exp(r) * q = p
        r = quat_error(p, q)
        dq = np.zeros(4)
        mujoco.mju_axisAngle2Quat(dq, r / np.linalg.norm(r), np.linalg.norm(r))
        out = np.zeros(4)
        mujoco.mju_mulQuat(out, dq, q)
        assert abs(abs(out @ p) - 1) < 1e-10
