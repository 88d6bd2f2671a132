"""World poses of a scene's bodies as (p, q) tensors, read the cheapest way for the sim backend.

On the CPU sim, ManiSkill's ``Actor.pose`` / ``Link.pose`` builds a ``Pose`` from a list of SAPIEN poses on
every read (``obj.pose.p`` and ``obj.pose.q`` build it twice), and a control step reads some twenty poses. Here the
CPU sim's bodies are read straight from SAPIEN, the same float32 values, at a fifth of the cost (measured:
docs/results/speed.md). The GPU sim keeps ManiSkill's batched read of its body buffer.
"""

import numpy as np
import torch
from mani_skill.utils.structs.link import Link

from asymdex_ms.geometry import se3


def world_pose(obj) -> tuple:
    """(p, q) of a ManiSkill ``Actor`` or ``Link``: (N, 3) and (N, 4), one row per SAPIEN body it holds (a merged
    actor holds several); ManiSkill's ``obj.pose`` on the GPU sim."""
    if obj.scene.gpu_sim_enabled:
        pose = obj.pose
        return pose.p, pose.q
    poses = [body.entity_pose for body in obj._objs] if isinstance(obj, Link) else [e.pose for e in obj._objs]
    raw = torch.from_numpy(np.stack([np.concatenate([pose.p, pose.q]) for pose in poses]))
    return raw[:, :3], raw[:, 3:]


def world_position(obj) -> torch.Tensor:
    """(N, 3) position of a ManiSkill ``Actor`` or ``Link``."""
    return world_pose(obj)[0]


def world_point(obj, local) -> torch.Tensor:
    """(N, 3) world position of a point given in an object's frame (e.g. a cup's mouth)."""
    p, q = world_pose(obj)
    return p + se3.quaternion_apply(q, se3.constant(local, p).expand(len(p), -1))


def hand_orientation(fingers, palm) -> torch.Tensor:
    """The base orientation (wxyz) that points a hand's fingers along ``fingers`` with its palm
    facing ``palm`` (world directions). Hand frame: fingers +z, palm facing -y (both hands)."""
    z = torch.tensor(fingers, dtype=torch.float32)
    y = -torch.tensor(palm, dtype=torch.float32)
    R = torch.stack([torch.linalg.cross(y, z), y, z], dim=1)
    return se3.axis_angle_to_quaternion(se3.rotation_vector(R[None]))[0]
