"""Where a CPU control step's time goes, and the highest PhysX share ManiSkill's own step leaves room for.

    python baselines/step_breakdown.py --env-ids Switch-v1 TwistLid-v1 --json-out docs/results/speed/step_breakdown.json
    python baselines/step_breakdown.py --env-ids Switch-v1 --compiled     # on the compiled control path

One env, one space (asymdex by default), uniform random actions, as ``python -m asymdex_ms.bench`` steps it. Each
task is stepped twice from the same seed, each time in a fresh env (PhysX keeps contact caches across resets):

- **full**: the env as it is, the step's time split into PhysX (the scene's physics steps), ManiSkill's controllers
  (``agent.set_action``, with our agents' drive-target writes), the base tracking (both hands' ``track_base``),
  Eq. 1 (``relative_displacements``: its pose reads and ``split_relative_command``), the task (evaluation,
  observation extras and reward) and the rest (ManiSkill's step around them, and our action handling).
- **ManiSkill alone**: the same motion with our per-step work made free. Every step hands ManiSkill's
  ``_step_action`` the joint targets the full run gave it at that step, and the evaluation, observation extras and
  reward return cached values (made after the warm-up step). What is left is ManiSkill's step for these robots,
  these controllers and this scene (and our agents' drive-target writes inside its controllers). It resets where
  the full run reset, with that run's generator states. The same targets from the same state give the same
  physics: the run checks that it passes through the very sim states of the full run before each reset and at the
  end (``same_motion``, with the full run's ``resets``).

``ceiling`` = the full run's PhysX time / (that + ManiSkill's own time outside PhysX): the PhysX share of a control
path that cost nothing. ``budget_ms_for_half`` = PhysX - ManiSkill's own time: what the rest of a step (the control
path, observation, reward, evaluation) may cost for a PhysX share of 0.5.
"""

import dataclasses
import json
import time
from dataclasses import dataclass, field

import gymnasium as gym
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.utils import common

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli
from asymdex_ms.bench import timed
from asymdex_ms.envs.registry import asymdex_env_ids
from asymdex_ms.envs.spaces import SPACES

PARTS = ("physics", "controllers", "base_tracking", "eq1", "task")


@dataclass
class Args:
    env_ids: list = field(default_factory=lambda: ["Switch-v1"])
    """AsymDex env ids"""
    space: str = "asymdex"
    """the space to time, of sym, asym, rel, asymdex"""
    steps: int = 300
    """timed control steps per run"""
    seed: int = 0
    """the episode and random-action seed"""
    compiled: bool = False
    """step on the compiled control path (the env's ``compiled`` kwarg)"""
    json_out: str | None = None
    """also write the rows as JSON to this file"""


def _sim_state(env) -> torch.Tensor:
    return common.flatten_state_dict(env.unwrapped.scene.get_sim_state(), use_torch=True).clone()


def _run(env, steps: int, seed: int, timers: dict, replay: dict | None = None) -> dict:
    """Step ``env`` from a seeded reset with seeded random actions; an episode's end resets it (untimed: the timers
    too). Returns the seconds in ``env.step``, what ManiSkill's ``_step_action`` was handed at each step, the steps
    after which it reset, the sim state before each reset and at the end, and the generators' states before each
    reset (ours and torch's global one, which ManiSkill's unseeded resets draw from). With ``replay`` (a full
    run's result), it resets where that run did, with that run's generator states."""
    u = env.unwrapped
    env.reset(seed=seed)
    for name in timers:
        timers[name] = 0.0
    generator = torch.Generator().manual_seed(seed)
    handed, resets, states, rng_states, total = [], [], [], [], 0.0
    set_action = u.agent.set_action
    u.agent.set_action = lambda action: (handed.append(action), set_action(action))[1]
    for i in range(steps):
        action = torch.rand(env.action_space.shape, generator=generator) * 2 - 1
        if replay is not None:
            u.handed_action = replay["handed"][i]
        t = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        total += time.perf_counter() - t
        ended = bool((terminated | truncated).any()) if replay is None else i in replay["resets"]
        if ended and i < steps - 1:
            resets.append(i)
            states.append(_sim_state(env))
            rng_states.append((u.get_rng_state(), torch.get_rng_state()))
            if replay is not None:
                noise, global_torch = replay["rng_states"][len(resets) - 1]
                u.set_rng_state(noise)
                torch.set_rng_state(global_torch)
            before_reset = dict(timers)
            env.reset()
            timers.update(before_reset)
    u.agent.set_action = set_action
    states.append(_sim_state(env))
    return dict(seconds=total, handed=handed, resets=resets, states=states, rng_states=rng_states)


def _maniskill_alone(env) -> dict:
    """Stand-ins that make our per-step work free, set on the env for a whole run: ``_step_action`` hands ManiSkill
    the recorded joint targets (``handed_action``, set before each step; our agents' drive-target writes inside
    ManiSkill's controllers stay), and evaluation, observation extras and reward return what they return when the
    stand-ins are made."""
    u = env.unwrapped
    info, zero = u.get_info(), torch.zeros(u.num_envs, device=u.device)
    extra = u._get_obs_extra(info)
    return dict(
        _step_action=lambda action: (BaseEnv._step_action(u, u.handed_action), action)[1],
        get_info=lambda: dict(info),
        _get_obs_extra=lambda info: extra,
        compute_normalized_dense_reward=lambda obs, action, info: zero,
    )


def _timed_env(env_id: str, space: str, seed: int, timers: dict, compiled: bool):
    """A fresh env with ``timers`` on its parts, reset and stepped once (a warm-up). Each run gets its own: PhysX
    keeps contact caches across resets, so two runs in one env would start from different histories."""
    env = gym.make(env_id, num_envs=1, space=space, sim_backend="cpu", obs_mode="state", compiled=compiled)
    u = env.unwrapped
    u.relative_displacements = timed(u.relative_displacements, timers, "eq1")
    u.scene.step = timed(u.scene.step, timers, "physics")
    u.agent.set_action = timed(u.agent.set_action, timers, "controllers")
    for agent in (u.dominant, u.facilitating):
        agent.track_base = timed(agent.track_base, timers, "base_tracking")
    for name in ("get_info", "_get_obs_extra", "compute_normalized_dense_reward"):
        setattr(u, name, timed(getattr(u, name), timers, "task"))
    env.reset(seed=seed)
    env.step(torch.zeros(env.action_space.shape))
    return env


def breakdown(env_id: str, space: str, steps: int, seed: int, compiled: bool = False) -> dict:
    timers = dict.fromkeys(PARTS, 0.0)
    env = _timed_env(env_id, space, seed, timers, compiled)
    full = _run(env, steps, seed, timers)
    env.close()
    full_ms = {name: spent / steps * 1e3 for name, spent in timers.items()}
    env = _timed_env(env_id, space, seed, timers, compiled)
    vars(env.unwrapped).update(_maniskill_alone(env))
    alone = _run(env, steps, seed, timers, replay=full)
    env.close()
    physics, maniskill = full_ms["physics"], (alone["seconds"] - timers["physics"]) / steps * 1e3
    step_ms = full["seconds"] / steps * 1e3
    return dict(
        env_id=env_id,
        space=space,
        compiled=compiled,
        step_ms=step_ms,
        **{f"{name}_ms": ms for name, ms in full_ms.items()},
        rest_ms=step_ms - sum(full_ms.values()),
        physx_share=physics / step_ms,
        maniskill_alone_step_ms=alone["seconds"] / steps * 1e3,
        maniskill_alone_physics_ms=timers["physics"] / steps * 1e3,
        maniskill_own_ms=maniskill,
        ceiling=physics / (physics + maniskill),
        budget_ms_for_half=physics - maniskill,
        resets=full["resets"],
        same_motion=full["resets"] == alone["resets"]
        and all(torch.equal(a, b) for a, b in zip(full["states"], alone["states"], strict=True)),
    )


def main(args: Args) -> list:
    unknown = [e for e in args.env_ids if e not in asymdex_env_ids()]
    if unknown:
        raise cli.UserError(f"unknown env ids {unknown}; valid: {asymdex_env_ids()}")
    if args.space not in SPACES:
        raise cli.UserError(f"unknown space {args.space!r}; valid: {sorted(SPACES)}")
    if args.steps < 1:
        raise cli.UserError(f"--steps must be at least 1, got {args.steps}")
    if args.json_out:
        cli.check_writable(args.json_out)
    rows = []
    print(
        f"{'env id':<17} {'step':>6} {'PhysX':>6} {'ctrl':>5} {'track':>6} {'Eq. 1':>6} {'task':>5} {'rest':>5}"
        f" {'MS own':>7} {'share':>6} {'ceiling':>8} {'for 0.5':>8} same  (ms per step)"
    )
    for env_id in args.env_ids:
        r = breakdown(env_id, args.space, args.steps, args.seed, args.compiled)
        rows.append(r)
        print(
            f"{env_id:<17} {r['step_ms']:>6.2f} {r['physics_ms']:>6.2f} {r['controllers_ms']:>5.2f}"
            f" {r['base_tracking_ms']:>6.2f} {r['eq1_ms']:>6.2f} {r['task_ms']:>5.2f} {r['rest_ms']:>5.2f}"
            f" {r['maniskill_own_ms']:>7.2f} {r['physx_share']:>6.2f} {r['ceiling']:>8.2f}"
            f" {r['budget_ms_for_half']:>8.2f} {r['same_motion']}",
            flush=True,
        )
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump([dict(r, args=dataclasses.asdict(args)) for r in rows], f, indent=1)
    return rows


if __name__ == "__main__":
    cli.run(main, Args, prog="python baselines/step_breakdown.py", description=__doc__)
