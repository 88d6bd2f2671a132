"""A hand on a Kinova Gen3 arm: the dominant Allegro hand and the facilitating Ability (or Allegro) hand.

The robot is the arm URDF with the hand fixed at the tool flange (`asymdex_ms.assets.arm_hand`). The hand base
xi^b is the hand's wrist, on the flange. A base pose target becomes arm joint targets by damped least squares
on the arm's kinematics (`arm_kinematics.py`), solved from the previous joint targets each control step; the
joint targets then move towards that solution at most as fast as the joint velocity limits allow (80 deg/s
for joints 1-4, 70 deg/s for 5-7), so a distant target is approached over several steps. A target the arm
cannot reach (beyond the joint limits or the workspace) is replaced by the pose of the best solution (so it
never winds up) and counted as unreachable.

Action layout of `pd_joint_pos` (absolute joint targets, not normalized): the 7 arm joints `Actuator1..7`,
then the hand's `action_joint_names`. Allegro: 16 joints. Ability: 6 (thumb_q1, thumb_q2 and the four
fingers' q1); each finger's q2 follows as q2 = 1.0585 q1 + 0.7235, the hand's linkage.
"""

import numpy as np
import sapien
import torch
from mani_skill.agents.base_agent import Keyframe
from mani_skill.agents.registration import register_agent

from asymdex_ms.agents.arm_kinematics import ArmChain
from asymdex_ms.agents.hand_agent import HandAgent
from asymdex_ms.assets.arm_hand import ensure_arm_hand
from asymdex_ms.assets.kinova_gen3 import ACTUATOR_LIMITS
from asymdex_ms.geometry import se3
from asymdex_ms.geometry.poses import world_pose

ARM_JOINTS = [f"Actuator{i}" for i in range(1, 8)]
# A base target further than this from what the solved joint targets reach counts as unreachable.
REACH_TOLERANCE = (0.005, 0.02)  # m, rad
# The IK stops once the solution is this close (m, rad): a tenth of the reach tolerance. From the previous step's
# joint targets, one damped-least-squares step nearly always gets there under random actions.
IK_TOLERANCE = (0.0005, 0.002)


class KinovaGen3Hand(HandAgent):
    """A Kinova Gen3 arm carrying a hand; subclasses name the hand."""

    hand: str  # asset name in `arm_hand.HANDS`
    root_joint_names = ARM_JOINTS
    base_link_name: str
    ik_iterations = 5  # at most; see IK_TOLERANCE

    # PD gains (stiffness N m/rad, damping N m s/rad, force limit N m). The arm moves ~7 kg; joint 1 sees up to
    # ~1 kg m^2, the wrist joints ~0.05: stiff, about critically damped drives within Kinova's torque limits.
    # Hand joints: ~1e-4 kg m^2 per finger.
    arm_gains = dict(large=(1e4, 140.0), small=(3000.0, 25.0))
    finger_gains = (10.0, 0.3, 1.0)

    @property
    def urdf_path(self) -> str:
        return str(ensure_arm_hand(self.hand))

    def _gains(self, joint: str) -> tuple:
        if joint in ARM_JOINTS:
            effort, _ = ACTUATOR_LIMITS[joint]
            return (*self.arm_gains["large" if effort > 10 else "small"], effort)
        return self.finger_gains

    def _after_init(self):
        super()._after_init()
        self.chain = ArmChain(self.urdf_path, self.base_link_name, device=self.device)
        assert self.chain.joint_names == ARM_JOINTS
        velocity = torch.tensor([float(ACTUATOR_LIMITS[j][1]) for j in ARM_JOINTS], device=self.device)
        self.max_step = velocity / self._control_freq  # rad per control step

    def _root_frame(self, env_idx: torch.Tensor = None):
        """The arm root's world pose (p, q): every env's rows, or those of ``env_idx``."""
        p, q = world_pose(self.robot.root)
        return (p, q) if env_idx is None else (p[env_idx], q[env_idx])

    def base_pose(self, arm_q: torch.Tensor, env_idx: torch.Tensor = None):
        """World pose (p, q) of the hand base for arm joint values: (N, 7) for every env, or one row per
        ``env_idx``."""
        return se3.pose_mul(*self._root_frame(env_idx), *self.chain.pose(arm_q))

    def root_qpos_for_start(self, start, env_idx: torch.Tensor = None):
        arm_q = start.to(self.device).clone()
        return (arm_q, *self.base_pose(arm_q, env_idx))

    def track_base(self, root_target, base_p, base_q):
        p, q = se3.pose_mul(*se3.pose_inv(*self._root_frame()), base_p, base_q)
        goal, reached_p, reached_R, position_error, rotation_error = self.chain.solve(
            root_target, p, se3.quaternion_to_matrix(q), iters=self.ik_iterations, tolerance=IK_TOLERANCE
        )
        unreachable = (position_error > REACH_TOLERANCE[0]) | (rotation_error > REACH_TOLERANCE[1])
        # The step to the IK's solution, shortened as a whole to what every joint's velocity limit allows: clamping
        # each joint apart turns the step, and near the wrist singularity (joint 6 at 0) the turned steps carry
        # the hand away from its target (0.7 m in 40 steps in Pour-v1, at every joint's limit).
        step = goal - root_target
        arm_q = root_target + step * (self.max_step / step.abs().clamp_min(1e-9)).amin(-1, keepdim=True).clamp(max=1.0)
        if se3.maybe_any(unreachable):
            reached_q = se3.axis_angle_to_quaternion(se3.rotation_vector(reached_R))
            reached_p, reached_q = se3.pose_mul(*self._root_frame(), reached_p, reached_q)
            keep = ~unreachable.unsqueeze(-1)
            base_p, base_q = torch.where(keep, base_p, reached_p), torch.where(keep, base_q, reached_q)
        return arm_q, base_p, base_q, unreachable


class KinovaGen3Allegro(KinovaGen3Hand):
    hand_joint_names = [f"joint_{i}.0" for i in range(16)]
    actuated_joint_names = hand_joint_names
    # index (joint 0-3), middle (4-7), ring (8-11), thumb (12-15)
    tip_link_names = dict(fftip="link_3.0_tip", mftip="link_7.0_tip", rftip="link_11.0_tip", thtip="link_15.0_tip")
    base_link_name, palm_link_name = "wrist", "palm"
    contact_link_names = [
        "palm",
        "base_link",
        *(f"link_{i}.0" for i in range(16)),
        *(f"link_{i}.0_tip" for i in (3, 7, 11, 15)),
    ]
    keyframes = dict(rest=Keyframe(qpos=np.zeros(7 + 16), pose=sapien.Pose()))


class KinovaGen3Ability(KinovaGen3Hand):
    fingers = ("index", "middle", "ring", "pinky")
    hand_joint_names = ["thumb_q1", "thumb_q2", *(f"{f}_q{k}" for f in fingers for k in (1, 2))]
    actuated_joint_names = ["thumb_q1", "thumb_q2", *(f"{f}_q1" for f in fingers)]
    coupled = {f"{f}_q2": (f"{f}_q1", 1.05851325, 0.72349796) for f in fingers}
    tip_link_names = dict(fftip="index_tip", mftip="middle_tip", rftip="ring_tip", lftip="pinky_tip", thtip="thumb_tip")
    base_link_name, palm_link_name = "base_link", "thumb_base"  # thumb_base is the palm housing
    contact_link_names = ["base", "thumb_base", "thumb_L1", "thumb_L2", *(f"{f}_L{k}" for f in fingers for k in (1, 2))]
    keyframes = dict(rest=Keyframe(qpos=np.zeros(7 + 10), pose=sapien.Pose()))


@register_agent()
class KinovaGen3AllegroRight(KinovaGen3Allegro):
    """The dominant hand of the arm tasks."""

    uid = "kinova_gen3_allegro"
    hand, side = "allegro_right", "right"


@register_agent()
class KinovaGen3AbilityLeft(KinovaGen3Ability):
    """The facilitating hand of the arm tasks, as on the paper's hardware."""

    uid = "kinova_gen3_ability"
    hand, side = "ability_left", "left"


@register_agent()
class KinovaGen3AllegroLeft(KinovaGen3Allegro):
    """The facilitating hand of the paper's simulated arm tasks (``facilitating_hand="allegro"``)."""

    uid = "kinova_gen3_allegro_left"
    hand, side = "allegro_left", "left"
