"""Eq. 1 of the paper: the relative-pose tracking controller.

The policy commands a target relative pose of the dominant hand base in the frame P_f (the pose
of the object held by the facilitating hand). The controller splits the commanded relative
displacement between the two hands:

    xi_d_hat = alpha       * R_world^{P_f} . dist(xi_r_hat, xi_r) + xi_d
    xi_f_hat = (alpha - 1) * R_world^{P_f} . dist(xi_r_hat, xi_r) + xi_f

``dist`` is taken on SE(3): the displacement D = xi_r_hat * xi_r^-1 expressed in P_f is mapped
to the world by conjugation, W = P_f D P_f^-1 (this is R_world^{P_f} applied to the twist), and the
two hands move by the screw motions W**alpha and W**(alpha - 1). Because
W**(alpha-1)^-1 * W**alpha = W, the relative pose reaches xi_r_hat exactly for every alpha;
alpha only decides which hand does the moving (1: only the dominant hand, 0: only the
facilitating hand).
"""

import torch

from asymdex_ms.geometry import se3
from asymdex_ms.kernels import Kernel


def relative_pose(frame_p, frame_q, p, q):
    """Pose (p, q) expressed in the frame (frame_p, frame_q)."""
    return se3.pose_mul(*se3.pose_inv(frame_p, frame_q), p, q)


def split_relative_command(P_f: tuple, xi_d: tuple, delta_p: torch.Tensor, delta_rot: torch.Tensor, alpha: float):
    """World displacements (W_d, W_f) of the two hand bases for a relative command.

    Args:
        P_f: (p, q) world pose of the facilitating object, the frame P_f.
        xi_d: (p, q) world pose of the dominant hand base now.
        delta_p, delta_rot: (N, 3) commanded change of the dominant base's relative pose, both in
            P_f coordinates: position offset and rotation vector (applied about the base origin).
        alpha: share of the motion done by the dominant hand, in [0, 1] (or an (N, 1) column of it).
    Returns:
        Two world-frame displacements (p, q); a hand base pose T moves to W * T.
    """
    xi_r = relative_pose(*P_f, *xi_d)
    target_q = se3.quaternion_multiply(se3.axis_angle_to_quaternion(delta_rot), xi_r[1])
    # D = xi_r_hat * xi_r^-1 in P_f, then W = P_f * D * P_f^-1 in the world.
    D = se3.pose_mul(xi_r[0] + delta_p, target_q, *se3.pose_inv(*xi_r))
    W = se3.pose_mul(*se3.pose_mul(*P_f, *D), *se3.pose_inv(*P_f))
    twist = se3.log(*W)
    p, q = se3.exp(torch.cat([alpha * twist, (alpha - 1.0) * twist]))  # both powers in one batch of small ops
    n = twist.shape[0]
    return (p[:n], q[:n]), (p[n:], q[n:])


def _split_relative_command_rows(P_f_p, P_f_q, xi_d_p, xi_d_q, delta_p, delta_rot, alpha):
    (W_d_p, W_d_q), (W_f_p, W_f_q) = split_relative_command((P_f_p, P_f_q), (xi_d_p, xi_d_q), delta_p, delta_rot, alpha)
    return W_d_p, W_d_q, W_f_p, W_f_q


compiled_relative_pose = Kernel(relative_pose, "relative_pose")
"""`relative_pose` compiled."""

compiled_split_relative_command = Kernel(_split_relative_command_rows, "split_relative_command")
"""`split_relative_command` compiled, on flat (N, k) inputs with alpha as an (N, 1) column: (W_d, W_f) flat."""
