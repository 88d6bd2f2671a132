"""Batched envs for the trainer: ManiSkill's GPU sim in this process, or one CPU env per worker process.

``Envs`` gives both one torch interface. ``step`` auto-resets finished envs and also returns each
finished episode's final observation (to bootstrap episodes that end by the time limit or by success) and
whether it succeeded. ``get_state`` / ``set_state`` capture everything an env needs to continue exactly as
before -- its simulation state, its RNGs and its step counters. What that guarantees: a restored env shows the
same observation, ends its episode at the same step and starts every later episode in the same state as the
original; within the episode the continuation drifts slightly, since PhysX warm-starts contacts from a cache
that no state holds. CPU workers seed their global RNGs from the run seed and their index (ManiSkill's unseeded
auto-resets draw from torch's), so two fresh runs with the same seed are the same.
"""

import copy
import functools
import multiprocessing
import os
import random
import signal
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from mani_skill.envs.utils.randomization.batched_rng import BatchedRNG

import asymdex_ms
from asymdex_ms import cli

# What a restored env also needs to continue exactly as the original: its RNGs (auto-resets draw
# episode seeds from them) and step counters (ManiSkill's and gymnasium's TimeLimit).
_ENV_BOOKKEEPING = (
    "_main_rng",
    "_batched_main_rng",
    "_episode_rng",
    "_batched_episode_rng",
    "_episode_seed",
    "_elapsed_steps",
    "_np_random",
)


def _time_limits(env):
    while env is not None:
        if isinstance(env, gym.wrappers.TimeLimit):
            yield env
        env = getattr(env, "env", None)


def is_maniskill(env_id: str) -> bool:
    """Whether ``env_id`` is a ManiSkill env (ours or ManiSkill's), not a plain gymnasium one."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    return env_id in REGISTERED_ENVS


def _freeze(value):
    """``value`` as tensors and plain Python values, which a checkpoint loads with ``torch.load(weights_only=True)``:
    numpy's RNGs as their states, numpy arrays as tensors, ManiSkill's BatchedRNG as its RNGs (it proxies every
    attribute to them, so it can be neither copied nor pickled as it is)."""
    if isinstance(value, BatchedRNG):
        return dict(numpy="BatchedRNG", rngs=[_freeze(rng) for rng in value.rngs])
    if isinstance(value, np.random.RandomState):
        name, keys, pos, has_gauss, cached = value.get_state()
        return dict(numpy="RandomState", state=[name, torch.from_numpy(keys.copy()), pos, has_gauss, cached])
    if isinstance(value, np.random.Generator):
        return dict(numpy="Generator", state=_freeze(value.bit_generator.state))
    if isinstance(value, np.ndarray):
        return dict(numpy="ndarray", data=torch.from_numpy(value.copy()))
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _freeze(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_freeze(v) for v in value)
    return value.clone() if torch.is_tensor(value) else copy.deepcopy(value)


def _thaw(value):
    kind = value.get("numpy") if isinstance(value, dict) else None
    if kind == "BatchedRNG":
        return BatchedRNG.from_rngs([_thaw(rng) for rng in value["rngs"]])
    if kind == "RandomState":
        name, keys, pos, has_gauss, cached = value["state"]
        rng = np.random.RandomState()
        rng.set_state((name, keys.numpy().copy(), pos, has_gauss, cached))
        return rng
    if kind == "Generator":
        generator = np.random.Generator(getattr(np.random, value["state"]["bit_generator"])())
        generator.bit_generator.state = _thaw(value["state"])
        return generator
    if kind == "ndarray":
        return value["data"].numpy().copy()
    if isinstance(value, dict):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_thaw(v) for v in value)
    return value.clone() if torch.is_tensor(value) else copy.deepcopy(value)


def snapshot(env, with_torch_rng: bool) -> dict | None:
    """Everything needed to continue an env exactly; None if the env cannot expose its state."""
    base = env.unwrapped
    if hasattr(base, "get_state_dict"):
        sim = base.get_state_dict()
    elif hasattr(base, "get_state") and hasattr(base, "set_state"):
        sim = base.get_state()
    else:
        return None
    return dict(
        sim=_freeze(sim),
        bookkeeping={a: _freeze(getattr(base, a)) for a in _ENV_BOOKKEEPING if getattr(base, a, None) is not None},
        env_rng=base.get_rng_state() if hasattr(base, "get_rng_state") else None,
        time_limits=[w._elapsed_steps for w in _time_limits(env)],
        torch_rng=torch.get_rng_state() if with_torch_rng else None,
    )


def _onto(value, device):
    """``value`` with its tensors on ``device`` (None: as they are): checkpoints load onto the CPU, and a GPU env's
    step counter must be back on the GPU, where ManiSkill combines it with the step's terminations."""
    if device is None or not torch.is_tensor(value):
        return value
    return value.to(device)


def restore(env, state: dict):
    base = env.unwrapped
    (base.set_state_dict if hasattr(base, "set_state_dict") else base.set_state)(_thaw(state["sim"]))
    device = getattr(base, "device", None)
    for name, value in state["bookkeeping"].items():
        setattr(base, name, _onto(_thaw(value), device))
    if state.get("env_rng") is not None:
        base.set_rng_state(state["env_rng"])
    for wrapper, steps in zip(_time_limits(env), state["time_limits"], strict=True):
        wrapper._elapsed_steps = steps
    if state["torch_rng"] is not None:
        torch.set_rng_state(state["torch_rng"])
    return base.get_obs()


def _package_path() -> str:
    """Where this process imported asymdex_ms from."""
    return str(Path(asymdex_ms.__file__).resolve())


class _CPUEnv(gym.Wrapper):
    """One CPU env in a worker process: numpy in and out, and a settable ``env_state`` (see snapshot)."""

    def __init__(self, env_id: str, kwargs: dict, seed: int, index: int, trainer: dict):
        # gymnasium also builds the first env in the trainer (to read its spaces): only a worker process takes the
        # trainer's environment variables, ignores the stop signals (the trainer's to handle: it stops the
        # workers), runs one thread and reseeds
        if multiprocessing.parent_process() is not None:
            # forked from the forkserver, a worker has the server's environment and the package it imported
            os.environ.clear()
            os.environ.update(trainer["environ"])
            if _package_path() != trainer["package"]:
                raise RuntimeError(
                    f"the env workers import asymdex_ms from {asymdex_ms.__file__}, the trainer from "
                    f"{trainer['package']}: install the package you run (pip install -e .)"
                )
            for s in cli.STOP_SIGNALS:
                signal.signal(s, signal.SIG_IGN)
            torch.set_num_threads(1)  # one env per worker: a thread pool only adds contention (see cli.run)
            worker_seed = int(np.random.SeedSequence([seed, index]).generate_state(1)[0])
            random.seed(worker_seed)
            np.random.seed(worker_seed)
            torch.manual_seed(worker_seed)
        env = gym.make(env_id, **kwargs)
        if hasattr(env.unwrapped, "get_state_dict"):
            from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

            env = CPUGymWrapper(env)
        super().__init__(env)
        self.restored_obs = None

    @property
    def env_state(self):
        return snapshot(self.env, with_torch_rng=True)  # the worker's own torch RNG drives ManiSkill resets

    @env_state.setter
    def env_state(self, state):
        self.restored_obs = np.asarray(torch.as_tensor(restore(self.env, state))).reshape(-1)

    def base_attr(self, name: str):
        """An attribute of the unwrapped env (None if it has none), e.g. the ``alpha`` it uses."""
        return getattr(self.env.unwrapped, name, None)


def _worker_start_method() -> str:
    """How CPU env workers start. On Linux "forkserver": a server process imports the package once, and each worker
    is forked from it, ready in ~0.1 s instead of a fresh ~6 s import of torch and ManiSkill (measured:
    docs/results/speed.md). Elsewhere "spawn": on macOS a fork after
    torch and the Metal/Vulkan libraries are loaded is unsafe. Never a fork of the trainer itself: a child would
    inherit its SAPIEN/Vulkan state and can hang. The preload list is the process's: it replaces one set before,
    and once the server runs it has no effect."""
    if not sys.platform.startswith("linux"):
        return "spawn"
    multiprocessing.set_forkserver_preload(["asymdex_ms", "asymdex_ms.vec_env"])
    return "forkserver"


class Envs:
    """A batch of envs with one torch interface for the GPU sim and CPU worker processes.

    ``step`` auto-resets finished envs and also returns the final observation of each finished
    episode (for bootstrapping episodes that end by the time limit or by success) and whether it was a success.
    """

    def __init__(self, env_id: str, kwargs: dict, num_envs: int, gpu: bool, seed: int = 0):
        self.gpu = gpu
        if gpu:
            from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

            env = gym.make(env_id, num_envs=num_envs, sim_backend="physx_cuda", **kwargs)
            self.envs = ManiSkillVectorEnv(env, num_envs, auto_reset=True, ignore_terminations=False)
            self.device = self.envs.device
        else:
            if is_maniskill(env_id):
                kwargs = dict(kwargs, sim_backend="cpu")
            trainer = dict(environ=dict(os.environ), package=_package_path())
            fns = [functools.partial(_CPUEnv, env_id, kwargs, seed, i, trainer) for i in range(num_envs)]
            self.envs = gym.vector.AsyncVectorEnv(
                fns, context=_worker_start_method(), autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
            )
            self.device = torch.device("cpu")
        self.num_envs = num_envs
        self.obs_dim = int(np.prod(self.envs.single_observation_space.shape))
        self.act_dim = int(np.prod(self.envs.single_action_space.shape))

    def _t(self, x, dtype=torch.float32):
        return torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x, dtype=dtype, device=self.device)

    def reset(self, seed: int):
        obs, _ = self.envs.reset(seed=seed)
        return self._t(obs).view(self.num_envs, -1)

    def step(self, action: torch.Tensor):
        a = action if self.gpu else action.cpu().numpy()
        obs, reward, terminated, truncated, info = self.envs.step(a)
        obs, reward = self._t(obs).view(self.num_envs, -1), self._t(reward).view(-1)
        terminated, truncated = self._t(terminated, torch.bool), self._t(truncated, torch.bool)
        done = terminated | truncated
        final_obs, success = obs.clone(), torch.zeros_like(done)
        if done.any():
            if self.gpu:
                final_obs[done] = info["final_observation"][done]
                final_info = info["final_info"]
                if "success" in final_info:
                    success = final_info["success"].to(torch.bool) & done
            else:
                for i in np.flatnonzero(done.numpy()):
                    final_obs[i] = self._t(info["final_obs"][i]).view(-1)
                    success[i] = bool(info["final_info"].get("success", np.zeros(self.num_envs))[i])
        return obs, reward, terminated, truncated, done, final_obs, success

    def base_attr(self, name: str):
        """An attribute of the (first) unwrapped env, None if it has none."""
        if self.gpu:
            return getattr(self.envs.base_env, name, None)
        return self.envs.call("base_attr", name)[0]

    def get_state(self):
        """The envs' states (None if they cannot expose them); the trainer saves it with a checkpoint."""
        if self.gpu:
            return snapshot(self.envs.base_env, with_torch_rng=False)
        states = self.envs.get_attr("env_state")
        return None if any(s is None for s in states) else list(states)

    def set_state(self, state) -> torch.Tensor:
        """Restore ``get_state``'s result and return the current observation."""
        if self.gpu:
            return self._t(restore(self.envs.base_env, state)).view(self.num_envs, -1)
        self.envs.set_attr("env_state", list(state))
        return self._t(np.stack(self.envs.get_attr("restored_obs"))).view(self.num_envs, -1)

    def close(self, terminate: bool = False):
        """``terminate``: stop CPU workers without waiting for a pending step. A Ctrl-C can land while the
        results are being read, and waiting for them again would then hang. The workers ignore SIGINT and SIGTERM
        (the trainer handles them), so they are killed."""
        if self.gpu:
            self.envs.close()
            return
        if terminate:
            for process in self.envs.processes:
                process.kill()
        self.envs.close(terminate=terminate)
