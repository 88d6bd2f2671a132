"""A cheap continuous-control task for trainer tests: steer a point to a goal in the plane.

Deterministic given its seed, and it exposes get_state/set_state/get_obs, so the trainer can
checkpoint it exactly. Workers import it through the env id "toy_env:PointReach-v0".
"""

import os

import gymnasium as gym
import numpy as np


class PointReach(gym.Env):
    observation_space = gym.spaces.Box(-2.0, 2.0, (4,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, nan_reward_after=None, success_radius=0.1):
        """``nan_reward_after``: from this many steps on the reward is NaN (a broken env, for the trainer's tests).
        ``success_radius``: how close to the goal is a success (which ends the episode)."""
        self.nan_reward_after, self.success_radius, self.steps = nan_reward_after, float(success_radius), 0

    @property
    def environ(self) -> dict:
        """The environment variables of the process the env runs in."""
        return dict(os.environ)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, 2)
        self.goal = self.np_random.uniform(-1, 1, 2)
        return self.get_obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.1 * np.clip(action, -1, 1), -2, 2)
        distance = float(np.linalg.norm(self.pos - self.goal))
        success = distance < self.success_radius
        self.steps += 1
        reward = -distance + 5.0 * success
        if self.nan_reward_after is not None and self.steps > self.nan_reward_after:
            reward = float("nan")
        return self.get_obs(), reward, success, False, {"success": success}

    def get_obs(self):
        return np.concatenate([self.pos, self.goal]).astype(np.float32)

    def get_state(self):
        return np.concatenate([self.pos, self.goal])

    def set_state(self, state):
        self.pos, self.goal = np.array(state[:2]), np.array(state[2:])


if "PointReach-v0" not in gym.registry:
    gym.register("PointReach-v0", entry_point=PointReach, max_episode_steps=50)
