"""The Kinova Gen3 arm asset (for the arm tasks): URDF from robosuite's MJCF, checked against Kinova's own numbers."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import sapien

from asymdex_ms.assets.kinova_gen3 import ensure_kinova_gen3

JOINTS = [f"Actuator{i}" for i in range(1, 8)]
# Joint origins (xyz, rpy) of Kinova's URDF for the Gen3 7-DoF arm (ros_kortex GEN3_URDF_V12), base to
# end-effector: independent numbers to check the conversion of robosuite's MJCF against.
KINOVA_ORIGINS = [
    ((0, 0, 0.15643), (np.pi, 0, 0)),
    ((0, 0.005375, -0.12838), (np.pi / 2, 0, 0)),
    ((0, -0.21038, -0.006375), (-np.pi / 2, 0, 0)),
    ((0, 0.006375, -0.21038), (np.pi / 2, 0, 0)),
    ((0, -0.20843, -0.006375), (-np.pi / 2, 0, 0)),
    ((0, 0.00017505, -0.10593), (np.pi / 2, 0, 0)),
    ((0, -0.10593, -0.00017505), (-np.pi / 2, 0, 0)),
    ((0, 0, -0.061525), (np.pi, 0, 0)),  # fixed: bracelet -> end effector (our tool_flange)
]
LINKS = [
    "shoulder_link",
    "HalfArm1_Link",
    "HalfArm2_Link",
    "forearm_link",
    "SphericalWrist1_Link",
    "SphericalWrist2_Link",
    "Bracelet_Link",
    "tool_flange",
]


def _transform(xyz, rpy, angle=0.0):
    """URDF joint origin (R = Rz Ry Rx) followed by a turn about the joint's z axis."""

    def rot(axis, a):
        c, s = np.cos(a), np.sin(a)
        i, j = [k for k in range(3) if k != axis]
        R = np.eye(3)
        R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
        return R

    T = np.eye(4)
    T[:3, :3] = rot(2, rpy[2]) @ rot(1, rpy[1]) @ rot(0, rpy[0]) @ rot(2, angle)
    T[:3, 3] = xyz
    return T


@pytest.fixture(scope="module")
def arm():
    scene = sapien.Scene()
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    arm = loader.load(str(ensure_kinova_gen3()))
    yield arm, {link.name: link for link in arm.get_links()}


def test_joints_and_limits(arm):
    arm, _ = arm
    assert [j.name for j in arm.get_active_joints()] == JOINTS
    limits = arm.get_qlimits()
    for i, bound in {1: 2.41, 3: 2.66, 5: 2.23}.items():  # joints 2, 4, 6, as in Kinova's URDF
        assert np.allclose(limits[i], [-bound, bound], atol=1e-5)
    assert np.isinf(limits[[0, 2, 4, 6]]).all()  # joints 1, 3, 5, 7 turn without limit


def test_every_link_matches_kinovas_kinematics(arm):
    arm, links = arm
    rng = np.random.default_rng(0)
    for q in [np.zeros(7), *rng.uniform(-2.2, 2.2, size=(5, 7))]:
        arm.set_qpos(q)
        T = np.eye(4)
        for i, (name, (xyz, rpy)) in enumerate(zip(LINKS, KINOVA_ORIGINS, strict=True)):
            T = T @ _transform(xyz, rpy, q[i] if i < 7 else 0.0)
            pose = links[name].entity_pose
            assert np.allclose(pose.p, T[:3, 3], atol=1e-4), (name, q)
            assert np.allclose(pose.to_transformation_matrix()[:3, :3], T[:3, :3], atol=1e-4), (name, q)


def test_velocity_and_effort_limits_are_kinovas():
    root = ET.parse(ensure_kinova_gen3()).getroot()
    joints = {j.get("name"): j.find("limit").attrib for j in root.iter("joint") if j.get("type") != "fixed"}
    # Gen3 user guide: large actuators 39 N m and 80 deg/s, small ones 9 N m and 70 deg/s
    assert [float(joints[j]["effort"]) for j in JOINTS] == [39.0] * 4 + [9.0] * 3
    assert np.allclose([float(joints[j]["velocity"]) for j in JOINTS], np.radians([80] * 4 + [70] * 3))


def test_license_travels_with_the_asset():
    folder = ensure_kinova_gen3().parent
    assert (folder / "LICENSE").read_text().startswith("MIT License")
    assert "robosuite==1.5.2" in (folder / "NOTICE.md").read_text()
