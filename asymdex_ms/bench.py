"""Speed benchmark: ``python -m asymdex_ms.bench --env-id BlockInCup-v1``.

For each space, one CPU env is stepped with uniform random actions and timed. Reported per space:
control steps/s, the share of step time spent inside PhysX (the scene's physics step / total
env.step time; 1.0 is the physical limit, everything else is Python: controller,
observations, reward, evaluation, ManiSkill's own step), and the share spent tracking the hand base
targets (both hands' ``track_base``: the arms' IK, the Shadow hands' wrist solve), and the torch operators a step
dispatches outside PhysX (views excluded) plus the kernels its compiled calls run: on the GPU sim each is a kernel
launch. ``--paths eager compiled`` times each space on both control paths (`asymdex_ms.kernels`), one after the
other in this process. Steps after which
an episode ended are followed by a reset, which is not timed. ``--busy N`` times each space again with N
busy-loop processes running beside it, and reports that speed and its ratio to the idle one, and, as the
machine's reference, the same ratio for a plain Python loop (what the scheduler leaves any process there).
"""

import contextlib
import json
import multiprocessing
import time
from dataclasses import dataclass, field

import gymnasium as gym
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli, kernels
from asymdex_ms.envs.spaces import SPACES


@dataclass
class Args:
    env_id: str = "BlockInCup-v1"
    """an AsymDex env id (listed above)"""
    spaces: list = field(default_factory=lambda: list(SPACES))
    """the spaces to time, of sym, asym, rel, asymdex"""
    steps: int = 300
    """timed control steps per space"""
    seed: int = 0
    """the episode and random-action seed"""
    paths: list = field(default_factory=lambda: ["eager"])
    """the control paths to time, of eager, compiled (the env's ``compiled`` kwarg), side by side per space"""
    busy: int = 0
    """also time each space with this many busy-loop processes beside it (as on a machine that trains)"""
    json_out: str | None = None
    """also write the rows as JSON to this file"""


def _busy_loop(seconds: float):
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


@contextlib.contextmanager
def busy_processes(n: int, seconds: float = 3600.0):
    """``n`` processes that keep a core busy each, as env workers and a learner do during training."""
    context = multiprocessing.get_context("spawn")
    procs = [context.Process(target=_busy_loop, args=(seconds,), daemon=True) for _ in range(n)]
    for proc in procs:
        proc.start()
    try:
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.join()


def _loop_rate(seconds: float) -> float:
    """Iterations per second of a plain Python loop."""
    n, end = 0, time.perf_counter() + seconds
    while time.perf_counter() < end:
        n += 1
    return n / seconds


def loop_ratio(busy: int, seconds: float = 2.0) -> float:
    """The speed a plain Python loop keeps beside ``busy`` busy-loop processes, as a ratio to its idle speed: what
    the machine leaves any process (on 2 cores beside 2 such processes, at most 2/3)."""
    idle = _loop_rate(seconds)
    with busy_processes(busy):
        time.sleep(0.5)  # let them start
        return _loop_rate(seconds) / idle


def _time_steps(env, timers: dict, steps: int, generator: torch.Generator) -> tuple:
    """(steps/s, share of each timer) of ``steps`` random-action steps; a reset after an episode ends is not timed."""
    for name in timers:
        timers[name] = 0.0
    total = 0.0
    for _ in range(steps):
        action = torch.rand(env.action_space.shape, generator=generator) * 2 - 1
        t = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        total += time.perf_counter() - t
        if (terminated | truncated).any():
            env.reset()
    return steps / total, {name: spent / total for name, spent in timers.items()}


def timed(function, timers: dict, name: str):
    """``function``, adding the seconds spent in each call to ``timers[name]``."""

    def call(*args, **kwargs):
        t = time.perf_counter()
        result = function(*args, **kwargs)
        timers[name] += time.perf_counter() - t
        return result

    return call


class CountOps(TorchDispatchMode):
    """Counts the torch operators dispatched while active, views excluded (they launch no kernel)."""

    def __init__(self):
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += not func.is_view
        return func(*args, **(kwargs or {}))


def ops_per_step(env, steps: int, generator: torch.Generator) -> float:
    """Mean torch operators per env step outside the scene's physics step, over ``steps`` random-action steps."""
    u, counter = env.unwrapped, CountOps()
    physics = u.scene.step

    def physics_uncounted():
        with torch.utils._python_dispatch._disable_current_modes():
            return physics()

    u.scene.step = physics_uncounted
    launched = kernels.launches
    try:
        for _ in range(steps):
            action = torch.rand(env.action_space.shape, generator=generator) * 2 - 1
            with counter:
                _, _, terminated, truncated, _ = env.step(action)
            if (terminated | truncated).any():
                env.reset()
    finally:
        u.scene.step = physics
    return (counter.count + kernels.launches - launched) / steps


def bench_space(env_id: str, space: str, steps: int, seed: int, busy: int = 0, path: str = "eager") -> dict:
    compiled = path == "compiled"
    env = gym.make(env_id, num_envs=1, space=space, sim_backend="cpu", obs_mode="state", compiled=compiled)
    u = env.unwrapped
    timers = dict(physics=0.0, base_tracking=0.0)
    u.scene.step = timed(u.scene.step, timers, "physics")
    for agent in (u.dominant, u.facilitating):
        agent.track_base = timed(agent.track_base, timers, "base_tracking")
    env.reset(seed=seed)
    generator = torch.Generator().manual_seed(seed)
    env.step(torch.zeros(env.action_space.shape))  # warm-up
    steps_per_s, shares = _time_steps(env, timers, steps, generator)
    row = dict(
        env_id=env_id,
        space=space,
        path=path,
        steps_per_s=steps_per_s,
        physx_share=shares["physics"],
        base_tracking_share=shares["base_tracking"],
        torch_ops_per_step=ops_per_step(env, min(steps, 20), generator),
    )
    if busy:
        with busy_processes(busy):
            time.sleep(0.5)  # let them start
            busy_steps_per_s, _ = _time_steps(env, timers, steps, generator)
        row.update(busy=busy, busy_steps_per_s=busy_steps_per_s, busy_ratio=busy_steps_per_s / steps_per_s)
    env.close()
    return row


def main(args: Args) -> list:
    cli.check_asymdex_env_id(args.env_id)
    unknown = sorted(set(args.spaces) - set(SPACES))
    if unknown or args.steps < 1:
        raise cli.UserError(f"--spaces must be some of {sorted(SPACES)} (got {unknown}) and --steps at least 1")
    if args.json_out:
        cli.check_writable(args.json_out)
    if args.busy < 0:
        raise cli.UserError(f"--busy must be 0 or more, got {args.busy}")
    if not args.paths or set(args.paths) - {"eager", "compiled"}:
        raise cli.UserError(f"--paths must be some of eager, compiled; got {args.paths}")
    rows = [bench_space(args.env_id, s, args.steps, args.seed, args.busy, p) for s in args.spaces for p in args.paths]
    if args.busy:
        reference = loop_ratio(args.busy)
        for row in rows:
            row["busy_loop_ratio"] = reference
    busy = f" {'busy steps/s':>13} {'ratio':>6}" if args.busy else ""
    print(f"{'space':<9} {'path':<9} {'steps/s':>8} {'PhysX share':>12} {'base tracking':>14} {'torch ops':>10}" + busy)
    for r in rows:
        line = f"{r['space']:<9} {r['path']:<9} {r['steps_per_s']:>8.1f} {r['physx_share']:>12.2f}"
        line += f" {r['base_tracking_share']:>14.2f}"
        line += f" {r['torch_ops_per_step']:>10.0f}"
        print(line + (f" {r['busy_steps_per_s']:>13.1f} {r['busy_ratio']:>6.2f}" if args.busy else ""))
    if args.busy:
        print(f"reference: a plain Python loop keeps {reference:.2f} of its idle speed beside the busy processes")
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


def cli_main(argv=None):
    return cli.run(
        main, Args, prog="python -m asymdex_ms.bench", description=f"{__doc__}\n{cli.env_ids_help()}", argv=argv
    )


if __name__ == "__main__":
    cli_main()
