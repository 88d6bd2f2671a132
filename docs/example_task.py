"""A minimal AsymDex task, as an example of the one file a new task is (docs/adding_a_task.md).

Copy it to ``asymdex_ms/envs/tasks/touch_cap.py``, make its start grasps with
``python -m asymdex_ms.envs.grasps --env-id TouchCap-v1`` and run the tests: they find the new task by themselves.
It is a variant of BottleCap-v1 and says so by subclassing it: the objects, the hands' starts and the grasp seeds
are BottleCap-v1's; the task, its success and its reward are its own. A task with new objects writes its own
``_load_objects``, ``hand_starts`` and ``grasp_seeds`` (see the task files in ``asymdex_ms/envs/tasks/``).
"""

import torch
from mani_skill.utils.registration import register_env

from asymdex_ms.envs.tasks.bottle_cap import BottleCapEnv
from asymdex_ms.geometry.poses import world_point


@register_env("TouchCap-v1", max_episode_steps=100)
class TouchCapEnv(BottleCapEnv):
    """
    **Task Description:**
    The facilitating Shadow hand holds a capped bottle lying across its palm (BottleCap-v1's); the dominant hand
    starts open above it and must touch the top of the cap with its index fingertip, leaving the cap on.

    **Randomizations:** BottleCap-v1's (the hand bases' positions and rolls; the bottle in its grasp).

    **Success Conditions:**
    - the dominant index fingertip is within 2 cm of the centre of the cap's top, the cap within 1 cm of its seat.

    **Failure:** the bottle falls to the ground.
    """

    table_starts = {}  # the in-hand start only
    reward_weights = (1.0, 2.0, 0.005, 10.0)  # Appendix C's a1..a4
    progress_bound = 0.0  # R_progress is a negative distance
    touch_distance = 0.02

    def cap_top(self) -> torch.Tensor:
        """World position of the centre of the cap's top face (the cap frame's z is the bottle axis)."""
        return world_point(self.cap, [0.0, 0.0, self.cap_half_length])

    def evaluate(self):
        distance = torch.linalg.norm(self.dominant.tip_links["fftip"].pose.p - self.cap_top(), dim=-1)
        seated = torch.linalg.norm(self.cap.pose.p - self.bottle_top(), dim=-1) < 0.01
        success = (distance < self.touch_distance) & seated
        return dict(success=success, fail=self.held_object_fell(), tip_distance=distance)

    def hand_distance_reward(self, info):
        return torch.exp(-info["tip_distance"])

    def progress_reward(self, info):
        return -info["tip_distance"]
