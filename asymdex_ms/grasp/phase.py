"""The grasp phase of a task (Sec. 4.4, Appendix B), mixed into ``BimanualEnv``.

``start="table"``: the objects rest on a table (``table_starts``), each grasping hand open at its annotated
pre-grasp (``annotations/``). ``phase="grasp"``: the env is the grasp task: each grasping hand's joints and
object are observed, its finger targets are the action, a script lifts its base to where the interaction
phase starts, and the reward is R_rel_pos + R_rel_rot. ``hand_over()`` switches to the task's own space
mid-episode (the two-stage runner, once ``grasp_firm`` says the grasps hold) until the next reset.
"""

import gymnasium as gym
import numpy as np
import torch
from mani_skill.utils import common
from mani_skill.utils.structs.pose import Pose

from asymdex_ms.envs import se3
from asymdex_ms.envs.building import place_at_rest
from asymdex_ms.envs.randomization import add_observation_noise
from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.envs.spaces import ROLES
from asymdex_ms.grasp import acquisition
from asymdex_ms.grasp.pregrasp import load_pregrasps

STARTS = ("in_hand", "table")
PHASES = ("interact", "grasp")
# the grasp phase's per-episode tensors (per role, in ROLES order), saved with the state
ACQUISITION_BUFFERS = (
    "_lift_start",
    "_lift_path",
    "_lift_step",
    "_object_rest_z",
    "_object_in_hand_start",
    "_object_in_hand_reference",
    "_steady_steps",
)


class GraspPhase:
    """The tabletop start and the grasp phase; see the module docstring."""

    # The tabletop start (start="table"): role -> OnTable for each object a hand must grasp from the table
    # (tasks without it have only the in-hand start), the table top's height and its box.
    table_starts: dict = {}
    table_top = 0.3
    table_center = (0.5, 0.25)
    table_half_size = (0.3, 0.45, 0.05)

    def _configure_acquisition(self, start: str, phase: str, grasp_roles):
        """Check and store ``start``, ``phase`` and ``grasp_roles`` (see the module docstring)."""
        if start not in STARTS:
            raise ValueError(f"start must be one of {list(STARTS)}, got {start!r}")
        if start == "table" and not self.table_starts:
            raise ValueError(f"{type(self).__name__} has only the in-hand start (start='in_hand')")
        if phase not in PHASES:
            raise ValueError(f"phase must be one of {list(PHASES)}, got {phase!r}")
        if phase == "grasp" and start != "table":
            raise ValueError("phase='grasp' needs start='table' (the grasp phase acquires objects from the table)")
        if grasp_roles is not None and start != "table":
            raise ValueError("grasp_roles needs start='table' (the hands that grasp from the table)")
        if isinstance(grasp_roles, str):
            grasp_roles = grasp_roles.split(",")
        grasp_roles = tuple(self.table_starts) if grasp_roles is None else tuple(grasp_roles)
        if start == "table" and (not grasp_roles or any(r not in self.table_starts for r in grasp_roles)):
            raise ValueError(
                f"grasp_roles must be some of {list(self.table_starts)} (the hands that grasp from the table), "
                f"got {list(grasp_roles)}"
            )
        self.start, self.phase, self._start_phase = start, phase, phase
        self._phase_switched_back = False
        self.grasp_roles = tuple(r for r in ROLES if r in grasp_roles)

    def hand_over(self):
        """Switch every env from the grasp phase to the interaction phase, mid-episode: the targets the grasp
        left are kept; the observation (and observation space), the action space, the reward and the evaluation
        become the task's. The next reset returns to the grasp phase. Call it on the unwrapped env (wrappers
        keep the spaces they saw)."""
        if self.phase != "grasp":
            raise ValueError("hand_over switches from the grasp phase; this env is already in the interaction phase")
        self._enter_phase("interact")
        self.update_obs_space(common.to_cpu_tensor(self.get_obs()))

    def _return_to_start_phase(self):
        """At reset, undo a ``hand_over`` (the observation space is updated once the reset's observation exists)."""
        if self.phase != self._start_phase:
            self._enter_phase(self._start_phase)
            self._phase_switched_back = True

    def _enter_phase(self, phase: str):
        self.phase = phase
        self._configure_phase()
        self._select_observers()
        self._prev_action = torch.zeros(self.num_envs, sum(self._action_sizes.values()), device=self.device)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (sum(self._action_sizes.values()),), np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    def _load_table(self):
        """The table and the pre-grasp annotations (while the scene loads)."""
        self.pregrasps = load_pregrasps(self.grasp_name)
        missing = [r for r in self.table_starts if r not in self.pregrasps]
        if missing:
            path = f"asymdex_ms/grasp/annotations/{self.grasp_name}.json"
            raise ValueError(f"no pre-grasp annotation for {missing} in {path}")
        held_in_air = [r for r in self.grasps if r not in self.table_starts]
        if held_in_air:
            raise ValueError(f"{type(self).__name__}: with start='table', {held_in_air} must grasp from the table too")
        self.table = acquisition.build_table(self.scene, self.table_top, self.table_center, self.table_half_size)
        self._compute_nominal_turns()

    def set_pregrasp(self, role: str, annotation):
        """Use another pre-grasp annotation (a ``PreGrasp``) for a role from the next reset on, e.g. while
        searching for one (``grasp/search.py``)."""
        self.pregrasps = {**self.pregrasps, role: annotation}
        self._compute_nominal_turns()

    def _compute_nominal_turns(self):
        """The turn from each nominal pre-grasp to its nominal lift goal, which every episode's lift follows."""
        self._nominal_turn = {}
        for role, on_table in self.table_starts.items():
            _, q0 = self._pregrasp_base(role, torch.zeros(1, 3), torch.tensor(on_table.q)[None])
            _, q1 = self._lift_goal(role, *self.hand_starts[role].nominal())
            turn = se3.axis_angle(se3.quaternion_multiply(se3.quaternion_invert(q0), q1))
            sign = self.pregrasps[role].turn_sign
            if sign and torch.sign(turn[0, 2]) != sign:  # the same rotation, the other way about the fingers' axis
                turn = turn - 2 * torch.pi * turn / turn.norm()
            self._nominal_turn[role] = turn

    def _pregrasp_base(self, role: str, obj_p: torch.Tensor, obj_q: torch.Tensor) -> tuple:
        """The hand base pose of a role's pre-grasp around its object at (obj_p, obj_q)."""
        rel = torch.tensor(self.pregrasps[role].object_in_base, device=obj_p.device).expand(len(obj_p), -1)
        return se3.pose_mul(obj_p, obj_q, *se3.pose_inv(rel[:, :3], rel[:, 3:]))

    def _lift_goal(self, role: str, start_p: torch.Tensor, start_q: torch.Tensor) -> tuple:
        """Where the lift takes a hand base: the in-hand start's base (start_p, start_q), moved so that the
        pre-grasp's hold on the object puts it where the in-hand grasp holds it."""
        b, device = len(start_p), start_p.device
        held = torch.tensor(self.grasps[role].object_in_base, device=device).expand(b, -1)
        rel = torch.tensor(self.pregrasps[role].object_in_base, device=device).expand(b, -1)
        obj = se3.pose_mul(start_p, start_q, held[:, :3], held[:, 3:])
        return se3.pose_mul(*obj, *se3.pose_inv(rel[:, :3], rel[:, 3:]))

    def _allocate_acquisition_buffers(self):
        n = self.num_envs
        with torch.device(self.device):
            # per role: the base's start pose (p, q); its goal position, nominal turn and correction (3 + 3 + 3)
            self._lift_start, self._lift_path = torch.zeros(n, 2, 7), torch.zeros(n, 2, 9)
            self._lift_step = torch.zeros(n, dtype=torch.int32)
            self._object_rest_z = torch.zeros(n, 2)
            self._object_in_hand_start, self._object_in_hand_reference = torch.zeros(n, 2, 7), torch.zeros(n, 2, 7)
            self._steady_steps = torch.zeros(n, 2, dtype=torch.int32)

    def start_at_pregrasps(self, env_idx: torch.Tensor):
        """The tabletop start: each object a hand grasps rests on the table, that hand open at its annotated
        pre-grasp pose; the lift it will follow ends where the in-hand start would hold the object."""
        b = len(env_idx)
        with torch.device(self.device):
            for role in ROLES:
                agent = self._role(role)
                i = ROLES.index(role)
                if role not in self.table_starts:  # a hand with nothing to grasp starts open where it always does
                    self._set_hand(role, env_idx, self._open_qpos[role], {})
                    continue
                fingers = self.pregrasps[role].fingers
                obj_p, obj_q = self.table_starts[role].sample(b, self.table_top)
                place_at_rest(getattr(self, f"{role}_object"), Pose.create_from_pq(obj_p, obj_q))
                root, p, q = agent.root_qpos_for_start(self._pregrasp_base(role, obj_p, obj_q))
                self._base_joint_target[role][env_idx] = root
                self._base_target[role][0][env_idx], self._base_target[role][1][env_idx] = p, q
                self._set_hand(role, env_idx, {**self._open_qpos[role], **fingers}, fingers)
                goal_p, goal_q = self._lift_goal(role, *self.hand_starts[role].sample(b))
                turn = self._nominal_turn[role].to(self.device).expand(b, -1)
                self._lift_start[env_idx, i] = torch.cat([p, q], -1)
                self._lift_path[env_idx, i] = torch.cat([goal_p, turn, acquisition.lift_turn(q, goal_q, turn)], -1)
                self._object_rest_z[env_idx, i] = obj_p[:, 2]
                rel = torch.tensor(self.pregrasps[role].object_in_base).expand(b, -1)
                self._object_in_hand_start[env_idx, i] = rel
                self._object_in_hand_reference[env_idx, i] = rel
            self._lift_step[env_idx] = 0
            self._steady_steps[env_idx] = 0
            self._place_contents(env_idx)

    def _lift_bases(self):
        """The scripted lift moves the grasping hands' base targets one step on."""
        self._lift_step += 1
        for role in self.grasp_roles:
            i = ROLES.index(role)
            start, path = self._lift_start[:, i], self._lift_path[:, i]
            self._base_target[role] = acquisition.lift_pose(
                (start[:, :3], start[:, 3:]), path[:, :3], path[:, 3:6], path[:, 6:], self._lift_step
            )

    def _object_in_hand(self, role: str) -> torch.Tensor:
        """(N, 7) pose of a role's object in its hand base frame."""
        obj = getattr(self, f"{role}_object").pose
        return torch.cat(relative_pose(*self._base_pose(role), obj.p, obj.q), dim=-1)

    def _track_grasp_steadiness(self):
        """Count, per grasping hand, the steps in a row in which its object stayed within the tolerances of
        where it was in the hand when the count began (a slow slip breaks the count too)."""
        for role in self.grasp_roles:
            i = ROLES.index(role)
            now, ref = self._object_in_hand(role), self._object_in_hand_reference[:, i]
            distance, angle = acquisition.pose_change(now[:, :3], now[:, 3:], ref[:, :3], ref[:, 3:])
            steady = (distance < acquisition.FIRM_POSITION) & (angle < acquisition.FIRM_ANGLE)
            self._steady_steps[:, i] = torch.where(steady, self._steady_steps[:, i] + 1, 0)
            self._object_in_hand_reference[:, i] = torch.where(steady.unsqueeze(-1), ref, now)

    def grasp_firm(self) -> torch.Tensor:
        """(N, len(grasp_roles)) the firm-grasp test that switches to the interaction phase: the lift has
        finished, the object is ``OFF_TABLE`` above where it rested, and its pose in the hand has stayed within
        1 cm and 10 deg of one pose for the last ``FIRM_STEPS`` steps. It is the grasp phase's test: after
        ``hand_over`` it keeps its last value."""
        firm = []
        for role in self.grasp_roles:
            i = ROLES.index(role)
            raised = getattr(self, f"{role}_object").pose.p[:, 2] - self._object_rest_z[:, i]
            firm.append(
                (self._lift_step >= acquisition.LIFT_STEPS)
                & (raised >= acquisition.OFF_TABLE)
                & (self._steady_steps[:, i] >= acquisition.FIRM_STEPS)
            )
        return torch.stack(firm, dim=-1)

    def grasp_action(self, targets: dict) -> torch.Tensor:
        """The grasp-phase action that sets these finger targets (role -> (N, fingers), ``grasp_roles`` order):
        the joint range maps linearly onto [-1, 1]."""
        action = []
        for role in self.grasp_roles:
            low, high = self._finger_limits[role]
            action.append((2 * (targets[role] - low) / (high - low) - 1).clamp(-1.0, 1.0))
        return torch.cat(action, dim=-1)

    def grasp_state(self, role: str) -> torch.Tensor:
        """Appendix B's grasp policy input, as simulated: the hand's joint positions and velocities and the object's
        pose in the hand base frame."""
        agent = self._role(role)
        return torch.cat([agent.hand_qpos(), agent.hand_qvel(), self._object_in_hand(role)], dim=-1)

    def grasp_observation(self, role: str) -> torch.Tensor:
        """What the grasp policy of a role observes: ``grasp_state`` with this step's observation noise if it is on
        (its joints and the object's position, as the same kinds are in the spaces)."""
        value, noise = self.grasp_state(role), self._observation_noise.get(f"{role}_grasp")
        return value if noise is None else add_observation_noise("grasp", value, noise)

    def evaluate_grasp(self) -> dict:
        """The grasp phase's episode ends at step ``GRASP_STEPS``: a success if every grasp is firm then, a
        failure otherwise or as soon as an object drops below the table top."""
        ended = self._lift_step >= acquisition.GRASP_STEPS
        firm = self.grasp_firm().all(dim=-1)
        dropped = torch.stack(
            [getattr(self, f"{r}_object").pose.p[:, 2] < self.table_top for r in self.grasp_roles], dim=-1
        ).any(dim=-1)
        return dict(success=ended & firm, fail=dropped | (ended & ~firm), grasp_firm=firm)

    def grasp_reward(self) -> torch.Tensor:
        """Appendix B's R_rel_pos + R_rel_rot, summed over the grasping hands. The directions u: the hand base's
        z axis, and the object axis that coincided with it when the grasp started."""
        total = 0.0
        z = torch.tensor([0.0, 0.0, 1.0], device=self.device).expand(self.num_envs, -1)
        for role in self.grasp_roles:
            i = ROLES.index(role)
            now, start = self._object_in_hand(role), self._object_in_hand_start[:, i]
            u_hand = se3.quaternion_apply(self._base_pose(role)[1], z)
            obj_q = getattr(self, f"{role}_object").pose.q
            # the hand's z in the object frame at the start, seen in the world now
            u_in_object = se3.quaternion_apply(se3.quaternion_invert(start[:, 3:]), z)
            u_obj = se3.quaternion_apply(obj_q, u_in_object)
            total = total + acquisition.grasp_reward(now[:, :3], start[:, :3], u_obj, u_hand)
        return total
