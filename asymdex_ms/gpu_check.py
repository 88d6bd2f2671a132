"""The GPU-sim check: ``python -m asymdex_ms.gpu_check [--dry-run]`` (``scripts/gpu_check.sh`` runs it on a GPU
machine).

A GPU machine is lent for about 15 minutes, its start included, and one command runs at most 10, so the check keeps
to a budget (``--budget-s``, 400 s): it builds as few scenes as it can, none of them renders
(``render_backend="none"``), and a stage that would start past the budget (less what the PPO stage needs) is
skipped and reported, so the JSON is always written. For every task, on ManiSkill's GPU sim (``physx_cuda``):

- stress: one env of 1024 envs (per-episode friction on) stepped for 300 steps, random actions in half the envs
  and bang-bang (+-1) in the other half, with partial resets of a random half (``env_idx``) every 100 steps; every
  observation and reward must be finite, and after each reset the held objects must stay put (a calm first 10
  zero-action steps); then a state-dict round trip, for all envs and for a random half;
- speed, on the same env: env steps/s, the PhysX share of the step, and what the action's NaN test costs (its
  ``.any()`` makes the host wait for the GPU): steps timed with the env's ``_refuse_nan`` and with it made free,
  ``nan_check_cost_share`` = 1 - (steps/s with it) / (steps/s without);
- friction, on the same env: whether per-episode friction takes effect on the GPU sim, whose shapes keep their
  materials once it is set up. Half the envs get friction 0.05 (objects and hands), the other half 2.0, then 20
  zero-action steps with the hands still: the held objects must move (slip, fall) clearly more at 0.05;
- drift: 4 GPU envs against the CPU sim over 20 steps of the same actions from the same state (randomization off,
  since the two sims draw their noise from different generators);
- speed at 4096 envs on BlockInCup-v1 and BlockInCupArm-v1 only (a Shadow-hand task and an arm task), and at the
  PPO stage's 2048 on BlockInCup-v1, for ``ppo_to_env_ratio``, each in an env of its own;

the JSON records each task's ``gpu_memory_config`` (PhysX's buffers, sized per env by the task). What the goals are
measured on runs first: BlockInCup-v1's stages and sizes, then ``python -m asymdex_ms.ppo`` on BlockInCup-v1 with
2048 envs (skipped if the budget cannot leave it the time it needs), then BlockInCupArm-v1, then the other tasks.
The PPO run's log goes to ``gpu_check_ppo.log`` beside the JSON;
once its first update is logged it trains ``--ppo-seconds`` (45) more and is stopped by SIGTERM; a trainer that dies
first is reported at once with its log's tail. PPO's env steps/s over the env-only steps/s at the same size is
``ppo_to_env_ratio``.

Each stage is its own try/except: a failure is recorded (error type, message, traceback's tail) and the check goes
on; the JSON (``gpu_check.json``) is written after every stage, and the exit status is 1 when anything in its
``problems`` list failed. PhysX reports buffer overflows from C++ to the process's output, not to Python:
``scripts/gpu_check.sh`` scans the log for them (and the check prints the PPO log's). ``--dry-run`` runs every
stage on the CPU sim with one env and a few steps (the friction stage runs its two settings one after the other,
from two resets with the same seed), to check the plumbing where there is no GPU (the tests do).
"""

import csv
import gc
import json
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import gymnasium as gym
import torch

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli, kernels
from asymdex_ms.envs.registry import asymdex_env_ids

PPO_TASK = "BlockInCup-v1"
BIG_TASKS = ("BlockInCup-v1", "BlockInCupArm-v1")  # a Shadow-hand task and an arm task
PPO_GPU_ENVS = 2048  # python -m asymdex_ms.ppo's num_envs on the GPU sim (passed explicitly)
PPO_START_S = 120.0  # what the PPO stage is given before its first update: 2048 envs built, one update
FRICTION = dict(low=0.05, high=2.0)  # both groups' (objects', hands') friction coefficients


@dataclass
class Args:
    dry_run: bool = False
    """run the plumbing on the CPU sim: one env, a few steps (no GPU needed)"""
    tasks: list = field(default_factory=list)
    """the env ids to check (default: every AsymDex task)"""
    out: Path = Path("gpu_check.json")
    """where the results are written (the PPO log goes beside it, gpu_check_ppo.log)"""
    ppo: bool = True
    """run the PPO stage"""
    ppo_seconds: float = 45.0
    """how long the PPO run trains after its first update"""
    speed_envs: tuple = (4096,)
    """env counts whose steps/s are measured beyond the stress env's, on BlockInCup-v1 and BlockInCupArm-v1"""
    budget_s: float | None = None
    """the whole check's wall-clock budget (default 400 s; the dry run: none): a stage that would start past it,
    less what the PPO stage needs, is skipped and reported"""


@dataclass(frozen=True)
class Sizes:
    """What one check runs: the real sizes, or the dry run's."""

    backend: str
    envs: int  # the stress env's envs (stress, speed with the NaN test's cost, friction)
    steps: int
    reset_every: int
    speed_steps: int  # steps per timed pass
    drift_envs: int
    drift_steps: int
    friction_steps: int
    big_envs: tuple  # further speed sizes, on BIG_TASKS
    ppo_envs: int
    ppo_first_update_s: float  # how long the PPO stage waits for its first update at most
    ppo_train_s: float  # how long it trains after that
    budget_s: float


def _sizes(args: Args) -> Sizes:
    if args.dry_run:
        budget = 1e9 if args.budget_s is None else args.budget_s  # none (JSON has no infinity)
        return Sizes("physx_cpu", 1, 12, 6, 5, 1, 20, 20, (1,), 1, 600.0, 600.0, budget)
    budget = 400.0 if args.budget_s is None else args.budget_s
    return Sizes(
        "physx_cuda",
        1024,
        300,
        100,
        100,
        4,
        20,
        20,
        tuple(args.speed_envs),
        PPO_GPU_ENVS,
        300.0,
        args.ppo_seconds,
        budget,
    )


def _make(env_id: str, num_envs: int, backend: str, **kwargs):
    return gym.make(env_id, num_envs=num_envs, sim_backend=backend, obs_mode="state", render_backend="none", **kwargs)


def _close(env):
    env.close()
    gc.collect()
    if torch.cuda.is_available():
        torch.cuda.empty_cache()


def _sync(env):
    if env.unwrapped.device.type == "cuda":
        torch.cuda.synchronize()


def _objects(u) -> list:
    return [u.dominant_object, u.facilitating_object]


def _calm_after_reset(env, env_idx: torch.Tensor) -> dict:
    """After a reset: the held objects' largest move in 10 zero-action steps, and how many fell."""
    u = env.unwrapped
    start = [obj.pose.p[env_idx].clone() for obj in _objects(u)]
    for _ in range(10):
        env.step(torch.zeros(env.action_space.shape, device=u.device))
    moved = max(float((obj.pose.p[env_idx] - p).norm(dim=-1).max()) for obj, p in zip(_objects(u), start, strict=True))
    return dict(max_object_move_m=moved, fell=int(u.held_object_fell()[env_idx].sum()))


def _actions(env, generator: torch.Generator) -> torch.Tensor:
    """Random actions in the first half of the envs, bang-bang (+-1) in the other half."""
    n, d = env.action_space.shape
    a = torch.rand(n, d, generator=generator) * 2 - 1
    a[n // 2 :] = torch.sign(a[n // 2 :])
    return a.to(env.unwrapped.device)


def _rows_of(state, idx):
    return {k: _rows_of(v, idx) for k, v in state.items()} if isinstance(state, dict) else state[idx]


# ---------------------------------------------------------------------------------------------------- stages
def stress(env, sizes: Sizes, seed: int = 0) -> dict:
    """Steps with partial resets, finite checks, calm resets and state round trips."""
    u = env.unwrapped
    n = u.num_envs
    generator = torch.Generator().manual_seed(seed)
    env.reset(seed=seed)
    everyone = torch.arange(n, device=u.device)
    resets = [_calm_after_reset(env, everyone)]
    nonfinite = 0
    for t in range(1, sizes.steps + 1):
        obs, reward, *_ = env.step(_actions(env, generator))
        nonfinite += int((~torch.isfinite(obs)).any(-1).sum() + (~torch.isfinite(reward)).sum())
        if t % sizes.reset_every == 0:
            half = torch.randperm(n, generator=generator)[: max(1, n // 2)].to(u.device)
            env.reset(options={"env_idx": half})
            resets.append(_calm_after_reset(env, half))
    # the state round trip: all envs, then a random half restored from rows of a saved state
    state, obs = u.get_state_dict(), u.get_obs()
    for _ in range(5):
        env.step(_actions(env, generator))
    u.set_state_dict(state)
    round_trip = float((u.get_obs() - obs).abs().max())
    half = torch.randperm(n, generator=generator)[: max(1, n // 2)].to(u.device)
    for _ in range(5):
        env.step(_actions(env, generator))
    u.set_state_dict(_rows_of(state, half), env_idx=half)
    partial = float((u.get_obs()[half] - obs[half]).abs().max())
    return dict(
        envs=n,
        steps=sizes.steps,
        nonfinite=nonfinite,
        resets=resets,
        max_object_move_after_reset_m=max(r["max_object_move_m"] for r in resets),
        fell_after_reset=sum(r["fell"] for r in resets),
        state_round_trip_max_obs_error=round_trip,
        partial_state_round_trip_max_obs_error=partial,
    )


def _steps_per_s(env, actions: list) -> float:
    """Env steps/s over these actions, timed as a whole (the host may run ahead of the GPU, as in training)."""
    _sync(env)
    t = time.perf_counter()
    for a in actions:
        env.step(a)
    _sync(env)
    return len(actions) * env.unwrapped.num_envs / (time.perf_counter() - t)


def _physx_share(env, actions: list) -> float:
    """The share of the step inside PhysX (each step and each scene step synchronized to time it)."""
    u = env.unwrapped
    physics, step_scene = [0.0], u.scene.step

    def timed_scene_step():
        _sync(env)
        t = time.perf_counter()
        step_scene()
        _sync(env)
        physics[0] += time.perf_counter() - t

    u.scene.step = timed_scene_step
    try:
        total = 0.0
        for a in actions:
            _sync(env)
            t = time.perf_counter()
            env.step(a)
            _sync(env)
            total += time.perf_counter() - t
    finally:
        del u.scene.step  # the instance attribute: the scene's own method again
    return physics[0] / total


def speed(env, sizes: Sizes, nan_check_cost: bool, seed: int = 0) -> dict:
    """Env steps/s with random actions and the PhysX share of the step; with ``nan_check_cost``, also the steps/s
    with the action's NaN test made free (passes alternate: with, without, with, without)."""
    u = env.unwrapped
    generator = torch.Generator().manual_seed(seed)
    actions = [_actions(env, generator) for _ in range(sizes.speed_steps)]  # made before the clock starts
    env.reset(seed=seed)
    for a in actions[:5]:  # warm-up
        env.step(a)
    out = dict(envs=u.num_envs, steps_per_pass=len(actions))
    if not nan_check_cost:
        out["env_steps_per_s"] = _steps_per_s(env, actions)
    else:
        with_test, without_test = [], []
        for _ in range(2):
            with_test.append(_steps_per_s(env, actions))
            u._refuse_nan = lambda action: None
            try:
                without_test.append(_steps_per_s(env, actions))
            finally:
                del u._refuse_nan  # the instance attribute: the class's method again
        out["env_steps_per_s"] = statistics.fmean(with_test)
        out["env_steps_per_s_without_nan_check"] = statistics.fmean(without_test)
        out["nan_check_cost_share"] = 1 - out["env_steps_per_s"] / out["env_steps_per_s_without_nan_check"]
    out["physx_share"] = _physx_share(env, actions)
    return out


def _group_result(u, moves: torch.Tensor, env_idx: torch.Tensor, mu: float) -> dict:
    fell = u.held_object_fell()[env_idx]
    slip = {role: float(u.slip(role)[env_idx].median()) for role in u.grasps}
    return dict(
        friction=mu,
        envs=len(env_idx),
        median_object_move_m=float(moves.median()),
        max_object_move_m=float(moves.max()),
        fell=int(fell.sum()),
        median_slip_m=slip,
    )


def friction(env, sizes: Sizes, seed: int = 0) -> dict:
    """Whether per-episode friction takes effect: the held objects' move over ``friction_steps`` zero-action steps
    (the hands still: their slip in the hands, or their fall) at friction 0.05 (objects and hands) against 2.0.
    Half the envs each, from one reset; one env (the CPU sim): the two settings one after the other, from two resets
    with the same seed."""
    u = env.unwrapped
    n = u.num_envs
    everyone = torch.arange(n, device=u.device)
    if n >= 2:
        runs = [[("low", everyone[: n // 2]), ("high", everyone[n // 2 :])]]
    else:
        runs = [[("low", everyone)], [("high", everyone)]]
    groups = {}
    for run in runs:
        env.reset(seed=seed)
        for name, idx in run:
            u._friction.apply(idx, torch.full((len(idx), 2), FRICTION[name], device=u.device))
        start = [obj.pose.p.clone() for obj in _objects(u)]
        for _ in range(sizes.friction_steps):
            env.step(torch.zeros(env.action_space.shape, device=u.device))
        moves = torch.stack([(obj.pose.p - p).norm(dim=-1) for obj, p in zip(_objects(u), start, strict=True)]).amax(0)
        for name, idx in run:
            groups[name] = _group_result(u, moves[idx], idx, FRICTION[name])
    low, high = groups["low"]["median_object_move_m"], groups["high"]["median_object_move_m"]
    return dict(
        steps=sizes.friction_steps,
        groups=groups,
        friction_takes_effect=low > max(3 * high, high + 0.003),  # CPU sim, 20 steps: 7.6 mm to 0.43 m, vs < 12 mm
    )


def drift(env_id: str, sizes: Sizes, seed: int = 0) -> dict:
    """Env 0 of the GPU sim against the CPU sim, from the same state with the same actions (randomization off: the
    two sims draw their noise from different generators)."""
    calm = dict(observation_noise=False, action_noise=False, randomize_friction=False)
    gpu = _make(env_id, sizes.drift_envs, sizes.backend, **calm)
    try:
        cpu = _make(env_id, 1, "physx_cpu", **calm)
        try:
            gpu.reset(seed=seed)
            cpu.reset(seed=seed)
            cpu.unwrapped.set_state_dict(_rows_of(gpu.unwrapped.get_state_dict(), slice(0, 1)))  # env 0
            device, generator, errors = gpu.unwrapped.device, torch.Generator().manual_seed(seed), []
            for _ in range(sizes.drift_steps):
                a = torch.rand(1, gpu.action_space.shape[1], generator=generator) * 2 - 1
                obs_gpu, *_ = gpu.step(a.expand(sizes.drift_envs, -1).to(device))
                obs_cpu, *_ = cpu.step(a)
                errors.append(float((obs_gpu[0].cpu() - obs_cpu[0]).abs().max()))
        finally:
            _close(cpu)
    finally:
        _close(gpu)
    return dict(envs=sizes.drift_envs, steps=sizes.drift_steps, max_obs_difference_per_step=errors)


def speed_at(env_id: str, num_envs: int, sizes: Sizes, compiled: bool = False) -> dict:
    """Env steps/s and the PhysX share in an env of its own, on the eager or the compiled control path (with the
    kernels that could not be built and ran eagerly)."""
    env = _make(env_id, num_envs, sizes.backend, compiled=compiled)
    try:
        out = speed(env, sizes, nan_check_cost=False)
        return dict(out, kernels_on_eager=sorted(kernels.fell_back)) if compiled else out
    finally:
        _close(env)


def _rows(progress: Path) -> list:
    if not progress.exists():
        return []
    with open(progress) as f:
        return list(csv.DictReader(f))


def _tail(path: Path, chars: int = 3000) -> str:
    return path.read_text(errors="replace")[-chars:] if path.exists() else ""


def ppo_run(sizes: Sizes, log: Path, seconds_left: float) -> dict:
    """``python -m asymdex_ms.ppo`` on BlockInCup-v1 (its log to ``log``): waits for its first update (or its death,
    or a deadline), lets it train ``ppo_train_s`` more, then stops it by SIGTERM (the dry run's few CPU updates end
    by themselves)."""
    with tempfile.TemporaryDirectory() as runs:
        cmd = [sys.executable, "-m", "asymdex_ms.ppo", "--env-id", PPO_TASK, "--runs-dir", runs, "--exp-name", "gpu"]
        if sizes.backend == "physx_cpu":
            cmd += ["--sim-backend", "cpu", "--num-envs", "1", "--num-steps", "8", "--total-timesteps", "24"]
        else:
            cmd += ["--sim-backend", "gpu", "--num-envs", str(sizes.ppo_envs), "--env-kwargs", "render_backend", "none"]
        progress = Path(runs) / "gpu" / "progress.csv"
        out = dict(command=" ".join(cmd[1:]), log=str(log))
        started = time.perf_counter()
        with open(log, "w") as log_file:
            proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT)
        try:
            deadline = started + max(30.0, min(sizes.ppo_first_update_s, seconds_left - sizes.ppo_train_s))
            while proc.poll() is None and not _rows(progress) and time.perf_counter() < deadline:
                time.sleep(0.5)
            out["seconds_to_first_update"] = time.perf_counter() - started if _rows(progress) else None
            if proc.poll() is not None and not _rows(progress):
                out["died_early"] = True
            elif not _rows(progress):
                out["no_update_by_deadline_s"] = deadline - started
            else:
                stop = time.perf_counter() + sizes.ppo_train_s
                while proc.poll() is None and time.perf_counter() < stop:
                    time.sleep(0.5)
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                out["stopped_by_sigterm"] = True
            try:
                proc.wait(timeout=90)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                out["killed"] = True
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        rows = _rows(progress)
    per_update = [float(r["steps_per_s"]) for r in rows]
    steady = per_update[1:] or per_update  # the first update includes the warm-up
    out.update(
        exit_status=proc.returncode,
        seconds=time.perf_counter() - started,
        updates=len(rows),
        env_steps=int(rows[-1]["global_step"]) if rows else 0,
        first_update_steps_per_s=per_update[0] if per_update else 0.0,
        env_steps_per_s=len(steady) / sum(1 / s for s in steady) if steady else 0.0,
        last_return=rows[-1]["return"] if rows else None,
        overflow_lines=[line for line in log.read_text(errors="replace").splitlines() if "overflow" in line.lower()],
        log_tail=_tail(log),
    )
    return out


# ---------------------------------------------------------------------------------------------------- the run
def _error(error: Exception) -> dict:
    return dict(error=type(error).__name__, message=str(error)[-2000:], traceback=traceback.format_exc()[-3000:])


class Report:
    """The results so far, written after every stage; stages run through ``run``."""

    def __init__(self, path: Path, sizes: Sizes, reserve_s: float, result: dict):
        self.path, self.sizes, self.reserve_s, self.result = path, sizes, reserve_s, result
        self.started = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    def save(self):
        self.result["seconds"] = self.elapsed()
        self.path.write_text(json.dumps(self.result, indent=1))

    def problem(self, text: str):
        self.result["problems"].append(text)
        print(f"[gpu_check] PROBLEM: {text}", flush=True)

    def run(self, row: dict, where: str, name: str, fn, summary, reserve_s: float = None):
        """``row[name] = fn()``, timed; a failure is recorded there instead, and past the budget it is skipped."""
        reserve = self.reserve_s if reserve_s is None else reserve_s
        if self.elapsed() > self.sizes.budget_s - reserve:
            row[name] = dict(skipped=f"time budget: {self.elapsed():.0f} s used of {self.sizes.budget_s:.0f} s")
            self.problem(f"{where} {name}: skipped ({row[name]['skipped']})")
            self.save()
            return None
        t, line = time.perf_counter(), None
        try:
            row[name] = fn()
        except Exception as error:  # recorded; the check goes on
            row[name] = _error(error)
            self.problem(f"{where} {name}: {type(error).__name__}: {' '.join(str(error).split())[:300]}")
        else:
            try:
                line = summary(row[name])
            except Exception as error:  # a summary that fails keeps its measurement
                self.problem(f"{where} {name}: its summary failed: {type(error).__name__}: {error}")
        row.setdefault("stage_seconds", {})[name] = time.perf_counter() - t
        if line is not None:
            print(f"[gpu_check] {where} {name}: {line} ({row['stage_seconds'][name]:.1f} s)", flush=True)
        self.save()
        return row[name]


def _speed_line(s: dict) -> str:
    line = f"{s['envs']} envs: {s['env_steps_per_s']:.0f} env steps/s, PhysX {s['physx_share']:.2f}"
    if "nan_check_cost_share" in s:
        line += f", the NaN test {s['nan_check_cost_share']:+.3f} of the step"
    return line


def _stress_line(s: dict) -> str:
    return (
        f"{s['envs']} envs x {s['steps']} steps: nonfinite {s['nonfinite']}, fell after reset "
        f"{s['fell_after_reset']}, largest move after reset {s['max_object_move_after_reset_m']:.4f} m, round trip "
        f"{s['state_round_trip_max_obs_error']:.2e} (half: {s['partial_state_round_trip_max_obs_error']:.2e})"
    )


def _friction_line(s: dict) -> str:
    g = s["groups"]
    return (
        f"median object move in {s['steps']} still steps: {g['low']['median_object_move_m']:.4f} m at friction "
        f"{g['low']['friction']} against {g['high']['median_object_move_m']:.4f} m at {g['high']['friction']}: "
        + ("takes effect" if s["friction_takes_effect"] else "NO EFFECT")
    )


def _drift_line(s: dict) -> str:
    return f"{s['envs']} envs, obs difference after {s['steps']} steps {s['max_obs_difference_per_step'][-1]:.2e}"


def _task_problems(report: Report, env_id: str, row: dict):
    s, f = row.get("stress", {}), row.get("friction", {})
    if s.get("nonfinite"):
        report.problem(f"{env_id}: {s['nonfinite']} nonfinite observations or rewards")
    if s.get("fell_after_reset"):
        report.problem(f"{env_id}: {s['fell_after_reset']} held objects fell right after a reset")
    for key in ("state_round_trip_max_obs_error", "partial_state_round_trip_max_obs_error"):
        if s.get(key, 0.0) > 1e-4:
            report.problem(f"{env_id}: {key} {s[key]:.2e}")
    if f.get("friction_takes_effect") is False:
        report.problem(f"{env_id}: per-episode friction has no effect on the sim")


def check_task(report: Report, env_id: str, sizes: Sizes) -> dict:
    row = report.result["tasks"][env_id] = {}
    print(f"[gpu_check] {env_id}: {sizes.envs} envs on {sizes.backend}", flush=True)
    made = []

    def stress_stage():
        made.append(_make(env_id, sizes.envs, sizes.backend, randomize_friction=True))
        u = made[0].unwrapped
        row["gpu_memory_config"] = dict(u.sim_config.gpu_memory_config.dict())
        return stress(made[0], sizes)

    try:
        report.run(row, env_id, "stress", stress_stage, _stress_line)
        if made:
            report.run(row, env_id, "speed", lambda: speed(made[0], sizes, nan_check_cost=True), _speed_line)
            report.run(row, env_id, "friction", lambda: friction(made[0], sizes), _friction_line)
    finally:
        if made:
            _close(made[0])
    report.run(row, env_id, "drift", lambda: drift(env_id, sizes), _drift_line)
    _task_problems(report, env_id, row)
    return row


def check_speed_sizes(report: Report, env_id: str, sizes: Sizes, ppo: bool):
    """The further speed sizes, each in an env of its own."""
    row = report.result["tasks"][env_id]
    extra = list(sizes.big_envs) if env_id in BIG_TASKS else []
    if ppo and env_id == PPO_TASK and sizes.ppo_envs not in extra + [sizes.envs]:
        extra.append(sizes.ppo_envs)  # for ppo_to_env_ratio
    for n in extra:
        report.run(row, env_id, f"speed_{n}", lambda n=n: speed_at(env_id, n, sizes), _speed_line)
    if env_id == PPO_TASK:  # the compiled control path at the first size (its first run builds the kernels)
        report.run(row, env_id, "speed_compiled", partial(speed_at, env_id, sizes.envs, sizes, True), _speed_line)


def _env_only_speed(result: dict, num_envs: int) -> float | None:
    """BlockInCup-v1's env-only steps/s at ``num_envs``, if a speed stage measured it."""
    row = result["tasks"].get(PPO_TASK, {})
    for name, s in row.items():
        if name.startswith("speed") and isinstance(s, dict) and s.get("envs") == num_envs and "env_steps_per_s" in s:
            return s["env_steps_per_s"]
    return None


def _ppo_line(p: dict) -> str:
    ratio = p.get("ppo_to_env_ratio")
    return (
        f"exit status {p['exit_status']}, {p['updates']} updates, {p['env_steps']} env steps, "
        f"{p['env_steps_per_s']:.0f} env steps/s" + (f" ({ratio:.2f} of the env alone)" if ratio is not None else "")
    )


def ppo_stage(report: Report, sizes: Sizes, log: Path) -> dict:
    p = ppo_run(sizes, log, sizes.budget_s - report.elapsed())
    env_only = _env_only_speed(report.result, sizes.ppo_envs)
    p["env_only_steps_per_s"] = env_only
    p["ppo_to_env_ratio"] = p["env_steps_per_s"] / env_only if env_only and p["env_steps_per_s"] else None
    for line in p["overflow_lines"]:
        print(f"[gpu_check] PPO log: {line}", flush=True)  # scripts/gpu_check.sh finds them in the check's log
    return p


def _ppo(report: Report, sizes: Sizes, log: Path, needs_s: float):
    """The PPO stage, if the budget leaves it the time it needs; a run that did not train is a problem."""
    p = report.run(report.result, PPO_TASK, "ppo", lambda: ppo_stage(report, sizes, log), _ppo_line, reserve_s=needs_s)
    ran = p and "error" not in p and "skipped" not in p
    if ran and (p.get("died_early") or p["updates"] == 0 or p["exit_status"] not in (0, -signal.SIGTERM, 143)):
        report.problem(f"PPO: exit status {p['exit_status']}, {p['updates']} updates; see {log}")


def main(args: Args) -> dict:
    tasks = args.tasks or asymdex_env_ids()
    unknown = sorted(set(tasks) - set(asymdex_env_ids()))
    if unknown:
        raise cli.UserError(f"--tasks: unknown env ids {unknown}; valid: {asymdex_env_ids()}")
    sizes = _sizes(args)
    if not args.dry_run and not torch.cuda.is_available():
        raise cli.UserError("no CUDA device here: run on a GPU machine, or use --dry-run to check the plumbing")
    cli.check_writable(args.out)
    result = dict(
        dry_run=args.dry_run,
        sizes=asdict(sizes),
        torch=torch.__version__,
        device=torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu",
        problems=[],
        tasks={},
    )
    ppo_needs = args.ppo_seconds + PPO_START_S
    report = Report(args.out, sizes, ppo_needs if args.ppo else 0.0, result)
    report.save()
    # what the goals are measured on first (BlockInCup-v1, its large sizes, PPO; the arm task at 4096), the rest after
    order = [t for t in (PPO_TASK, *BIG_TASKS) if t in tasks]
    order = list(dict.fromkeys(order)) + [t for t in tasks if t not in order]
    for env_id in order:
        checks = dict(
            check_task=lambda env_id=env_id: check_task(report, env_id, sizes),
            check_speed_sizes=lambda env_id=env_id: check_speed_sizes(report, env_id, sizes, args.ppo),
        )
        for name, check in checks.items():
            try:
                check()
            except Exception as error:  # a failure outside the stages: the task's, recorded; the others go on
                result["tasks"].setdefault(env_id, {})[f"{name}_error"] = _error(error)
                report.problem(f"{env_id}: {type(error).__name__}: {' '.join(str(error).split())[:300]}")
                report.save()
        if args.ppo and env_id == order[0]:
            _ppo(report, sizes, args.out.parent / "gpu_check_ppo.log", ppo_needs)
            report.reserve_s = 0.0  # the later stages may use what PPO was kept for
    report.save()
    print(f"[gpu_check] wrote {args.out} in {result['seconds']:.0f} s, {len(result['problems'])} problems", flush=True)
    return result


def cli_main(argv=None):
    result = cli.run(main, Args, prog="python -m asymdex_ms.gpu_check", description=__doc__, argv=argv)
    if result["problems"]:
        raise SystemExit(1)
    return result


if __name__ == "__main__":
    cli_main()
