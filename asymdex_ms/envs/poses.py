"""World poses of a scene's bodies as (p, q) tensors, read the cheapest way for the sim backend.

On the CPU sim, ManiSkill's ``Actor.pose`` / ``Link.pose`` builds a ``Pose`` from a list of SAPIEN poses on
every read (``obj.pose.p`` and ``obj.pose.q`` build it twice), and a control step reads some twenty poses. Here the
CPU sim's bodies are read straight from SAPIEN, the same float32 values, at a fifth of the cost (measured under
"Speed" in the README). The GPU sim keeps ManiSkill's batched read of its body buffer.
"""

import numpy as np
import torch
from mani_skill.utils.structs.link import Link


def world_pose(obj) -> tuple:
    """(p, q) of a ManiSkill ``Actor`` or ``Link``: (N, 3) and (N, 4), one row per SAPIEN body it holds (a merged
    actor holds several); ManiSkill's ``obj.pose`` on the GPU sim."""
    if obj.scene.gpu_sim_enabled:
        pose = obj.pose
        return pose.p, pose.q
    if isinstance(obj, Link):
        poses = [body.entity_pose for body in obj._objs]
    else:
        poses = [entity.pose for entity in obj._objs]
    raw = torch.from_numpy(np.stack([np.concatenate([pose.p, pose.q]) for pose in poses]))
    return raw[:, :3], raw[:, 3:]


def world_position(obj) -> torch.Tensor:
    """(N, 3) position of a ManiSkill ``Actor`` or ``Link``."""
    return world_pose(obj)[0]
