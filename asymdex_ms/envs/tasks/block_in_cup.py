import sapien
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env

from asymdex_ms.assets import objects
from asymdex_ms.envs.bimanual import BimanualEnv
from asymdex_ms.envs.building import mesh_actor
from asymdex_ms.envs.episode import HandStart
from asymdex_ms.envs.grasps import GraspSeed
from asymdex_ms.envs.tasks.common import CUP_ON_PALM, CUP_UPRIGHT_START, SHADOW_CUP
from asymdex_ms.geometry.poses import hand_orientation, world_point, world_position
from asymdex_ms.grasp.acquisition import OnTable

# Dominant (right) hand: forearm vertical, fingers down, palm facing the other hand; the "axis
# along the arm" of the randomized rotation is then the vertical.
DOMINANT_NOMINAL_Q = hand_orientation(fingers=[0, 0, -1], palm=[0, 1, 0])
# Facilitating (left) hand: the cup stands upright on its palm (common.CUP_UPRIGHT_START).
# On the table (start="table"): the block rests turned so that the block grasp's hand is palm down, fingers
# towards +y (the cube looks the same either way); the cup is upright, turned so that its side grasp's
# hand reaches it with the fingers towards -y (the cup looks the same either way).
BLOCK_ON_TABLE_Q = tuple(hand_orientation(fingers=[0, 1, 0], palm=[0, 0, -1]).tolist())
CUP_ON_TABLE_Q = (0.7071068, 0.0, 0.0, -0.7071068)


@register_env("BlockInCup-v1", max_episode_steps=150)
class BlockInCupEnv(BimanualEnv):
    """
    **Task Description:**
    Two floating Shadow hands hold a 4 cm block (dominant, right hand) and an open cup (facilitating,
    left hand) in the air, with no table. They must coordinate to put the block into the cup.

    **Randomizations:**
    - dominant hand base position x ~ U(0.3, 0.7), y ~ U(-0.2, 0.0), z ~ U(0.7, 1.1)
    - dominant hand base rotated about its forearm axis by U(-1.57, 1.57) rad
    - facilitating hand base fixed at [0.548, 0.607, 0.894], turned so that the cup stands upright in it (in
      the nominal pose, at [0.55, 0.6, 0.8], the stored grasp leaves the cup tilted 18.6 deg)
    - block and cup start in their hands' grasps (held by contact and friction only)
    - ``start="table"``: block centre x ~ U(0.45, 0.55), y ~ U(0.0, 0.1) and cup centre x ~ U(0.5, 0.6),
      y ~ U(0.4, 0.5) on a table whose top is at 0.3 m, each turned about the vertical by U(-0.3, 0.3) rad;
      each hand open at its pre-grasp pose (``asymdex_ms/grasp/annotations/block_in_cup.json``)

    **Success Conditions:**
    - the block centre is within 0.035 m of the cup centre (only possible with the block inside).

    Calibrated with the reference solution (``asymdex_ms/solutions/block_in_cup.py``: carry the block over the mouth,
    open the hand; ``python -m asymdex_ms.solve --env-id BlockInCup-v1 --episodes 20``; measured:
    docs/results/solutions.md):
    - the block is a 4 cm cube: a 5 cm cube wedges diagonally across the 8 cm mouth, 4.8-5.0 cm above the cup's
      centre, and only drops within ~2 mm of the axis go in. 4 cm in 8 cm is the real-world task's ratio (a 5 cm
      block, a 10 cm cup); even the cube's space diagonal (6.9 cm) fits the mouth. The cup is not wider: the
      Shadow hand's palm-up grasp does not hold an 11 cm wide cup (it slides off the palm).
    - the block grasp squeezes (the J1 targets 1.1 rad, past contact; at 0.6 the fingers do not touch it), so
      that the block stays put when shaken at alpha 1 (the dominant base at full speed, 10 steps each way along
      and about each axis).
    - the cup stands upright in the facilitating hand (``common.CUP_UPRIGHT_START``).
    - the tabletop pre-grasp of the block is searched for the 4 cm cube (``python -m asymdex_ms.grasp.search
      --env-id BlockInCup-v1 --role dominant --candidates 60``).

    **Failure:** the block or the cup falls to the ground (episodes also end at the time limit:
    150 control steps = 2.5 s at 60 Hz, in the range Bi-DexHands uses for its Shadow tasks).

    Objects: block 0.04 m cube, 0.032 kg; cup outer diameter 0.09 m, inner 0.08 m, height 0.09 m,
    bottom 0.008 m, concave collision from 30-odd coacd convex parts.
    """

    block_half_size = 0.02
    cup_dims = SHADOW_CUP
    object_density = 500.0
    success_distance = 0.035
    gpu_contacts_per_env = 2048  # up to 558 contact points an env (756 on the arms): the cup's convex parts
    hand_starts = dict(
        dominant=HandStart(low=(0.3, -0.2, 0.7), high=(0.7, 0.0, 1.1), q=DOMINANT_NOMINAL_Q, roll=1.57),
        facilitating=CUP_UPRIGHT_START,
    )
    table_starts = dict(
        dominant=OnTable(low=(0.45, 0.0), high=(0.55, 0.1), height=block_half_size, q=BLOCK_ON_TABLE_Q, yaw=0.3),
        facilitating=OnTable(low=(0.5, 0.4), high=(0.6, 0.5), height=cup_dims["height"] / 2, q=CUP_ON_TABLE_Q, yaw=0.3),
    )

    @classmethod
    def cup_paths(cls) -> dict:
        return objects.cup(**cls.cup_dims)

    # Where each object is put against the open hand, and the finger targets that close the grasp
    # (see asymdex_ms/envs/grasps.py, which turns these into the stored grasps).
    grasp_seeds = dict(
        dominant=GraspSeed(
            # the block against the palm, proximal phalanges folded under it, the thumb across it
            object_in_base=[0.0, -0.032, 0.338, 1.0, 0.0, 0.0, 0.0],
            close=dict(
                FFJ2=1.57,
                FFJ1=1.1,
                MFJ2=1.57,
                MFJ1=1.1,
                RFJ2=1.57,
                RFJ1=1.1,
                LFJ4=0.3,
                LFJ2=1.57,
                LFJ1=1.1,
                THJ4=1.2,
                THJ3=1.2,
                THJ2=0.2,
                THJ1=0.5,
                THJ0=-0.3,
            ),
        ),
        facilitating=CUP_ON_PALM,
    )

    def _load_objects(self, options: dict):
        self.cup = mesh_actor(
            self.scene,
            self.cup_paths(),
            "cup",
            [0.2, 0.45, 0.85, 1],
            self.object_density,
            sapien.Pose(p=[0.55, 0.45, 0.8]),
        )
        self.block = actors.build_cube(
            self.scene,
            half_size=self.block_half_size,
            color=[0.9, 0.35, 0.1, 1],
            name="block",
            initial_pose=sapien.Pose(p=[0.5, 0.1, 0.9]),
        )
        self.block.set_mass(self.object_density * (2 * self.block_half_size) ** 3)
        self.dominant_object, self.facilitating_object = self.block, self.cup

    def evaluate(self):
        distance = torch.linalg.norm(world_position(self.block) - world_position(self.cup), dim=-1)
        return dict(success=distance < self.success_distance, fail=self.held_object_fell(), block_cup_distance=distance)

    def hand_distance_reward(self, info):
        return self.palm_reward(world_point(self.cup, [0, 0, self.cup_dims["height"] / 2]))

    def progress_reward(self, info):
        return -info["block_cup_distance"]
