"""Switch-v1's reference solution: the index fingertip presses the rocker's raised end in.

Planned in P_f (the switch's frame), where the relative command acts (Eq. 1). The dominant hand turns its palm to
face the switch's end face, with the index finger bent at its knuckle so that its tip points at the face and the
other fingers straight. The base is steered so that the fingertip (a fixed point of the base frame once the finger
is bent) stands off in front of the rocker's raised end and goes in along the switch's axis as it comes into line.
Steering the base to where it puts the fingertip, rather than the measured fingertip itself, keeps the turn and the
move apart: the fingertip is ~0.45 m from the base, and chasing it with both turns them into an oscillation.

Every goal is a function of the state, with no memory of the episode (a student that is slower or off the
solution's path gets the labels of where it is): the pressed point and the palm's orientation are fixed in P_f, and
how far in the fingertip goes follows from how well it is in line with the point (``aligned``).
"""

import torch

from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3
from asymdex_ms.solutions.approach import asymdex_action, finger_action, in_frame, orientation

POINTING = dict(FFJ2=1.57)  # the index finger bent at its knuckle; the other fingers straight
PRESS_AT = 0.012  # m from the pivot along the rocker, towards its raised end
# m along the axis from the raised rocker's top: the standoff, then the press, aimed past where the rocker stops the
# fingertip so that it pushes through. Aimed at -0.015, the press crawls past the success angle, and replays of its
# demos in sym (world base actions) lose it on 5 of seeds 0-5, against 2.
GOAL_ALONG_AXIS = (0.06, -0.045)
# In line: the fingertip goes in by the product of (1 - its offset across the axis, scaled by these m along P_f's x
# and y) and (1 - its orientation error over this many rad). Tighter (0.02, 0.04) and 0.15 rad, it stays out on
# seed 14, whose fingertip swings 5 cm along y at the standoff.
LATERAL, TILT = (0.03, 0.06), 0.2
# Fractions of the error commanded per step. The base targets lead the bases by up to 0.24 rad, so a turn gain
# of 0.5 or more (the command saturated) overshoots into a +-0.3 rad limit cycle that can never align.
POSITION_GAIN, TURN_GAIN = 0.3, 0.1


class SwitchSolution:
    def __init__(self, env):
        u = env.unwrapped
        names = u.dominant.action_joint_names
        self.fingers = torch.tensor([POINTING.get(n, 0.0) for n in names], device=u.device)
        self.lateral = torch.tensor(LATERAL, device=u.device)
        # the pressed point in P_f, on the rocker as it stands raised (its joint at 0)
        top = torch.tensor([[PRESS_AT, 0.0, 2 * u.rocker_half_size[2]]], device=u.device)
        raised = se3.axis_angle_to_quaternion(torch.tensor([[0.0, -u.button_range / 2, 0.0]], device=u.device))
        pivot = torch.tensor([[0.0, 0.0, u.housing_half_length + u.pivot_height]], device=u.device)
        self.point = pivot + se3.quaternion_apply(raised, top)
        # the palm's normal (the base's -y) into the end face (P_f's -z): the base's y is P_f's z; the fingers (the
        # base's z) along P_f's -x, within 0.06 rad of where every start puts them
        axis, fingers = torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([[-1.0, 0.0, 0.0]])
        self.q_goal = orientation(torch.linalg.cross(axis, fingers), axis, fingers).to(u.device)

    def reset(self, env):
        """Nothing to plan: every goal is read from the state."""

    def aligned(self, tip: torch.Tensor, rotation_error: torch.Tensor) -> torch.Tensor:
        """How far (N,) in [0, 1] the fingertip (in P_f) is in line with the pressed point: 0 at the standoff, 1 in
        to the press."""
        lateral = ((self.point[:, :2] - tip[:, :2]) / self.lateral).norm(dim=-1)
        return (1 - lateral).clamp(0, 1) * (1 - rotation_error.norm(dim=-1) / TILT).clamp(0, 1)

    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        P_f, base = u.switch.pose, u.dominant.base_link.pose
        p_rel, q_rel = relative_pose(P_f.p, P_f.q, base.p, base.q)
        q_goal = self.q_goal.expand(len(p_rel), 4)
        # where the fingertip is once the palm is turned to the goal
        tip = se3.quaternion_apply(q_goal, in_frame(base, u.dominant.robot.links_map["fftip"].pose.p)) + p_rel
        rotation_error = se3.rotation_error(q_goal, q_rel)
        standoff, press = GOAL_ALONG_AXIS
        tip_goal = self.point.expand(len(p_rel), 3).clone()
        tip_goal[:, 2] += standoff + (press - standoff) * self.aligned(tip, rotation_error)
        return asymdex_action(
            u, finger_action(u, self.fingers), POSITION_GAIN * (tip_goal - tip), TURN_GAIN * rotation_error
        )
