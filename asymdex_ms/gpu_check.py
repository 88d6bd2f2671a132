"""The GPU-sim check: ``python -m asymdex_ms.gpu_check [--dry-run]`` (``scripts/gpu_check.sh`` runs it on a GPU
machine).

For every task, on ManiSkill's GPU sim (``physx_cuda``):
- 1024 envs stepped for 300 steps, random actions in half the envs and bang-bang (+-1) in the other half, with
  partial resets of a random half of the envs (``env_idx``) every 100 steps; every observation and reward must be
  finite, and after each reset the held objects must stay put (no explosion: a calm first 10 zero-action steps);
- a state-dict round trip, for all envs and for a random half (``env_idx``);
- the drift of env 0 against the CPU sim over 20 steps of the same actions, from the same state (randomization
  off, since the two sims draw their noise from different generators);
- env steps/s at 256, 1024 and 4096 envs, and the PhysX share of the step;
then ``python -m asymdex_ms.ppo`` on BlockInCup-v1 with its GPU defaults for ~60 s, and its steps/s.
Everything goes to ``gpu_check.json`` (and the log to stdout). ``--dry-run`` runs the same code on the CPU sim with
one env and a few steps, to check the plumbing where there is no GPU (the tests do).
"""

import csv
import json
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import torch

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli


@dataclass
class Args:
    dry_run: bool = False
    """run the plumbing on the CPU sim: one env, a few steps (no GPU needed)"""
    tasks: list = field(default_factory=list)
    """the env ids to check (default: every AsymDex task)"""
    out: Path = Path("gpu_check.json")
    """where the results are written"""
    ppo_seconds: float = 60.0
    """how long the PPO run trains"""
    speed_envs: tuple = (256, 1024, 4096)
    """env counts whose steps/s are measured"""


@dataclass(frozen=True)
class Sizes:
    """What one check runs: the real sizes, or the dry run's."""

    backend: str
    envs: int
    steps: int
    reset_every: int
    speed_envs: tuple
    speed_steps: int


def _sizes(args: Args) -> Sizes:
    if args.dry_run:
        return Sizes("physx_cpu", 1, 12, 6, (1,), 5)
    return Sizes("physx_cuda", 1024, 300, 100, tuple(args.speed_envs), 100)


def _make(env_id: str, num_envs: int, backend: str, **kwargs):
    return gym.make(env_id, num_envs=num_envs, sim_backend=backend, obs_mode="state", **kwargs)


def _objects(u) -> list:
    return [u.dominant_object, u.facilitating_object]


def _calm_after_reset(env, env_idx: torch.Tensor) -> dict:
    """After a reset: the held objects' largest move in 10 zero-action steps, and how many fell."""
    u = env.unwrapped
    start = [obj.pose.p[env_idx].clone() for obj in _objects(u)]
    for _ in range(10):
        env.step(torch.zeros(env.action_space.shape, device=u.device))
    moved = max(float((obj.pose.p[env_idx] - p).norm(dim=-1).max()) for obj, p in zip(_objects(u), start))
    return dict(max_object_move_m=moved, fell=int(u.held_object_fell()[env_idx].sum()))


def _actions(env, generator: torch.Generator) -> torch.Tensor:
    """Random actions in the first half of the envs, bang-bang (+-1) in the other half."""
    n, d = env.action_space.shape
    a = torch.rand(n, d, generator=generator) * 2 - 1
    a[n // 2 :] = torch.sign(a[n // 2 :])
    return a.to(env.unwrapped.device)


def _largest_state_difference(a: dict, b: dict, rows=slice(None)) -> float:
    if isinstance(a, dict):
        return max((_largest_state_difference(a[k], b[k], rows) for k in a), default=0.0)
    return float((a[rows].float() - b[rows].float()).abs().max()) if a.numel() else 0.0


def stress(env_id: str, sizes: Sizes, seed: int = 0) -> dict:
    """Steps with partial resets, finite checks, calm resets and state round trips for one task."""
    env = _make(env_id, sizes.envs, sizes.backend)
    u = env.unwrapped
    generator = torch.Generator().manual_seed(seed)
    env.reset(seed=seed)
    everyone = torch.arange(sizes.envs, device=u.device)
    resets = [_calm_after_reset(env, everyone)]
    nonfinite = 0
    for t in range(1, sizes.steps + 1):
        obs, reward, *_ = env.step(_actions(env, generator))
        nonfinite += int((~torch.isfinite(obs)).any(-1).sum() + (~torch.isfinite(reward)).sum())
        if t % sizes.reset_every == 0:
            half = torch.randperm(sizes.envs, generator=generator)[: max(1, sizes.envs // 2)].to(u.device)
            env.reset(options={"env_idx": half})
            resets.append(_calm_after_reset(env, half))
    # the state round trip: all envs, then a random half restored from rows of a saved state
    state, obs = u.get_state_dict(), u.get_obs()
    for _ in range(5):
        env.step(_actions(env, generator))
    u.set_state_dict(state)
    round_trip = float((u.get_obs() - obs).abs().max())
    half = torch.randperm(sizes.envs, generator=generator)[: max(1, sizes.envs // 2)].to(u.device)
    for _ in range(5):
        env.step(_actions(env, generator))
    u.set_state_dict(_rows_of(state, half), env_idx=half)
    partial = float((u.get_obs()[half] - obs[half]).abs().max())
    env.close()
    return dict(
        envs=sizes.envs,
        steps=sizes.steps,
        nonfinite=nonfinite,
        resets=resets,
        max_object_move_after_reset_m=max(r["max_object_move_m"] for r in resets),
        fell_after_reset=sum(r["fell"] for r in resets),
        state_round_trip_max_obs_error=round_trip,
        partial_state_round_trip_max_obs_error=partial,
    )


def _rows_of(state, idx):
    return {k: _rows_of(v, idx) for k, v in state.items()} if isinstance(state, dict) else state[idx]


def drift(env_id: str, sizes: Sizes, steps: int = 20, seed: int = 0) -> dict:
    """Env 0 of the GPU sim against the CPU sim, from the same state with the same actions (randomization off: the
    two sims draw their noise from different generators)."""
    calm = dict(observation_noise=False, action_noise=False, randomize_friction=False)
    gpu, cpu = _make(env_id, sizes.envs, sizes.backend, **calm), _make(env_id, 1, "physx_cpu", **calm)
    gpu.reset(seed=seed)
    cpu.reset(seed=seed)
    cpu.unwrapped.set_state_dict(_rows_of(gpu.unwrapped.get_state_dict(), slice(0, 1)))  # env 0
    device, generator, errors = gpu.unwrapped.device, torch.Generator().manual_seed(seed), []
    for _ in range(steps):
        a = torch.rand(1, gpu.action_space.shape[1], generator=generator) * 2 - 1
        obs_gpu, *_ = gpu.step(a.expand(sizes.envs, -1).to(device))
        obs_cpu, *_ = cpu.step(a)
        errors.append(float((obs_gpu[0].cpu() - obs_cpu[0]).abs().max()))
    gpu.close()
    cpu.close()
    return dict(steps=steps, max_obs_difference_per_step=errors)


def speed(env_id: str, num_envs: int, backend: str, steps: int, seed: int = 0) -> dict:
    """Env steps/s with random actions, and the share of the step inside PhysX."""
    env = _make(env_id, num_envs, backend)
    u = env.unwrapped
    cuda = backend == "physx_cuda"
    physics, step_scene = [0.0], u.scene.step

    def timed_scene_step():
        if cuda:
            torch.cuda.synchronize()
        t = time.perf_counter()
        step_scene()
        if cuda:
            torch.cuda.synchronize()
        physics[0] += time.perf_counter() - t

    u.scene.step = timed_scene_step
    env.reset(seed=seed)
    generator = torch.Generator().manual_seed(seed)
    for _ in range(5):  # warm-up
        env.step(_actions(env, generator))
    physics[0], total = 0.0, 0.0
    for _ in range(steps):
        a = _actions(env, generator)
        if cuda:
            torch.cuda.synchronize()
        t = time.perf_counter()
        env.step(a)
        if cuda:
            torch.cuda.synchronize()
        total += time.perf_counter() - t
    env.close()
    return dict(envs=num_envs, env_steps_per_s=num_envs * steps / total, physx_share=physics[0] / total)


def ppo_run(sizes: Sizes, seconds: float) -> dict:
    """``python -m asymdex_ms.ppo`` on BlockInCup-v1 with its GPU defaults, stopped by SIGTERM ``seconds`` after its
    first update (the dry run trains a few CPU updates to the end)."""
    with tempfile.TemporaryDirectory() as runs:
        cmd = [
            sys.executable,
            "-m",
            "asymdex_ms.ppo",
            "--env-id",
            "BlockInCup-v1",
            "--runs-dir",
            runs,
            "--exp-name",
            "gpu",
        ]
        if sizes.backend == "physx_cpu":
            cmd += ["--sim-backend", "cpu", "--num-envs", "1", "--num-steps", "8", "--total-timesteps", "24"]
        else:
            cmd += ["--sim-backend", "gpu"]
        progress = Path(runs) / "gpu" / "progress.csv"
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if sizes.backend == "physx_cuda":
            deadline = time.perf_counter() + 600
            while proc.poll() is None and not progress.exists() and time.perf_counter() < deadline:
                time.sleep(0.5)
            time.sleep(seconds)
            proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=600)
        rows = list(csv.DictReader(open(progress))) if progress.exists() else []
    per_update = [float(r["steps_per_s"]) for r in rows]
    return dict(
        command=" ".join(cmd[1:]),
        exit_status=proc.returncode,
        updates=len(rows),
        env_steps=int(rows[-1]["global_step"]) if rows else 0,
        env_steps_per_s=len(per_update) / sum(1 / s for s in per_update) if per_update else 0.0,
        last_return=rows[-1]["return"] if rows else None,
        log_tail=out[-2000:],
    )


def main(args: Args) -> dict:
    tasks = args.tasks or cli.asymdex_env_ids()
    unknown = sorted(set(tasks) - set(cli.asymdex_env_ids()))
    if unknown:
        raise cli.UserError(f"--tasks: unknown env ids {unknown}; valid: {cli.asymdex_env_ids()}")
    sizes = _sizes(args)
    if not args.dry_run and not torch.cuda.is_available():
        raise cli.UserError("no CUDA device here: run on a GPU machine, or use --dry-run to check the plumbing")
    cli.check_writable(args.out)
    started = time.perf_counter()
    result = dict(
        dry_run=args.dry_run,
        sizes=sizes.__dict__,
        torch=torch.__version__,
        device=torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu",
        tasks={},
    )
    for env_id in tasks:
        print(f"[gpu_check] {env_id}: {sizes.envs} envs on {sizes.backend}", flush=True)
        row = dict(stress(env_id, sizes), drift=drift(env_id, sizes))
        row["speed"] = [speed(env_id, n, sizes.backend, sizes.speed_steps) for n in sizes.speed_envs]
        result["tasks"][env_id] = row
        print(
            f"[gpu_check] {env_id}: nonfinite {row['nonfinite']}, fell after reset {row['fell_after_reset']}, "
            f"round trip {row['state_round_trip_max_obs_error']:.2e}, drift after 20 steps "
            f"{row['drift']['max_obs_difference_per_step'][-1]:.2e}, steps/s "
            + ", ".join(
                f"{s['envs']}: {s['env_steps_per_s']:.0f} (PhysX {s['physx_share']:.2f})" for s in row["speed"]
            ),
            flush=True,
        )
        args.out.write_text(json.dumps(result, indent=1))  # what is done so far survives a time-out
    result["ppo"] = ppo_run(sizes, args.ppo_seconds)
    print(
        f"[gpu_check] PPO: {result['ppo']['env_steps']} env steps, {result['ppo']['env_steps_per_s']:.0f} env steps/s",
        flush=True,
    )
    result["seconds"] = time.perf_counter() - started
    args.out.write_text(json.dumps(result, indent=1))
    print(f"[gpu_check] wrote {args.out} in {result['seconds']:.0f} s")
    return result


def cli_main(argv=None):
    return cli.run(main, Args, prog="python -m asymdex_ms.gpu_check", description=__doc__, argv=argv)


if __name__ == "__main__":
    cli_main()
