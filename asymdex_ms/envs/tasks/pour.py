import numpy as np
import sapien
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.actor import Actor
from mani_skill.utils.structs.pose import Pose

from asymdex_ms.assets import objects
from asymdex_ms.envs.arm_bimanual import ArmBimanualEnv, standing_on_palm
from asymdex_ms.envs.building import mesh_actor
from asymdex_ms.envs.episode import ArmStart
from asymdex_ms.envs.grasps import GraspSeed
from asymdex_ms.envs.tasks.common import ARM_CUP, HALF_PI
from asymdex_ms.geometry import se3
from asymdex_ms.geometry.poses import world_point, world_pose, world_position


@register_env("Pour-v1", max_episode_steps=300)
class PourEnv(ArmBimanualEnv):
    """
    **Task Description:**
    The dominant Allegro hand holds a small cup with beans in it by its handle (palm down, the handle
    across the fingers); the facilitating Ability hand holds an open cup standing on its palm. They must
    bring the rims together and pour, keeping the facilitating cup upright: the simulated counterpart
    of the paper's real-world pour task.

    **Randomizations:**
    - arm joint angles (Appendix D): dominant [0.2, 0.8, 0, pi/2 + 0.5, 0, -1.3, -pi/2] plus U(-0.1, 0.1)
      on joints 1-4, U(-0.2, 0.2) on joints 5-6, U(-1.1, 0.6) on joint 7; facilitating
      [-0.2, 0.8, 0, pi/2 + 0.5, 0, -1.3, 0] plus U(-0.1, 0.1) on joints 4-7
    - both cups start in their hands' grasps (held by contact and friction only), the beans at rest
      in the dominant cup
    - observation noise of the paper's table (``observation_noise=False`` turns it off)

    **Success Conditions:** the paper's, and the beans poured
    - the rims' centres are within 0.035 m and the facilitating cup is upright (its axis within ~25 deg
      of the vertical), as in the paper;
    - and at least half of the beans (14 of 27) are in the facilitating cup, out of the dominant one
      (``info["beans_transferred"]``). Without it, lowering the upright small cup (7 cm across) into the big one's
      10 cm mouth (the reference solution without its tip) meets the paper's test on most seeds with no bean
      poured.

    **Failure:** either cup falls to the ground (episodes also end at the time limit: 300 control steps).

    Calibrated with the reference solution (``asymdex_ms/solutions/pour.py``: carry the small cup upright above the
    big one, tip it about the axis across its handle at 0.02 rad per step, lower it once poured; ``python -m
    asymdex_ms.solve --env-id Pour-v1 --episodes 60``; measured: docs/results/solutions.md):
    - ``default_alpha = 1``: the facilitating hand holds its cup still while the dominant hand pours (Eq. 1's
      alpha is the paper's free hyperparameter). The big cup stands on an open palm, held by contact alone, and
      Eq. 1 turns it by (1 - alpha) of every relative tip, the other way, about the dominant base: the solution
      fails at alpha 0.5 and mostly at 0.85, as the big cup tilts or tips off its palm.
    - 300 control steps (the paper gives none): the carry takes ~100 steps and the tip 110 (2.2 rad at 0.02 rad
      per step, the arm tasks' turn per unit action).
    - the arms face each other, 1.45 m apart (as in BlockInCupArm-v1): side by side, the dominant arm's wrist
      jams against the facilitating arm where the cups meet. Closer (1.35 m), the arms and cups collide; farther
      (1.52 m), the small cup is out of reach.

    Objects: dominant cup outer diameter 0.07 m, inner 0.062 m, 0.08 m tall, with a 0.11 m handle
    (0.024 m wide, 0.02 m thick) flush with its rim; facilitating cup as in BlockInCupArm-v1 (inner diameter 0.10 m);
    27 beans, spheres 0.012 m across, 0.9 g each.
    """

    cup_dims = dict(
        dominant=dict(outer_radius=0.035, inner_radius=0.031, height=0.08, bottom=0.005, handle=(0.11, 0.024, 0.02)),
        facilitating=ARM_CUP,
    )
    object_density = 500.0
    bean_radius, bean_density, bean_layers = 0.006, 1000.0, 3
    rim_distance = 0.035
    upright_cos = 0.9
    default_alpha = 1.0  # see the docstring
    poured_share = 0.5  # of the beans, in the facilitating cup for success
    gpu_contacts_per_env = 8192  # up to 2276 contact points an env: the beans in the cups
    # the facilitating arm at the origin facing +x, the dominant one 1.45 m ahead of it facing -x
    robot_poses = (sapien.Pose(p=[1.45, -0.18, 0.6], q=[0.0, 0.0, 0.0, 1.0]), sapien.Pose(p=[0.0, -0.15, 0.6]))
    camera_look_at = ([0.7, -0.95, 1.3], [0.7, -0.12, 0.95])  # from the side: the arms face each other in x
    cup_orient_weight = 0.5  # beta_3 / beta_2: R_progress here is -|rim_d - rim_f| + 0.5 R_cup_orient
    progress_bound = cup_orient_weight
    hand_starts = dict(
        dominant=ArmStart(
            q=(0.2, 0.8, 0.0, HALF_PI + 0.5, 0.0, -1.3, -HALF_PI),
            low=(-0.1,) * 4 + (-0.2,) * 2 + (-1.1,),
            high=(0.1,) * 4 + (0.2,) * 2 + (0.6,),
        ),
        facilitating=ArmStart(
            q=(-0.2, 0.8, 0.0, HALF_PI + 0.5, 0.0, -1.3, 0.0),
            low=(0.0,) * 3 + (-0.1,) * 4,
            high=(0.0,) * 3 + (0.1,) * 4,
        ),
    )

    @classmethod
    def cup_paths(cls) -> dict:
        return {role: objects.cup(**dims) for role, dims in cls.cup_dims.items()}

    @property
    def grasp_seeds(self):
        # The handle across the Allegro fingers (along the hand's y), hooked by them (the thumb stays off it),
        # the cup upright on the hand's +y side:
        # the cup frame's x (its handle points along -x) on the hand's y, its axis on the hand's -x (up).
        dominant = GraspSeed(
            object_in_base=[0.055, 0.086, 0.12, 0.5, -0.5, -0.5, 0.5],
            close={f"joint_{f + k}.0": angle for f in (0, 4, 8) for k, angle in ((1, 0.3), (2, 1.7), (3, 1.7))}
            | {"joint_12.0": 0.3, "joint_13.0": 0.6, "joint_14.0": 1.0, "joint_15.0": 0.8},
        )
        return dict(
            dominant=dominant,
            facilitating=standing_on_palm(self.facilitating_hand, self.cup_dims["facilitating"]["height"]),
        )

    def _load_objects(self, options: dict):
        paths = self.cup_paths()
        self.cup_d = mesh_actor(
            self.scene,
            paths["dominant"],
            "cup_d",
            [0.9, 0.6, 0.1, 1],
            self.object_density,
            sapien.Pose(p=[0.6, 0.2, 0.9]),
        )
        self.cup_f = mesh_actor(
            self.scene,
            paths["facilitating"],
            "cup_f",
            [0.2, 0.45, 0.85, 1],
            self.object_density,
            sapien.Pose(p=[0.6, -0.2, 0.9]),
        )
        self.beans = [
            actors.build_sphere(
                self.scene,
                self.bean_radius,
                [0.45, 0.25, 0.1, 1],
                f"bean_{i}",
                initial_pose=sapien.Pose(p=[0.0, 0.4 + 0.02 * i, 0.02]),
            )
            for i in range(9 * self.bean_layers)
        ]
        for bean in self.beans:
            bean.set_mass(self.bean_density * 4 / 3 * np.pi * self.bean_radius**3)
        # one view of all beans: poses (B * N, 7), bean-major
        self.bean_view = Actor.merge(self.beans, "beans")
        self.dominant_object, self.facilitating_object = self.cup_d, self.cup_f

    def bean_slots(self) -> torch.Tensor:
        """(B, 3) bean centres in the dominant cup's frame: 3 x 3 per layer, resting on the bottom."""
        d, gap = self.cup_dims["dominant"], 2.1 * self.bean_radius
        floor = -d["height"] / 2 + d["bottom"] + self.bean_radius + 0.001
        grid = [(i * gap, j * gap) for i in (-1, 0, 1) for j in (-1, 0, 1)]
        return torch.tensor([(x, y, floor + k * gap) for k in range(self.bean_layers) for x, y in grid])

    def _place_contents(self, env_idx: torch.Tensor):
        b, slots = len(env_idx), self.bean_slots().to(self.device)
        cup = self.cup_d.pose
        p, q = cup.p[env_idx], cup.q[env_idx]
        # bean-major, like the merged view: bean k of env j at k * b + j
        beans = p.repeat(len(slots), 1) + se3.quaternion_apply(q.repeat(len(slots), 1), slots.repeat_interleave(b, 0))
        self.bean_view.set_pose(Pose.create_from_pq(beans))
        self.bean_view.set_linear_velocity(torch.zeros(len(beans), 3, device=self.device))
        self.bean_view.set_angular_velocity(torch.zeros(len(beans), 3, device=self.device))

    def rims(self):
        """World centres of the two cups' mouths."""
        return tuple(
            world_point(cup, [0, 0, self.cup_dims[role]["height"] / 2])
            for cup, role in ((self.cup_d, "dominant"), (self.cup_f, "facilitating"))
        )

    def _inside(self, role: str, beans: torch.Tensor) -> torch.Tensor:
        """(beans, N) whether each bean (``beans``: (beans, N, 3) world positions) is within a cup's inner
        cylinder."""
        d, cup = self.cup_dims[role], self.cup_f if role == "facilitating" else self.cup_d
        inv_p, inv_q = se3.pose_inv(*world_pose(cup))
        local = inv_p + se3.quaternion_apply(inv_q.repeat(len(self.beans), 1), beans.reshape(-1, 3)).view_as(beans)
        return (local[..., :2].norm(dim=-1) < d["inner_radius"]) & (local[..., 2].abs() < d["height"] / 2)

    def beans_in_facilitating_cup(self) -> torch.Tensor:
        """(N,) beans in the facilitating cup and out of the dominant one: with the small cup dipped into the big
        one, the beans still in it are inside both cylinders and do not count."""
        beans = world_position(self.bean_view).view(len(self.beans), self.num_envs, 3)
        return (self._inside("facilitating", beans) & ~self._inside("dominant", beans)).sum(0).int()

    def evaluate(self):
        rim_d, rim_f = self.rims()
        distance = torch.linalg.norm(rim_d - rim_f, dim=-1)
        cup_q = world_pose(self.cup_f)[1]
        upright = se3.quaternion_apply(cup_q, se3.constant([0.0, 0.0, 1.0], cup_q).expand(self.num_envs, -1))[:, 2]
        poured = self.beans_in_facilitating_cup()
        return dict(
            success=(distance < self.rim_distance)
            & (upright > self.upright_cos)
            & (poured >= self.poured_share * len(self.beans)),
            fail=self.held_object_fell(),
            rim_distance=distance,
            cup_f_upright=upright,
            beans_transferred=poured,
        )

    def hand_distance_reward(self, info):
        return self.palm_reward(self.rims()[1])

    def progress_reward(self, info):
        return -info["rim_distance"] + self.cup_orient_weight * info["cup_f_upright"]

    def object_bodies(self):
        return super().object_bodies() + self.beans
