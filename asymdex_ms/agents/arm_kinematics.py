"""Forward kinematics of a serial arm from its URDF, and batched damped-least-squares IK.

The arm agents turn hand base pose targets (from the world actions or Eq. 1) into arm joint targets with
``ArmChain.solve``. The solve is torch over environments, so it runs on the GPU sim; for the CPU sim's single env
the same steps take their kinematics from SAPIEN's pinocchio model instead, in numpy: on one env the solve's
many small torch ops cost a few us each, several times what pinocchio takes (measured: docs/results/speed.md,
`baselines/ik_backends.py`), and the two give the same result to float32's precision.
"""

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import torch
from sapien.wrapper.pinocchio_model import PinocchioModel  # None where SAPIEN has none (not Linux, no pinocchio)

from asymdex_ms.geometry import se3

_EYE6 = torch.eye(6)


def _urdf_origin(joint) -> np.ndarray:
    """4x4 pose of a URDF joint's <origin> (rpy: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    origin = joint.find("origin")
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()] if origin is not None else [0.0] * 3
    r, p, y = [float(v) for v in origin.get("rpy", "0 0 0").split()] if origin is not None else [0.0] * 3
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    T = np.eye(4)
    T[:3, :3] = (
        np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    )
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
        # 4x4 cross-product matrices of the joint axes (zero last row and column): a joint's transform is
        # I + sin(q) K + (1 - cos(q)) K^2 (Rodrigues), and its origin's transform times that is the link's
        K = torch.zeros(len(self.joint_names), 4, 4, device=device)
        K[:, :3, :3] = se3.skew(self.axes)
        self._K, self._K2, self._eye = K, K @ K, torch.eye(4, device=device)
        self._urdf_path, self._tip_link, self._pinocchio = urdf_path, tip_link, None

    def forward(self, q: torch.Tensor):
        """Tip pose (p (N, 3), R (N, 3, 3)) in the root frame, and each joint's axis and origin there
        (N, J, 3) for the Jacobian.

        All links' transforms are made in one batched product, then chained: one 4x4 product per joint. A joint
        turns about its own axis, so its axis and origin in the root frame are those of the link it moves.
        """
        s, c = q.sin()[..., None, None], q.cos()[..., None, None]
        link = self.origins @ (self._eye + s * self._K + (1 - c) * self._K2)  # (N, J, 4, 4)
        chained = [link[:, 0]]
        for i in range(1, link.shape[1]):
            chained.append(chained[-1] @ link[:, i])
        T = torch.stack(chained, 1)
        tip = T[:, -1] @ self.tip
        axes = (T[..., :3, :3] @ self.axes.unsqueeze(-1)).squeeze(-1)
        return tip[:, :3, 3], tip[:, :3, :3], axes, T[..., :3, 3]

    @staticmethod
    def jacobian(p: torch.Tensor, axes: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """The tip's Jacobian (N, 6, J) in the root frame from ``forward``'s outputs: rows are the tip point's
        velocity, then the angular velocity."""
        return torch.cat([torch.linalg.cross(axes, p.unsqueeze(1) - points), axes], -1).transpose(1, 2)

    def pose(self, q: torch.Tensor):
        """Tip pose (p, q wxyz) in the root frame."""
        p, R, _, _ = self.forward(q)
        return p, se3.axis_angle_to_quaternion(se3.rotation_vector(R))

    def solve(self, q, target_p, target_R, iters: int, tolerance: tuple, damping: float = 0.05):
        """Joint values near ``q`` that bring the tip towards (target_p, target_R) (root frame), by at most
        ``iters`` steps of damped least squares, clamped to the joint limits.

        An env stops once its tip is within ``tolerance`` (m, rad) of its target, so its result does not depend on
        the other envs of the batch. A target moves little in one control step, so from the previous step's joint
        targets one step usually suffices.
        Returns the joint values, the tip pose (p, R) they reach, and its position (m) and rotation (rad) errors.
        """
        if q.device.type == "cpu" and len(q) == 1 and PinocchioModel is not None:
            return self._solve_one(q, target_p, target_R, iters, tolerance, damping)
        return self._solve_batched(q, target_p, target_R, iters, tolerance, damping)

    def _solve_batched(self, q, target_p, target_R, iters: int, tolerance: tuple, damping: float):
        """``solve`` in torch ops over the batch: always ``iters`` steps, each env's frozen once it is within
        ``tolerance``, since asking whether every env has stopped would make the host wait for the GPU (and at
        thousands of envs, some env always moves)."""
        eye = se3.on(_EYE6, q)
        for i in range(iters + 1):
            p, R, axes, points = self.forward(q)
            # the rotation error: sin(angle) * axis from the skew part, cos(angle) from the trace
            E = target_R @ R.transpose(1, 2)
            spin = 0.5 * torch.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], -1)
            err = torch.cat([target_p - p, spin], -1)
            position_error = err[:, :3].norm(dim=-1)
            rotation_error = torch.atan2(spin.norm(dim=-1), 0.5 * (E.diagonal(dim1=1, dim2=2).sum(-1) - 1))
            if i == iters:
                return q, p, R, position_error, rotation_error
            moving = (position_error >= tolerance[0]) | (rotation_error >= tolerance[1])
            J = self.jacobian(p, axes, points)
            # J J^T + damping^2 I is positive definite: solve_ex skips the error check that would wait for the GPU
            step, _ = torch.linalg.solve_ex(J @ J.transpose(1, 2) + damping**2 * eye, err.unsqueeze(-1))
            dq = J.transpose(1, 2) @ step
            stepped = torch.maximum(torch.minimum(q + dq.squeeze(-1), self.upper), self.lower)
            q = torch.where(moving.unsqueeze(-1), stepped, q)

    def _solve_one(self, q, target_p, target_R, iters: int, tolerance: tuple, damping: float):
        """``solve`` for a batch of one env on the CPU: the same steps, with the tip pose and its Jacobian from
        pinocchio (the one SAPIEN ships, as ManiSkill's CPU IK uses): the pose in SAPIEN's float32, the Jacobian
        and the solve in float64."""
        model, qpos, arm, link, lower, upper, eye = self._pinocchio_model()
        target_p, target_R = (np.asarray(x.numpy()[0], dtype=np.float64) for x in (target_p, target_R))
        joints = np.asarray(q.numpy()[0], dtype=np.float64)
        for i in range(iters + 1):
            qpos[arm] = joints
            model.compute_forward_kinematics(qpos)
            T = model.get_link_pose(link).to_transformation_matrix()
            p, R = T[:3, 3], T[:3, :3]
            E = target_R @ R.T
            dp = target_p - p
            spin = (0.5 * (E[2, 1] - E[1, 2]), 0.5 * (E[0, 2] - E[2, 0]), 0.5 * (E[1, 0] - E[0, 1]))
            position_error = math.hypot(*dp)
            rotation_error = math.atan2(math.hypot(*spin), 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1))
            if i == iters or (position_error < tolerance[0] and rotation_error < tolerance[1]):
                break
            # the link-frame Jacobian turned into the root frame: the tip point's velocity and the angular one
            local = model.compute_single_link_local_jacobian(qpos, link)[:, arm]
            J = np.concatenate([R @ local[:3], R @ local[3:]])
            dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * eye, np.concatenate([dp, spin]))
            joints = np.minimum(np.maximum(joints + dq, lower), upper)
        as_batch = lambda a: torch.from_numpy(np.asarray(a, dtype=np.float32)[None])  # noqa: E731
        return as_batch(joints), as_batch(p), as_batch(R), as_batch(position_error), as_batch(rotation_error)

    def _pinocchio_model(self):
        """SAPIEN's pinocchio model of the whole URDF, a qpos buffer for it, the chain's columns in it, the tip
        link's index, the joint limits and a 6x6 identity; made on first use."""
        if self._pinocchio is None:
            root = ET.parse(self._urdf_path).getroot()
            joints = [j.get("name") for j in root.iter("joint") if j.get("type") != "fixed"]
            links = [link.get("name") for link in root.iter("link")]
            model = PinocchioModel(Path(self._urdf_path).read_text(), np.zeros(3))
            model.set_joint_order(joints)
            model.set_link_order(links)
            arm = np.array([joints.index(name) for name in self.joint_names])
            limits = (self.lower.cpu().double().numpy(), self.upper.cpu().double().numpy())
            self._pinocchio = (model, np.zeros(len(joints)), arm, links.index(self._tip_link), *limits, np.eye(6))
        return self._pinocchio
