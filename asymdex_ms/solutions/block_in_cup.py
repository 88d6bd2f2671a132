"""BlockInCup-v1's reference solution: carry the block above the cup's mouth, then open the hand slowly.

Planned in P_f (the cup's frame), where the relative command acts (Eq. 1), so both hands move and the plan does not
chase the cup. The block's measured position is steered to a point on the cup's axis above the rim (near the cup,
rising first: ``approach.rising_first``). The hand keeps its orientation relative to the cup. Over the mouth the
dominant fingers open at 0.03 rad per step and the block drops in (opened at the full 0.1 rad per step, they fling
the block sideways).
"""

import torch

from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3
from asymdex_ms.solutions.approach import asymdex_action, in_frame, rising_first

CARRY, RELEASE = range(2)
DROP_HEIGHT = 0.145  # m from the cup's centre up to the block's centre when it is let go (the rim is at 0.045)
GAIN = 0.5  # share of the position error commanded per step (1 overshoots: the bases lag their targets)
OPEN_RATE = 0.3  # finger action while letting go (x 0.1 rad per step)


class BlockInCupSolution:
    def __init__(self, env):
        self.above_mouth = torch.tensor([0.0, 0.0, DROP_HEIGHT], device=env.unwrapped.device)

    def reset(self, env):
        """Keep each env's relative orientation of the hand base; call after each reset of all envs."""
        u = env.unwrapped
        P_f, base = u.facilitating_object.pose, u.dominant.base_link.pose
        self.q_hold = relative_pose(P_f.p, P_f.q, base.p, base.q)[1]
        self.phase = torch.zeros(u.num_envs, dtype=torch.long, device=u.device)

    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        P_f, base = u.facilitating_object.pose, u.dominant.base_link.pose
        error = rising_first(self.above_mouth - in_frame(P_f, u.block.pose.p))
        self.phase = torch.where((self.phase == CARRY) & (error.norm(dim=-1) < 0.004), RELEASE, self.phase)
        opening = (-u.finger_targets("dominant") / u.finger_action_scale).clamp(-OPEN_RATE, OPEN_RATE)
        fingers = torch.where((self.phase == RELEASE)[:, None], opening, 0.0)
        q_rel = relative_pose(P_f.p, P_f.q, base.p, base.q)[1]
        return asymdex_action(u, fingers, GAIN * error, se3.rotation_error(self.q_hold, q_rel))
