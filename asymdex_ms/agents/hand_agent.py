"""What every hand agent of this package shares: the interface `BimanualEnv` drives a hand through.

A hand agent is a hand on a *root* that carries it: a floating base (the Shadow hands) or a Kinova arm.
The env gives it a hand base pose target and finger joint targets; the agent turns the pose target into
root joint targets (`track_base`) and the whole into its `pd_joint_pos` action (`controller_action`).

Subclasses set the joint and link names, the gains and the root's kinematics. Joints coupled to another
(Shadow's distal joints, the Ability hand's second phalanges) follow it through a mimic controller
(`coupled`: mimic joint -> (controlling joint, multiplier, offset)); they are observed but not acted.
"""

from dataclasses import dataclass

import torch
from mani_skill.agents.base_agent import BaseAgent
from mani_skill.agents.controllers import PDJointPosControllerConfig, PDJointPosMimicControllerConfig
from mani_skill.agents.controllers.pd_joint_pos import PDJointPosController, PDJointPosMimicController
from mani_skill.utils.structs import Link

# Collision-group-2 bits: shapes sharing a set bit never collide. ManiSkill itself uses bits 29-31 (self-collision
# switch, ground, Fetch/xArm parts) and SRDF/MJCF loaders count up from bit 0, so the hands take 26 and 27.
COLLISION_BITS = {"right": 26, "left": 27}


class _DirectCPUTargets:
    """Sets the drive targets on the CPU sim straight on SAPIEN's joints. ManiSkill's CPU path converts every
    joint's target to a tensor and back (31 joints a Shadow hand, every control step; measured: docs/results/speed.md);
    the targets set are the same float32 values. The GPU sim keeps ManiSkill's batched path."""

    def _initialize_joints(self):
        super()._initialize_joints()
        self._px_joints = [joint._objs[0] for joint in self.joints]

    def set_drive_targets(self, targets):
        if self.scene.gpu_sim_enabled:
            return super().set_drive_targets(targets)
        for joint, target in zip(self._px_joints, targets[0].tolist(), strict=True):
            joint.set_drive_target(target)


class _PDJointPosController(_DirectCPUTargets, PDJointPosController):
    """ManiSkill's `pd_joint_pos` controller."""


@dataclass
class _PDJointPosControllerConfig(PDJointPosControllerConfig):
    controller_cls = _PDJointPosController


class _ClampedMimicController(_DirectCPUTargets, PDJointPosMimicController):
    """Mimic controller whose drive targets are clamped to the joint limits (a mimic target can exceed them)."""

    def _initialize_joints(self):
        super()._initialize_joints()
        limits = self.articulation.get_qlimits()[0, self.active_joint_indices]
        self._lower, self._upper = limits[:, 0], limits[:, 1]

    def set_drive_targets(self, targets):
        super().set_drive_targets(torch.clamp(targets, self._lower, self._upper))


@dataclass
class ClampedMimicControllerConfig(PDJointPosMimicControllerConfig):
    """`PDJointPosMimicControllerConfig` whose mimic targets are clamped to the mimic joints' limits."""

    controller_cls = _ClampedMimicController


class HandAgent(BaseAgent):
    """Base of the hand agents; see the module docstring. Gravity is off on every link (ManiSkill's
    passive-force balancing does the same for its arms), and self-collisions inside one robot are off (all its
    links share a collision-group bit); the two robots of a task use different bits (``side``)."""

    side: str
    root_joint_names: list
    hand_joint_names: list
    """the hand's joints, in the order they are observed"""
    coupled: dict = {}
    actuated_joint_names: list
    tip_link_names: dict
    """fftip, mftip, rftip, (lftip,) thtip -> the hand's link at that fingertip"""
    base_link_name: str
    """the link whose pose is the hand base xi^b"""
    palm_link_name: str
    contact_link_names: list = []
    """links whose collision shapes get the high-friction finger material"""
    finger_material = dict(static_friction=2.0, dynamic_friction=1.5, restitution=0.0)
    compiled = False
    """whether ``track_base`` runs its compiled kernel (`asymdex_ms.kernels`); the env sets it from its kwarg"""

    @property
    def _controlling(self) -> list:
        """The joints that coupled joints follow, each once."""
        return list(dict.fromkeys(joint for joint, _, _ in self.coupled.values()))

    @property
    def action_joint_names(self) -> list:
        """The actuated hand joints in controller order: uncoupled ones, then the controlling joints of the
        coupled ones. `controller_action` takes finger targets in this order."""
        return [j for j in self.actuated_joint_names if j not in self._controlling] + self._controlling

    @property
    def urdf_config(self):
        return dict(
            _materials=dict(finger=self.finger_material),
            link={
                name: dict(material="finger", patch_radius=0.02, min_patch_radius=0.01)
                for name in self.contact_link_names
            },
        )

    def _gains(self, joint: str) -> tuple:
        """(stiffness, damping, force limit) of a joint's PD drive."""
        raise NotImplementedError

    @property
    def _controller_configs(self):
        controlling = self._controlling
        fingers = [j for j in self.actuated_joint_names if j not in controlling]
        controllers = dict(root=self._pd_config(self.root_joint_names), fingers=self._pd_config(fingers))
        if self.coupled:
            joints = controlling + list(self.coupled)
            mimic = {j: dict(joint=c, multiplier=m, offset=o) for j, (c, m, o) in self.coupled.items()}
            controllers["coupled"] = self._pd_config(joints, ClampedMimicControllerConfig, mimic=mimic)
        return dict(pd_joint_pos=controllers)

    def _pd_config(self, joints, config_cls=_PDJointPosControllerConfig, **kwargs):
        stiffness, damping, force_limit = (list(gains) for gains in zip(*map(self._gains, joints), strict=True))
        return config_cls(joints, None, None, stiffness, damping, force_limit, normalize_action=False, **kwargs)

    def _after_loading_articulation(self):
        for link in self.robot.links:
            link.disable_gravity = True
            link.set_collision_group_bit(group=2, bit_idx=COLLISION_BITS[self.side], bit=1)

    def _after_init(self):
        self.base_link: Link = self.robot.links_map[self.base_link_name]
        self.palm_link: Link = self.robot.links_map[self.palm_link_name]
        self.tip_links: dict[str, Link] = {key: self.robot.links_map[name] for key, name in self.tip_link_names.items()}
        qpos_index = {joint.name: i for i, joint in enumerate(self.robot.active_joints)}
        index = lambda names: torch.tensor([qpos_index[j] for j in names], device=self.device)  # noqa: E731
        self.root_qpos_index = index(self.root_joint_names)
        """`robot.get_qpos()[:, root_qpos_index]` are the root joints in `root_joint_names` order"""
        self.hand_qpos_index = index(self.hand_joint_names)
        self.action_qpos_index = index(self.action_joint_names)

    # ------------------------------------------------------------------ the interface BimanualEnv uses
    def hand_qpos(self) -> torch.Tensor:
        """(N, len(hand_joint_names)) hand joint positions (the root joints excluded)."""
        return self.robot.get_qpos()[:, self.hand_qpos_index]

    def hand_qvel(self) -> torch.Tensor:
        return self.robot.get_qvel()[:, self.hand_qpos_index]

    def finger_target_limits(self) -> tuple:
        """(low, high), each (len(action_joint_names),): the joint range of each finger target."""
        limits = self.robot.get_qlimits()[0, self.action_qpos_index]
        return limits[:, 0], limits[:, 1]

    def open_hand_qpos(self) -> dict:
        """hand joint -> its position in the open hand: every finger target at 0 (within the joint's limits),
        coupled joints where their coupling puts them."""
        limits = dict(zip(self.robot.active_joints_map, self.robot.get_qlimits()[0].tolist(), strict=True))
        clamp = lambda joint, value: min(max(value, limits[joint][0]), limits[joint][1])  # noqa: E731
        qpos = {j: clamp(j, 0.0) for j in self.hand_joint_names if j not in self.coupled}
        for joint, (controlling, multiplier, offset) in self.coupled.items():
            qpos[joint] = clamp(joint, multiplier * qpos[controlling] + offset)
        return {j: qpos[j] for j in self.hand_joint_names}

    def compose_qpos(self, root_qpos, hand_qpos) -> torch.Tensor:
        """Full qpos (PhysX order) from the root joints and the hand joints."""
        qpos = torch.zeros(len(root_qpos), self.robot.max_dof, device=self.device)
        qpos[:, self.root_qpos_index] = root_qpos
        qpos[:, self.hand_qpos_index] = hand_qpos
        return qpos

    def root_qpos_for_start(self, start, env_idx: torch.Tensor = None) -> tuple:
        """(root joint values, base p, base q) for a value sampled from the task's start distribution for this
        hand (`HandStart` for a floating hand: a base pose; `ArmStart` for an arm: joint angles), one row per
        env of ``env_idx`` (default: every env)."""
        raise NotImplementedError

    def track_base(self, root_target, base_p, base_q) -> tuple:
        """Root joint targets near ``root_target`` that move the hand base to (base_p, base_q) (world).

        Returns (root targets, base p, base q, unreachable): where the target cannot be reached, the base
        target is replaced by the closest pose the root can reach, and ``unreachable`` is True."""
        raise NotImplementedError

    def tracks_like(self, other: "HandAgent") -> bool:
        """Whether this agent's ``track_base`` also tracks ``other``'s base, so that the env can track both hands in
        one call on their rows (its tensor ops run once): true only where it reads nothing but its arguments."""
        return False

    def controller_action(self, root_target, finger_targets) -> torch.Tensor:
        """The `pd_joint_pos` action: root joint targets, then finger targets (`action_joint_names` order)."""
        return torch.cat([root_target, finger_targets], dim=-1)
