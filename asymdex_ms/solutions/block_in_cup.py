"""BlockInCup-v1's reference solution: carry the block above the cup's mouth, then open the hand slowly.

Planned in P_f (the cup's frame), where the relative command acts (Eq. 1), so both hands move and the plan does not
chase the cup. The block's measured position is steered to a point on the cup's axis above the rim (near the cup,
rising first: ``approach.rising_first``). The relative command turns nothing, so the hand keeps its orientation
relative to the cup. A student imitating the solution needs its actions to follow from the state, not from the
episode's start: a turn back to the hand's orientation at reset would not (it varies by up to 2.2 rad between seeds,
and the student does not see it). Over the mouth the dominant fingers open at 0.03 rad per step and the block drops
in (opened at the full 0.1 rad per step, they fling the block sideways).
"""

import torch

from asymdex_ms.solutions.approach import asymdex_action, finger_action, in_frame, rising_first

CARRY, RELEASE = range(2)
DROP_HEIGHT = 0.145  # m from the cup's centre up to the block's centre when it is let go (the rim is at 0.045)
GAIN = 0.5  # share of the position error commanded per step (1 overshoots: the bases lag their targets)
OPEN_RATE = 0.3  # finger action while letting go (x 0.1 rad per step)
RELEASE_WITHIN = 0.015  # m from the point above the mouth where the block is let go (20/20 on seeds 0-19 at 4-20 mm)


class BlockInCupSolution:
    def __init__(self, env):
        self.above_mouth = torch.tensor([0.0, 0.0, DROP_HEIGHT], device=env.unwrapped.device)

    def reset(self, env):
        """Call after each reset of all envs: the plan restarts for every env."""
        u = env.unwrapped
        self.phase = torch.zeros(u.num_envs, dtype=torch.long, device=u.device)
        self.grasp = u.finger_targets("dominant").clone()  # held while carrying (``approach.finger_action``)

    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        P_f = u.facilitating_object.pose
        error = rising_first(self.above_mouth - in_frame(P_f, u.block.pose.p))
        self.phase = torch.where((self.phase == CARRY) & (error.norm(dim=-1) < RELEASE_WITHIN), RELEASE, self.phase)
        opening = (-u.finger_targets("dominant") / u.finger_action_scale).clamp(-OPEN_RATE, OPEN_RATE)
        fingers = torch.where((self.phase == RELEASE)[:, None], opening, finger_action(u, self.grasp))
        return asymdex_action(u, fingers, GAIN * error, torch.zeros_like(error))
