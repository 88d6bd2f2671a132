"""Switch-v1's reference solution: the index fingertip presses the rocker's raised end in.

Planned in P_f (the switch's frame), where the relative command acts (Eq. 1). The dominant hand turns its palm to
face the switch's end face, with the index finger bent at its knuckle so that its tip points at the face and the
other fingers straight. The base is steered so that the fingertip (a fixed point of the base frame once the finger
is bent) stands off in front of the rocker's raised end, then goes in along the switch's axis. Steering the base
to where it puts the fingertip, rather than the measured fingertip itself, keeps the turn and the move apart: the
fingertip is ~0.45 m from the base, and chasing it with both turns them into an oscillation.
"""

import torch

from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3
from asymdex_ms.solutions.approach import asymdex_action, finger_action, in_frame, orientation, perpendicular

STANDOFF, PRESS = range(2)
POINTING = dict(FFJ2=1.57)  # the index finger bent at its knuckle; the other fingers straight
PRESS_AT = 0.012  # m from the pivot along the rocker, towards its raised end
GOAL_ALONG_AXIS = (0.06, -0.015)  # m in front of the rocker's top at reset: the standoff, then the press
# Fractions of the error commanded per step. The base targets lead the bases by up to 0.24 rad, so a turn gain
# of 0.5 or more (the command saturated) overshoots into a +-0.3 rad limit cycle that can never align.
POSITION_GAIN, TURN_GAIN = 0.3, 0.1


class SwitchSolution:
    def __init__(self, env):
        u = env.unwrapped
        names = u.dominant.action_joint_names
        self.fingers = torch.tensor([POINTING.get(n, 0.0) for n in names], device=u.device)
        self.goal_along_axis = torch.tensor(GOAL_ALONG_AXIS, device=u.device)

    def reset(self, env):
        """The pressed point and the palm's orientation, in P_f; call after each reset of all envs."""
        u = env.unwrapped
        n = u.num_envs
        top = torch.tensor([[PRESS_AT, 0.0, 2 * u.rocker_half_size[2]]], device=u.device).expand(n, 3)
        self.point = in_frame(u.switch.pose, se3.quaternion_apply(u.button.pose.q, top) + u.button.pose.p)
        P_f, base = u.switch.pose, u.dominant.base_link.pose
        q_rel = relative_pose(P_f.p, P_f.q, base.p, base.q)[1]
        axis = torch.tensor([[0.0, 0.0, 1.0]], device=u.device).expand(n, 3)
        # the base's z (along the fingers), kept as far as it can be
        fingers = perpendicular(se3.quaternion_apply(q_rel, axis), axis)
        # the palm's normal (the base's -y) into the end face (P_f's -z): the base's y is P_f's z
        self.q_goal = orientation(torch.linalg.cross(axis, fingers), axis, fingers)
        self.phase = torch.zeros(n, dtype=torch.long, device=u.device)
        self.since = torch.zeros(n, dtype=torch.long, device=u.device)

    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        P_f, base = u.switch.pose, u.dominant.base_link.pose
        p_rel, q_rel = relative_pose(P_f.p, P_f.q, base.p, base.q)
        tip_in_base = in_frame(base, u.dominant.robot.links_map["fftip"].pose.p)
        tip_goal = self.point.clone()
        tip_goal[:, 2] += self.goal_along_axis[self.phase]
        position_error = tip_goal - se3.quaternion_apply(self.q_goal, tip_in_base) - p_rel
        rotation_error = se3.rotation_error(self.q_goal, q_rel)
        self._advance(position_error.norm(dim=-1), rotation_error.norm(dim=-1))
        return asymdex_action(
            u, finger_action(u, self.fingers), POSITION_GAIN * position_error, TURN_GAIN * rotation_error
        )

    def _advance(self, position_error, rotation_error):
        """Press once the fingertip stands in front of the raised end (5 mm, 0.05 rad; at most 60 steps)."""
        self.since += 1
        ready = (self.phase == STANDOFF) & (((position_error < 0.005) & (rotation_error < 0.05)) | (self.since > 60))
        self.phase = self.phase + ready.long()
        self.since = torch.where(ready, 0, self.since)
