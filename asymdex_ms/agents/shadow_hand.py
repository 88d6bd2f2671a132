"""Floating Shadow hands (right and left) as ManiSkill agents.

The hand model is OpenAI's Shadow hand MJCF (gymnasium-robotics), converted to URDF by
`asymdex_ms.assets.shadow_hand`, which also generates the mirrored left hand. Each hand floats on a 7-joint base
(`root_x, root_y, root_z` prismatic along world axes, then `root_r1..root_r4` revolute about z, x, y, z through
the forearm origin) that stands in for the arm carrying it; `base_link` (the `forearm` link) is the paper's hand
base pose xi^b. The URDF is built on first use of an agent, not on import.

Action layout of the default `pd_joint_pos` mode (27 numbers, absolute joint targets, not normalized):
    [0:7]   root     root_x, root_y, root_z (m), root_r1, root_r2, root_r3, root_r4 (rad)
    [7:23]  fingers  WRJ1, WRJ0, FFJ3, FFJ2, MFJ3, MFJ2, RFJ3, RFJ2, LFJ4, LFJ3, LFJ2, THJ4, THJ3, THJ2, THJ1, THJ0
    [23:27] coupled  FFJ1, MFJ1, RFJ1, LFJ1; each distal J0 follows as J0 = COUPLING_RATIO * J1 (clamped)
"""

from dataclasses import dataclass

import numpy as np
import sapien
import torch

from mani_skill.agents.base_agent import BaseAgent, Keyframe
from mani_skill.agents.controllers import PDJointPosControllerConfig, PDJointPosMimicControllerConfig
from mani_skill.agents.controllers.pd_joint_pos import PDJointPosMimicController
from mani_skill.agents.registration import register_agent
from mani_skill.utils.structs import Link

from asymdex_ms.agents import floating_base
from asymdex_ms.assets.shadow_hand import ensure_shadow_hand

# Shadow's distal joints are tendon-coupled to the middle ones: the MJCF fixed tendons T_xxJ1c keep
# 0.00705 * J0 - 0.00805 * J1 = 0 (within +-0.001), i.e. J0 = (0.00805 / 0.00705) * J1.
COUPLING_RATIO = 0.00805 / 0.00705
# Collision-group-2 bits: shapes sharing a set bit never collide. ManiSkill itself uses bits 29-31 (self-collision
# switch, ground, Fetch/xArm parts) and SRDF/MJCF loaders count up from bit 0, so the hands take 26 and 27.
COLLISION_BITS = {"right": 26, "left": 27}

ROOT_JOINTS = ["root_x", "root_y", "root_z", "root_r1", "root_r2", "root_r3", "root_r4"]
HAND_JOINTS = [
    "WRJ1", "WRJ0",
    "FFJ3", "FFJ2", "FFJ1", "FFJ0",
    "MFJ3", "MFJ2", "MFJ1", "MFJ0",
    "RFJ3", "RFJ2", "RFJ1", "RFJ0",
    "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
    "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
]  # fmt: skip
COUPLED = {"FFJ0": "FFJ1", "MFJ0": "MFJ1", "RFJ0": "RFJ1", "LFJ0": "LFJ1"}
ACTUATED_JOINTS = [j for j in HAND_JOINTS if j not in COUPLED]
# The 20 actuated joints in the order the controller takes their targets: uncoupled ones, then the coupled J1s.
ACTION_JOINTS = [j for j in ACTUATED_JOINTS if j not in COUPLED.values()] + list(COUPLED.values())


class _ClampedMimicController(PDJointPosMimicController):
    """Mimic controller whose drive targets are clamped to the joint limits (J0 = 1.14 * J1 can exceed J0's)."""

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


class ShadowHand(BaseAgent):
    """A floating Shadow hand; subclasses fix the side. Gravity is off on all links (an arm would carry the hand).

    Self-collisions inside one hand are disabled (all its links share a collision-group bit): the simplest stable
    choice, since the MJCF collision shapes of the proximal phalanges and the palm overlap at rest (by 2 mm for the
    fingers, 1.5-2.4 cm for the thumb), and the MJCF itself lets hand geoms touch each other only in a short list of
    finger/thumb pairs. The two hands use different bits, so they collide with each other and with every object.
    """

    side: str
    root_joint_names = ROOT_JOINTS
    hand_joint_names = HAND_JOINTS
    """the 24 hand joints in MJCF order; PhysX orders qpos differently (breadth-first), see `hand_qpos_index`"""
    coupled = COUPLED
    """distal joint J0 -> the actuated joint J1 it follows (J0 = COUPLING_RATIO * J1, clamped to J0's range)"""
    actuated_joint_names = ACTUATED_JOINTS
    action_joint_names = ACTION_JOINTS
    """the actuated joints in controller order: `controller_action` takes their targets in this order"""
    tip_link_names = ["fftip", "mftip", "rftip", "lftip", "thtip"]
    contact_link_names = [
        "palm", "lfmetacarpal", "thproximal", "thmiddle", "thdistal",
        *(f"{f}{part}" for f in ("ff", "mf", "rf", "lf") for part in ("proximal", "middle", "distal")),
    ]  # fmt: skip
    """links whose collision shapes get the high-friction finger material"""

    # PD gains (force drives): (stiffness, damping, force limit) in N/m, N s/m, N or N m/rad, N m s/rad, N m.
    # The base carries ~5.5 kg (a 4 kg forearm, the hand, the floating-base links), ~0.4 kg m^2 about a horizontal
    # axis through the forearm origin: these gains are about critically damped and lag a moving target by ~20 ms.
    # Fingers: ~1e-4 kg m^2 per finger; the force limits are about twice the Shadow MJCF actuators' force ranges.
    root_translation_gains = (1e5, 2e3, 2e3)
    root_rotation_gains = (5e3, 1e2, 5e2)
    wrist_gains = (50.0, 1.0, 10.0)
    finger_gains = (10.0, 0.2, 2.0)

    urdf_config = dict(
        _materials=dict(finger=dict(static_friction=2.0, dynamic_friction=1.5, restitution=0.0)),
        link={name: dict(material="finger", patch_radius=0.02, min_patch_radius=0.01) for name in contact_link_names},
    )
    keyframes = dict(rest=Keyframe(qpos=np.zeros(7 + 24), pose=sapien.Pose()))

    @property
    def urdf_path(self) -> str:
        return str(ensure_shadow_hand()[self.side])

    @property
    def _controller_configs(self):
        fingers = [j for j in self.action_joint_names if j not in self.coupled.values()]
        coupled = [j for j0, j1 in self.coupled.items() for j in (j1, j0)]
        mimic = {j0: dict(joint=j1, multiplier=COUPLING_RATIO) for j0, j1 in self.coupled.items()}
        return dict(
            pd_joint_pos=dict(
                root=self._pd_config(self.root_joint_names),
                fingers=self._pd_config(fingers),
                coupled=self._pd_config(coupled, ClampedMimicControllerConfig, mimic=mimic),
            )
        )

    def _pd_config(self, joints, config_cls=PDJointPosControllerConfig, **kwargs):
        stiffness, damping, force_limit = (list(gains) for gains in zip(*map(self._gains, joints)))
        return config_cls(joints, None, None, stiffness, damping, force_limit, normalize_action=False, **kwargs)

    def _gains(self, joint: str) -> tuple[float, float, float]:
        if joint in self.root_joint_names:
            return self.root_translation_gains if joint in self.root_joint_names[:3] else self.root_rotation_gains
        return self.wrist_gains if joint.startswith("WR") else self.finger_gains

    def _after_loading_articulation(self):
        for link in self.robot.links:
            link.disable_gravity = True
            link.set_collision_group_bit(group=2, bit_idx=COLLISION_BITS[self.side], bit=1)

    def _after_init(self):
        self.base_link: Link = self.robot.links_map["forearm"]
        self.palm_link: Link = self.robot.links_map["palm"]
        self.tip_links: dict[str, Link] = {name: self.robot.links_map[name] for name in self.tip_link_names}
        qpos_index = {joint.name: i for i, joint in enumerate(self.robot.active_joints)}
        self.root_qpos_index = torch.tensor([qpos_index[j] for j in self.root_joint_names], device=self.device)
        """`robot.get_qpos()[:, root_qpos_index]` are the root joints in `root_joint_names` order"""
        self.hand_qpos_index = torch.tensor([qpos_index[j] for j in self.hand_joint_names], device=self.device)
        """`robot.get_qpos()[:, hand_qpos_index]` are the 24 hand joints in MJCF order"""
        self.action_qpos_index = torch.tensor([qpos_index[j] for j in self.action_joint_names], device=self.device)

    # The interface BimanualEnv drives a hand through: base pose targets + finger joint targets.
    def hand_qpos(self) -> torch.Tensor:
        """(N, 24) hand joint positions in MJCF order (the floating base joints excluded)."""
        return self.robot.get_qpos()[:, self.hand_qpos_index]

    def hand_qvel(self) -> torch.Tensor:
        return self.robot.get_qvel()[:, self.hand_qpos_index]

    def finger_target_limits(self) -> tuple:
        """(low, high), each (len(action_joint_names),): the joint range of each finger target."""
        limits = self.robot.get_qlimits()[0, self.action_qpos_index]
        return limits[:, 0], limits[:, 1]

    def compose_qpos(self, base_p, base_q, hand_qpos) -> torch.Tensor:
        """Full qpos (PhysX order) that puts the base at (base_p, base_q) with the hand joints at hand_qpos."""
        qpos = torch.zeros(len(base_p), self.robot.max_dof, device=self.device)
        qpos[:, self.root_qpos_index] = torch.cat([base_p, floating_base.initial_wrist(base_q)], dim=-1)
        qpos[:, self.hand_qpos_index] = hand_qpos
        return qpos

    def controller_action(self, base_joint_target, base_p, base_q, finger_targets):
        """Agent action (N, 27) driving the base to (base_p, base_q) and the fingers to their targets.

        The base joint targets are solved from the previous ones (not from the measured joints), so
        the redundant wrist joints stay anchored and move smoothly. Returns (action, new base joint targets).
        """
        base = floating_base.base_joint_targets(base_joint_target, base_p, base_q)
        return torch.cat([base, finger_targets], dim=-1), base


@register_agent()
class ShadowHandRight(ShadowHand):
    uid = "shadow_hand_right"
    side = "right"


@register_agent()
class ShadowHandLeft(ShadowHand):
    uid = "shadow_hand_left"
    side = "left"
