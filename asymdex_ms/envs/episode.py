"""What ``BimanualEnv`` delegates an episode to: where it starts, which phase it is in, and the per-episode tensors.

- a *start* puts the hands and objects where an episode begins: ``InHandStart`` (the objects in their grasps, every
  task) or the tabletop start of the acquisition phase (``asymdex_ms/grasp/phase.py``). It has ``episode_buffers``,
  ``load()`` (while the scene loads) and ``initialize(env_idx)`` (at each reset, after the bases are placed).
- a *phase* is what the env observes, acts on, rewards and evaluates: ``InteractionPhase`` (the task in its space)
  or the grasp phase (``asymdex_ms/grasp/phase.py``); ``BimanualEnv.hand_over`` switches from one to the other
  mid-episode. It has the methods of ``InteractionPhase``.
- ``Buffer``: a per-episode (N, ...) tensor, declared once by name (``episode_buffers``): allocated with the scene,
  zeroed for the envs a reset starts, saved and restored with the state.
"""

from dataclasses import dataclass

import torch

from asymdex_ms.envs import spaces
from asymdex_ms.geometry import se3


@dataclass(frozen=True)
class Buffer:
    """A per-episode tensor: its shape per env and its dtype."""

    shape: tuple = ()
    dtype: torch.dtype = torch.float32


def allocate_buffers(owner, buffers: dict, n: int, device):
    """Set each declared buffer (name -> Buffer) on ``owner`` as zeros of shape (n, *shape)."""
    for name, buffer in buffers.items():
        setattr(owner, name, torch.zeros(n, *buffer.shape, dtype=buffer.dtype, device=device))


def zero_buffers(owner, buffers: dict, env_idx: torch.Tensor):
    for name in buffers:
        getattr(owner, name)[env_idx] = 0


class InHandStart:
    """Every task's start: each object in its hand's stored grasp (a hand without one open), at rest."""

    episode_buffers: dict = {}

    def __init__(self, env):
        self.env = env

    def load(self):
        pass

    def initialize(self, env_idx: torch.Tensor):
        self.env.start_in_grasps(self.env.grasps, env_idx)


class InteractionPhase:
    """The task itself: its space's observation and action, Appendix C's reward and the task's evaluation."""

    observes_previous_action = True

    def __init__(self, env):
        self.env = env

    def describe(self) -> str:
        return f"space {self.env.space.name!r}"

    def observers(self) -> dict:
        """The components observed (name -> ``spaces.Component``), in the space's order."""
        env, components = self.env, self.env.observation_components()
        return {n: components[n] for n in env.space.observation if env.obs_joint_velocities or not n.endswith("_qvel")}

    def action_sizes(self) -> dict:
        env = self.env
        return spaces.action_sizes(
            env.space, len(env.dominant.action_joint_names), len(env.facilitating.action_joint_names)
        )

    def finger_target(self, role: str, action: torch.Tensor) -> torch.Tensor:
        """A finger action changes the targets by ``finger_action_scale`` rad per unit (clamped to the limits by the
        env)."""
        return self.env.finger_targets(role) + self.env.finger_action_scale * action

    def scripted_base_targets(self) -> dict:
        """Base targets a script sets this step (role -> (p, q)) before the action's base commands: none here."""
        return {}

    def after_step(self):
        pass

    def evaluate(self) -> dict:
        return self.env.evaluate()

    def dense_reward(self, obs, action, info) -> torch.Tensor:
        """Appendix C: a1 R_hand_distance + a2 R_progress - a3 |a|^2 + a4 success."""
        env = self.env
        a1, a2, a3, a4 = env.reward_weights
        return (
            a1 * env.hand_distance_reward(info)
            + a2 * env.progress_reward(info)
            - a3 * env.action_penalty(action)
            + a4 * info["success"].float()
        )

    def normalized_dense_reward(self, obs, action, info) -> torch.Tensor:
        a1, a2, _, a4 = self.env.reward_weights
        return self.dense_reward(obs, action, info) / (a1 + a2 * self.env.progress_bound + a4)


@dataclass(frozen=True)
class HandStart:
    """Where a hand base starts: position ~ U(low, high), orientation ``q`` rotated about the
    forearm axis (the base's z) by ~ U(-roll, roll), as in the paper's sampling procedure."""

    low: tuple
    high: tuple
    q: torch.Tensor
    roll: float = 0.0

    def sample(self, b: int):
        low, high = torch.tensor(self.low), torch.tensor(self.high)
        p = low + (high - low) * torch.rand(b, 3)
        angle = (torch.rand(b, 1) * 2 - 1) * self.roll
        about_forearm = se3.axis_angle_to_quaternion(angle * torch.tensor([0.0, 0.0, 1.0]))
        return p, se3.quaternion_multiply(self.q.to(p).expand(b, -1), about_forearm)

    def nominal(self):
        """The middle of the range, not rolled: (p (1, 3), q (1, 4))."""
        return (torch.tensor(self.low) + torch.tensor(self.high))[None] / 2, self.q[None].clone()


@dataclass(frozen=True)
class ArmStart:
    """Where an arm-carried hand starts: the arm's joint angles ``q`` plus ~ U(low, high) per joint, as in
    the paper's sampling procedure for the arm tasks (Appendix D); the hand base pose follows from them."""

    q: tuple
    low: tuple = (0.0,) * 7
    high: tuple = (0.0,) * 7

    def sample(self, b: int) -> torch.Tensor:
        low, high = torch.tensor(self.low), torch.tensor(self.high)
        return torch.tensor(self.q) + low + (high - low) * torch.rand(b, len(self.q))

    def nominal(self) -> torch.Tensor:
        return torch.tensor(self.q)[None]
