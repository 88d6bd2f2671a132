"""The shared base of the arm tasks: two Kinova Gen3 arms, the dominant Allegro hand and the facilitating
Ability (or Allegro) hand, as in the paper's real-world set-up (Sec. 5.2, Appendix D).

What differs from the Shadow tasks lives here once:
- the robots stand on fixed roots 0.6 m above the ground; by default side by side and facing +x, the
  dominant arm at y = +0.15 and the facilitating arm at y = -0.15 (tasks set their own ``robot_poses``);
- episodes start from arm joint angles (``ArmStart``, the paper's defaults and ranges), not base poses;
- the observation holds hand joint positions and poses only (no velocities, no previous action), which
  gives Appendix D's dimensions: with ``facilitating_hand="allegro"`` obs 60 / 44 / 53 / 30 and action
  44 / 28 / 38 / 22 (sym / asym / rel / asymdex). The Ability hand (default, as on the hardware) has
  10 observed joints and 6 acted ones: obs 54 / 44 / 47 / 30, action 34 / 28 / 28 / 22;
- the observation noise of the paper's table is on by default;
- a unit base action turns the base by 0.02 rad (1.2 rad/s at 60 Hz), within what the arm's joint velocity
  limits allow, and moves it by 0.01 m (0.6 m/s) as in the Shadow tasks.
"""

import sapien

from asymdex_ms.envs.bimanual import BimanualEnv
from asymdex_ms.envs.grasps import GraspSeed

FACILITATING_HANDS = {"ability": "kinova_gen3_ability", "allegro": "kinova_gen3_allegro_left"}
DOMINANT_ARM = "kinova_gen3_allegro"


class ArmBimanualEnv(BimanualEnv):
    """Base class of the arm tasks; see the module docstring."""

    SUPPORTED_ROBOTS = [(DOMINANT_ARM, uid) for uid in FACILITATING_HANDS.values()]
    table_starts: dict = {}  # the tabletop start (Sec. 4.4) is the Shadow tasks'
    robot_poses = (sapien.Pose(p=[0.0, 0.15, 0.6]), sapien.Pose(p=[0.0, -0.15, 0.6]))
    build_poses = None  # the arms are built where they stand, upright (all joints at 0), clear of everything
    base_rotation_scale = 0.02  # rad per unit action and step
    obs_joint_velocities = False
    obs_previous_action = False
    randomization_defaults = dict(observation_noise=True, action_noise=False, randomize_friction=False)
    camera_look_at = ([1.05, -0.45, 1.1], [0.6, 0.0, 0.86])

    def __init__(self, *args, facilitating_hand: str = "ability", **kwargs):
        if facilitating_hand not in FACILITATING_HANDS:
            raise ValueError(
                f"facilitating_hand {facilitating_hand!r} is not known; valid: {sorted(FACILITATING_HANDS)}"
            )
        if kwargs.get("robot_uids") is not None:
            raise ValueError("the arm tasks choose their robots; pick the facilitating hand with facilitating_hand=")
        self.facilitating_hand = facilitating_hand
        super().__init__(*args, robot_uids=(DOMINANT_ARM, FACILITATING_HANDS[facilitating_hand]), **kwargs)

    @property
    def grasp_name(self) -> str:
        name = super().grasp_name
        return name if self.facilitating_hand == "ability" else f"{name}_{self.facilitating_hand}"

    @property
    def grasp_command(self) -> str:
        command = super().grasp_command
        return (
            command
            if self.facilitating_hand == "ability"
            else f"{command} --facilitating-hand {self.facilitating_hand}"
        )


def standing_on_palm(facilitating_hand: str, height: float, finger_curl=0.9, thumb_flex=0.8, offset_y=0.0) -> GraspSeed:
    """The facilitating hand's grasp of an object (a cup, a jar) of this height standing on its palm, upright at
    the default joint angles: its axis along the palm normal (the hand's +x), the fingers curled up its side.
    ``finger_curl``, ``thumb_flex`` (rad) and ``offset_y`` (m, across the palm) tune the Ability hand's grasp."""
    if facilitating_hand == "ability":
        pose = [0.03 + height / 2, offset_y, 0.06, 0.7071068, 0.0, 0.7071068, 0.0]
        close = dict(
            thumb_q1=-0.3, thumb_q2=thumb_flex, **{f"{f}_q1": finger_curl for f in ("index", "middle", "ring", "pinky")}
        )
    else:
        pose = [0.015 + height / 2, 0.0, 0.07, 0.7071068, 0.0, 0.7071068, 0.0]
        close = {f"joint_{i}.0": 1.2 for i in (1, 5, 9)} | {"joint_12.0": 0.3}
    return GraspSeed(object_in_base=pose, close=close)
