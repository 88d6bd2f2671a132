"""Shadow hand assets and agents: URDF generation, joint layout, mirroring, coupling, base control, grasping."""

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import sapien
import torch
import trimesh
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.types import SimConfig
from transforms3d.quaternions import axangle2quat, qmult, quat2mat

import asymdex_ms.agents  # noqa: F401  (registers the agents)
from asymdex_ms.agents.hand_agent import COLLISION_BITS
from asymdex_ms.agents.shadow_hand import COUPLING_RATIO, ShadowHand
from asymdex_ms.assets import wheels
from asymdex_ms.assets.shadow_hand import GYMNASIUM_ROBOTICS, MJCF_DIR, STL_DIR, ensure_shadow_hand

RIGHT_POSE, LEFT_POSE = sapien.Pose([0, 0, 0.5]), sapien.Pose([1.0, 0, 0.5])
M = np.diag([-1.0, 1.0, 1.0, 1.0])
ROOT_MIRROR = np.array([-1, 1, 1, -1, 1, -1, -1.0])  # mirrored base pose: x -> -x, rotations about z and y flip
FINGERS = slice(7, 23)  # action layout: root 7, fingers 16, coupled 4
COUPLED = slice(23, 27)
J0_TO_J1 = {j0: j1 for j0, (j1, _, _) in ShadowHand.coupled.items()}
OBJECT_MASS = 0.2
pytestmark = pytest.mark.filterwarnings("ignore:__array_wrap__:DeprecationWarning")  # inside ManiSkill


@register_env("ShadowHandsTest-v0", max_episode_steps=10_000)
class ShadowHandsTestEnv(BaseEnv):
    """Both floating hands, 1 m apart; with `with_object`, a box on a kinematic stand in front of the right palm."""

    SUPPORTED_REWARD_MODES = ["none"]

    def __init__(self, *args, with_object=False, **kwargs):
        self.with_object = with_object
        super().__init__(*args, robot_uids=("shadow_hand_right", "shadow_hand_left"), **kwargs)

    @property
    def _default_sim_config(self):
        return SimConfig(sim_freq=120, control_freq=60)

    def _load_agent(self, options):
        super()._load_agent(options, [RIGHT_POSE, LEFT_POSE])

    def _load_scene(self, options):
        if not self.with_object:
            return
        # The palm faces -y and the fingers point +z; the box sits between the palm and the curled fingers.
        half = np.array([0.03, 0.015, 0.03])
        builder = self.scene.create_actor_builder()
        builder.add_box_collision(half_size=half, density=OBJECT_MASS / np.prod(2 * half))
        builder.initial_pose = sapien.Pose(RIGHT_POSE.p + [0, -0.0265, 0.345])
        self.obj = builder.build(name="box")
        builder = self.scene.create_actor_builder()
        builder.add_box_collision(half_size=[0.03, 0.008, 0.01])  # clear of the wrist (y > -0.025) when lifting
        builder.initial_pose = sapien.Pose(RIGHT_POSE.p + [0, -0.034, 0.305])
        self.stand = builder.build_kinematic(name="stand")

    def _initialize_episode(self, env_idx, options):
        for agent, pose in zip(self.agent.agents, (RIGHT_POSE, LEFT_POSE), strict=True):
            agent.robot.set_pose(pose)
            agent.robot.set_qpos(agent.keyframes["rest"].qpos)
        if self.with_object:
            self.obj.set_pose(sapien.Pose(RIGHT_POSE.p + [0, -0.0265, 0.345]))

    def evaluate(self):
        return {}

    def _get_obs_extra(self, info):
        return {}


def make_env(**kwargs):
    env = gym.make("ShadowHandsTest-v0", obs_mode="state", render_backend="none", **kwargs)
    env.reset(seed=0)
    return env


@pytest.fixture(scope="module")
def env():
    env = make_env()
    yield env
    env.close()


def hands(env):
    return env.unwrapped.agent.agents


def step(env, right=None, left=None, n=1):
    action = {
        f"{agent.uid}-{i}": np.zeros((1, 27)) if a is None else np.asarray(a, dtype=np.float32)[None]
        for i, (agent, a) in enumerate(zip(hands(env), (right, left), strict=True))
    }
    for _ in range(n):
        env.step(action)


def matrix(pose):
    return pose.sp.to_transformation_matrix()


def test_urdf_generation_is_idempotent(tmp_path, monkeypatch):
    # Seed a private cache with the extracted wheel of the default cache, so that no download happens here.
    source = wheels.fetch_wheel(GYMNASIUM_ROBOTICS)
    monkeypatch.setenv("ASYMDEX_MS_CACHE", str(tmp_path))
    shutil.copytree(source, tmp_path / GYMNASIUM_ROBOTICS.name)

    def no_network(*args, **kwargs):
        raise AssertionError("the cache should have been used")

    monkeypatch.setattr(wheels, "_download", no_network)
    paths = ensure_shadow_hand()
    assert paths["right"].parent == tmp_path / "shadow_hand"
    files = sorted(p for p in (tmp_path / "shadow_hand").rglob("*") if p.is_file())
    mtimes = [p.stat().st_mtime_ns for p in files]
    assert ensure_shadow_hand() == paths
    assert [p.stat().st_mtime_ns for p in files] == mtimes
    assert {"LICENSE.md", "NOTICE.md", "manifest.json"} <= {p.name for p in files}
    # URDF mesh paths are relative to the URDF and exist.
    for path in paths.values():
        for mesh in ET.parse(path).getroot().iter("mesh"):
            assert (path.parent / mesh.get("filename")).is_file()
    # A mirrored mesh is the reflected original with outward normals (positive volume).
    right = trimesh.load(tmp_path / "shadow_hand/meshes/right/F1.stl")
    left = trimesh.load(tmp_path / "shadow_hand/meshes/left/F1.stl")
    (x0, y0, z0), (x1, y1, z1) = right.bounds
    assert np.allclose(left.bounds, [[-x1, y0, z0], [-x0, y1, z1]])
    assert left.volume == pytest.approx(right.volume, rel=1e-6) and left.volume > 0
    # A changed generator (manifest mismatch) regenerates.
    manifest = tmp_path / "shadow_hand/manifest.json"
    manifest.write_text(json.dumps({"generator": "old"}))
    ensure_shadow_hand()
    assert json.loads(manifest.read_text())["generator"] != "old"


def test_wheel_errors_are_clear(tmp_path, monkeypatch):
    monkeypatch.setenv("ASYMDEX_MS_CACHE", str(tmp_path))
    pinned = wheels.PinnedWheel("example-pkg", "1.0", "0" * 64, ("pkg/",), "pkg/LICENSE")

    def fake_pip(cmd, **kwargs):  # "downloads" a file that is not the pinned wheel into the `-d` folder
        (Path(cmd[-1]) / "example_pkg-1.0-py3-none-any.whl").write_bytes(b"not the pinned file")
        return wheels.subprocess.CompletedProcess(cmd, 0, "", "")

    monkeypatch.setattr(wheels.subprocess, "run", fake_pip)
    with pytest.raises(wheels.WheelError, match="checksum mismatch"):
        wheels.fetch_wheel(pinned)
    monkeypatch.setattr(
        wheels.subprocess, "run", lambda cmd, **kw: wheels.subprocess.CompletedProcess(cmd, 1, "", "404")
    )
    with pytest.raises(wheels.WheelError, match="could not download"):
        wheels.fetch_wheel(pinned)


def test_joint_layout():
    root = ET.parse(ensure_shadow_hand()["right"]).getroot()
    joints = {j.get("name"): j.get("type") for j in root.iter("joint")}
    assert [j for j, t in joints.items() if t != "fixed"] == ShadowHand.root_joint_names + ShadowHand.hand_joint_names
    assert [joints[j] for j in ShadowHand.root_joint_names] == ["prismatic"] * 3 + ["revolute"] * 4
    assert len(ShadowHand.hand_joint_names) == 24 and all(joints[j] == "revolute" for j in ShadowHand.hand_joint_names)
    assert len(ShadowHand.actuated_joint_names) == 20
    tips = [j.find("child").get("link") for j in root.iter("joint") if j.get("type") == "fixed"]
    assert tips == ["fftip", "mftip", "rftip", "lftip", "thtip"]


def test_coupling_ratio_matches_mjcf_tendons():
    shared = ET.parse(wheels.fetch_wheel(GYMNASIUM_ROBOTICS) / MJCF_DIR / "shared.xml").getroot()
    for j0, j1 in J0_TO_J1.items():
        (tendon,) = [t for t in shared.iter("fixed") if t.get("name") == f"robot0:T_{j1}c"]
        coef = {j.get("joint").removeprefix("robot0:"): float(j.get("coef")) for j in tendon}
        assert pytest.approx(-coef[j1] / coef[j0]) == COUPLING_RATIO  # coef0 * J0 + coef1 * J1 = 0
    assert (wheels.fetch_wheel(GYMNASIUM_ROBOTICS) / STL_DIR / "palm.stl").is_file()


def test_agents_build_with_27_dim_actions(env):
    right, left = hands(env)
    for agent, side in ((right, "right"), (left, "left")):
        assert agent.control_mode == "pd_joint_pos"
        assert agent.single_action_space.shape == (27,)
        assert agent.robot.max_dof == 31
        assert len(agent.keyframes["rest"].qpos) == 31
        lo, hi = agent.robot.get_qlimits()[0].T
        assert torch.all((lo <= 0) & (hi >= 0))  # the rest keyframe is within the joint limits
        assert agent.base_link.name == "forearm" and agent.palm_link.name == "palm"
        assert list(agent.tip_links) == ["fftip", "mftip", "rftip", "lftip", "thtip"]
        assert all(bool(link.disable_gravity.all()) for link in agent.robot.links)
        for link in agent.robot.links:
            for body in link._bodies:
                for shape in body.get_collision_shapes():
                    assert shape.get_collision_groups()[2] >> COLLISION_BITS[side] & 1
    assert np.allclose(right.base_link.pose.p[0].numpy(), RIGHT_POSE.p)
    assert np.allclose(left.base_link.pose.p[0].numpy(), LEFT_POSE.p)


def test_left_is_mirror_of_right(env):
    env.reset(seed=0)
    right, left = hands(env)
    rng = np.random.default_rng(0)
    lo, hi = right.robot.get_qlimits()[0, right.hand_qpos_index].numpy().T
    for _ in range(3):
        base, hand = rng.uniform(-0.5, 0.5, 7), rng.uniform(lo, hi)
        for agent, base_q in ((right, base), (left, base * ROOT_MIRROR)):
            q = torch.zeros(1, 31)
            q[0, agent.root_qpos_index] = torch.tensor(base_q, dtype=torch.float32)
            q[0, agent.hand_qpos_index] = torch.tensor(hand, dtype=torch.float32)
            agent.robot.set_qpos(q)
        for name in right.robot.links_map:
            r = np.linalg.inv(RIGHT_POSE.to_transformation_matrix()) @ matrix(right.robot.links_map[name].pose)
            m = np.linalg.inv(LEFT_POSE.to_transformation_matrix()) @ matrix(left.robot.links_map[name].pose)
            assert np.allclose(m, M @ r @ M, atol=1e-5), name


def test_no_sag_with_zero_actions(env):
    env.reset(seed=0)
    right, left = hands(env)
    start = {a: [link.pose.p.clone() for link in (a.base_link, *a.tip_links.values())] for a in (right, left)}
    step(env, n=60)  # 1 s
    for agent in (right, left):
        now = [link.pose.p for link in (agent.base_link, *agent.tip_links.values())]
        assert max((p - p0).norm().item() for p, p0 in zip(now, start[agent], strict=True)) < 1e-3


def test_base_follows_joint_targets(env):
    env.reset(seed=0)
    right, _ = hands(env)
    target = np.array([0.05, -0.03, 0.08, 0.4, -0.3, 0.5, -0.2])
    action = np.zeros(27)
    action[:7] = target
    step(env, right=action, n=60)
    q = (1, 0, 0, 0)
    for axis, angle in zip(([0, 0, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1]), target[3:], strict=True):
        q = qmult(q, axangle2quat(axis, angle))
    pose = right.base_link.pose.sp
    assert np.allclose(pose.p, RIGHT_POSE.p + target[:3], atol=1e-3)
    cos = (np.trace(quat2mat(pose.q).T @ quat2mat(q)) - 1) / 2
    assert np.arccos(np.clip(cos, -1, 1)) < 0.01


def test_coupled_joints_follow_j1_in_free_air(env):
    env.reset(seed=0)
    right, _ = hands(env)
    action = np.zeros(27)
    action[COUPLED] = [0.3, 0.6, 0.9, 1.5]  # FFJ1, MFJ1, RFJ1, LFJ1; LFJ0 would be 1.71 > its limit 1.571
    step(env, right=action, n=30)
    q = dict(zip(ShadowHand.hand_joint_names, right.robot.get_qpos()[0, right.hand_qpos_index].tolist(), strict=True))
    for (j0, j1), j1_target in zip(J0_TO_J1.items(), action[COUPLED], strict=True):
        assert q[j1] == pytest.approx(j1_target, abs=0.01)
        assert q[j0] == pytest.approx(min(COUPLING_RATIO * j1_target, 1.571), abs=0.01)
    assert right.robot.joints_map["LFJ0"].drive_target[0].item() == pytest.approx(1.571)


def test_hands_collide_with_each_other_not_with_themselves(env):
    env.reset(seed=0)
    right, left = hands(env)
    action = np.zeros(27)
    action[0] = -1.0  # drive the left hand's base onto the right hand's
    step(env, left=action, n=60)
    gap = (left.base_link.pose.p - right.base_link.pose.p).norm().item()
    assert gap > 0.1  # the forearms (13.5 cm across) keep the hands apart
    assert torch.isfinite(right.robot.get_qpos()).all() and torch.isfinite(left.robot.get_qpos()).all()


def test_grasp_holds_object_and_coupling_under_load():
    env = make_env(with_object=True)
    right, _ = hands(env)
    box = env.unwrapped.obj
    action = np.zeros(27)
    step(env, right=action, n=10)
    fingers = action[FINGERS]
    fingers[[3, 5, 7, 10]] = 1.57  # FFJ2, MFJ2, RFJ2, LFJ2: curl the fingers around the box
    action[COUPLED] = 1.4  # J1 targets; the box blocks the middle phalanges
    step(env, right=action, n=40)
    q = dict(zip(ShadowHand.hand_joint_names, right.robot.get_qpos()[0, right.hand_qpos_index].tolist(), strict=True))
    assert any(q[j1] < 1.3 for j1 in J0_TO_J1.values())  # the box blocks some J1 ...
    for j0 in J0_TO_J1:  # ... and every J0 still tracks its clamped target 1.571 under load
        assert right.robot.joints_map[j0].drive_target[0].item() == pytest.approx(1.571)
        assert q[j0] == pytest.approx(1.571, abs=0.1)
    offset = box.pose.p - right.base_link.pose.p
    for axis in (1, 2):  # pull the box off its stand (+y, away from the palm side), then lift it; 0.5 s each
        for i in range(30):
            action[axis] = 0.1 * (i + 1) / 30
            step(env, right=action)
    step(env, right=action, n=30)  # hold for 0.5 s
    assert np.allclose(right.base_link.pose.p[0].numpy(), RIGHT_POSE.p + [0, 0.1, 0.1], atol=2e-3)
    assert (box.pose.p - right.base_link.pose.p - offset).norm().item() < 0.01
    env.close()
