"""BottleCap-v1's reference solution: a scissor grip of the cap between the index and middle fingers, then a pull
along the bottle axis.

Everything is planned in P_f (the bottle's frame), where the relative command acts (Eq. 1), so both hands move
and the plan does not chase the bottle. The dominant hand turns its palm to face the cap's end face, with the
fingers straight and the index and middle fingers spread; it slides the fingers over the cap until the cap sits
between their distal phalanges, closes them sideways (the abduction joints FFJ3, MFJ3 squeeze the cap) and pulls
the cap off along the bottle axis. The grip holds the cap by friction between two fingers: a grasp, not a push.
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


class BottleCapSolution:
    def __init__(self, env):
        u = env.unwrapped
        names = u.dominant.action_joint_names
        posture = lambda joints: torch.tensor([joints.get(n, 0.0) for n in names], device=u.device)  # noqa: E731
        self.fingers = torch.stack([posture(SPREAD), posture(SPREAD), posture(SQUEEZE_SHUT), posture(SQUEEZE_SHUT)])
        self.grip = torch.tensor([GRIP_POINT], device=u.device)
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
        """Call after each reset of all envs: the plan restarts for every env."""
        u = env.unwrapped
        n = u.num_envs
        self.phase = torch.zeros(n, dtype=torch.long, device=u.device)
        self.since = torch.zeros(n, dtype=torch.long, device=u.device)

    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        P_f, base = u.facilitating_object.pose, u.dominant.base_link.pose
        p_rel, q_rel = relative_pose(P_f.p, P_f.q, base.p, base.q)
        q_grip = self.q_grip.expand_as(q_rel)
        position_error = self.goals[self.phase] - se3.quaternion_apply(q_grip, self.grip.expand_as(p_rel)) - p_rel
        rotation_error = se3.rotation_error(q_grip, q_rel)
        fingers = finger_action(u, self.fingers[self.phase])
        self._advance(position_error.norm(dim=-1), rotation_error.norm(dim=-1))
        return asymdex_action(u, fingers, position_error, rotation_error)

    def _advance(self, position_error, rotation_error):
        """Next phase: aligned (1 cm, 0.05 rad; at most 70 steps), inserted (4 mm; at most 15), squeezed (6 steps).
        Aligning from 0.72-0.74 m away takes ~55 steps, so a cut at 50 can miss the cap."""
        self.since += 1
        done = torch.stack(
            [
                ((position_error < 0.01) & (rotation_error < 0.05)) | (self.since > 70),
                (position_error < 0.004) | (self.since > 15),
                self.since >= 6,
                torch.zeros_like(self.since, dtype=torch.bool),
            ]
        )[self.phase, torch.arange(len(self.phase), device=self.phase.device)]
        self.phase = self.phase + done.long()
        self.since = torch.where(done, 0, self.since)
