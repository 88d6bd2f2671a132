import sapien
import torch
from mani_skill.utils.registration import register_env

from asymdex_ms.assets import objects
from asymdex_ms.envs.bimanual import BimanualEnv
from asymdex_ms.envs.building import mesh_actor
from asymdex_ms.envs.episode import HandStart
from asymdex_ms.envs.grasps import GraspSeed
from asymdex_ms.envs.tasks.common import CUP_ON_PALM, CUP_UPRIGHT_START, FINGERS_X_PALM_DOWN, SHADOW_CUP
from asymdex_ms.geometry.poses import world_point, world_position

# Dominant (right) hand: forearm horizontal along +x, palm down, index side toward the other hand; it holds the
# small cup by its handle in an overhand grip, the cup beside the index finger. Facilitating (left) hand:
# BlockInCup-v1's, holding the same cup upright (common.CUP_UPRIGHT_START).


@register_env("Stack-v1", max_episode_steps=150)
class StackEnv(BimanualEnv):
    """
    **Task Description:**
    Each floating Shadow hand holds a cup in the air, with no table: the dominant (right) hand a
    small measuring cup by its handle, the facilitating (left) hand an open cup standing on its palm.
    They must align the cups so that the small one slides into the other, down to its bottom.

    **Randomizations:**
    - dominant hand base position x ~ U(0.3, 0.7), y ~ U(-0.2, 0.0), z ~ U(0.7, 1.1)
    - dominant hand base rotated about its forearm axis by U(-1.57, 1.57) rad
    - facilitating hand base fixed at [0.548, 0.607, 0.894], turned so that the cup stands upright in it (in
      the nominal pose, at [0.55, 0.6, 0.8], the grasp leaves the cup tilted 17.8 deg)
    - both cups start in their hands' grasps (held by contact and friction only)

    **Success Conditions:**
    - the cup centres are within 0.02 m (the small cup nested within 5 mm of the other's bottom).

    Calibrated with the reference solution (``asymdex_ms/solutions/stack.py``: turn the small cup upright, carry it over
    the mouth, lower it in; ``python -m asymdex_ms.solve --env-id Stack-v1 --episodes 20``; measured:
    docs/results/solutions.md): the facilitating hand starts turned so that the cup stands upright (the cup grasp
    is made in that pose). The facilitating grasp keeps the cup while the small cup is pressed into it (aimed 1 cm
    below where it rests): the cup stays within a few mm of where the grasp holds it.

    **Failure:** either cup falls to the ground (episodes also end at the time limit: 150 control
    steps = 2.5 s at 60 Hz).

    Objects: facilitating cup outer diameter 0.09 m, inner 0.08 m, height 0.09 m, bottom 0.008 m; dominant cup
    outer diameter 0.07 m, inner 0.062 m, height 0.104 m, bottom 0.005 m, with a 0.14 m long, 0.014 m square
    handle flush with its rim. Nested, the small cup's rim stands only 0.022 m above the other's: too little for
    fingers, so the hand holds the handle and its fist stays outside the outer cup.
    Both have concave collision from coacd convex parts.
    """

    cup_dims = dict(
        facilitating=SHADOW_CUP,
        dominant=dict(outer_radius=0.035, inner_radius=0.031, height=0.104, bottom=0.005, handle=(0.14, 0.014, 0.014)),
    )
    object_density = 500.0
    success_distance = 0.02
    gpu_contacts_per_env = 4096  # up to 1349 contact points an env: two cups of convex parts nested
    camera_look_at = ([1.4, -0.1, 1.15], [0.74, 0.2, 0.8])
    hand_starts = dict(
        dominant=HandStart(low=(0.3, -0.2, 0.7), high=(0.7, 0.0, 1.1), q=FINGERS_X_PALM_DOWN, roll=1.57),
        facilitating=CUP_UPRIGHT_START,
    )

    @classmethod
    def cup_paths(cls) -> dict:
        return {role: objects.cup(**dims) for role, dims in cls.cup_dims.items()}

    grasp_seeds = dict(
        dominant=GraspSeed(
            # the fingers wrapped around the handle, which lies across them; the cup (upright) hangs
            # beyond the index finger, the thumb stays open above its rim
            object_in_base=[0.101, -0.072, 0.38, 0.7071068, -0.7071068, 0.0, 0.0],
            close=dict(FFJ2=1.3, FFJ1=1.5, MFJ2=1.3, MFJ1=1.5, RFJ2=1.3, RFJ1=1.5, LFJ2=1.3, LFJ1=1.5),
        ),
        facilitating=CUP_ON_PALM,
    )

    def _load_objects(self, options: dict):
        paths = self.cup_paths()
        self.cup_f = mesh_actor(
            self.scene,
            paths["facilitating"],
            "cup_f",
            [0.2, 0.45, 0.85, 1],
            self.object_density,
            sapien.Pose([0.55, 0.45, 0.8]),
        )
        self.cup_d = mesh_actor(
            self.scene,
            paths["dominant"],
            "cup_d",
            [0.9, 0.35, 0.1, 1],
            self.object_density,
            sapien.Pose([0.8, 0.0, 0.9]),
        )
        self.dominant_object, self.facilitating_object = self.cup_d, self.cup_f

    def evaluate(self):
        distance = torch.linalg.norm(world_position(self.cup_d) - world_position(self.cup_f), dim=-1)
        return dict(success=distance < self.success_distance, fail=self.held_object_fell(), cup_distance=distance)

    def hand_distance_reward(self, info):
        return self.palm_reward(world_point(self.cup_f, [0, 0, self.cup_dims["facilitating"]["height"] / 2]))

    def progress_reward(self, info):
        return -info["cup_distance"]
