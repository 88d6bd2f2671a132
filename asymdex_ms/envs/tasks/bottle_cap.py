import sapien
import torch
from mani_skill.utils.registration import register_env

from asymdex_ms.envs.bimanual import BimanualEnv
from asymdex_ms.envs.building import seat_with_detent
from asymdex_ms.envs.episode import HandStart
from asymdex_ms.envs.tasks.common import (
    ALONG_Z,
    BOTTLE_ACROSS_PALM,
    BOTTLE_HALF_LENGTH,
    BOTTLE_RADIUS,
    FINGERS_MINUS_Y_PALM_UP,
)
from asymdex_ms.geometry import se3
from asymdex_ms.geometry.poses import hand_orientation, world_point, world_position
from asymdex_ms.grasp.acquisition import OnTable

# Both forearms horizontal and pointing at each other along y, as the bases are 0.8 m apart in y.
# Dominant (right) hand: palm down, reaching over the bottle.
DOMINANT_NOMINAL_Q = hand_orientation(fingers=[0, 1, 0], palm=[0, 0, -1])
# Facilitating (left) hand: palm up (FINGERS_MINUS_Y_PALM_UP), the bottle lying across it, the cap past the little
# finger.


@register_env("BottleCap-v1", max_episode_steps=125)
class BottleCapEnv(BimanualEnv):
    """
    **Task Description:**
    The facilitating (left) Shadow hand holds a capped bottle in the air, with no table; the
    dominant (right) hand starts open just above it and must take the cap off the bottle.

    **Randomizations:**
    - dominant hand base position x ~ U(0.58, 0.62), y ~ U(-0.21, -0.19), z ~ U(0.58, 0.62),
      rotated about its forearm axis by U(-1.0, 1.0) rad
    - facilitating hand base position x ~ U(0.53, 0.57), y ~ U(0.59, 0.61), z ~ U(0.43, 0.45),
      rotated about its forearm axis by U(-0.5, 0.5) rad
    - the bottle starts in the facilitating hand's grasp (held by contact and friction only)
    - ``start="table"``: the bottle lies on its side on a table whose top is at 0.3 m, centre x ~ U(0.5, 0.6),
      y ~ U(0.2, 0.3), turned about the vertical by U(-0.3, 0.3) rad; the facilitating hand open at its
      pre-grasp pose above it (``asymdex_ms/grasp/annotations/bottle_cap.json``); the dominant hand as above

    **Success Conditions:**
    - the cap is 0.05 m or more away from its seat on the bottle, and held: two or more of the dominant
      hand's fingers (the thumb counts as one) touch it, each with more than 0.1 N.

    Why "held": with the distance alone, a swipe or flick counts. One fingertip dragging the cap along the
    axis takes it off, as does an accidental flick, and a palm-down hand rolling about its forearm flicks it
    off in 12 steps; none of these grips the cap. The reference solution (``asymdex_ms/solutions/bottle_cap.py``:
    a scissor grip between the index and middle fingers, then a pull) meets this condition (`python -m
    asymdex_ms.solve --env-id BottleCap-v1 --episodes 60`; measured: docs/results/solutions.md). "Held" reads
    PhysX's contacts of the last physics step, which a saved state does not hold: right after ``set_state_dict``,
    before a step, ``evaluate`` reports a gripped cap as not held. ``info["cap_held"]`` is evaluated only once the
    cap is off its seat (False before).

    **Failure:** the bottle falls to the ground (episodes also end at the time limit: 125 control
    steps, Bi-DexHands' length for this task, ~2.1 s at 60 Hz).

    Objects: an articulated wide-mouthed bottle (0.1 kg), 0.094 m long: body 0.084 m diameter and
    0.07 m long, neck 0.028 m diameter, cap 0.036 m diameter and 0.018 m tall (4.6 g). The cap
    sits on a prismatic joint along the bottle axis (0 to 0.08 m), seated by a detent
    (``building.seat_with_detent``): a spring toward the seat capped at ``cap_hold_force`` = 1 N
    (~20x its weight). Tilting and shaking the bottle leave it
    seated (< 0.1 mm); a pull along the axis beyond 1 N slides it off, and it slides back if let go
    before the success distance. There is no thread: twisting alone does not loosen it.
    """

    body_radius, body_half_length = BOTTLE_RADIUS, BOTTLE_HALF_LENGTH
    neck_radius, neck_half_length = 0.014, 0.006
    cap_radius, cap_half_length = 0.018, 0.009
    cap_seat = 0.05  # cap centre on the bottle axis when seated (it covers the neck's top)
    cap_travel = 0.08
    cap_hold_force = 1.0
    object_density = 250.0
    success_distance = 0.05
    held_force = 0.1  # N, per finger touching the cap
    fingers = ("ff", "mf", "rf", "lf", "th")
    # R_hand_distance = (1 - (|index tip - cap| + |thumb tip - cap|))^3, R_progress = |cap - bottle top|;
    # a2 is larger than in the cup tasks as the progress term only spans 0 to 0.05 m before success
    reward_weights = (1.0, 10.0, 0.005, 10.0)
    progress_bound = cap_travel
    camera_look_at = ([0.05, -0.05, 0.85], [0.52, 0.2, 0.52])
    hand_starts = dict(
        dominant=HandStart(low=(0.58, -0.21, 0.58), high=(0.62, -0.19, 0.62), q=DOMINANT_NOMINAL_Q, roll=1.0),
        facilitating=HandStart(low=(0.53, 0.59, 0.43), high=(0.57, 0.61, 0.45), q=FINGERS_MINUS_Y_PALM_UP, roll=0.5),
    )
    # on the table the bottle lies on its side along x, the cap towards +x as in the hand, so that the
    # facilitating hand takes it palm down with the in-hand grasp and turns it palm up while lifting it
    table_starts = dict(
        facilitating=OnTable(low=(0.5, 0.2), high=(0.6, 0.3), height=body_radius, q=(0.5, 0.5, 0.5, 0.5), yaw=0.3)
    )
    table_center = (0.55, 0.25)
    grasp_seeds = dict(facilitating=BOTTLE_ACROSS_PALM)

    def _load_objects(self, options: dict):
        glass = sapien.render.RenderMaterial(base_color=[0.3, 0.7, 0.5, 1])
        red = sapien.render.RenderMaterial(base_color=[0.85, 0.15, 0.1, 1])
        builder = self.scene.create_articulation_builder()
        builder.initial_pose = sapien.Pose(p=[0.55, 0.26, 0.5])
        body = builder.create_link_builder()
        body.set_name("bottle")
        for radius, half_length, z in [
            (self.body_radius, self.body_half_length, 0.0),
            (self.neck_radius, self.neck_half_length, self.body_half_length + self.neck_half_length),
        ]:
            pose = sapien.Pose(p=[0, 0, z], q=ALONG_Z)
            body.add_cylinder_collision(pose, radius, half_length, density=self.object_density)
            body.add_cylinder_visual(pose, radius, half_length, material=glass)
        cap = builder.create_link_builder(body)
        cap.set_name("cap")
        cap.set_joint_name("cap_joint")
        pose = sapien.Pose(q=ALONG_Z)
        cap.add_cylinder_collision(pose, self.cap_radius, self.cap_half_length, density=self.object_density)
        cap.add_cylinder_visual(pose, self.cap_radius, self.cap_half_length, material=red)
        # the joint's axis is its frame's x: turned onto the bottle axis, the cap frame stays the bottle's
        cap.set_joint_properties(
            "prismatic",
            limits=[[0.0, self.cap_travel]],
            pose_in_parent=sapien.Pose(p=[0, 0, self.cap_seat], q=ALONG_Z),
            pose_in_child=sapien.Pose(q=ALONG_Z),
        )
        bottle = builder.build(name="bottle")
        seat_with_detent(bottle.active_joints[0], self.cap_hold_force)
        self.bottle, self.cap = bottle.links
        self.dominant_object, self.facilitating_object = self.cap, self.bottle

    def bottle_top(self) -> torch.Tensor:
        """World position of the cap's seat."""
        return world_point(self.bottle, [0.0, 0.0, self.cap_seat])

    def cap_held(self) -> torch.Tensor:
        """Whether two or more of the dominant hand's fingers touch the cap, each with more than ``held_force``."""
        links = self.dominant.robot.links_map
        parts = [links[f"{finger}{part}"] for finger in self.fingers for part in ("proximal", "middle", "distal")]
        force = self.pairwise_contact_forces([(link, self.cap) for link in parts]).norm(dim=-1)  # (N, 15)
        per_finger = force.view(self.num_envs, len(self.fingers), 3).sum(-1)
        return (per_finger > self.held_force).sum(-1) >= 2

    def evaluate(self):
        off_seat = torch.linalg.norm(world_position(self.cap) - self.bottle_top(), dim=-1)
        off = off_seat >= self.success_distance
        held = (self.cap_held() & off) if se3.maybe_any(off) else torch.zeros_like(off)  # only when it counts
        return dict(success=off & held, fail=self.held_object_fell(), cap_off_seat=off_seat, cap_held=held)

    def hand_distance_reward(self, info):
        return self.pinch_reward(world_position(self.cap))

    def progress_reward(self, info):
        return info["cap_off_seat"]
