import math

import sapien
from mani_skill.utils.registration import register_env

from asymdex_ms.envs.bimanual import BimanualEnv
from asymdex_ms.envs.building import seat_with_detent
from asymdex_ms.envs.episode import HandStart
from asymdex_ms.envs.tasks.common import (
    ALONG_Z,
    BOTTLE_ACROSS_PALM,
    BOTTLE_HALF_LENGTH,
    BOTTLE_RADIUS,
    FINGERS_X_PALM_DOWN,
)
from asymdex_ms.geometry.poses import hand_orientation, world_point

# Both forearms horizontal along +x, side by side (the bases are 0.1-0.5 m apart in y). The dominant
# (right) hand is palm down as in Stack-v1, its index side toward the other hand.
# Facilitating (left) hand: palm up, the switch across it, its rocker end toward the dominant hand.
FACILITATING_NOMINAL_Q = hand_orientation(fingers=[1, 0, 0], palm=[0, 0, 1])


def _rotation_y(angle: float) -> list:
    return [math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0]


@register_env("Switch-v1", max_episode_steps=125)
class SwitchEnv(BimanualEnv):
    """
    **Task Description:**
    The facilitating (left) Shadow hand holds a switch in the air, with no table; the dominant
    (right) hand starts open beside it and must press the switch's rocker button over.

    **Randomizations:**
    - dominant hand base position x ~ U(0.2, 0.6), y ~ U(-0.25, -0.05), z ~ U(0.5, 0.9),
      rotated about its forearm axis by U(-1.0, 1.0) rad
    - facilitating hand base position x ~ U(0.2, 0.6), y ~ U(0.05, 0.25), z ~ U(0.41, 0.81),
      rotated about its forearm axis by U(-1.0, 1.0) rad
    - the switch starts in the facilitating hand's grasp (held by contact and friction only)

    **Success Conditions:**
    - the button is rotated 0.3585 rad (of its 0 to 0.5585 rad range),
    - while the switch is held: within ``held_slip`` = 2 cm of its place in the facilitating hand's grasp.

    **Failure:** the switch falls to the ground (episodes also end at the time limit: 125 control
    steps, ~2.1 s at 60 Hz).

    Objects: an articulated switch. Its housing is the BottleCap-v1 bottle body (0.084 m diameter,
    0.07 m long, held the same way); on its end face a 0.036 x 0.024 x 0.008 m rocker on a revolute
    joint from 0 to 0.5585 rad, tilted +0.28 rad at 0 (that end raised) and level at mid-range.
    The rocker is momentary: a detent (``building.seat_with_detent``) holds it at 0 up to
    ``button_hold_torque`` = 0.01 N m (a 0.55 N push at its end) and returns it when let go.

    Why the switch must be held: with the button angle alone, the sym policies of the learning check
    (docs/results/learning.md) score by pressing the rocker of a switch their facilitating fingers have let go,
    most of them with the switch more than 2 cm out of its grasp place at the button's turn. That is not the
    paper's task, a switch held by one hand and pressed by the other.

    Solvable as it stands: the reference solution (``asymdex_ms/solutions/switch.py``: the palm turned to the end face,
    the index bent, its fingertip pressing the rocker's raised end) solves it with only the index's distal phalanx
    on the button and the switch well within ``held_slip`` of its grasp place (measured: docs/results/solutions.md).
    The start grasp holds a press on the rocker's end far above the 0.55 N that turns it (a 16 N press, 29x that,
    held 1 s keeps the switch within 1 cm). Learned policies that drop it push harder or strike the facilitating
    hand (docs/results/learning.md).
    """

    housing_radius, housing_half_length = BOTTLE_RADIUS, BOTTLE_HALF_LENGTH
    rocker_half_size = (0.018, 0.012, 0.004)
    pivot_height = 0.006  # pivot above the end face, so the tilted rocker clears it
    button_range = 0.5585
    success_angle = 0.3585
    held_slip = 0.02  # the switch must be within 2 cm of its grasp place when the button counts
    button_hold_torque = 0.01
    progress_bound = 2 * button_range
    object_density = 150.0  # a light plastic housing (58 g)
    camera_look_at = ([0.95, -0.55, 1.05], [0.45, 0.0, 0.66])
    hand_starts = dict(
        dominant=HandStart(low=(0.2, -0.25, 0.5), high=(0.6, -0.05, 0.9), q=FINGERS_X_PALM_DOWN, roll=1.0),
        facilitating=HandStart(low=(0.2, 0.05, 0.41), high=(0.6, 0.25, 0.81), q=FACILITATING_NOMINAL_Q, roll=1.0),
    )
    grasp_seeds = dict(facilitating=BOTTLE_ACROSS_PALM)

    def _load_objects(self, options: dict):
        builder = self.scene.create_articulation_builder()
        builder.initial_pose = sapien.Pose(p=[0.75, 0.15, 0.5])
        body = builder.create_link_builder()
        body.set_name("switch")
        pose = sapien.Pose(q=ALONG_Z)
        body.add_cylinder_collision(pose, self.housing_radius, self.housing_half_length, density=self.object_density)
        grey = sapien.render.RenderMaterial(base_color=[0.85, 0.85, 0.8, 1])
        body.add_cylinder_visual(pose, self.housing_radius, self.housing_half_length, material=grey)
        rocker = builder.create_link_builder(body)
        rocker.set_name("button")
        rocker.set_joint_name("button_joint")
        half = self.rocker_half_size
        rocker.add_box_collision(sapien.Pose([0, 0, half[2]]), half, density=self.object_density)
        blue = sapien.render.RenderMaterial(base_color=[0.1, 0.6, 0.9, 1])
        rocker.add_box_visual(sapien.Pose([0, 0, half[2]]), half, material=blue)
        # The joint's axis is its frame's x, turned onto the housing's y; at 0 the rocker is tilted
        # by half its range so that its +x end stands out, and pressing that end in turns it positive.
        pivot = [0.0, 0.0, self.housing_half_length + self.pivot_height]
        joint_frame = sapien.Pose(pivot, [0.7071068, 0.0, 0.0, 0.7071068])
        rocker_at_zero = sapien.Pose(pivot, _rotation_y(-self.button_range / 2))
        rocker.set_joint_properties(
            "revolute",
            limits=[[0.0, self.button_range]],
            pose_in_parent=joint_frame,
            pose_in_child=(joint_frame.inv() * rocker_at_zero).inv(),
        )
        switch = builder.build(name="switch")
        self.button_joint = switch.active_joints[0]
        seat_with_detent(self.button_joint, self.button_hold_torque)
        self.switch, self.button = switch.links
        self.dominant_object, self.facilitating_object = self.button, self.switch

    def evaluate(self):
        angle, slip = self.button_joint.qpos, self.slip("facilitating")
        success = (angle >= self.success_angle) & (slip < self.held_slip)
        return dict(success=success, fail=self.held_object_fell(), button_angle=angle, switch_slip=slip)

    def hand_distance_reward(self, info):
        # "the button's position": the end of the rocker that must be pressed (its origin is the pivot)
        return self.pinch_reward(world_point(self.button, [self.rocker_half_size[0], 0.0, 0.0]))

    def progress_reward(self, info):
        return 2 * info["button_angle"]
