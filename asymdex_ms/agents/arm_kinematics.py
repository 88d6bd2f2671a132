"""Forward kinematics of a serial arm from its URDF, and batched damped-least-squares IK.

The arm agents turn hand base pose targets (from the world actions or Eq. 1) into arm joint targets with
``ArmChain.solve``. Everything is torch over environments, so it runs on the GPU sim as on the CPU one,
and costs a few dozen small tensor ops per iteration.
"""

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import torch

from asymdex_ms.envs import se3


def _urdf_origin(joint) -> np.ndarray:
    """4x4 pose of a URDF joint's <origin> (rpy: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    origin = joint.find("origin")
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()] if origin is not None else [0.0] * 3
    r, p, y = [float(v) for v in origin.get("rpy", "0 0 0").split()] if origin is not None else [0.0] * 3
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    T = np.eye(4)
    T[:3, :3] = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array(
        [[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]]
    ) @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    T[:3, 3] = xyz
    return T


class ArmChain:
    """The serial chain from a URDF's root link to ``tip_link``.

    Each movable joint is "fixed transform to the joint frame, then a rotation about its axis"; fixed joints
    between movable ones fold into the next transform. ``limits`` are (lower, upper) per joint, +-inf for
    continuous joints.
    """

    def __init__(self, urdf_path: Path, tip_link: str, device="cpu"):
        joints = {j.find("child").get("link"): j for j in ET.parse(urdf_path).getroot().iter("joint")}
        chain, link = [], tip_link
        while link in joints:
            chain.append(joints[link])
            link = joints[link].find("parent").get("link")
        chain.reverse()
        self.joint_names, origins, axes, lower, upper = [], [], [], [], []
        pending = np.eye(4)
        for joint in chain:
            pending = pending @ _urdf_origin(joint)
            if joint.get("type") == "fixed":
                continue
            assert joint.get("type") in ("revolute", "continuous"), joint.get("type")
            self.joint_names.append(joint.get("name"))
            origins.append(pending)
            axes.append([float(v) for v in joint.find("axis").get("xyz").split()])
            limit = joint.find("limit")
            bounded = joint.get("type") == "revolute"
            lower.append(float(limit.get("lower")) if bounded else -np.inf)
            upper.append(float(limit.get("upper")) if bounded else np.inf)
            pending = np.eye(4)
        as_tensor = lambda a: torch.tensor(np.asarray(a), dtype=torch.float32, device=device)  # noqa: E731
        self.origins, self.axes, self.tip = as_tensor(origins), as_tensor(axes), as_tensor(pending)
        self.lower, self.upper = as_tensor(lower), as_tensor(upper)
        self._K = se3.skew(self.axes)  # (J, 3, 3) cross-product matrices of the joint axes
        self._K2 = self._K @ self._K
        self._eye = torch.eye(3, device=device)

    def forward(self, q: torch.Tensor):
        """Tip pose (p (N, 3), R (N, 3, 3)) in the root frame, and each joint's axis and origin there
        (N, J, 3) for the Jacobian."""
        n = len(q)
        # every joint's rotation at once (Rodrigues): I + sin(q) K + (1 - cos(q)) K^2
        s, c = q.sin()[..., None, None], q.cos()[..., None, None]
        joint_R = self._eye + s * self._K + (1 - c) * self._K2
        R = torch.eye(3, device=q.device).expand(n, 3, 3)
        p = torch.zeros(n, 3, device=q.device)
        axes, points = [], []
        for i in range(len(self.joint_names)):
            p = p + R @ self.origins[i, :3, 3]
            R = R @ self.origins[i, :3, :3]
            axes.append(R @ self.axes[i])
            points.append(p)
            R = R @ joint_R[:, i]
        p = p + R @ self.tip[:3, 3]
        return p, R @ self.tip[:3, :3], torch.stack(axes, 1), torch.stack(points, 1)

    def pose(self, q: torch.Tensor):
        """Tip pose (p, q wxyz) in the root frame."""
        p, R, _, _ = self.forward(q)
        return p, se3.axis_angle_to_quaternion(se3.rotation_vector(R))

    def solve(self, q, target_p, target_R, iters: int, damping: float = 0.05):
        """Joint values near ``q`` that bring the tip towards (target_p, target_R) (root frame), by damped
        least squares, clamped to the joint limits.

        Returns the joint values and the remaining position (m) and rotation (rad) errors.
        """
        eye = torch.eye(6, device=q.device)
        for _ in range(iters):
            p, R, axes, points = self.forward(q)
            # the rotation error's direction: sin(angle) * axis, from the skew part (no log map needed)
            E = target_R @ R.transpose(1, 2)
            spin = 0.5 * torch.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], -1)
            err = torch.cat([target_p - p, spin], -1)
            J = torch.cat([torch.linalg.cross(axes, p.unsqueeze(1) - points), axes], -1).transpose(1, 2)
            dq = J.transpose(1, 2) @ torch.linalg.solve(J @ J.transpose(1, 2) + damping**2 * eye, err.unsqueeze(-1))
            q = q + dq.squeeze(-1)
            q = torch.maximum(torch.minimum(q, self.upper), self.lower)
        p, R, _, _ = self.forward(q)
        return q, torch.linalg.norm(target_p - p, dim=-1), se3.rotation_vector(target_R @ R.transpose(1, 2)).norm(dim=-1)
