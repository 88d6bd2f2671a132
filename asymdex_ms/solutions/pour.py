"""Pour-v1's reference solution: carry the small cup upright above the big one, tip it, lower it once poured.

Planned in P_f (the big cup's frame). The small cup's rim is steered to a point on the big cup's axis
(``approach.rising_first``) while the dominant base turns the small cup upright: the arm's start randomization
leaves it leaning up to ~50 deg in its handle grasp. Held ``POUR_HEIGHT`` above the big cup's rim, the cup is tipped
about its own axis across the handle at ``TIP_RATE`` (the hand swinging the cup forward, as one tips a mug): the
handle grasp holds it that way, while about the handle's own axis the cup rolls in the curled fingers. Once tipped
by ``TIP_ANGLE`` (the beans are out by then) the rim comes down to ``LOWER_HEIGHT`` above the big rim: the paper's
rim-to-rim test.
"""

import torch

from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3
from asymdex_ms.solutions.approach import asymdex_action, finger_action, in_frame, rising_first, within_step

CARRY, TIP, LOWER = range(3)
POUR_HEIGHT, LOWER_HEIGHT = 0.10, 0.02  # m from the big cup's rim up to the small cup's
TIP_ANGLE, TIP_RATE = 2.2, 0.02  # rad, rad per step
GAIN, TURN_GAIN = 0.3, 0.5  # share of the position / orientation error commanded per step
CARRIED = 0.01, 0.05  # m, rad: how close the carry comes before the tip starts
UP = torch.tensor([0.0, 0.0, 1.0])
ACROSS_HANDLE = torch.tensor([0.0, 1.0, 0.0])  # in the small cup's frame (its handle points along -x)


class PourSolution:
    def __init__(self, env):
        self.device = env.unwrapped.device

    def reset(self, env):
        """The upright orientation of the dominant base in P_f; call after each reset of all envs."""
        u = env.unwrapped
        n = u.num_envs
        axis = self._in_P_f(u, UP)  # the small cup's axis in P_f
        up = se3.on(UP, axis).expand(n, -1)
        cross = torch.linalg.cross(axis, up)
        angle = torch.arccos((axis * up).sum(-1, keepdim=True).clamp(-1, 1))
        turn = cross / cross.norm(dim=-1, keepdim=True).clamp_min(1e-9) * angle
        self.q_upright = se3.quaternion_multiply(se3.axis_angle_to_quaternion(turn), self._q_rel(u))
        self.q_tip_start = self.q_upright.clone()
        self.tip_axis = torch.zeros(n, 3, device=self.device)
        self.phase = torch.zeros(n, dtype=torch.long, device=self.device)
        self.since = torch.zeros(n, dtype=torch.long, device=self.device)
        self.grasp = u.finger_targets("dominant").clone()  # the handle grasp, held (``approach.finger_action``)

    @staticmethod
    def _q_rel(u):
        P_f, base = u.facilitating_object.pose, u.dominant.base_link.pose
        return relative_pose(P_f.p, P_f.q, base.p, base.q)[1]

    def _in_P_f(self, u, v: torch.Tensor) -> torch.Tensor:
        """A direction of the small cup's frame, in P_f."""
        P_f, cup = u.facilitating_object.pose, u.dominant_object.pose
        v = se3.on(v, cup.q).expand(u.num_envs, -1)
        return se3.quaternion_apply(se3.quaternion_invert(P_f.q), se3.quaternion_apply(cup.q, v))

    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        P_f = u.facilitating_object.pose
        rim_d, rim_f = (in_frame(P_f, rim) for rim in u.rims())
        q_rel = self._q_rel(u)
        height = torch.where(self.phase == LOWER, LOWER_HEIGHT, POUR_HEIGHT)
        error = rim_f - rim_d
        error[:, 2] += height
        carrying = self.phase == CARRY
        error = torch.where(carrying[:, None], rising_first(error), error)
        self.since += 1
        upright = se3.rotation_error(self.q_upright, q_rel).norm(dim=-1) < CARRIED[1]
        ready = carrying & (error.norm(dim=-1) < CARRIED[0]) & upright
        # the tip: about the cup's axis across its handle, as it is when the tip starts
        self.tip_axis = torch.where(ready[:, None], self._in_P_f(u, ACROSS_HANDLE), self.tip_axis)
        self.q_tip_start = torch.where(ready[:, None], q_rel, self.q_tip_start)
        self.since = torch.where(ready, 0, self.since)
        tipping = self.phase >= TIP
        angle = torch.where(tipping, (TIP_RATE * self.since).clamp(max=TIP_ANGLE), 0.0)
        tipped = se3.quaternion_multiply(se3.axis_angle_to_quaternion(self.tip_axis * angle[:, None]), self.q_tip_start)
        goal = torch.where(tipping[:, None], tipped, self.q_upright)
        self.phase = self.phase + (ready | ((self.phase == TIP) & (angle >= TIP_ANGLE))).long()
        # The turn is about the base's origin: it would swing the rim (and the cup's body into the big cup) by
        # turn x (rim - base) unless the move takes that back.
        turn = TURN_GAIN * se3.rotation_error(goal, q_rel)
        turn = within_step(turn / u.base_rotation_scale) * u.base_rotation_scale  # what the action will do
        base = in_frame(P_f, u.dominant.base_link.pose.p)
        move = GAIN * error - torch.linalg.cross(turn, rim_d - base)
        fingers = finger_action(u, self.grasp)
        return asymdex_action(u, fingers, move, turn)
