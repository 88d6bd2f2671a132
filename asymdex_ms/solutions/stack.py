"""Stack-v1's reference solution: carry the small cup upright over the big cup's mouth, then lower it in.

Planned in P_f (the big cup's frame), where the relative command acts (Eq. 1), so both hands move. The small
cup's measured axis is turned onto the big cup's, and its measured centre is steered to a point on that axis above
the rim (rising first near the cup), then down the axis until it rests nested. The small cup hangs from its handle
in the grip and swings: the steering damps its measured velocity (without damping, the cup circles over the
mouth).
"""

import torch

from asymdex_ms.geometry import se3
from asymdex_ms.solutions.approach import asymdex_action, finger_action, in_frame, rising_first

CARRY, LOWER = range(2)
# the small cup's centre in P_f: over the mouth (its bottom 3 cm above the rim), then 1 cm below where it rests
# nested on the big cup's bottom (0.015 m above the big cup's centre), so that it is pressed down
GOALS = ((0.0, 0.0, 0.13), (0.0, 0.0, 0.005))
ALIGNED = 0.003, 0.03  # m, rad: close enough over the mouth to go down
GAIN, DAMPING = 0.3, 1.0  # share of the position error, and of the last step's motion, commanded per step
TURN_GAIN = 0.2


class StackSolution:
    def __init__(self, env):
        self.goals = torch.tensor(GOALS, device=env.unwrapped.device)

    def reset(self, env):
        """Call after each reset of all envs: the plan restarts for every env."""
        u = env.unwrapped
        self.phase = torch.zeros(u.num_envs, dtype=torch.long, device=u.device)
        self.last = in_frame(u.cup_f.pose, u.cup_d.pose.p)
        self.grasp = u.finger_targets("dominant").clone()  # the handle grasp, held (``approach.finger_action``)

    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        cup = in_frame(u.cup_f.pose, u.cup_d.pose.p)
        velocity, self.last = cup - self.last, cup
        up = se3.constant([[0.0, 0.0, 1.0]], cup).expand_as(cup)
        axis = in_frame(u.cup_f.pose, u.cup_d.pose.p + se3.quaternion_apply(u.cup_d.pose.q, up)) - cup  # its axis
        spin = torch.linalg.cross(axis, up)
        angle = torch.atan2(spin.norm(dim=-1), (axis * up).sum(-1))
        turn_error = spin / spin.norm(dim=-1, keepdim=True).clamp_min(1e-9) * angle[:, None]
        error = self.goals[self.phase] - cup
        error = torch.where((self.phase == CARRY)[:, None], rising_first(error), error)
        aligned = (error.norm(dim=-1) < ALIGNED[0]) & (angle < ALIGNED[1])
        self.phase = torch.where((self.phase == CARRY) & aligned, LOWER, self.phase)
        fingers = finger_action(u, self.grasp)
        # each axis at up to its own full step: with the command's direction kept instead (``approach.within_step``)
        # the carry slows across while it rises, and the swinging cup falls on 4 of seeds 0-19 (20/20 so)
        move = (GAIN * error - DAMPING * velocity).clamp(-u.base_position_scale, u.base_position_scale)
        return asymdex_action(u, fingers, move, TURN_GAIN * turn_error)
