"""TwistLid-v1's reference solution: finger gaiting. The middle fingertip presses the lid's top and sweeps it round.

Planned in P_f (the jar's frame), where the relative command acts (Eq. 1). The dominant hand turns palm down over
the lid (it starts nearly so), its fingers level, and holds there: the base is steered so that the middle
fingertip stands 2 cm above a point of the lid's top 3 cm from the axis along the fingers, then lowered to press
it. From then on only the middle finger moves, in strokes: pressed on the lid, its abduction joint sweeps the
fingertip across the lid (tangentially, in the opening direction), it lifts, sweeps back in the air and presses
again. The wrist cannot do it: a relative turn is capped at 0.02 rad per step (the arm's 1.2 rad/s), 6 rad in the
300-step episode, less than the 3 pi the task asks. The fingers turn at 0.1 rad per step; a stroke turns the lid
about 2 rad in 28 steps, while the wrist barely turns.
"""

import torch

from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3
from asymdex_ms.solutions.approach import asymdex_action, finger_action, in_frame, orientation, perpendicular

ALIGN, RETURN, PRESS, SWEEP, LIFT = range(5)
STROKE_STEPS = (0, 9, 4, 11, 4)  # steps in each phase of a stroke (ALIGN ends when aligned)
CONTACT = 0.03  # m from the lid's axis along the fingers: where the middle fingertip presses
STANDOFF, DEPTH = 0.02, 0.004  # m above the lid's top while aligning; below it when pressed (the press)
FLEX = dict(MCP=0.9, PIP=0.6, DIP=0.4)  # the middle finger's bend (joints 5, 6, 7): its tip points down
LIFTED_MCP = 0.6  # the MCP flexion with the fingertip lifted off the lid
SWEEP_ANGLE = 0.45  # rad either side on the middle finger's abduction joint (joint 4)
POSITION_GAIN, TURN_GAIN = 0.3, 0.1


class TwistLidSolution:
    def __init__(self, env):
        u = env.unwrapped
        names = u.dominant.action_joint_names

        def posture(abduction: float, mcp: float) -> list:
            joints = {
                "joint_4.0": abduction,
                "joint_5.0": mcp,
                "joint_6.0": FLEX["PIP"],
                "joint_7.0": FLEX["DIP"],
                "joint_1.0": -0.15,
                "joint_9.0": -0.15,
                "joint_12.0": 0.3,
            }
            return [joints.get(n, 0.0) for n in names]

        # per phase: aligning with the tip down (no sweep), back in the air, pressed, swept across, lifted
        self.fingers = torch.tensor(
            [
                posture(0.0, FLEX["MCP"]),
                posture(-SWEEP_ANGLE, LIFTED_MCP),
                posture(-SWEEP_ANGLE, FLEX["MCP"]),
                posture(SWEEP_ANGLE, FLEX["MCP"]),
                posture(SWEEP_ANGLE, LIFTED_MCP),
            ],
            device=u.device,
        )
        self.stroke_steps = torch.tensor(STROKE_STEPS, device=u.device)
        self.lid_top = u.jar_half_height + 2 * u.lid_half_height

    def reset(self, env):
        """The palm-down orientation and the pressed point, in P_f; call after each reset of all envs."""
        u = env.unwrapped
        n = u.num_envs
        P_f, base = u.jar.pose, u.dominant.base_link.pose
        q_rel = relative_pose(P_f.p, P_f.q, base.p, base.q)[1]
        up = torch.tensor([[0.0, 0.0, 1.0]], device=u.device).expand(n, 3)
        along = perpendicular(se3.quaternion_apply(q_rel, up), up)  # the base's z: along the fingers, levelled
        # the palm's normal (the Allegro base's +x) down; the fingers' sweep (the base's y) is then the opening
        # direction at the pressed point
        self.q_goal = orientation(-up, torch.linalg.cross(along, -up), along)
        self.tip_goal = CONTACT * along + (self.lid_top + STANDOFF) * up
        self.base_goal = torch.zeros(n, 3, device=u.device)
        self.phase = torch.zeros(n, dtype=torch.long, device=u.device)
        self.since = torch.zeros(n, dtype=torch.long, device=u.device)

    def act(self, env) -> torch.Tensor:
        u = env.unwrapped
        P_f, base = u.jar.pose, u.dominant.base_link.pose
        p_rel, q_rel = relative_pose(P_f.p, P_f.q, base.p, base.q)
        aligning = self.phase == ALIGN
        tip_in_base = in_frame(base, u.dominant.tip_links["mftip"].pose.p)
        aligned_base = self.tip_goal - se3.quaternion_apply(self.q_goal, tip_in_base)
        goal = torch.where(aligning[:, None], aligned_base, self.base_goal)
        position_error = goal - p_rel
        rotation_error = se3.rotation_error(self.q_goal, q_rel)
        self._advance(aligning, aligned_base, position_error.norm(dim=-1), rotation_error.norm(dim=-1))
        fingers = finger_action(u, self.fingers[self.phase])
        return asymdex_action(u, fingers, POSITION_GAIN * position_error, TURN_GAIN * rotation_error)

    def _advance(self, aligning, aligned_base, position_error, rotation_error):
        """Strokes start once aligned (5 mm, 0.05 rad; at most 120 steps), the base then held where the pressed
        fingertip is DEPTH below the lid's top; each stroke phase lasts its STROKE_STEPS."""
        self.since += 1
        aligned = aligning & (((position_error < 0.005) & (rotation_error < 0.05)) | (self.since > 120))
        press_height = se3.constant([0.0, 0.0, STANDOFF + DEPTH], aligned_base)
        self.base_goal = torch.where(aligned[:, None], aligned_base - press_height, self.base_goal)
        done = aligned | (~aligning & (self.since >= self.stroke_steps[self.phase]))
        self.phase = torch.where(done, torch.where(self.phase == LIFT, RETURN, self.phase + 1), self.phase)
        self.since = torch.where(done, 0, self.since)
