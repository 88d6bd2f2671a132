"""What the solutions share: a point's place in P_f, the flat action that steers there, and (for the cup tasks)
steering an object to a point above a cup's mouth."""

import torch

from asymdex_ms.geometry import se3

CLEAR = 0.2  # m: closer than this to the cup's axis, the object rises before it moves across
LEVEL = 0.02  # m: "below the goal's height"


def in_frame(frame, p: torch.Tensor) -> torch.Tensor:
    """World points ``p`` (N, 3) in the frame of the pose ``frame`` (P_f, where the relative command acts)."""
    return se3.quaternion_apply(se3.quaternion_invert(frame.q), p - frame.p)


def rising_first(error: torch.Tensor) -> torch.Tensor:
    """The position error (N, 3) in the cup's frame, with no motion across while the object is near the cup's
    axis and below the goal: the dominant forearm stands 0.3-0.4 m above the object and would sweep through the
    cup and the facilitating hand."""
    rising = (error[:, 2] > LEVEL) & (error[:, :2].norm(dim=-1) < CLEAR)
    return torch.cat([torch.where(rising[:, None], 0.0, error[:, :2]), error[:, 2:]], dim=-1)


def perpendicular(v: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
    """The unit direction of ``v`` (N, 3) in the plane normal to the unit vectors ``normal`` (N, 3)."""
    v = v - (v * normal).sum(-1, keepdim=True) * normal
    return v / v.norm(dim=-1, keepdim=True)


def orientation(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """The orientation (N, 4, wxyz) of the frame whose axes are the orthonormal directions x, y, z (N, 3 each)."""
    return se3.axis_angle_to_quaternion(se3.rotation_vector(torch.stack([x, y, z], dim=-1)))


def finger_action(u, goal: torch.Tensor) -> torch.Tensor:
    """The dominant finger action (N, k) that moves the finger targets towards ``goal`` (rad), one step's reach.
    A solution holds a grasp with ``finger_action(u, grasp)`` (the targets at reset), not with a zero action: on its
    own episodes the two are the same, but on a student's, whose finger actions add up to a drift, only the first
    labels the way back (a zero label lets a student's slow opening drop the block)."""
    return (goal - u.finger_targets("dominant")) / u.finger_action_scale


def within_step(command: torch.Tensor) -> torch.Tensor:
    """A move or turn command (N, 3, in action units) scaled down as a whole until it fits the action's box: its
    direction is kept. Clipping each part instead would make the action a sign function of the error wherever it is
    large (most of a reach), which a policy imitating the solution cannot fit near the error's zero crossings."""
    return command / command.abs().amax(dim=-1, keepdim=True).clamp_min(1.0)


def asymdex_action(u, fingers: torch.Tensor, move: torch.Tensor, turn: torch.Tensor) -> torch.Tensor:
    """The flat action of the asymdex space: the finger action (N, k), then the relative base command, a move (m)
    and a turn (rad, a rotation vector) of the dominant base in P_f, each scaled to what one step allows."""
    return torch.cat(
        [fingers.clamp(-1, 1), within_step(move / u.base_position_scale), within_step(turn / u.base_rotation_scale)],
        dim=-1,
    )
