"""What the grasp phase adds to a task (Appendix B): the table, the scripted lift of the hand base, the
grasp reward, and the firm-grasp test that hands an object over to the interaction policy."""

from dataclasses import dataclass

import sapien
import torch
from mani_skill.utils.building import actors

from asymdex_ms.geometry import se3

# The scripted lift (control steps at 60 Hz): the base waits while the fingers close, rises straight up by
# ``LIFT_CLEARANCE``, then moves and turns to where the interaction phase starts.
CLOSE_STEPS = 20
RISE_STEPS = 30
CARRY_STEPS = 50
LIFT_STEPS = CLOSE_STEPS + RISE_STEPS + CARRY_STEPS
LIFT_CLEARANCE = 0.15  # m
# Appendix B's R_rel_pos = (alpha - |x_obj - x_initial|) * beta (m, 1/m): 1 while the object stays put in
# the hand, 0 when it has slipped by alpha.
REWARD_ALPHA, REWARD_BETA = 0.1, 10.0
# The firm-grasp test: lift finished, object this far above where it rested, and its pose in the hand
# within the tolerances of one reference pose for the last FIRM_STEPS steps (a slip of at most 1 mm per step).
OFF_TABLE = 0.05  # m
FIRM_STEPS = 10
FIRM_POSITION, FIRM_ANGLE = 0.01, 0.175  # m, rad (1 cm, 10 deg)
# A grasp-phase episode: the lift, then the firm-grasp test's window.
GRASP_STEPS = LIFT_STEPS + FIRM_STEPS


@dataclass(frozen=True)
class OnTable:
    """Where an object rests on the table: centre (x, y) ~ U(low, high), ``height`` above the table top,
    resting orientation ``q`` (wxyz) turned about the vertical by ~ U(-yaw, yaw)."""

    low: tuple
    high: tuple
    height: float
    q: tuple = (1.0, 0.0, 0.0, 0.0)
    yaw: float = 0.0

    def sample(self, b: int, table_top: float):
        low, high = torch.tensor(self.low), torch.tensor(self.high)
        xy = low + (high - low) * torch.rand(b, 2)
        p = torch.cat([xy, torch.full((b, 1), table_top + self.height)], dim=-1)
        angle = (torch.rand(b, 1) * 2 - 1) * self.yaw
        turn = se3.axis_angle_to_quaternion(angle * torch.tensor([0.0, 0.0, 1.0]))
        return p, se3.quaternion_multiply(turn, torch.tensor(self.q).expand(b, -1))


def build_table(scene, top: float, center: tuple, half_size: tuple):
    """A static box whose top surface is at height ``top``, centred at ``center`` (x, y)."""
    pose = sapien.Pose(p=[center[0], center[1], top - half_size[2]])
    return actors.build_box(scene, half_size, [0.55, 0.4, 0.3, 1], "table", body_type="static", initial_pose=pose)


def _smoothstep(t: torch.Tensor) -> torch.Tensor:
    t = t.clamp(0.0, 1.0)
    return t * t * (3 - 2 * t)


def lift_turn(q0: torch.Tensor, q1: torch.Tensor, nominal: torch.Tensor) -> torch.Tensor:
    """The correction (rotation vector in the turned frame) that, after the ``nominal`` turn (rotation vector in
    the start frame), brings orientation ``q0`` to ``q1``. Turning by the nominal turn first keeps the direction
    of a large turn (a hand rolled over by half a turn) the same in every episode; the correction is only what
    the random start adds, the shortest way."""
    turned = se3.quaternion_multiply(q0, se3.axis_angle_to_quaternion(nominal))
    return se3.axis_angle(se3.quaternion_multiply(se3.quaternion_invert(turned), q1))


def lift_pose(start: tuple, goal_p: torch.Tensor, turn: torch.Tensor, correction: torch.Tensor, step: torch.Tensor):
    """The base pose target at control step ``step`` (N,) of the lift from ``start`` (p, q) to ``goal_p``, turning
    by ``turn`` then ``correction`` (see ``lift_turn``): wait ``CLOSE_STEPS``, rise by ``LIFT_CLEARANCE``, then move
    in a straight line while turning (smoothstep timing in each part)."""
    p0, q0 = start
    step = step.float().unsqueeze(-1)
    up = se3.constant([0.0, 0.0, LIFT_CLEARANCE], p0)
    rise = _smoothstep((step - CLOSE_STEPS) / RISE_STEPS)
    carry = _smoothstep((step - CLOSE_STEPS - RISE_STEPS) / CARRY_STEPS)
    p = p0 + rise * up + carry * (goal_p - p0 - up)
    q = se3.quaternion_multiply(q0, se3.axis_angle_to_quaternion(carry * turn))
    return p, se3.quaternion_multiply(q, se3.axis_angle_to_quaternion(carry * correction))


def grasp_reward(x_obj, x_initial, u_obj, u_hand) -> torch.Tensor:
    """Appendix B: R_rel_pos + R_rel_rot = (alpha - |x_obj - x_initial|) beta + <u_obj, u_hand>, where x is the
    object's position in the hand base frame and u_obj, u_hand are world directions fixed in the object and
    the hand that coincide when the grasp starts."""
    r_pos = (REWARD_ALPHA - torch.linalg.norm(x_obj - x_initial, dim=-1)) * REWARD_BETA
    return r_pos + (u_obj * u_hand).sum(-1)


def pose_change(p, q, p_prev, q_prev) -> tuple:
    """(distance, angle) between two poses, batched."""
    angle = torch.linalg.norm(se3.rotation_error(q, q_prev), dim=-1)
    return torch.linalg.norm(p - p_prev, dim=-1), angle
