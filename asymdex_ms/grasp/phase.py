"""The acquisition phase of a task (Sec. 4.4, Appendix B): the tabletop start and the grasp phase, one object that
``BimanualEnv`` delegates to (``env.acquisition``; see ``envs/episode.py`` for what a start and a phase do).

``start="table"``: the objects rest on a table (the task's ``table_starts``), each grasping hand open at its
annotated pre-grasp (``annotations/``). ``phase="grasp"``: the env is the grasp task: each grasping hand's joints and
object are observed, its finger targets are the action, a script lifts its base to where the interaction phase
starts, and the reward is R_rel_pos + R_rel_rot. ``env.hand_over()`` switches to the task's own space mid-episode
(the two-stage runner, once ``grasp_firm`` says the grasps hold) until the next reset.
"""

import torch
from mani_skill.utils.structs.pose import Pose

from asymdex_ms.envs.building import place_at_rest
from asymdex_ms.envs.episode import Buffer
from asymdex_ms.envs.spaces import POSE, ROLES, Component
from asymdex_ms.geometry import se3
from asymdex_ms.geometry.poses import world_pose, world_position
from asymdex_ms.grasp import acquisition
from asymdex_ms.grasp.pregrasp import load_pregrasps

STARTS = ("in_hand", "table")
PHASES = ("interact", "grasp")


def acquisition_for(env, start: str, phase: str, grasp_roles):
    """The env's acquisition (an ``Acquisition``) for ``start="table"``, None for the in-hand start; a ValueError
    naming the valid choices for a start, phase or grasp_roles that do not fit the task."""
    if start not in STARTS:
        raise ValueError(f"start must be one of {list(STARTS)}, got {start!r}")
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {list(PHASES)}, got {phase!r}")
    if start == "in_hand":
        if phase == "grasp":
            raise ValueError("phase='grasp' needs start='table' (the grasp phase acquires objects from the table)")
        if grasp_roles is not None:
            raise ValueError("grasp_roles needs start='table' (the hands that grasp from the table)")
        return None
    if not env.table_starts:
        raise ValueError(f"{type(env).__name__} has only the in-hand start (start='in_hand')")
    return Acquisition(env, grasp_roles)


class Acquisition:
    """The tabletop start, and the grasp phase (``phase="grasp"``); see the module docstring."""

    observes_previous_action = False
    # per role (in ROLES order), saved with the state
    episode_buffers = dict(
        _lift_start=Buffer((2, 7)),  # the base's start pose (p, q)
        _lift_path=Buffer((2, 9)),  # its goal position, nominal turn and correction (3 + 3 + 3)
        _lift_step=Buffer((), torch.int32),
        _object_rest_z=Buffer((2,)),
        _object_in_hand_start=Buffer((2, 7)),
        _object_in_hand_reference=Buffer((2, 7)),
        _steady_steps=Buffer((2,), torch.int32),
    )

    def __init__(self, env, grasp_roles):
        """``grasp_roles``: the hands that grasp from the table (None: every role in ``env.table_starts``)."""
        self.env = env
        table_starts = env.table_starts
        if isinstance(grasp_roles, str):
            grasp_roles = grasp_roles.split(",")
        grasp_roles = tuple(table_starts) if grasp_roles is None else tuple(grasp_roles)
        if not grasp_roles or any(r not in table_starts for r in grasp_roles):
            raise ValueError(
                f"grasp_roles must be some of {list(table_starts)} (the hands that grasp from the table), "
                f"got {list(grasp_roles)}"
            )
        self.grasp_roles = tuple(r for r in ROLES if r in grasp_roles)

    # ------------------------------------------------------------------ the tabletop start
    def load(self):
        """The table and the pre-grasp annotations (while the scene loads)."""
        env = self.env
        self.pregrasps = load_pregrasps(env.grasp_name)
        missing = [r for r in env.table_starts if r not in self.pregrasps]
        if missing:
            path = f"asymdex_ms/grasp/annotations/{env.grasp_name}.json"
            raise ValueError(f"no pre-grasp annotation for {missing} in {path}")
        held_in_air = [r for r in env.grasps if r not in env.table_starts]
        if held_in_air:
            raise ValueError(f"{type(env).__name__}: with start='table', {held_in_air} must grasp from the table too")
        self.table = acquisition.build_table(env.scene, env.table_top, env.table_center, env.table_half_size)
        self._compute_nominal_turns()

    def set_pregrasp(self, role: str, annotation):
        """Use another pre-grasp annotation (a ``PreGrasp``) for a role from the next reset on, e.g. while
        searching for one (``grasp/search.py``)."""
        self.pregrasps = {**self.pregrasps, role: annotation}
        self._compute_nominal_turns()

    def _compute_nominal_turns(self):
        """The turn from each nominal pre-grasp to its nominal lift goal, which every episode's lift follows."""
        self._nominal_turn = {}
        for role, on_table in self.env.table_starts.items():
            _, q0 = self._pregrasp_base(role, torch.zeros(1, 3), torch.tensor(on_table.q)[None])
            _, q1 = self._lift_goal(role, *self.env.hand_starts[role].nominal())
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
        held = torch.tensor(self.env.grasps[role].object_in_base, device=device).expand(b, -1)
        rel = torch.tensor(self.pregrasps[role].object_in_base, device=device).expand(b, -1)
        obj = se3.pose_mul(start_p, start_q, held[:, :3], held[:, 3:])
        return se3.pose_mul(*obj, *se3.pose_inv(rel[:, :3], rel[:, 3:]))

    def initialize(self, env_idx: torch.Tensor):
        """Each object a hand grasps rests on the table, that hand open at its annotated pre-grasp pose; the lift
        it will follow ends where the in-hand start would hold the object."""
        env, b = self.env, len(env_idx)
        with torch.device(env.device):
            for i, role in enumerate(ROLES):
                if role not in env.table_starts:  # a hand with nothing to grasp starts open where it always does
                    env.set_hand(role, env_idx, env.open_qpos[role], {})
                    continue
                fingers = self.pregrasps[role].fingers
                obj_p, obj_q = env.table_starts[role].sample(b, env.table_top)
                place_at_rest(env.held_object(role), Pose.create_from_pq(obj_p, obj_q))
                pregrasp = self._pregrasp_base(role, obj_p, obj_q)
                root, p, q = getattr(env, role).root_qpos_for_start(pregrasp, env_idx)
                env.place_base(role, env_idx, root, p, q)
                env.set_hand(role, env_idx, {**env.open_qpos[role], **fingers}, fingers)
                goal_p, goal_q = self._lift_goal(role, *env.hand_starts[role].sample(b))
                turn = self._nominal_turn[role].to(env.device).expand(b, -1)
                self._lift_start[env_idx, i] = torch.cat([p, q], -1)
                self._lift_path[env_idx, i] = torch.cat([goal_p, turn, acquisition.lift_turn(q, goal_q, turn)], -1)
                self._object_rest_z[env_idx, i] = obj_p[:, 2]
                rel = torch.tensor(self.pregrasps[role].object_in_base).expand(b, -1)
                self._object_in_hand_start[env_idx, i] = rel
                self._object_in_hand_reference[env_idx, i] = rel
            env._place_contents(env_idx)

    # ------------------------------------------------------------------ the grasp phase
    def describe(self) -> str:
        return "the grasp phase"

    def observers(self) -> dict:
        """Each grasping hand's ``grasp_state``, as the policy of Appendix B observes it."""
        env = self.env
        return {
            f"{role}_grasp": Component(
                lambda role=role: self.grasp_state(role), 2 * len(getattr(env, role).hand_joint_names) + POSE, "grasp"
            )
            for role in self.grasp_roles
        }

    def action_sizes(self) -> dict:
        return {f"{r}_fingers": len(getattr(self.env, r).action_joint_names) for r in self.grasp_roles}

    def finger_target(self, role: str, action: torch.Tensor) -> torch.Tensor:
        """Appendix B: the grasp policy outputs the finger targets themselves, each joint's range on [-1, 1]."""
        low, high = self.env.finger_limits[role]
        return low + (action + 1) / 2 * (high - low)

    def scripted_base_targets(self) -> dict:
        """The scripted lift moves the grasping hands' base targets one step on."""
        self._lift_step += 1
        targets = {}
        for role in self.grasp_roles:
            i = ROLES.index(role)
            start, path = self._lift_start[:, i], self._lift_path[:, i]
            targets[role] = acquisition.lift_pose(
                (start[:, :3], start[:, 3:]), path[:, :3], path[:, 3:6], path[:, 6:], self._lift_step
            )
        return targets

    def after_step(self):
        """Count, per grasping hand, the steps in a row in which its object stayed within the tolerances of
        where it was in the hand when the count began (a slow slip breaks the count too)."""
        for role in self.grasp_roles:
            i = ROLES.index(role)
            now, ref = self.env.object_in_hand(role), self._object_in_hand_reference[:, i]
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
            raised = world_position(self.env.held_object(role))[:, 2] - self._object_rest_z[:, i]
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
            low, high = self.env.finger_limits[role]
            action.append((2 * (targets[role] - low) / (high - low) - 1).clamp(-1.0, 1.0))
        return torch.cat(action, dim=-1)

    def grasp_state(self, role: str) -> torch.Tensor:
        """Appendix B's grasp policy input, as simulated: the hand's joint positions and velocities and the object's
        pose in the hand base frame."""
        agent = getattr(self.env, role)
        return torch.cat([agent.hand_qpos(), agent.hand_qvel(), self.env.object_in_hand(role)], dim=-1)

    def grasp_observation(self, role: str) -> torch.Tensor:
        """What the grasp policy of a role observes: ``grasp_state`` with this step's observation noise if it is on
        (its joints and the object's position, as the same kinds are in the spaces); after ``hand_over``, which
        observes the task's components instead, without noise."""
        if self.env.phase != "grasp":
            return self.grasp_state(role)
        return self.env.observed(f"{role}_grasp")

    def evaluate(self) -> dict:
        """The grasp phase's episode ends at step ``GRASP_STEPS``: a success if every grasp is firm then, a
        failure otherwise or as soon as an object drops below the table top."""
        env = self.env
        ended = self._lift_step >= acquisition.GRASP_STEPS
        firm = self.grasp_firm().all(dim=-1)
        heights = torch.stack([world_position(env.held_object(r))[:, 2] for r in self.grasp_roles], dim=-1)
        dropped = (heights < env.table_top).any(dim=-1)
        return dict(success=ended & firm, fail=dropped | (ended & ~firm), grasp_firm=firm)

    def dense_reward(self, obs, action, info) -> torch.Tensor:
        """Appendix B's R_rel_pos + R_rel_rot, summed over the grasping hands. The directions u: the hand base's
        z axis, and the object axis that coincided with it when the grasp started."""
        env, total = self.env, 0.0
        for role in self.grasp_roles:
            i = ROLES.index(role)
            now, start = env.object_in_hand(role), self._object_in_hand_start[:, i]
            z = se3.constant([0.0, 0.0, 1.0], now).expand(env.num_envs, -1)
            u_hand = se3.quaternion_apply(env.base_pose(role)[1], z)
            # the hand's z in the object frame at the start, seen in the world now
            u_in_object = se3.quaternion_apply(se3.quaternion_invert(start[:, 3:]), z)
            u_obj = se3.quaternion_apply(world_pose(env.held_object(role))[1], u_in_object)
            total = total + acquisition.grasp_reward(now[:, :3], start[:, :3], u_obj, u_hand)
        return total

    def normalized_dense_reward(self, obs, action, info) -> torch.Tensor:
        return self.dense_reward(obs, action, info) / (2 * len(self.grasp_roles))  # each hand's is at most 2
