import sapien
from mani_skill.utils.registration import register_env

from asymdex_ms.envs.arm_bimanual import ArmBimanualEnv, standing_on_palm
from asymdex_ms.envs.episode import ArmStart
from asymdex_ms.envs.grasps import GraspSeed
from asymdex_ms.envs.tasks.block_in_cup import BlockInCupEnv
from asymdex_ms.envs.tasks.common import ARM_CUP, HALF_PI


@register_env("BlockInCupArm-v1", max_episode_steps=150)
class BlockInCupArmEnv(ArmBimanualEnv, BlockInCupEnv):
    """
    BlockInCup-v1's objects, success test and reward (inherited), on the arms.

    **Task Description:**
    Two Kinova Gen3 arms hold a 5 cm block (dominant Allegro hand, palm down, the block under it) and a cup
    with a 10 cm inner diameter (facilitating Ability hand, palm up, the cup standing on it). They must
    put the block into the cup: the simulated counterpart of the paper's real-world block-in-cup task.

    **Randomizations:**
    - arm joint angles (Appendix D): dominant [0, 0.8, 0, pi/2 + 0.5, 0, -1.3, -pi/2] plus U(-0.1, 0.1)
      on joints 1-4, U(-0.2, 0.2) on joints 5-6, U(-0.3, 0.3) on joint 7; facilitating
      [0, 0.8, 0, pi/2 + 0.5, 0, -1.3, 0] plus U(-0.1, 0.1) on joints 4-7
    - block and cup start in their hands' grasps (held by contact and friction only)
    - observation noise of the paper's table (``observation_noise=False`` turns it off)
    - the arms face each other across the cup: the facilitating arm at the origin facing +x, the dominant arm
      1.59 m ahead of it facing -x; the block starts 0.3 m from the cup, 0.17 m below its rim

    **Success Conditions:**
    - the block centre is within 0.035 m of the cup centre (only possible with the block inside).

    Why the arms face each other: standing side by side 0.3 m apart (the base's default, both facing +x), the
    dominant arm's wrist (SphericalWrist2) runs into the facilitating arm's HalfArm2 link (104 N) as the hands
    meet between the arms at alpha 0.5, and both base targets are blocked. Facing each other, the arms come from
    opposite sides, and BlockInCup-v1's reference solution (``asymdex_ms/solutions/block_in_cup.py``) solves it
    (``python -m asymdex_ms.solve --env-id BlockInCupArm-v1 --episodes 20``; measured:
    docs/results/solutions.md).

    **Failure:** the block or the cup falls to the ground (episodes also end at the time limit:
    150 control steps = 2.5 s at 60 Hz).

    Objects: block 0.05 m cube, 0.0625 kg; cup outer diameter 0.11 m, inner 0.10 m, height 0.08 m,
    bottom 0.008 m, concave collision from coacd convex parts.
    """

    block_half_size = 0.025  # the paper's real-world 5 cm block (BlockInCup-v1's is 4 cm)
    robot_poses = (sapien.Pose(p=[1.59, -0.18, 0.6], q=[0.0, 0.0, 0.0, 1.0]), sapien.Pose(p=[0.0, -0.15, 0.6]))
    camera_look_at = ([0.75, -0.95, 1.3], [0.75, -0.18, 0.9])  # from the side: the arms face each other in x
    cup_dims = ARM_CUP
    hand_starts = dict(
        dominant=ArmStart(
            q=(0.0, 0.8, 0.0, HALF_PI + 0.5, 0.0, -1.3, -HALF_PI),
            low=(-0.1,) * 4 + (-0.2,) * 2 + (-0.3,),
            high=(0.1,) * 4 + (0.2,) * 2 + (0.3,),
        ),
        facilitating=ArmStart(
            q=(0.0, 0.8, 0.0, HALF_PI + 0.5, 0.0, -1.3, 0.0), low=(0.0,) * 3 + (-0.1,) * 4, high=(0.0,) * 3 + (0.1,) * 4
        ),
    )

    @property
    def grasp_seeds(self):
        # Hand frames: fingers +z, palm facing +x, wrist at the origin.
        dominant = GraspSeed(
            # palm down, the block under the palm; the fingers hook under it, the thumb presses it against them
            object_in_base=[0.03, 0.0, 0.13, 1.0, 0.0, 0.0, 0.0],
            close={f"joint_{f + k}.0": angle for f in (0, 4, 8) for k, angle in ((1, 0.7), (2, 1.4), (3, 1.2))}
            | {"joint_12.0": 1.39, "joint_13.0": 0.6, "joint_14.0": 1.0, "joint_15.0": 0.8},
        )
        return dict(dominant=dominant, facilitating=standing_on_palm(self.facilitating_hand, self.cup_dims["height"]))
