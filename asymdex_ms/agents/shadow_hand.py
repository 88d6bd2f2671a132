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

import numpy as np
import sapien
import torch
from mani_skill.agents.base_agent import Keyframe
from mani_skill.agents.registration import register_agent

from asymdex_ms.agents import floating_base
from asymdex_ms.agents.hand_agent import HandAgent
from asymdex_ms.assets.shadow_hand import ensure_shadow_hand

# Shadow's distal joints are tendon-coupled to the middle ones: the MJCF fixed tendons T_xxJ1c keep
# 0.00705 * J0 - 0.00805 * J1 = 0 (within +-0.001), i.e. J0 = (0.00805 / 0.00705) * J1.
COUPLING_RATIO = 0.00805 / 0.00705

ROOT_JOINTS = ["root_x", "root_y", "root_z", "root_r1", "root_r2", "root_r3", "root_r4"]
HAND_JOINTS = [
    "WRJ1",
    "WRJ0",
    "FFJ3",
    "FFJ2",
    "FFJ1",
    "FFJ0",
    "MFJ3",
    "MFJ2",
    "MFJ1",
    "MFJ0",
    "RFJ3",
    "RFJ2",
    "RFJ1",
    "RFJ0",
    "LFJ4",
    "LFJ3",
    "LFJ2",
    "LFJ1",
    "LFJ0",
    "THJ4",
    "THJ3",
    "THJ2",
    "THJ1",
    "THJ0",
]
COUPLED = {"FFJ0": "FFJ1", "MFJ0": "MFJ1", "RFJ0": "RFJ1", "LFJ0": "LFJ1"}
ACTUATED_JOINTS = [j for j in HAND_JOINTS if j not in COUPLED]


class ShadowHand(HandAgent):
    """A floating Shadow hand; subclasses fix the side.

    Self-collisions inside one hand are off (`HandAgent`): the simplest stable choice, since the MJCF collision
    shapes of the proximal phalanges and the palm overlap at rest (by 2 mm for the fingers, 1.5-2.4 cm for the
    thumb), and the MJCF itself lets hand geoms touch each other only in a short list of finger/thumb pairs.
    """

    root_joint_names = ROOT_JOINTS
    hand_joint_names = HAND_JOINTS
    """the 24 hand joints in MJCF order; PhysX orders qpos differently (breadth-first), see `hand_qpos_index`"""
    coupled = {j0: (j1, COUPLING_RATIO, 0.0) for j0, j1 in COUPLED.items()}
    """distal joint J0 -> the actuated joint J1 it follows (J0 = COUPLING_RATIO * J1, clamped to J0's range)"""
    actuated_joint_names = ACTUATED_JOINTS
    tip_link_names = {name: name for name in ("fftip", "mftip", "rftip", "lftip", "thtip")}
    base_link_name, palm_link_name = "forearm", "palm"
    contact_link_names = [
        "palm",
        "lfmetacarpal",
        "thproximal",
        "thmiddle",
        "thdistal",
        *(f"{f}{part}" for f in ("ff", "mf", "rf", "lf") for part in ("proximal", "middle", "distal")),
    ]

    # PD gains (force drives): (stiffness, damping, force limit) in N/m, N s/m, N or N m/rad, N m s/rad, N m.
    # The base carries ~5.5 kg (a 4 kg forearm, the hand, the floating-base links), ~0.4 kg m^2 about a horizontal
    # axis through the forearm origin: these gains are about critically damped and lag a moving target by ~20 ms.
    # Fingers: ~1e-4 kg m^2 per finger; the force limits are about twice the Shadow MJCF actuators' force ranges.
    root_translation_gains = (1e5, 2e3, 2e3)
    root_rotation_gains = (5e3, 1e2, 5e2)
    wrist_gains = (50.0, 1.0, 10.0)
    finger_gains = (10.0, 0.2, 2.0)

    keyframes = dict(rest=Keyframe(qpos=np.zeros(7 + 24), pose=sapien.Pose()))

    @property
    def urdf_path(self) -> str:
        return str(ensure_shadow_hand()[self.side])

    def _gains(self, joint: str) -> tuple[float, float, float]:
        if joint in self.root_joint_names:
            return self.root_translation_gains if joint in self.root_joint_names[:3] else self.root_rotation_gains
        return self.wrist_gains if joint.startswith("WR") else self.finger_gains

    def root_qpos_for_start(self, start, env_idx: torch.Tensor = None):
        base_p, base_q = start
        return torch.cat([base_p, floating_base.initial_wrist(base_q)], dim=-1), base_p, base_q

    def tracks_like(self, other) -> bool:
        # two floating bases whose track_base is this one, which reads only its arguments
        return type(self).track_base is type(other).track_base is ShadowHand.track_base

    def track_base(self, root_target, base_p, base_q):
        """Every pose is reachable: the base joint targets are solved from the previous ones (not from the
        measured joints), so the redundant wrist joints stay anchored and move smoothly."""
        if self.compiled:
            (root,) = floating_base.compiled_base_joint_targets(root_target, base_p, base_q)
        else:
            root = floating_base.base_joint_targets(root_target, base_p, base_q)
        return root, base_p, base_q, torch.zeros(len(base_p), dtype=torch.bool, device=base_p.device)


@register_agent()
class ShadowHandRight(ShadowHand):
    uid = "shadow_hand_right"
    side = "right"


@register_agent()
class ShadowHandLeft(ShadowHand):
    uid = "shadow_hand_left"
    side = "left"
