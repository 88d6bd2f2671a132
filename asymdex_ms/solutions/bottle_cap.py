"""BottleCap-v1's reference solution: a scissor grip of the cap between the index and middle fingers, then a pull
along the bottle axis.

Everything is planned in P_f (the bottle's frame), where the relative command acts (Eq. 1), so both hands move
and the plan does not chase the bottle. The dominant hand turns its palm to face the cap's end face, with the
fingers straight and the index and middle fingers spread; it slides the fingers over the cap until the cap sits
between their distal phalanges, closes them sideways (the abduction joints FFJ3, MFJ3 squeeze the cap) and pulls
the cap off along the bottle axis. The grip holds the cap by friction between two fingers: a grasp, not a push.
Each step's phase is read from the state (where the grip point is, how far the fingers are spread), not counted,
so the solution labels any state a student reaches as it would on its own path.
"""

import torch

from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3
from asymdex_ms.solutions.approach import asymdex_action, finger_action, orientation, perpendicular

ALIGN, INSERT, SQUEEZE, PULL = range(4)
# between the index and middle distal phalanges with the fingers straight, in the dominant base frame (m)
GRIP_POINT = (0.022, 0.0, 0.457)
# Where the fingers point, in P_f: the world's up seen from the bottle, averaged over seeds 0-19 (the bottle lies in
# the facilitating hand, so this varies by 0.2 rad between seeds). A fixed direction keeps every action a function
# of what the asymdex space observes, which does not include the world's up; a student imitating the solution needs
# that, and the solution succeeds as often (18/20 on seeds 0-19 either way).
FINGERS_IN_P_F = (-0.08, -0.924, 0.2)
# where the grip point goes in each phase: this far from the seated cap's centre along the bottle axis (m)
GOAL_ALONG_AXIS = (0.06, 0.0, 0.0, 0.12)
SPREAD = dict(FFJ3=0.35, MFJ3=-0.35)  # the index and middle fingers apart: the cap fits between them
SQUEEZE_SHUT = dict(FFJ3=-0.35, MFJ3=0.35)  # past each other: the fingers press the cap from both sides
ALIGNED = 0.01, 0.05  # m, rad: the grip point's distance from the bottle axis, the grip orientation's error
CONE = 0.2  # the distance from the axis allowed grows by this much per metre above the cap
INSERTED = 0.005  # m: the grip point this close to the cap's centre, the fingers squeeze
# FFJ3 - MFJ3 (rad): 0.7 spread, 0.41-0.46 squeezed on the cap, -0.7 shut on nothing. Below CLOSING the squeeze
# has begun, and it goes on within twice INSERTED (its own motion shakes the hand by ~5 mm); between SQUEEZED the
# fingers hold the cap.
CLOSING, SQUEEZED = 0.65, (0.2, 0.5)
# Shares of the position and orientation errors commanded per step. A larger share gets there no sooner (a step
# moves at most 1 cm and 0.05 rad) and saturates the action wherever the error exceeds a step: a unit command whose
# direction turns round at the goal (a label discontinuous there).
POSITION_GAIN, TURN_GAIN = 0.5, 0.3


class BottleCapSolution:
    def __init__(self, env):
        u = env.unwrapped
        names = u.dominant.action_joint_names
        posture = lambda joints: torch.tensor([joints.get(n, 0.0) for n in names], device=u.device)  # noqa: E731
        self.fingers = torch.stack([posture(SPREAD), posture(SPREAD), posture(SQUEEZE_SHUT), posture(SQUEEZE_SHUT)])
        self.grip = torch.tensor([GRIP_POINT], device=u.device)
        self.spread_joints = [u.dominant.hand_joint_names.index(j) for j in SPREAD]
        axis = torch.tensor([0.0, 0.0, 1.0], device=u.device)
        self.goals = (
            torch.tensor([0.0, 0.0, u.cap_seat], device=u.device)
            + torch.tensor(GOAL_ALONG_AXIS, device=u.device)[:, None] * axis
        )
        # the grip orientation in P_f: the palm facing the cap's end face (the base's y along the bottle axis), the
        # fingers (the base's z) as close to FINGERS_IN_P_F as that allows
        axis = axis[None]
        up = perpendicular(torch.tensor([FINGERS_IN_P_F], device=u.device), axis)
        self.q_grip = orientation(torch.linalg.cross(axis, up), axis, up)

    def reset(self, env):
        """Nothing to plan: every phase is read from the state (``phase_of``)."""

    def phase_of(self, u, grip: torch.Tensor, rotation_error: torch.Tensor) -> torch.Tensor:
        """The phase (N,) that the observed state is in, with no memory of the episode, so that a student who is
        slower or off the solution's path gets the labels of where it is: pulling while the index and middle
        fingers are closed on the cap (their spread within ``SQUEEZED``, not past each other) around the grip
        point, squeezing once inserted, inserting inside a cone over the cap, aligning anywhere else. ``grip`` is
        the grip point in P_f (where it would be at the grip orientation) from the cap's seat."""
        qpos = u.dominant.hand_qpos()
        spread = qpos[:, self.spread_joints[0]] - qpos[:, self.spread_joints[1]]
        lateral, along = grip[:, :2].norm(dim=-1), grip[:, 2]
        over_cap = (rotation_error < ALIGNED[1]) & (along > -INSERTED) & (along < GOAL_ALONG_AXIS[ALIGN] + ALIGNED[0])
        inside_cone = over_cap & (lateral < ALIGNED[0] + CONE * along.clamp_min(0.0))
        inserted = inside_cone & (lateral < INSERTED) & (along.abs() < INSERTED)
        squeezing = (spread < CLOSING) & (lateral < 2 * INSERTED) & (along.abs() < 2 * INSERTED)
        closed = (spread > SQUEEZED[0]) & (spread < SQUEEZED[1]) & (lateral < 2 * ALIGNED[0]) & (along > -INSERTED)
        phase = torch.where(inside_cone, INSERT, ALIGN)
        phase = torch.where(inserted | squeezing, SQUEEZE, phase)
        return torch.where(closed, PULL, phase)

    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        P_f, base = u.facilitating_object.pose, u.dominant.base_link.pose
        p_rel, q_rel = relative_pose(P_f.p, P_f.q, base.p, base.q)
        q_grip = self.q_grip.expand_as(q_rel)
        grip = p_rel + se3.quaternion_apply(q_grip, self.grip.expand_as(p_rel))
        rotation_error = se3.rotation_error(q_grip, q_rel)
        self.phase = self.phase_of(u, grip - self.goals[INSERT], rotation_error.norm(dim=-1))
        fingers = finger_action(u, self.fingers[self.phase])
        return asymdex_action(u, fingers, POSITION_GAIN * (self.goals[self.phase] - grip), TURN_GAIN * rotation_error)
