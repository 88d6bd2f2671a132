import numpy as np
import sapien
import torch
from mani_skill.utils.registration import register_env

from asymdex_ms.envs.arm_bimanual import ArmBimanualEnv, standing_on_palm
from asymdex_ms.envs.episode import ArmStart, Buffer
from asymdex_ms.envs.tasks.common import ALONG_Z, HALF_PI
from asymdex_ms.geometry import se3
from asymdex_ms.geometry.poses import world_pose, world_position

# Cylinders in SAPIEN run along x; this pose turns them along the jar's z axis.


@register_env("TwistLid-v1", max_episode_steps=300)
class TwistLidEnv(ArmBimanualEnv):
    """
    **Task Description:**
    The facilitating Ability hand holds a jar standing on its palm; the dominant Allegro hand starts open
    above the jar's lid and must twist the lid (on a revolute joint, as the articulated bottle of the
    twisting work the paper cites) by more than 3 pi. The simulated counterpart of the paper's twist-lid task.

    **Randomizations:**
    - arm joint angles (Appendix D): dominant [0.1, 0.5, 0, pi/2 + 0.55, 0.75, -1.5, -pi/2 - 0.2] plus
      U(-0.05, 0.05) on joint 5, U(-0.2, 0) on joint 6, U(-0.1, 0.1) on joint 7; facilitating fixed at
      [-0.1, 0.8, 0, pi/2 + 0.5, -0.7, -1.35, -0.1]
    - the jar starts in the facilitating hand's grasp (held by contact and friction only)
    - domain randomization of the paper's table, all on by default: object and hand friction U(0.5, 1.5)
      per episode, observation noise, action noise N(0, 0.1)

    **Success Conditions:**
    - the lid has turned by more than 3 pi (accumulated, in the opening direction: anticlockwise seen from
      above the lid) within the time limit of 300 control steps (5 s).

    **Failure:** the jar falls to the ground.

    Objects: an articulated jar, body 0.10 m diameter and 0.08 m tall (0.25 kg), lid 0.104 m diameter and
    0.02 m tall (68 g) on a revolute joint about the jar axis, with a little viscous resistance
    (``lid_damping``). Arms: the dominant arm faces the facilitating one from across the jar; the paper's
    default angles then hold the open dominant hand about 0.1 m above the lid.

    Solvable as it stands, by finger gaiting: the wrist alone cannot do it (a relative turn is capped at 0.02 rad
    per step, 6 rad in 300 steps, short of 3 pi), but the reference solution (``asymdex_ms/solutions/twist_lid.py``:
    palm down over the lid, the middle fingertip pressing the lid's top and sweeping it round with its abduction
    joint, about 2 rad a stroke) turns it past 3 pi with action noise on, touching the lid with that fingertip
    alone (measured: docs/results/solutions.md).
    """

    robot_poses = (sapien.Pose(p=[1.138, -0.18, 0.70], q=[0.0, 0.0, 0.0, 1.0]), sapien.Pose(p=[0.0, -0.15, 0.6]))
    randomization_defaults = dict(observation_noise=True, action_noise=True, randomize_friction=True)
    camera_look_at = ([0.6, -0.85, 1.2], [0.6, -0.25, 0.98])  # from the side: the arms face each other in x
    jar_radius, jar_half_height = 0.05, 0.04
    lid_radius, lid_half_height = 0.052, 0.01
    object_density = 400.0
    lid_damping = 2e-3  # N m s/rad
    success_angle = 3 * np.pi
    # R = R_finger + 0.5 R_orient + 20 R_twist + 10 R_hand_dist_penalty - 0.005 |a|^2 + 10 success (see below)
    reward_weights = (1.0, 1.0, 0.005, 10.0)
    orient_weight, twist_weight, penalty_weight = 0.5, 20.0, 10.0
    max_twist_reward = 0.1  # rad per step (6 rad/s) counted in R_twist at most, so the reward stays bounded
    progress_bound = orient_weight + twist_weight * max_twist_reward
    episode_buffers = dict(
        lid_turned=Buffer(),  # accumulated lid angle this episode (rad, + opens)
        lid_delta=Buffer(),  # the lid's turn during the last control step (R_twist)
        _lid_previous=Buffer(),  # the lid joint's reading after the last control step
    )
    hand_starts = dict(
        dominant=ArmStart(
            q=(0.1, 0.5, 0.0, HALF_PI + 0.55, 0.75, -1.5, -HALF_PI - 0.2),
            low=(0.0,) * 4 + (-0.05, -0.2, -0.1),
            high=(0.0,) * 4 + (0.05, 0.0, 0.1),
        ),
        facilitating=ArmStart(q=(-0.1, 0.8, 0.0, HALF_PI + 0.5, -0.7, -1.35, -0.1)),
    )

    @property
    def grasp_seeds(self):
        # the jar standing on the palm; the Ability fingers curl further round it than round a cup
        jar = standing_on_palm(
            self.facilitating_hand, 2 * self.jar_half_height, finger_curl=1.2, thumb_flex=1.0, offset_y=0.01
        )
        return dict(facilitating=jar)

    def _load_objects(self, options: dict):
        glass = sapien.render.RenderMaterial(base_color=[0.75, 0.8, 0.7, 1])
        red = sapien.render.RenderMaterial(base_color=[0.85, 0.15, 0.1, 1])
        white = sapien.render.RenderMaterial(base_color=[0.95, 0.95, 0.95, 1])
        builder = self.scene.create_articulation_builder()
        builder.initial_pose = sapien.Pose(p=[0.55, -0.3, 0.5])
        body = builder.create_link_builder()
        body.set_name("jar")
        pose = sapien.Pose(q=ALONG_Z)
        body.add_cylinder_collision(pose, self.jar_radius, self.jar_half_height, density=self.object_density)
        body.add_cylinder_visual(pose, self.jar_radius, self.jar_half_height, material=glass)
        lid = builder.create_link_builder(body)
        lid.set_name("lid")
        lid.set_joint_name("lid_joint")
        lid.add_cylinder_collision(pose, self.lid_radius, self.lid_half_height, density=self.object_density)
        lid.add_cylinder_visual(pose, self.lid_radius, self.lid_half_height, material=red)
        # a white mark on the lid's rim, so its turning shows in videos
        lid.add_box_visual(
            sapien.Pose(p=[self.lid_radius - 0.006, 0, self.lid_half_height]), [0.006, 0.003, 0.001], white
        )
        # the joint's axis is its frame's x: turned onto the jar axis, the lid frame stays the jar's
        lid.set_joint_properties(
            "revolute",
            limits=[[-np.inf, np.inf]],
            pose_in_parent=sapien.Pose(p=[0, 0, self.jar_half_height + self.lid_half_height], q=ALONG_Z),
            pose_in_child=sapien.Pose(q=ALONG_Z),
        )
        jar = builder.build(name="jar")
        jar.active_joints[0].set_drive_properties(stiffness=0.0, damping=self.lid_damping)
        self.jar_articulation = jar
        self.jar, self.lid = jar.links
        self.dominant_object, self.facilitating_object = self.lid, self.jar

    def _after_control_step_state(self):
        # The joint reading may wrap at +-pi; a lid turns far less than pi in one control step.
        angle = self.jar_articulation.get_qpos()[:, 0]
        self.lid_delta = torch.remainder(angle - self._lid_previous + np.pi, 2 * np.pi) - np.pi
        self.lid_turned = self.lid_turned + self.lid_delta
        self._lid_previous = angle

    def evaluate(self):
        jar_p, jar_q = world_pose(self.jar)
        up = se3.constant([0.0, 0.0, 1.0], jar_q).expand(self.num_envs, -1)
        return dict(
            success=self.lid_turned > self.success_angle,
            fail=jar_p[:, 2] < self.fall_height,
            lid_turned=self.lid_turned.clone(),
            jar_upright=se3.quaternion_apply(jar_q, up)[:, 2],
        )

    def finger_reward(self) -> torch.Tensor:
        """The finger contact reward: mean over the dominant fingertips of exp(-d / 1 cm), d the distance of the
        tip link's origin to the lid (0 on or inside its cylinder). That origin sits ~1 cm inside the fingertip, so
        one tip on the lid gives about 0.08, none near it ~0."""
        inv_p, inv_q = se3.pose_inv(*world_pose(self.lid))
        tips = torch.stack([world_position(tip) for tip in self.dominant.tip_links.values()], dim=1)  # (N, tips, 3)
        local = inv_p.unsqueeze(1) + (se3.quaternion_to_matrix(inv_q).unsqueeze(1) @ tips.unsqueeze(-1)).squeeze(-1)
        radial = (local[..., :2].norm(dim=-1) - self.lid_radius).clamp_min(0)
        axial = (local[..., 2].abs() - self.lid_half_height).clamp_min(0)
        return torch.exp(-torch.sqrt(radial**2 + axial**2) / 0.01).mean(-1)

    def hand_distance_reward(self, info):
        """R_finger_dist + 10 R_hand_dist_penalty, the penalty -max(0.1 - |x_f - x_d|, 0) for palms closer
        than 0.1 m (the paper's -min(|x_f - x_d| - 0.1, 0) with its sign made a penalty)."""
        palms = world_position(self.facilitating.palm_link) - world_position(self.dominant.palm_link)
        distance = torch.linalg.norm(palms, dim=-1)
        return self.finger_reward() - self.penalty_weight * (0.1 - distance).clamp_min(0)

    def progress_reward(self, info):
        """0.5 R_orient (jar axis . world z) + 20 R_twist (the lid's turn this step, rad, within +-0.1)."""
        twist = self.lid_delta.clamp(-self.max_twist_reward, self.max_twist_reward)
        return self.orient_weight * info["jar_upright"] + self.twist_weight * twist
