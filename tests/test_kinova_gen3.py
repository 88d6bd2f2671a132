"""The Kinova Gen3 arm asset (for the arm tasks): URDF from robosuite's MJCF, checked against Kinova's numbers."""
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import sapien

from asymdex_ms.assets.kinova_gen3 import ensure_kinova_gen3

JOINTS = [f"Actuator{i}" for i in range(1, 8)]


@pytest.fixture(scope="module")
def arm():
    scene = sapien.Scene()
    loader = scene.create_urdf_loader()
    loader.fix_root_link = True
    arm = loader.load(str(ensure_kinova_gen3()))
    yield arm, next(link for link in arm.get_links() if link.name == "tool_flange")


def test_joints_and_limits(arm):
    arm, _ = arm
    assert [j.name for j in arm.get_active_joints()] == JOINTS
    limits = arm.get_qlimits()
    for i, bound in {1: 2.41, 3: 2.66, 5: 2.23}.items():  # joints 2, 4, 6 (MJCF ranges)
        assert np.allclose(limits[i], [-bound, bound], atol=1e-5)
    assert np.isinf(limits[[0, 2, 4, 6]]).all()  # joints 1, 3, 5, 7 turn without limit


def test_velocity_and_effort_limits_are_written():
    root = ET.parse(ensure_kinova_gen3()).getroot()
    joints = {j.get("name"): j.find("limit").attrib for j in root.iter("joint") if j.get("type") != "fixed"}
    assert [float(joints[j]["velocity"]) for j in JOINTS] == [1.39] * 4 + [1.22] * 3  # Kinova Gen3 user guide
    assert [float(joints[j]["effort"]) for j in JOINTS] == [32.0] * 5 + [13.0] * 2  # robosuite's motor ranges


def test_flange_matches_kinova_dh_table(arm):
    """At zero the arm stands straight up: the DH table in Kinova's user guide puts the flange
    0.2848 + 0.4208 + 0.3143 + 0.1674 = 1.1873 m up, 0.0118 + 0.0128 m off to the side."""
    arm, flange = arm
    arm.set_qpos(np.zeros(7))
    assert np.allclose(flange.entity_pose.p, [0.0, -0.0246, 1.1873], atol=1e-3)
    arm.set_qpos(np.array([0.7, 0, 0, 0, 0, 0, 0]))  # joint 1 turns everything about the vertical
    p = flange.entity_pose.p
    assert np.isclose(p[2], 1.1873, atol=1e-3) and np.isclose(np.hypot(p[0], p[1]), 0.0246, atol=1e-3)
    arm.set_qpos(np.array([0, 1.0, 0, 0, 0, 0, 0]))  # joint 2 (the shoulder) tips it over
    assert flange.entity_pose.p[2] < 1.0


def test_license_travels_with_the_asset():
    folder = ensure_kinova_gen3().parent
    assert (folder / "LICENSE").read_text().startswith("MIT License")
    assert "robosuite==1.5.2" in (folder / "NOTICE.md").read_text()
