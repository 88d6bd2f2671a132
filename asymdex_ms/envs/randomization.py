"""Domain randomization of the paper's table (Appendix D): friction per episode, observation and action noise.

- Friction: every parallel env gets its own PhysX material for its objects and one for its hands, assigned
  to their shapes while the scene is loaded (before the GPU sim is set up, after which shapes keep their
  materials); each episode draws both friction coefficients (static = dynamic) from ``FRICTION_RANGE``
  and writes them into those materials. The hands' material replaces their usual high-friction finger
  material (2.0 / 1.5). Rebuilding the scene is never needed.
- Observation noise is added per component kind (see ``OBSERVATION_NOISE`` and ``NOISE_KINDS``), drawn once
  per step; action noise to the policy's action before it is clipped to [-1, 1]. Both draw from a torch
  generator on the sim device, seeded by ``reset(seed=...)``, so seeded episodes replay exactly.
"""

import sapien.physx as physx
import torch

# Which noise each observed component gets (the paper's table): hand joints N(0, 0.2) rad; hand base
# position N(0, 0.02) m and orientation N(0, 0.05) on the quaternion (then normalized); object position
# N(0, 0.02) m. Joint velocities and the previous action are not noised.
OBSERVATION_NOISE = dict(hand_joints=0.2, hand_position=0.02, hand_orientation=0.05, object_position=0.02)
ACTION_NOISE = 0.1
FRICTION_RANGE = (0.5, 1.5)


NOISE_KINDS = ("joints", "hand_pose", "object_pose", "grasp")
"""The observation noise an observation component gets (declared with the component, ``spaces.Component``):
a hand's joints; a hand pose (position and quaternion); an object pose (position only); the grasp phase's
observation (joints, their velocities, the object's pose in the hand: the joints and the object position)."""


def draw_observation_noise(kind: str, n: int, size: int, generator: torch.Generator, device) -> torch.Tensor:
    """(n, size) additive noise for a component of this kind. It is drawn once per step (and at reset), so every
    read of the step's observation sees the same noise, and the state holds it."""
    randn = lambda std, k: std * torch.randn(n, k, generator=generator, device=device)  # noqa: E731
    zeros = lambda k: torch.zeros(n, k, device=device)  # noqa: E731
    if kind == "joints":
        return randn(OBSERVATION_NOISE["hand_joints"], size)
    if kind == "hand_pose":
        return torch.cat(
            [randn(OBSERVATION_NOISE["hand_position"], 3), randn(OBSERVATION_NOISE["hand_orientation"], 4)], -1
        )
    if kind == "object_pose":
        return torch.cat([randn(OBSERVATION_NOISE["object_position"], 3), zeros(4)], -1)
    if kind == "grasp":
        joints = (size - 7) // 2
        hand = [randn(OBSERVATION_NOISE["hand_joints"], joints), zeros(joints)]
        return torch.cat(hand + [randn(OBSERVATION_NOISE["object_position"], 3), zeros(4)], -1)
    raise ValueError(f"unknown observation noise kind {kind!r}; valid: {list(NOISE_KINDS)}")


def add_observation_noise(kind: str, value: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """``value`` plus its drawn ``noise``; a noisy hand quaternion is normalized again."""
    noisy = value + noise
    if kind == "hand_pose":
        noisy = torch.cat([noisy[:, :3], noisy[:, 3:] / noisy[:, 3:].norm(dim=-1, keepdim=True)], dim=-1)
    return noisy


def _components(body):
    """The per-env PhysX bodies of an actor or a link (ManiSkill keeps one per parallel env)."""
    return [
        obj
        if isinstance(obj, physx.PhysxRigidBaseComponent)
        else obj.find_component_by_type(physx.PhysxRigidBaseComponent)
        for obj in body._objs
    ]


class FrictionRandomization:
    """Per-env, per-episode friction of two groups of bodies: the objects and the hands."""

    groups = ("object", "hand")

    def __init__(self, bodies: dict, num_envs: int, device):
        """``bodies``: group -> list of actors/links. Gives each env its own material per group."""
        self.materials = {g: [physx.PhysxMaterial(1.0, 1.0, 0.0) for _ in range(num_envs)] for g in self.groups}
        for group, members in bodies.items():
            for body in members:
                for env, component in enumerate(_components(body)):
                    for shape in component.get_collision_shapes():
                        shape.set_physical_material(self.materials[group][env])
        self.friction = torch.ones(num_envs, len(self.groups), device=device)
        """(N, 2) the friction coefficients in use: objects, hands"""

    def sample(self, env_idx: torch.Tensor, generator: torch.Generator):
        low, high = FRICTION_RANGE
        draw = torch.rand(len(env_idx), len(self.groups), generator=generator, device=self.friction.device)
        self.apply(env_idx, low + (high - low) * draw)

    def apply(self, env_idx: torch.Tensor, mu: torch.Tensor):
        """Set the friction coefficients (len(env_idx), 2) of these envs (a new episode, or a restored state)."""
        self.friction[env_idx] = mu.to(self.friction.device)
        # Materials are host objects, one per env: a reset sets the few that it draws.
        for env, values in zip(env_idx.tolist(), mu.tolist(), strict=True):
            for group, value in zip(self.groups, values, strict=True):
                self.materials[group][env].static_friction = value
                self.materials[group][env].dynamic_friction = value
