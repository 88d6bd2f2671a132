"""The shared base of every AsymDex task: two hands with roles, the frame P_f, the four spaces.

A task subclass states only what is particular to it: its objects (``_load_objects``, which the base's
``_load_scene`` calls between the ground and the per-env friction materials), where the hand bases start
(``hand_starts``), the grasps that hold the objects at reset (``grasp_seeds``), ``evaluate`` and the
reward. Everything else lives here once:

- roles: ``self.dominant`` / ``self.facilitating`` (the agents) and ``self.dominant_object`` /
  ``self.facilitating_object`` (the actors); the pose of ``facilitating_object`` is the frame P_f.
- the ``space`` kwarg (sym / asym / rel / asymdex) sets the flat Box action and the observation.
- actions change persistent targets: finger joint targets and hand base pose targets. Base
  targets are changed in the world (sym, asym) or through the relative controller (Eq. 1). In the
  grasp phase the action is the grasping hands' finger targets themselves, each joint's range on [-1, 1].
- held objects start in the hands in a grasp that holds by contact and friction alone. A role
  without a grasp seed starts with an open hand (e.g. the dominant hand that must reach a cap).
- an object may be an actor or a link of an articulated object (a bottle and its cap); an
  articulated object held by a hand is placed by its root link, with its joints at 0.
- a hand rides a floating base (Shadow tasks) or an arm (Kinova tasks); its agent turns base pose
  targets into root joint targets and reports targets it cannot reach (``info["unreachable_base_targets"]``).
- a base target never runs more than ``max_base_lead`` ahead of the real base: where a contact blocks a base,
  its target stops there (counted in ``info["blocked_base_targets"]``) instead of winding up. The ``base_targets``
  kwarg says what a base command moves: the previous target ("target", the default: ManiSkill's delta
  controllers with ``use_target=True``) or the base's current pose ("pose": Eq. 1 as written).
- domain randomization (``randomization.py``): kwargs ``observation_noise``, ``action_noise`` and
  ``randomize_friction``; each task sets its defaults in ``randomization_defaults``.
- an episode's start and phase are objects the hooks delegate to (``episode.py``): the in-hand start and the
  interaction phase (the task in its space), or the acquisition phase (Sec. 4.4, ``asymdex_ms/grasp/phase.py``,
  ``self.acquisition``): ``start="table"`` puts the objects on a table and the hands at their pre-grasp poses;
  ``phase="grasp"`` makes the env the grasp task of Appendix B; ``hand_over`` switches to the interaction phase
  mid-episode (the two-stage runner).
- the ``obs_previous_action`` kwarg (default: the task's, on in the Shadow tasks as in the paper) puts the previous
  action in the observation; an imitating student goes without it (``asymdex_ms.dagger``).
- the ``compiled`` kwarg (default: ``$ASYMDEX_COMPILE``, off) runs Eq. 1, the base lead bound, the Shadow wrist
  solve and the relative poses the observation reads from kernels compiled ahead of time (``asymdex_ms.kernels``).
- per-episode tensors are declared once (``episode_buffers``: name -> ``episode.Buffer``): allocated, zeroed at
  reset and saved with the state by the base.
"""

import inspect

import gymnasium as gym
import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import common, sapien_utils
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.registration import REGISTERED_ENVS
from mani_skill.utils.structs.link import Link
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import GPUMemoryConfig, SimConfig

from asymdex_ms import kernels
from asymdex_ms.envs import spaces
from asymdex_ms.envs.building import place_at_rest
from asymdex_ms.envs.episode import InHandStart, InteractionPhase, allocate_buffers, zero_buffers
from asymdex_ms.envs.grasps import load_grasps
from asymdex_ms.envs.randomization import (
    ACTION_NOISE,
    FrictionRandomization,
    add_observation_noise,
    draw_observation_noise,
)
from asymdex_ms.envs.relative_control import (
    compiled_relative_pose,
    compiled_split_relative_command,
    relative_pose,
    split_relative_command,
)
from asymdex_ms.envs.spaces import POSE, ROLES, Component
from asymdex_ms.geometry import se3
from asymdex_ms.geometry.poses import world_pose, world_position
from asymdex_ms.grasp.phase import acquisition_for

# What a base command (world or Eq. 1) moves, the kwarg ``base_targets``: the previous base target ("target", as
# ManiSkill's delta controllers with use_target=True) or the base's current pose ("pose", Eq. 1 as written).
BASE_TARGETS = ("target", "pose")


class BimanualEnv(BaseEnv):
    """Base class; see the module docstring. Subclasses set ``SUPPORTED_ROBOTS`` and the hooks."""

    SUPPORTED_REWARD_MODES = ["normalized_dense", "dense", "sparse", "none"]
    SUPPORTED_ROBOTS = [("shadow_hand_right", "shadow_hand_left")]

    # Eq. 1's alpha when the ``alpha`` kwarg is not given: the dominant hand's share of a relative command
    default_alpha = 0.5
    # Per-step scaling of a [-1, 1] action into target changes.
    finger_action_scale = 0.1  # rad
    base_position_scale = 0.01  # m
    base_rotation_scale = 0.05  # rad
    # How far (m, rad) a base target may lead the real base. Free motion leads by at most 3.0 cm and 0.24 rad
    # (bang-bang actions, every space, BlockInCup-v1, Switch-v1 and two arm tasks); without this bound, a
    # contact-blocked target runs 0.26 m ahead.
    max_base_lead = (0.05, 0.3)
    # What the observation holds besides poses (Shadow tasks: both, as in the paper; the ``obs_previous_action``
    # kwarg sets the second).
    obs_joint_velocities = True
    obs_previous_action = True
    # An object whose centre drops below this height has fallen to the ground.
    fall_height = 0.1
    # Where the cameras (observation and render) stand and look: (eye, target) in the world.
    camera_look_at = ([1.25, 0.35, 1.05], [0.5, 0.15, 0.68])
    # Where the two robots' roots stand (arms); floating hands have their roots at the world origin, so
    # their base joints read directly as world coordinates.
    robot_poses = (sapien.Pose(), sapien.Pose())
    # Where the robots stand while the scene is built, when the GPU sim's initialisation steps it once: apart from
    # each other, the ground and the objects (two floating hands at the origin overlap, and overlaps at that step
    # can overflow PhysX's GPU buffers). ManiSkill moves them to ``robot_poses`` right after; None: ``robot_poses``.
    build_poses = (sapien.Pose(p=[-1.0, 0.5, 1.5]), sapien.Pose(p=[-1.0, -0.5, 1.5]))
    # The GPU sim's contact buffers, sized once for all envs: contact points per env (patches: half as many). At
    # least twice the most that one env of the task makes in a physics step on the CPU sim, under its solution and
    # random actions (``baselines/contacts_per_env.py``), as a power of two: Switch-v1 and TwistLid-v1 make up to
    # 65 and 122, BottleCap-v1 200; tasks with more set their own.
    gpu_contacts_per_env = 1024
    hand_starts: dict  # role -> HandStart (floating hand) or ArmStart (arm): where each hand starts an episode
    grasp_seeds: dict  # role -> GraspSeed for the roles that hold their object at reset (see grasps.py)
    # Appendix C's reward: a1 R_hand_distance + a2 R_progress - a3 |a|^2 + a4 success
    reward_weights: tuple = (1.0, 2.0, 0.005, 10.0)
    progress_bound = 0.0  # the largest R_progress (0 where it is a negative distance)
    randomization_defaults = dict(observation_noise=False, action_noise=False, randomize_friction=False)
    episode_buffers: dict = {}  # name -> episode.Buffer: the (N, ...) tensors a task keeps per episode
    # The tabletop start (start="table"): role -> OnTable for each object a hand must grasp from the table
    # (tasks without it have only the in-hand start), the table top's height and its box.
    table_starts: dict = {}
    table_top = 0.3
    table_center = (0.5, 0.25)
    table_half_size = (0.3, 0.45, 0.05)

    def __init__(
        self,
        *args,
        space: str = "asymdex",
        alpha: float = None,
        observation_noise: bool = None,
        action_noise: bool = None,
        randomize_friction: bool = None,
        start: str = "in_hand",
        phase: str = "interact",
        grasp_roles=None,
        robot_uids=None,
        base_targets: str = "target",
        compiled: bool = None,
        obs_previous_action: bool = None,
        **kwargs,
    ):
        _check_kwargs(type(self), kwargs)
        if robot_uids is not None and _as_tuple(robot_uids) not in [_as_tuple(r) for r in self.SUPPORTED_ROBOTS]:
            raise ValueError(
                f"{type(self).__name__} does not support robot_uids={robot_uids!r}; valid: {self.SUPPORTED_ROBOTS}"
            )
        self.start = start
        self.acquisition = acquisition_for(self, start, phase, grasp_roles)  # None with the in-hand start
        self._start = self.acquisition or InHandStart(self)
        self._buffer_names_checked = False
        self._interaction = InteractionPhase(self)
        self._start_phase = self.acquisition if phase == "grasp" else self._interaction
        self._phase, self._phase_switched_back = self._start_phase, False
        chosen = dict(
            observation_noise=observation_noise, action_noise=action_noise, randomize_friction=randomize_friction
        )
        for name, value in chosen.items():
            setattr(self, name, self.randomization_defaults[name] if value is None else as_bool(name, value))
        if obs_previous_action is not None:
            self.obs_previous_action = as_bool("obs_previous_action", obs_previous_action)
        self._noise_seed, self._noise_generator = None, None
        if kwargs.get("control_mode") not in (None, "pd_joint_pos"):
            raise ValueError(
                f"control_mode {kwargs['control_mode']!r} is not supported; valid: 'pd_joint_pos' (the agents' "
                "joint targets; the env's action is always the flat Box of its `space`)"
            )
        self.space = spaces.get_space(space)
        alpha = self.default_alpha if alpha is None else alpha
        if not 0.0 <= float(alpha) <= 1.0:
            raise ValueError(
                f"alpha must be in [0, 1] (1: only the dominant hand moves, 0: only the facilitating hand), got {alpha}"
            )
        self.alpha = float(alpha)
        if base_targets not in BASE_TARGETS:
            raise ValueError(f"base_targets {base_targets!r} is not known; valid: {list(BASE_TARGETS)}")
        self.base_targets = base_targets
        self.compiled = kernels.wanted(compiled)
        super().__init__(*args, robot_uids=robot_uids or self.SUPPORTED_ROBOTS[0], **kwargs)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (sum(self._action_sizes.values()),), np.float32)
        self._orig_single_action_space = self.agent.single_action_space
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    # ------------------------------------------------------------------ configuration
    @property
    def _default_sim_config(self):
        # 120 Hz physics, 60 Hz control: Bi-DexHands' rates for its Shadow-hand tasks.
        contacts = self.num_envs * self.gpu_contacts_per_env
        return SimConfig(
            sim_freq=120,
            control_freq=60,
            gpu_memory_config=GPUMemoryConfig(
                max_rigid_contact_count=max(2**19, contacts),
                max_rigid_patch_count=max(2**18, contacts // 2),
                found_lost_pairs_capacity=2**26,  # as ManiSkill's in-hand rotation task, for thousands of envs
            ),
        )

    @property
    def _default_sensor_configs(self):
        pose = sapien_utils.look_at(*self.camera_look_at)
        return [CameraConfig("base_camera", pose, 128, 128, np.pi / 2, 0.01, 10)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(*self.camera_look_at)
        return CameraConfig("render_camera", pose, 512, 512, 1.0, 0.01, 10)

    @property
    def control_mode(self) -> str:
        """The agents' control mode as one string (the multi-agent base reports a dict; ManiSkill's tools name
        trajectory files by it)."""
        return "pd_joint_pos"

    # ------------------------------------------------------------------ roles
    @property
    def dominant(self):
        return self.agent.agents[0]

    @property
    def facilitating(self):
        return self.agent.agents[1]

    def _role(self, role: str):
        return self.dominant if role == "dominant" else self.facilitating

    def finger_targets(self, role: str) -> torch.Tensor:
        """A hand's finger joint targets (N, k), in its agent's ``action_joint_names`` order (a copy): what a
        finger action of the interaction phase changes, by ``finger_action_scale`` rad per unit."""
        return self._finger_target[role].clone()

    @property
    def grasp_name(self) -> str:
        """The name of this task's stored grasps (``tasks/grasps/<grasp_name>.json``)."""
        return type(self).__module__.rsplit(".", 1)[-1]

    @property
    def grasp_command(self) -> str:
        """The command that makes this task's stored grasps."""
        env_id = next((env_id for env_id, spec in REGISTERED_ENVS.items() if spec.cls is type(self)), "<its env id>")
        return f"python -m asymdex_ms.envs.grasps --env-id {env_id}"

    # ------------------------------------------------------------------ loading
    def _load_agent(self, options: dict):
        super()._load_agent(options, list(self.build_poses or self.robot_poses))
        for agent, pose in zip(self.agent.agents, self.robot_poses, strict=True):
            agent.robot.initial_pose = Pose.create(pose)  # where ManiSkill puts them once the sim is set up
            agent.compiled = self.compiled
        self._configure_phase()

    def _configure_phase(self):
        """What this phase acts on (named parts of the flat action and their sizes)."""
        self._action_sizes = self._phase.action_sizes()

    def _load_scene(self, options: dict):
        self.ground = build_ground(self.scene)
        self._contact_queries = {}  # the GPU sim's contact queries of this scene (``pairwise_contact_forces``)
        self._allocate_targets()
        self.grasps = load_grasps(self.grasp_name, self.grasp_seeds, self.open_qpos, self.grasp_command)
        # where each start grasp holds its object in the hand base frame, for ``slip``
        self._grasp_place = {r: torch.tensor(g.object_in_base[:3], device=self.device) for r, g in self.grasps.items()}
        self._start.load()
        self._load_objects(options)
        if self.randomize_friction:  # before the GPU sim is set up, which fixes each shape's material
            hands = [link for role in ROLES for link in self._role(role).robot.links]
            self._friction = FrictionRandomization(
                dict(object=self.object_bodies(), hand=hands), self.num_envs, self.device
            )
        self._allocate_buffers()

    def _load_objects(self, options: dict):
        """Build the task's objects and set ``dominant_object`` / ``facilitating_object``."""
        raise NotImplementedError

    # ------------------------------------------------------------------ episodes
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            for role in ROLES:
                start = self.hand_starts[role].sample(len(env_idx))
                root, p, q = self._role(role).root_qpos_for_start(start, env_idx)
                self.place_base(role, env_idx, root, p, q)
                self._unreachable[role][env_idx] = False
                self._blocked[role][env_idx] = False
            self._prev_action[env_idx] = 0.0
            for owner, buffers in self._buffers():
                zero_buffers(owner, buffers, env_idx)
            if self._phase is not self._start_phase:  # a reset after hand_over returns to the start's phase
                self._enter_phase(self._start_phase)
                self._phase_switched_back = True
            self._start.initialize(env_idx)
            if self.randomize_friction:
                self._friction.sample(env_idx, self.noise_generator)
            self._draw_observation_noise(env_idx)

    def start_in_grasps(self, grasps: dict, env_idx: torch.Tensor = None):
        """Put each hand at its base target, in its grasp with its object in the hand, or open
        if its role has no grasp; everything at rest."""
        env_idx = torch.arange(self.num_envs, device=self.device) if env_idx is None else env_idx
        b = len(env_idx)
        with torch.device(self.device):
            for role in ROLES:
                grasp = grasps.get(role)
                p, q = self._base_target[role][0][env_idx], self._base_target[role][1][env_idx]
                qpos = grasp.hand_qpos if grasp else self.open_qpos[role]
                self.set_hand(role, env_idx, qpos, grasp.finger_targets if grasp else {})
                if grasp:
                    obj = torch.tensor(grasp.object_in_base).expand(b, -1)
                    pose = Pose.create_from_pq(*se3.pose_mul(p, q, obj[:, :3], obj[:, 3:]))
                    place_at_rest(getattr(self, f"{role}_object"), pose)
            self._place_contents(env_idx)

    def place_base(self, role: str, env_idx: torch.Tensor, root: torch.Tensor, p: torch.Tensor, q: torch.Tensor):
        """Set a hand's base joint target ``root`` and base pose target (p, q) for the envs ``env_idx``."""
        self._base_joint_target[role][env_idx] = root
        self._base_target[role][0][env_idx], self._base_target[role][1][env_idx] = p, q

    def set_hand(self, role: str, env_idx: torch.Tensor, qpos: dict, targets: dict):
        """Put a hand at its base target with hand joints ``qpos``, at rest, finger targets ``targets`` (0 if
        absent)."""
        agent, b = self._role(role), len(env_idx)
        hand_qpos = torch.tensor([qpos[j] for j in agent.hand_joint_names], device=self.device)
        agent.robot.set_qpos(agent.compose_qpos(self._base_joint_target[role][env_idx], hand_qpos.expand(b, -1)))
        agent.robot.set_qvel(torch.zeros(b, agent.robot.max_dof, device=self.device))
        target = torch.tensor([targets.get(j, 0.0) for j in agent.action_joint_names], device=self.device)
        low, high = self.finger_limits[role]
        self._finger_target[role][env_idx] = torch.maximum(torch.minimum(target, high), low)

    def _place_contents(self, env_idx: torch.Tensor):
        """Put loose contents (e.g. beans in a cup) where they start, once the held objects are placed."""

    def _allocate_targets(self):
        """The persistent targets that actions change (see the module docstring)."""
        n = self.num_envs
        with torch.device(self.device):
            self._base_target = {r: (torch.zeros(n, 3), torch.zeros(n, 4)) for r in ROLES}
            self._base_joint_target = {r: torch.zeros(n, len(self._role(r).root_joint_names)) for r in ROLES}
            self._finger_target = {r: torch.zeros(n, len(self._role(r).action_joint_names)) for r in ROLES}
            self._unreachable = {r: torch.zeros(n, dtype=torch.bool) for r in ROLES}
            self._blocked = {r: torch.zeros(n, dtype=torch.bool) for r in ROLES}
            self._prev_action = torch.zeros(n, sum(self._action_sizes.values()))
        self.finger_limits = {r: self._role(r).finger_target_limits() for r in ROLES}
        self.open_qpos = {r: self._role(r).open_hand_qpos() for r in ROLES}

    def _allocate_buffers(self):
        """The per-episode buffers, once the scene is loaded; their names are checked before the first time."""
        if not self._buffer_names_checked:
            self._check_buffer_names()
            self._buffer_names_checked = True
        for owner, buffers in self._buffers():
            allocate_buffers(owner, buffers, self.num_envs, self.device)

    # ------------------------------------------------------------------ actions
    def _checked_action(self, action) -> torch.Tensor:
        """The action as an (N, D) float tensor on the sim device (detached), or a ValueError that leaves the env
        as it was: a wrong shape, a NaN, or something that is not an array."""
        n, d = self.num_envs, self.single_action_space.shape[0]
        takes = f"({n}, {d})" + (f" or ({d},)" if n == 1 else "")
        where = self._phase.describe()
        try:
            action = (
                action.detach() if torch.is_tensor(action) else torch.as_tensor(np.asarray(action, dtype=np.float32))
            )
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"the action must be an array of shape {takes} ({where}); got {type(action).__name__}: {error}"
            ) from None
        if tuple(action.shape) == (d,) and n == 1:
            action = action.unsqueeze(0)
        if tuple(action.shape) != (n, d):
            raise ValueError(f"action has shape {tuple(action.shape)}; {where} with num_envs={n} takes {takes}")
        self._refuse_nan(action)  # before the copy to the sim device
        return action.to(device=self.device, dtype=torch.float32)

    @staticmethod
    def _refuse_nan(action: torch.Tensor):
        """A ValueError if the action holds a NaN. An action from the host is checked there, without waiting for the
        GPU; one already on the GPU makes the host wait for this one reduction (the GPU check measures its cost)."""
        if torch.isnan(action).any():
            raise ValueError("action contains NaN")

    def _step_action(self, action):
        if action is None:  # ManiSkill's step without action: the drives keep their targets, time goes on
            super()._step_action(None)
            self._prev_action = torch.zeros_like(self._prev_action)
            self._after_step()
            return None
        action = self._checked_action(action).clamp(-1.0, 1.0)
        executed = action  # the policy's action; with action noise, a noisy copy is executed
        if self.action_noise:
            noise = ACTION_NOISE * torch.randn(action.shape, generator=self.noise_generator, device=self.device)
            executed = (action + noise).clamp(-1.0, 1.0)
        parts = spaces.split_action(executed, self._action_sizes)
        for role in ROLES:
            if f"{role}_fingers" in parts:
                low, high = self.finger_limits[role]
                target = self._phase.finger_target(role, parts[f"{role}_fingers"])
                self._finger_target[role] = torch.maximum(torch.minimum(target, high), low)
        self._base_target.update(self._phase.scripted_base_targets())
        commanded = [r for r in ROLES if "relative_base" in parts or f"{r}_base" in parts]
        if self.base_targets == "pose":  # Eq. 1 as written: the command moves the base from where it is
            for role in commanded:
                self._base_target[role] = self.base_pose(role)
        if "relative_base" in parts:
            for role, w in zip(ROLES, self.relative_displacements(parts["relative_base"]), strict=True):
                self._base_target[role] = se3.pose_mul(*w, *self._base_target[role])
        for role in ROLES:
            if f"{role}_base" in parts:
                a = parts[f"{role}_base"]
                p, q = self._base_target[role]
                dq = se3.axis_angle_to_quaternion(self.base_rotation_scale * a[:, 3:])
                self._base_target[role] = (p + self.base_position_scale * a[:, :3], se3.quaternion_multiply(dq, q))
        self._track_base_targets()
        agent_action = {
            uid: self._role(role).controller_action(self._base_joint_target[role], self._finger_target[role])
            for uid, role in zip(self.agent.agents_dict, ROLES, strict=True)
        }
        super()._step_action(agent_action)
        self._prev_action = action
        self._after_step()
        return action

    def relative_displacements(self, rel: torch.Tensor) -> tuple:
        """Eq. 1 for a relative base action (N, 6) from the current state: each hand base's world displacement
        (W_d, W_f), as (p, q); a base target T moves to W T."""
        P_f, xi_d = self._P_f(), self.base_pose("dominant")
        delta_p, delta_rot = self.base_position_scale * rel[:, :3], self.base_rotation_scale * rel[:, 3:]
        if self.compiled:
            alpha = torch.full((len(rel), 1), self.alpha, device=rel.device)
            W_d_p, W_d_q, W_f_p, W_f_q = compiled_split_relative_command(*P_f, *xi_d, delta_p, delta_rot, alpha)
            return (W_d_p, W_d_q), (W_f_p, W_f_q)
        return split_relative_command(P_f, xi_d, delta_p, delta_rot, self.alpha)

    def _track_base_targets(self):
        """Set each hand's base target, pulled back to within ``max_base_lead`` of its base, the root joint targets
        that track it, and where it was blocked or unreachable. Both hands' rows go through one call where they can:
        the bound always, the tracking where both agents track alike (``HandAgent.tracks_like``), since a call
        costs its small tensor ops once whatever its rows."""
        n, agents = self.num_envs, [self._role(role) for role in ROLES]
        rows = (slice(0, n), slice(n, 2 * n))  # the roles' rows, dominant first
        target_p, target_q = (torch.cat(t) for t in zip(*(self._base_target[role] for role in ROLES), strict=True))
        base_p, base_q = (torch.cat(t) for t in zip(*(self.base_pose(role) for role in ROLES), strict=True))
        if self.compiled:
            bound = se3.constant(self.max_base_lead, base_p).expand(len(base_p), 2)  # made on the device once
            p, q, blocked = compiled_bounded_lead(target_p, target_q, base_p, base_q, bound[:, :1], bound[:, 1:])
        else:
            (p, q), blocked = bounded_lead(target_p, target_q, base_p, base_q, *self.max_base_lead)
        if agents[0].tracks_like(agents[1]):
            tracked = agents[0].track_base(torch.cat([self._base_joint_target[role] for role in ROLES]), p, q)
            per_role = [[t[r] for t in tracked] for r in rows]
        else:
            per_role = [
                agent.track_base(self._base_joint_target[role], p[r], q[r])
                for agent, role, r in zip(agents, ROLES, rows, strict=True)
            ]
        for role, r, (root, role_p, role_q, unreachable) in zip(ROLES, rows, per_role, strict=True):
            self._base_joint_target[role], self._base_target[role] = root, (role_p, role_q)
            self._unreachable[role], self._blocked[role] = unreachable, blocked[r]

    def _after_step(self):
        """What follows every control step: the task's buffers, the phase's (the grasp phase's steadiness count),
        and the observation noise of the step's observation."""
        self._after_control_step_state()
        self._phase.after_step()
        self._draw_observation_noise()

    def _after_control_step_state(self):
        """Update a task's per-episode buffers from the simulated state after each control step (here, not in
        ``_after_control_step``, the GPU sim's state has been fetched)."""

    def reset(self, seed=None, options=None):
        if options and "env_idx" in options:
            options = dict(options, env_idx=self._checked_env_idx(options["env_idx"]))
            if self._phase is not self._start_phase and len(options["env_idx"].unique()) < self.num_envs:
                raise ValueError(
                    "a partial reset after hand_over would put every env back in the grasp phase, the others "
                    "mid-episode: hand_over switches all envs at once, so reset all of them"
                )
        if seed is not None:  # seeded resets replay the noise too
            self._noise_seed = int(np.atleast_1d(seed)[0])
            self._noise_generator = None
        obs, info = super().reset(seed=seed, options=options)
        if self._phase_switched_back:  # a reset after hand_over is back in the start's phase
            self.update_obs_space(common.to_cpu_tensor(obs))
            self._phase_switched_back = False
        return obs, info

    def _checked_env_idx(self, env_idx) -> torch.Tensor:
        """A partial reset's env indices as a tensor, or a ValueError before anything is reset."""
        idx = env_idx if torch.is_tensor(env_idx) else torch.as_tensor(np.asarray(env_idx))
        if idx.ndim != 1 or idx.numel() == 0 or idx.is_floating_point() or idx.dtype == torch.bool:
            raise ValueError(
                f"options['env_idx'] must be a non-empty 1-d list of env indices in [0, {self.num_envs}),"
                f" got {env_idx!r}"
            )
        if idx.min() < 0 or idx.max() >= self.num_envs:
            raise ValueError(f"options['env_idx'] holds indices outside [0, {self.num_envs}): {idx.tolist()}")
        return idx.to(device=self.device, dtype=torch.long)

    @property
    def noise_generator(self) -> torch.Generator:
        """The torch generator (on the sim device) of the randomization noise."""
        if self._noise_generator is None:
            self._noise_generator = torch.Generator(device=self.device)
            if self._noise_seed is None:
                self._noise_generator.seed()
            else:
                self._noise_generator.manual_seed(self._noise_seed)
        return self._noise_generator

    def get_rng_state(self) -> dict:
        """The randomization noise generator's seed and state (one for all envs, so not in ``get_state_dict``):
        with ``set_rng_state`` a restored env draws the same noise as the original (``vec_env.snapshot``)."""
        generator = self._noise_generator
        return dict(seed=self._noise_seed, generator=None if generator is None else generator.get_state())

    def set_rng_state(self, state: dict):
        self._noise_seed, self._noise_generator = state["seed"], None
        if state["generator"] is not None:
            self.noise_generator.set_state(state["generator"])

    def get_info(self):
        info = dict(elapsed_steps=self.elapsed_steps.clone(), **self._phase.evaluate())
        # how many of the two hands got a base target they could not reach in the last control step
        info["unreachable_base_targets"] = sum(self._unreachable[role].int() for role in ROLES)
        # and how many had their target pulled back to ``max_base_lead`` ahead of the base (blocked by a contact)
        info["blocked_base_targets"] = sum(self._blocked[role].int() for role in ROLES)
        return info

    def object_bodies(self) -> list:
        """Every dynamic body of the task's objects: the held objects (all links of an articulated one) and
        what a task adds (loose contents). ``randomize_friction`` draws their friction; grasp synthesis
        makes them weightless while the hands close."""
        bodies = []
        for obj in (self.dominant_object, self.facilitating_object):
            bodies += obj.articulation.links if isinstance(obj, Link) else [obj]
        return bodies

    # ------------------------------------------------------------------ poses
    def base_pose(self, role: str):
        """A hand base's world pose (p, q)."""
        return world_pose(self._role(role).base_link)

    def held_object(self, role: str):
        """The object a role holds or manipulates (``dominant_object`` / ``facilitating_object``)."""
        return getattr(self, f"{role}_object")

    def object_in_hand(self, role: str) -> torch.Tensor:
        """(N, 7) pose of a role's object in its hand base frame."""
        return torch.cat(self.relative_pose(*self.base_pose(role), *world_pose(self.held_object(role))), dim=-1)

    def relative_pose(self, frame_p, frame_q, p, q) -> tuple:
        """`relative_control.relative_pose` on this env's control path (compiled or eager)."""
        return (compiled_relative_pose if self.compiled else relative_pose)(frame_p, frame_q, p, q)

    def _P_f(self):
        return world_pose(self.facilitating_object)

    # ------------------------------------------------------------------ observations
    def observation_components(self) -> dict:
        """Every named quantity a space can observe (see spaces.py for the names): name -> ``Component`` (how it
        is computed, its size, its observation noise), so an observation computes only what its space uses."""

        def pose(p, q):
            return torch.cat([p, q], dim=-1)

        def world(role):
            return lambda: pose(*self.base_pose(role))

        def held(role):
            return lambda: pose(*world_pose(self.held_object(role)))

        out = {}
        for role in ROLES:
            agent = self._role(role)
            joints = len(agent.hand_joint_names)
            out[f"{role}_qpos"] = Component(agent.hand_qpos, joints, "joints")
            out[f"{role}_qvel"] = Component(agent.hand_qvel, joints, None)
            out[f"{role}_base"] = Component(world(role), POSE, "hand_pose")
            out[f"{role}_object"] = Component(held(role), POSE, "object_pose")
        d_obj = self.dominant_object
        out["dominant_base_in_P_f"] = Component(
            lambda: pose(*self.relative_pose(*self._P_f(), *self.base_pose("dominant"))), POSE, "hand_pose"
        )
        out["dominant_object_in_P_f"] = Component(
            lambda: pose(*self.relative_pose(*self._P_f(), *world_pose(d_obj))), POSE, "object_pose"
        )
        out["facilitating_object_in_facilitating_base"] = Component(
            lambda: self.object_in_hand("facilitating"), POSE, "object_pose"
        )
        return out

    def _get_obs_agent(self):
        # The spaces choose what each hand shows (asymdex shows none of the facilitating hand), so the named
        # state is all under "extra", in the space's order.
        return dict()

    def _after_reconfigure(self, options: dict):
        super()._after_reconfigure(options)
        self._select_observers()

    def _select_observers(self):
        """The components this phase observes, picked once per scene (and phase) rather than on every step, and
        their observation noise (drawn for every env)."""
        self._observers = self._phase.observers()
        self._observation_noise = {}
        self._draw_observation_noise()

    def _draw_observation_noise(self, env_idx: torch.Tensor = None):
        """Draw the observation noise of the coming observation (all envs, or those reset): once per step, so
        every ``get_obs`` of a state is the same, and a saved state holds it."""
        if not self.observation_noise:
            return
        n = self.num_envs if env_idx is None else len(env_idx)
        for name, component in self._observers.items():
            if component.noise is None:
                continue
            noise = draw_observation_noise(component.noise, n, component.size, self.noise_generator, self.device)
            if env_idx is None:
                self._observation_noise[name] = noise
            else:
                self._observation_noise[name][env_idx] = noise

    def observed(self, name: str) -> torch.Tensor:
        """The observed value of one component this phase observes, with this step's noise if it is on."""
        component = self._observers[name]
        value = component.observe()
        if name in self._observation_noise:
            value = add_observation_noise(component.noise, value, self._observation_noise[name])
        return value

    def _get_obs_extra(self, info: dict):
        obs = {name: self.observed(name) for name in self._observers}
        if self.obs_previous_action and self._phase.observes_previous_action:
            obs["prev_action"] = self._prev_action.clone()
        return obs

    # ------------------------------------------------------------------ state
    def _buffers(self) -> tuple:
        """The per-episode tensors, as (owner, name -> Buffer): the task's and its start's (the acquisition's)."""
        return ((self, self.episode_buffers), (self._start, self._start.episode_buffers))

    def _check_buffer_names(self):
        """A ValueError if an ``episode_buffers`` name would overwrite something: an attribute of its owner (its
        class's or one already set), another buffer, or the env's own state (they share ``state["task"]``)."""
        own_state = {*self._own_task_state(), "observation_noise", "friction"}
        names = [name for _, buffers in self._buffers() for name in buffers]
        clashes = {n for n in names if names.count(n) > 1 or n in own_state}
        clashes |= {n for owner, buffers in self._buffers() for n in buffers if hasattr(owner, n)}
        if clashes:
            raise ValueError(
                f"{type(self).__name__}: episode_buffers {sorted(clashes)} clash with another buffer, an attribute or "
                f"the env's own state ({sorted(own_state)}): rename them"
            )

    def _own_task_state(self) -> dict:
        """The env's own part of ``state["task"]``: the previous action and each hand's targets."""
        return dict(
            prev_action=self._prev_action.clone(),
            **{f"{r}_base_target": torch.cat(self._base_target[r], dim=-1).clone() for r in ROLES},
            **{f"{r}_base_joint_target": self._base_joint_target[r].clone() for r in ROLES},
            **{f"{r}_finger_target": self._finger_target[r].clone() for r in ROLES},
            **{f"{r}_unreachable": _rows(self._unreachable[r]) for r in ROLES},
            **{f"{r}_blocked": _rows(self._blocked[r]) for r in ROLES},
        )

    def get_state_dict(self):
        state = super().get_state_dict()
        state["task"] = dict(
            **self._own_task_state(),
            **{name: _rows(getattr(owner, name)) for owner, buffers in self._buffers() for name in buffers},
        )
        if self._observation_noise:
            state["task"]["observation_noise"] = {
                name: noise.clone() for name, noise in self._observation_noise.items()
            }
        if self.randomize_friction:
            state["task"]["friction"] = self._friction.friction.clone()
        return state

    def set_state_dict(self, state: dict, env_idx: torch.Tensor = None):
        """Restore ``get_state_dict()`` (torch or numpy, as in ManiSkill's trajectory files) for all envs, or for
        ``env_idx`` with one row per index. The whole state is checked against this env (task, space, shapes,
        finite values) before anything is written, so a state that does not fit raises and changes nothing. A state
        without ``task`` (ManiSkill's ``set_state`` of a flat vector rebuilds only the simulation) sets the
        simulation and leaves the targets as they are."""
        if env_idx is not None:
            env_idx = self._checked_env_idx(env_idx)
        state = self._checked_state(state, self.num_envs if env_idx is None else len(env_idx))
        task = state.pop("task", None)
        super().set_state_dict(state, env_idx)
        if task is None:
            return
        idx = slice(None) if env_idx is None else env_idx
        self._prev_action[idx] = task["prev_action"]
        for r in ROLES:
            target = task[f"{r}_base_target"]
            self._base_target[r][0][idx] = target[:, :3]
            self._base_target[r][1][idx] = target[:, 3:]
            self._finger_target[r][idx] = task[f"{r}_finger_target"]
            self._base_joint_target[r][idx] = task[f"{r}_base_joint_target"]
            self._unreachable[r][idx] = task[f"{r}_unreachable"].reshape(-1)
            self._blocked[r][idx] = task[f"{r}_blocked"].reshape(-1)
        for owner, buffers in self._buffers():
            for name in buffers:
                buffer = getattr(owner, name)
                buffer[idx] = task[name].reshape(-1, *buffer.shape[1:])
        for name, noise in self._observation_noise.items():
            noise[idx] = task["observation_noise"][name]
        if self.randomize_friction:
            env_idx = torch.arange(self.num_envs, device=self.device) if env_idx is None else env_idx
            self._friction.apply(env_idx, task["friction"])

    def _checked_state(self, state: dict, rows: int) -> dict:
        """``state`` as torch tensors on the sim device, if it has exactly this env's entries (or only the
        simulation's), each with ``rows`` rows (a single row may come unbatched) of this env's widths and finite
        values; else a ValueError."""
        expected = self.get_state_dict()
        if isinstance(state, dict) and "task" not in state:
            expected = {k: v for k, v in expected.items() if k in ("actors", "articulations")}

        def check(value, reference, path: str):
            if isinstance(reference, dict):
                if not isinstance(value, dict) or set(value) != set(reference):
                    keys = sorted(value) if isinstance(value, dict) else type(value).__name__
                    raise ValueError(
                        f"state{path} does not fit {type(self).__name__} (space {self.space.name!r}): "
                        f"it has {keys}, this env has {sorted(reference)}"
                    )
                return {k: check(value[k], reference[k], f"{path}/{k}") for k in reference}
            t = value.detach() if torch.is_tensor(value) else torch.as_tensor(np.asarray(value))
            t = t.to(self.device)
            shape = (rows, *reference.shape[1:])
            per_env = int(np.prod(shape[1:]))
            if t.numel() == rows * per_env and (rows == 1 or (t.ndim >= 1 and len(t) == rows)):
                t = t.reshape(shape)  # one env's row unbatched, or the same numbers per env laid out as (N,) / (N, k)
            if tuple(t.shape) != shape:
                raise ValueError(
                    f"state{path} has shape {tuple(t.shape)}; {type(self).__name__} (space "
                    f"{self.space.name!r}) takes {shape}"
                )
            if t.is_floating_point() and not torch.isfinite(t).all():
                raise ValueError(f"state{path} holds NaN or infinite values")
            return t.to(reference.dtype)

        return check(state, expected, "")

    # ------------------------------------------------------------------ reward
    def hand_distance_reward(self, info: dict) -> torch.Tensor:
        """R_hand_distance of Appendix C: brings the dominant hand to where it must act."""
        raise NotImplementedError

    def progress_reward(self, info: dict) -> torch.Tensor:
        """R_progress of Appendix C: how far the task has come."""
        raise NotImplementedError

    def compute_dense_reward(self, obs, action, info):
        return self._phase.dense_reward(obs, action, info)

    def compute_normalized_dense_reward(self, obs, action, info):
        return self._phase.normalized_dense_reward(obs, action, info)

    # ------------------------------------------------------------------ phases
    @property
    def phase(self) -> str:
        """The phase this env is in: "interact" (the task) or "grasp" (the acquisition's grasp phase)."""
        return "interact" if self._phase is self._interaction else "grasp"

    def hand_over(self):
        """Switch every env from the grasp phase to the interaction phase, mid-episode: the targets the grasp
        left are kept; the observation (and observation space), the action space, the reward and the evaluation
        become the task's. The next reset returns to the grasp phase. Call it on the unwrapped env (wrappers
        keep the spaces they saw)."""
        if self._phase is self._interaction:
            raise ValueError("hand_over switches from the grasp phase; this env is already in the interaction phase")
        self._enter_phase(self._interaction)
        self.update_obs_space(common.to_cpu_tensor(self.get_obs()))

    def _enter_phase(self, phase):
        self._phase = phase
        self._configure_phase()
        self._select_observers()
        self._prev_action = torch.zeros(self.num_envs, sum(self._action_sizes.values()), device=self.device)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (sum(self._action_sizes.values()),), np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)

    # ------------------------------------------------------------------ helpers for tasks
    def slip(self, role: str) -> torch.Tensor:
        """(N,) how far (m) a role's object has moved in its hand from the place its start grasp holds it."""
        return torch.linalg.norm(self.object_in_hand(role)[:, :3] - self._grasp_place[role], dim=-1)

    def pairwise_contact_forces(self, pairs: list) -> torch.Tensor:
        """(N, P, 3) contact forces (N) between each of P pairs of bodies (actors or links) in the last physics step,
        in one query: ManiSkill's ``scene.get_pairwise_contact_forces`` makes a query a pair on the GPU sim (and
        reads every contact of the scene a pair on the CPU sim)."""
        px = self.scene.px
        if self.scene.gpu_sim_enabled:
            key = tuple((id(a), id(b)) for a, b in pairs)  # not names: the two hands' links share theirs
            if key not in self._contact_queries:  # pair-major: pair k of env i is row k * N + i
                bodies = [body_pair for a, b in pairs for body_pair in zip(a._bodies, b._bodies, strict=True)]
                self._contact_queries[key] = px.gpu_create_contact_pair_impulse_query(bodies)
            query = self._contact_queries[key]
            px.gpu_query_contact_pair_impulses(query)
            impulses = query.cuda_impulses.torch().clone().view(len(pairs), self.num_envs, 3).transpose(0, 1)
        else:
            contacts = px.get_contacts()
            impulses = torch.from_numpy(
                np.stack(
                    [
                        sapien_utils.get_pairwise_contact_impulse(contacts, a._bodies[0].entity, b._bodies[0].entity)
                        for a, b in pairs
                    ]
                ).astype(np.float32)
            )[None]
        return impulses / px.timestep

    def held_object_fell(self) -> torch.Tensor:
        return (world_position(self.dominant_object)[:, 2] < self.fall_height) | (
            world_position(self.facilitating_object)[:, 2] < self.fall_height
        )

    def palm_reward(self, point: torch.Tensor) -> torch.Tensor:
        """exp(-|palm - point|) for the dominant hand: Appendix C's R_hand_distance for the cup tasks."""
        return torch.exp(-torch.linalg.norm(world_position(self.dominant.palm_link) - point, dim=-1))

    def pinch_reward(self, point: torch.Tensor) -> torch.Tensor:
        """(1 - (|index tip - point| + |thumb tip - point|))^3 for the dominant hand: Appendix C's
        R_hand_distance for the tasks where the dominant hand reaches for a part."""
        tips = self.dominant.tip_links
        distance = sum(torch.linalg.norm(world_position(tips[tip]) - point, dim=-1) for tip in ("fftip", "thtip"))
        return (1 - distance) ** 3

    def action_penalty(self, action: torch.Tensor) -> torch.Tensor:
        """|a|^2; a step without action (``step(None)``) costs nothing."""
        if action is None:
            return torch.zeros(self.num_envs, device=self.device)
        return (action**2).sum(dim=-1)


def bounded_lead(p, q, base_p, base_q, max_p: float, max_r: float):
    """A base target (p, q) pulled back to within ``max_p`` (m) and ``max_r`` (rad) of the real base (base_p,
    base_q), and where it was pulled: a base that a contact blocks keeps a target just ahead of it, not one that
    runs away."""
    lead = p - base_p
    distance = lead.norm(dim=-1, keepdim=True)
    turn = se3.rotation_error(q, base_q)  # world rotation vector from the base to the target
    angle = turn.norm(dim=-1, keepdim=True)
    blocked = ((distance > max_p) | (angle > max_r)).squeeze(-1)
    if not se3.maybe_any(blocked):
        return (p, q), blocked
    p = torch.where(distance > max_p, base_p + lead * (max_p / distance.clamp_min(max_p)), p)
    bounded_q = se3.quaternion_multiply(se3.axis_angle_to_quaternion(turn * (max_r / angle.clamp_min(max_r))), base_q)
    return (p, torch.where(angle > max_r, bounded_q, q)), blocked


def _bounded_lead_rows(p, q, base_p, base_q, max_p, max_r):
    (p, q), blocked = bounded_lead(p, q, base_p, base_q, max_p, max_r)
    return p, q, blocked


compiled_bounded_lead = kernels.Kernel(_bounded_lead_rows, "bounded_lead")
"""`bounded_lead` compiled, with the bounds as (N, 1) columns: (p, q, blocked)."""


def _rows(x: torch.Tensor) -> torch.Tensor:
    """A per-env tensor as (N, k) rows, the layout ManiSkill's trajectory tools expect of every state entry."""
    return x.reshape(len(x), -1).clone()


def as_bool(name: str, value) -> bool:
    """A boolean env kwarg from a bool, 0/1, or a string such as "false" (command lines give strings: a plain
    ``bool("False")`` is True); anything else is a ValueError."""
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, (int, np.integer)) and value in (0, 1)):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
        return value.strip().lower() in _TRUE
    raise ValueError(f"{name} must be true or false (a bool, 0/1, or one of {list(_TRUE + _FALSE)}), got {value!r}")


_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def _as_tuple(robot_uids) -> tuple:
    return tuple(robot_uids) if isinstance(robot_uids, (list, tuple)) else (robot_uids,)


def _check_kwargs(cls, kwargs: dict):
    """Unknown env kwargs raise ValueError naming the valid ones (not a TypeError deep in ManiSkill)."""
    valid = set()
    for klass in cls.__mro__:
        if "__init__" in vars(klass):
            valid |= {
                name
                for name, p in inspect.signature(klass.__init__).parameters.items()
                if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and name != "self"
            }
    unknown = sorted(set(kwargs) - valid)
    if unknown:
        raise ValueError(f"{cls.__name__} got unknown kwargs {unknown}; valid kwargs are {sorted(valid)}")
