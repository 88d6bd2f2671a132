"""PPO for the AsymDex spaces: ``python -m asymdex_ms.ppo --env-id BlockInCup-v1 --space asymdex``.

One readable file in the CleanRL / ManiSkill-PPO-baseline style: arguments -> envs -> agent ->
rollout -> GAE -> clipped update, top to bottom. The paper's settings (Appendix A) are the defaults:
separate actor (256, 256, 128) and critic (512, 512, 512) MLPs with ELU, gamma 0.98, lambda 0.95,
clip 0.2, minibatch 8092, and a learning rate adapted to keep the policy's KL near 0.016
(rl_games / Bi-DexHands). Observations are normalized with running statistics; the log-std is a
state-independent parameter.

The same code runs ManiSkill's GPU sim (thousands of envs in one process) or, without a GPU, N CPU
envs in N worker processes. A run lives in ``runs/<exp-name>/``: ``config.json`` (the values the run
uses), ``progress.csv``, TensorBoard events, ``checkpoints/`` and ``videos/``. Checkpoints are written
atomically: ``latest.pt`` every ``--checkpoint-freq`` updates and when the run stops (finished, Ctrl-C or
SIGTERM; never after an error, so a failed update cannot overwrite the last good one), and the last
``--keep-checkpoints`` periodic ones as ``update_<n>.pt``. One trainer at a time holds a run dir.

    python -m asymdex_ms.ppo --env-id BlockInCup-v1                     # train
    python -m asymdex_ms.ppo --resume runs/BlockInCup-v1__asymdex__1    # continue a run
    python -m asymdex_ms.ppo --evaluate --checkpoint runs/.../checkpoints/latest.pt
"""

import ast
import importlib.util
import json
import os
import pickle
import random
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
from tqdm import tqdm

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli, rundir, vec_env
from asymdex_ms.cli import UserError
from asymdex_ms.vec_env import Envs, is_maniskill

DEFAULT_TIMESTEPS = 10_000_000


@dataclass
class Args:
    env_id: str = "BlockInCup-v1"
    """any registered env id: an AsymDex one (listed above), a ManiSkill one, or a gymnasium one"""
    space: Literal["sym", "asym", "rel", "asymdex"] = "asymdex"
    """the paper's observation/action space (AsymDex envs only)"""
    alpha: float | None = None
    """Eq. 1's share of the dominant hand in [0, 1] (AsymDex envs only; default: the env's)"""
    exp_name: str | None = None
    """run name; default <env-id>__<space>__<seed>"""
    runs_dir: str = "runs"
    """where run dirs are made"""
    seed: int = 1
    """seeds the agent, the envs (worker i of a CPU run: from the seed and i) and the evaluation episodes"""
    torch_deterministic: bool = True
    """cuDNN's deterministic mode"""
    sim_backend: Literal["auto", "cpu", "gpu"] = "auto"
    """auto: ManiSkill's GPU sim if CUDA is available, else CPU envs in worker processes"""
    num_envs: int | None = None
    """parallel envs; default: 2048 on the GPU sim, the number of CPU cores on the CPU"""
    total_timesteps: int | None = None
    """env steps to train for (whole batches of num_envs x num_steps); default 10M (on --resume: the saved run's)"""
    num_steps: int | None = None
    """rollout length per env per update; default 32 on the GPU sim, 128 on the CPU (docs/results/learning.md)"""
    learning_rate: float = 5e-4
    """the initial learning rate (then adapted, see --desired-kl)"""
    desired_kl: float = 0.016
    """adaptive learning rate: /1.5 when KL > 2x this, x1.5 when KL < this/2 (0 disables)"""
    gamma: float = 0.98
    """discount factor"""
    bootstrap_success: bool = True
    """a success that ends an episode is bootstrapped from its final state's value, as a time limit is (ManiSkill's
    PPO bootstraps every end), so that succeeding never forfeits the shaped reward it would have kept earning; a
    failure (e.g. a dropped object) stays a dead end. False: every termination is a dead end"""
    gae_lambda: float = 0.95
    """GAE's lambda"""
    minibatch_size: int = 8092
    """clamped to the batch size (num_envs * num_steps) when larger"""
    update_epochs: int = 5
    """passes over each batch"""
    clip_coef: float = 0.2
    """PPO's clipping of the probability ratio"""
    ent_coef: float = 0.0
    """weight of the entropy bonus"""
    vf_coef: float = 1.0
    """weight of the value loss"""
    max_grad_norm: float = 1.0
    """gradient norm clipping"""
    init_log_std: float = -0.5
    """initial log standard deviation of the Gaussian policy"""
    actor_hidden: tuple = (256, 256, 128)
    """hidden layer sizes of the actor MLP"""
    critic_hidden: tuple = (512, 512, 512)
    """hidden layer sizes of the critic MLP"""
    checkpoint_freq: int = 20
    """write checkpoints/latest.pt (and a periodic copy) every this many updates; also when the run stops"""
    keep_checkpoints: int = 3
    """periodic checkpoints kept as checkpoints/update_<n>.pt besides latest.pt (0: none)"""
    eval_freq: int = 0
    """evaluate the deterministic policy every this many updates (0: never), on --num-eval-episodes episodes in one
    CPU env: logged as eval/success_rate and eval/return (and to eval.csv), the best kept as checkpoints/best.pt"""
    capture_video: bool = False
    """record the first episode of each evaluation: <run>/videos/update_<n>.mp4 while training (with --eval-freq),
    <run>/videos/eval.mp4 when evaluating a checkpoint"""
    resume: str | None = None
    """a run directory to continue with its saved config (only --total-timesteps may be changed)"""
    init_checkpoint: str | None = None
    """start the actor and its observation normalizer from this checkpoint of the same env id and space (a policy of
    python -m asymdex_ms.bc or asymdex_ms.dagger, or a PPO run's), in its env kwargs unless --env-kwargs gives them;
    the log-std starts at --init-log-std"""
    critic_warmup_updates: int = 5
    """with --init-checkpoint: the first updates train the critic alone, on the started policy's rollouts, so that
    the first policy updates follow a fitted critic instead of undoing the start"""
    evaluate: bool = False
    """evaluate --checkpoint instead of training: deterministic episodes in one CPU env"""
    checkpoint: str | None = None
    """with --evaluate: the checkpoint file to evaluate"""
    num_eval_episodes: int = 20
    """episodes per evaluation (of a checkpoint, or during training): seeds seed+10000, seed+10001, ..., the same
    every time"""
    env_kwargs: dict = field(default_factory=dict)
    """extra kwargs for gym.make as NAME VALUE pairs, e.g. --env-kwargs observation_noise False start table"""
    track: bool = False
    """also log the run to Weights & Biases (pip install wandb; TensorBoard is always written): the TensorBoard
    scalars and the config, one W&B run per run dir, which a resumed run continues"""
    wandb_project: str = "asymdex_ms"
    """with --track: the W&B project"""
    wandb_entity: str | None = None
    """with --track: the W&B entity (team or user; default: yours)"""
    wandb_group: str | None = None
    """with --track: the W&B group, also the start of the run's W&B name (the experiment grid: the grid's name)"""


def check_args(args: Args):
    """A UserError naming the flag for any value out of range, before anything starts or is written."""

    def flag(name):
        return "--" + name.replace("_", "-")

    for name in ("minibatch_size", "update_epochs", "checkpoint_freq", "num_eval_episodes"):
        if getattr(args, name) < 1:
            raise UserError(f"{flag(name)} must be at least 1, got {getattr(args, name)}")
    for name in ("num_envs", "num_steps", "total_timesteps"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise UserError(f"{flag(name)} must be at least 1 (or left out for the default), got {getattr(args, name)}")
    for name in ("keep_checkpoints", "eval_freq", "critic_warmup_updates"):
        if getattr(args, name) < 0:
            raise UserError(f"{flag(name)} must be 0 or more, got {getattr(args, name)}")
    for name, low, high in (("gamma", 0, 1), ("gae_lambda", 0, 1), ("alpha", 0, 1)):
        value = getattr(args, name)
        if value is not None and not low <= value <= high:
            raise UserError(f"{flag(name)} must be in [{low}, {high}], got {value}")
    for name in ("learning_rate", "clip_coef"):
        if not getattr(args, name) > 0:
            raise UserError(f"{flag(name)} must be positive, got {getattr(args, name)}")
    if args.space not in ("sym", "asym", "rel", "asymdex"):
        raise UserError(f"--space must be one of ['asym', 'asymdex', 'rel', 'sym'], got {args.space!r}")
    if args.sim_backend not in ("auto", "cpu", "gpu"):
        raise UserError(f"--sim-backend must be one of ['auto', 'cpu', 'gpu'], got {args.sim_backend!r}")
    cli.check_env_id(args.env_id)
    if args.track and importlib.util.find_spec("wandb") is None:
        raise UserError("--track logs to Weights & Biases, which is not installed: pip install wandb")


def resolved(args: Args) -> Args:
    """``args`` checked, with the defaults that depend on the machine filled in: what the run uses."""
    check_args(args)
    gpu = args.sim_backend == "gpu" or (args.sim_backend == "auto" and torch.cuda.is_available())
    return replace(
        args,
        sim_backend="gpu" if gpu else "cpu",
        num_envs=args.num_envs or (2048 if gpu else os.cpu_count() or 1),
        num_steps=args.num_steps or (32 if gpu else 128),
        exp_name=args.exp_name or f"{args.env_id}__{args.space}__{args.seed}",
        total_timesteps=DEFAULT_TIMESTEPS if args.total_timesteps is None else args.total_timesteps,
    )


# ---------------------------------------------------------------------------------------- envs
def _value(text):
    """A command-line value as Python: "False" -> False, "5" -> 5, "0.5" -> 0.5; other text stays a string."""
    if not isinstance(text, str):
        return text
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def make_env_kwargs(args: Args) -> dict:
    """gym.make kwargs for a run: space/alpha only for AsymDex envs, so the trainer works for any env id."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    from asymdex_ms.envs.bimanual import BimanualEnv

    kwargs = {name: _value(value) for name, value in args.env_kwargs.items()}
    spec = REGISTERED_ENVS.get(args.env_id)
    if spec is not None and issubclass(spec.cls, BimanualEnv):
        kwargs["space"] = args.space
        if args.alpha is not None:
            kwargs["alpha"] = args.alpha
    if spec is not None:
        kwargs.setdefault("obs_mode", "state")
    return kwargs


# ---------------------------------------------------------------------------------------- agent
class RunningMeanStd(nn.Module):
    """Running mean/variance of observations (parallel-variance update), saved with the model."""

    def __init__(self, dim: int, clip: float = 5.0):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(1e-4))
        self.clip = clip

    def update(self, x: torch.Tensor):
        batch_mean, batch_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta, total = batch_mean - self.mean, self.count + n
        self.mean += delta * n / total
        self.var = (self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / torch.sqrt(self.var + 1e-8)).clamp(-self.clip, self.clip)


def mlp(sizes: list, out_gain: float) -> nn.Sequential:
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        linear = nn.Linear(a, b)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, out_gain if last else np.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers += [linear] if last else [linear, nn.ELU()]
    return nn.Sequential(*layers)


class Agent(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, args: Args):
        super().__init__()
        self.obs_rms = RunningMeanStd(obs_dim)
        self.actor = mlp([obs_dim, *args.actor_hidden, act_dim], 0.01)
        self.critic = mlp([obs_dim, *args.critic_hidden, 1], 1.0)
        self.log_std = nn.Parameter(torch.full((act_dim,), args.init_log_std))

    def value(self, obs):
        return self.critic(self.obs_rms(obs)).squeeze(-1)

    def dist(self, obs):
        mean = self.actor(self.obs_rms(obs))
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean), validate_args=False)

    def act(self, obs, deterministic: bool = False):
        return self.actor(self.obs_rms(obs)) if deterministic else self.dist(obs).sample()


# ---------------------------------------------------------------------------------------- PPO pieces
def compute_gae(rewards, values, terminated, ended, next_values, gamma: float, lam: float):
    """Advantages and returns over a rollout (time first).

    ``next_values[t]`` is V of the state after step t: for an episode that ended there, its final
    state. ``terminated[t]``: a dead end, nothing to bootstrap (``dead_ends``). ``ended[t]``: the
    episode ended either way, so the lambda-trace does not run into the next episode.
    """
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * next_values[t] * (1.0 - terminated[t]) - values[t]
        last = delta + gamma * lam * (1.0 - ended[t]) * last
        advantages[t] = last
    return advantages, advantages + values


def dead_ends(terminated: torch.Tensor, success: torch.Tensor, bootstrap_success: bool) -> torch.Tensor:
    """The terminations with nothing to bootstrap (``--bootstrap-success``): failures, and successes unless they
    bootstrap. Why: with a shaped reward that pays every step near the goal and a success that ends the episode, a
    dead-end success is worth less than hovering short of it (Switch-v1 at gamma 0.98: docs/training.md). A
    step that is both (a task's success and failure at once: rare) counts as a success."""
    return terminated & ~success if bootstrap_success else terminated


def adapt_learning_rate(lr: float, kl: float, desired_kl: float, low=1e-6, high=1e-2) -> float:
    """rl_games' adaptive schedule: keep the measured KL within [desired/2, 2 desired]."""
    if desired_kl <= 0:
        return lr
    if kl > 2.0 * desired_kl:
        return max(lr / 1.5, low)
    if kl < 0.5 * desired_kl:
        return min(lr * 1.5, high)
    return lr


def _numpy_rng() -> dict:
    """numpy's global RNG state as plain values and a tensor (``vec_env._thaw`` gives a RandomState in it)."""
    rng = np.random.RandomState()
    rng.set_state(np.random.get_state())
    return vec_env._freeze(rng)


def load_checkpoint(path) -> dict:
    """A checkpoint written by ``train``, or a UserError that names the file and what is wrong with it."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"no checkpoint at {path}")
    try:  # tensors and plain values only: a checkpoint made elsewhere runs no code it carries
        state = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as error:
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(error))
        if found is None:  # not a pickle the safe loader can read at all
            raise UserError(f"checkpoint {path} is damaged (UnpicklingError)") from None
        raise UserError(
            f"checkpoint {path} holds more than tensors and plain values ({found.group(1)}); refused: loading it "
            "could run code it carries"
        ) from None
    except Exception as error:  # torch raises many kinds for a truncated or foreign file
        raise UserError(f"checkpoint {path} is damaged ({type(error).__name__}: {error})") from None
    needed = {"agent", "optimizer", "config", "update", "global_step", "obs_dim", "act_dim"}
    if not isinstance(state, dict) or not needed <= set(state):
        raise UserError(f"{path} is not a checkpoint of asymdex_ms.ppo (it lacks {sorted(needed - set(state or {}))})")
    return state


def success_rate(successes) -> dict:
    """The success rate of a list of episode outcomes and its standard error."""
    s = np.asarray(successes, dtype=float)
    se = float(s.std(ddof=1) / np.sqrt(len(s))) if len(s) > 1 else 0.0
    return dict(success_rate=float(s.mean()), success_rate_se=se)


# ---------------------------------------------------------------------------------------- evaluation
def evaluate(args: Args, agent: Agent, episodes: int, video_path: str | None = None) -> dict:
    """Deterministic episodes (the actor's mean) in one CPU env: the success rate (success at any
    step) with its standard error, and the mean return. Records the first episode if asked."""
    kwargs = make_env_kwargs(args)
    maniskill = is_maniskill(args.env_id)
    if maniskill:
        kwargs.update(sim_backend="cpu", num_envs=1)
    if video_path:
        cli.check_writable(video_path)
        kwargs["render_mode"] = "rgb_array"
    env = gym.make(args.env_id, **kwargs)
    observed = env.observation_space.shape[-1]
    if observed != agent.obs_rms.mean.numel():
        env.close()
        raise UserError(
            f"the policy observes {agent.obs_rms.mean.numel()} dims, {args.env_id} with env kwargs "
            f"{args.env_kwargs} gives {observed}"
        )
    device = next(agent.parameters()).device  # a GPU run's agent, evaluated in a CPU env
    frames, successes, returns = [], [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=args.seed + 10_000 + episode)
        done, episode_return, success = False, 0.0, False
        while not done:
            with torch.no_grad():
                obs = torch.as_tensor(np.asarray(obs), dtype=torch.float32).view(1, -1).to(device)
                action = agent.act(obs, deterministic=True).cpu()
            obs, reward, terminated, truncated, info = env.step(action if maniskill else action[0].numpy())
            episode_return += float(np.asarray(reward).sum())
            success |= bool(np.asarray(info.get("success", False)).any())
            done = bool(np.asarray(terminated).any() or np.asarray(truncated).any())
            if video_path and episode == 0:
                frame = np.asarray(env.render())
                frames.append(frame.reshape(-1, *frame.shape[-3:])[0])
        successes.append(success)
        returns.append(episode_return)
    env.close()
    if frames:
        import imageio

        imageio.mimwrite(video_path, frames, fps=30, macro_block_size=1)
    return dict(**success_rate(successes), mean_return=float(np.mean(returns)), episodes=episodes)


def evaluate_during_training(args: Args, agent: Agent, run_dir: Path, update: int) -> dict:
    """``evaluate`` between updates (``--eval-freq``), without touching the training's random state: a run gives
    the same parameters with or without its evaluations."""
    video = str(run_dir / "videos" / f"update_{update:06d}.mp4") if args.capture_video else None
    if video:
        Path(video).parent.mkdir(parents=True, exist_ok=True)
    numpy_state = np.random.get_state()
    with torch.random.fork_rng(devices=[]):
        result = evaluate(args, agent, args.num_eval_episodes, video)
    np.random.set_state(numpy_state)
    return result


# ---------------------------------------------------------------------------------------- run dir
def _saved_args(config: dict) -> dict:
    """A config.json / checkpoint config back into Args fields (JSON turns tuples into lists). A config without
    ``bootstrap_success`` resumes with it off: successes stay dead ends, as in the run that saved it."""
    return {
        "bootstrap_success": False,
        **config,
        "actor_hidden": tuple(config["actor_hidden"]),
        "critic_hidden": tuple(config["critic_hidden"]),
    }


def _read_config(run_dir: Path) -> Args:
    path = run_dir / "config.json"
    if not path.is_file():
        raise UserError(f"--resume {run_dir}: no run there (no {path})")
    try:
        return Args(**_saved_args(json.loads(path.read_text())))
    except (ValueError, TypeError, KeyError) as error:
        raise UserError(f"{path} is damaged ({type(error).__name__}: {error})") from None


# ---------------------------------------------------------------------------------------- training
def train(args: Args, on_update: Callable[[dict], None] | None = None) -> Path:
    """Train (or continue, with ``args.resume``) and return the run directory. A run stopped by SIGINT or SIGTERM
    saves its state and raises ``cli.Interrupted``; a failed one raises without touching its checkpoints.
    ``on_update`` gets each update's progress.csv row (the experiment grid's progress display)."""
    resume_state, lock = None, None
    if args.resume:
        run_dir = Path(args.resume)
        saved = _read_config(run_dir)
        total = saved.total_timesteps if args.total_timesteps is None else args.total_timesteps
        args = replace(saved, resume=str(run_dir), total_timesteps=total)
    args = resolved(args)
    batch_size = args.num_envs * args.num_steps
    num_updates = args.total_timesteps // batch_size
    if num_updates < 1:
        raise UserError(
            f"--total-timesteps {args.total_timesteps} is less than one batch ({args.num_envs} envs x "
            f"{args.num_steps} steps = {batch_size})"
        )
    if not args.resume:
        run_dir = Path(args.runs_dir) / args.exp_name
        if (run_dir / "checkpoints" / "latest.pt").exists():
            raise UserError(
                f"{run_dir} already holds a run: continue it with --resume {run_dir}, or pick another --exp-name"
            )
        cli.check_can_make_dir(run_dir)

    start = _initial_policy(args) if args.init_checkpoint and not args.resume else None
    if start is not None:  # the started policy's env kwargs (what it observes), unless given here
        args = replace(args, env_kwargs={**start["config"].get("env_kwargs", {}), **args.env_kwargs})
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    envs, stopped_cleanly = None, False
    try:
        if args.resume:
            lock = rundir.RunLock(run_dir)
            resume_state = load_checkpoint(run_dir / "checkpoints" / "latest.pt")
        envs = Envs(args.env_id, make_env_kwargs(args), args.num_envs, args.sim_backend == "gpu", seed=args.seed)
        if start is not None and (start["obs_dim"], start["act_dim"]) != (envs.obs_dim, envs.act_dim):
            raise UserError(
                f"--init-checkpoint {args.init_checkpoint} observes {start['obs_dim']} and acts in {start['act_dim']} "
                f"dims; these envs observe {envs.obs_dim} and act in {envs.act_dim} (other env kwargs?)"
            )
        if lock is None:  # the run dir is made (and taken) once its envs are up: a failed start leaves nothing
            run_dir.mkdir(parents=True, exist_ok=True)
            lock = rundir.RunLock(run_dir)
            if (run_dir / "checkpoints" / "latest.pt").exists():
                raise UserError(f"{run_dir} already holds a run: continue it with --resume {run_dir}")
        if args.alpha is None:
            args = replace(args, alpha=envs.base_attr("alpha"))
        _train(args, envs, run_dir, resume_state, batch_size, num_updates, on_update, start)
        stopped_cleanly = True
    finally:
        if envs is not None:  # after an interrupt, workers may be mid-step: stop them without waiting
            envs.close(terminate=not stopped_cleanly)
        if lock is not None:
            lock.release()
    return run_dir


def _initial_policy(args: Args) -> dict:
    """The checkpoint ``--init-checkpoint`` names, if it is of this env id and space; else a UserError."""
    state = load_checkpoint(args.init_checkpoint)
    made = _saved_args(state["config"])
    if (made["env_id"], made["space"]) != (args.env_id, args.space):
        raise UserError(
            f"--init-checkpoint {args.init_checkpoint} is a policy of {made['env_id']} in space {made['space']!r}, "
            f"not of {args.env_id} in {args.space!r}"
        )
    if tuple(made["actor_hidden"]) != tuple(args.actor_hidden):
        raise UserError(
            f"--init-checkpoint {args.init_checkpoint} has actor layers {tuple(made['actor_hidden'])}, this run "
            f"{tuple(args.actor_hidden)} (--actor-hidden)"
        )
    return state


# ---------------------------------------------------------------------------------------- rollout
@dataclass
class Rollout:
    """One rollout, each tensor (num_steps, num_envs, ...). ``next_obs[t]`` is the observation after step t, or where
    an episode ended there, its final one: time limits and successes bootstrap from it, dead ends do not."""

    obs: torch.Tensor
    next_obs: torch.Tensor
    actions: torch.Tensor
    logprobs: torch.Tensor
    rewards: torch.Tensor
    terminated: torch.Tensor  # dead ends (``dead_ends``)
    ended: torch.Tensor  # every episode end

    @classmethod
    def zeros(cls, steps: int, num_envs: int, obs_dim: int, act_dim: int, device) -> "Rollout":
        obs, next_obs = (torch.zeros(steps, num_envs, obs_dim, device=device) for _ in range(2))
        actions = torch.zeros(steps, num_envs, act_dim, device=device)
        return cls(obs, next_obs, actions, *(torch.zeros(steps, num_envs, device=device) for _ in range(4)))


class Episodes:
    """The running episodes' return, length and success (at any step) per env, and those ended since ``pop``."""

    def __init__(self, num_envs: int, device):
        self.ret, self.length = torch.zeros(num_envs, device=device), torch.zeros(num_envs, device=device)
        self.success = torch.zeros(num_envs, dtype=torch.bool, device=device)
        self.ended = dict(ret=[], length=[], success=[])

    def add(self, reward: torch.Tensor, success: torch.Tensor, done: torch.Tensor):
        self.ret += reward
        self.length += 1
        self.success |= success
        if done.any():
            self.ended["ret"] += self.ret[done].tolist()
            self.ended["length"] += self.length[done].tolist()
            self.ended["success"] += self.success[done].float().tolist()
            self.ret[done], self.length[done], self.success[done] = 0.0, 0.0, False

    def pop(self) -> dict:
        """The ended episodes' count and means (progress.csv's columns; "" where none ended), forgetting them."""
        ended, self.ended = self.ended, dict(ret=[], length=[], success=[])
        means = dict(ret="return", success="success_once", length="episode_length")
        return dict(episodes=len(ended["ret"]), **{means[k]: float(np.mean(v)) if v else "" for k, v in ended.items()})


def collect(agent, envs: Envs, obs, rollout: Rollout, episodes: Episodes, args: Args, stop, update: int, latest: Path):
    """Run the actor (sampling) for one rollout from ``obs`` into ``rollout``; the observation after it."""
    device = rollout.obs.device
    for t in range(args.num_steps):
        with torch.no_grad():
            dist = agent.dist(obs)
            action = dist.sample()
            rollout.logprobs[t] = dist.log_prob(action).sum(-1)
        rollout.obs[t], rollout.actions[t] = obs, action
        obs, reward, terminated, truncated, done, final_obs, success = envs.step(action)
        obs, reward, final_obs = obs.to(device), reward.to(device), final_obs.to(device)
        if not (torch.isfinite(obs).all() and torch.isfinite(reward).all()):
            raise cli.TrainingError(
                f"the env returned a NaN or infinite observation or reward in update {update}; stopped without "
                f"saving: {latest} keeps the last good checkpoint"
            )
        done = done.to(device)
        rollout.next_obs[t] = final_obs
        dead_end = dead_ends(terminated, success, args.bootstrap_success).to(device)
        rollout.rewards[t], rollout.terminated[t], rollout.ended[t] = reward, dead_end.float(), done.float()
        episodes.add(reward, success.to(device), done)
        if stop.signum:  # mid-rollout: the run saves its last completed update, without the envs' state
            raise cli.Interrupted(stop.signum)
    return obs


# ---------------------------------------------------------------------------------------- advantages and update
def flatten(agent: Agent, rollout: Rollout, args: Args) -> dict:
    """The rollout as one batch, with GAE advantages and returns. Valued in two batches after the rollout, not a step
    at a time: the same normalizer acted, and a 2-row critic pass beside the workers costs ~20% of a 2-env CPU
    rollout's speed (measured: docs/results/speed.md)."""
    obs_dim, act_dim = rollout.obs.shape[-1], rollout.actions.shape[-1]
    with torch.no_grad():
        values, next_values = (
            agent.value(x.view(-1, obs_dim)).view_as(rollout.rewards) for x in (rollout.obs, rollout.next_obs)
        )
    advantages, returns = compute_gae(
        rollout.rewards, values, rollout.terminated, rollout.ended, next_values, args.gamma, args.gae_lambda
    )
    return dict(
        obs=rollout.obs.view(-1, obs_dim),
        actions=rollout.actions.view(-1, act_dim),
        logprobs=rollout.logprobs.view(-1),
        advantages=advantages.view(-1),
        returns=returns.view(-1),
        values=values.view(-1),
    )


def update_policy(agent: Agent, optimizer, batch: dict, args: Args, lr: float, warming_up: bool, update: int, latest):
    """PPO's clipped update over ``args.update_epochs`` epochs of minibatches, the learning rate adapted per minibatch
    to the measured KL; the critic alone while it warms up on a started policy's rollouts. The new learning rate
    and what CleanRL logs of an update (the last minibatch's losses and entropy, the mean KL and clip fraction, the
    critic's explained variance before the update)."""
    batch_size = len(batch["obs"])
    kls, clipfracs = [], []
    for _ in range(args.update_epochs):
        order = torch.randperm(batch_size, device=batch["obs"].device)
        for mb in order.split(min(args.minibatch_size, batch_size)):
            dist = agent.dist(batch["obs"][mb])
            logratio = dist.log_prob(batch["actions"][mb]).sum(-1) - batch["logprobs"][mb]
            ratio = logratio.exp()
            with torch.no_grad():
                kl = ((ratio - 1) - logratio).mean().item()
                clipfracs.append(((ratio - 1).abs() > args.clip_coef).float().mean().item())
            adv = batch["advantages"][mb]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8) if len(mb) > 1 else adv
            policy_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)).mean()
            value_loss = 0.5 * ((agent.value(batch["obs"][mb]) - batch["returns"][mb]) ** 2).mean()
            entropy = dist.entropy().sum(-1).mean()
            loss = args.vf_coef * value_loss
            if not warming_up:
                loss = loss + policy_loss - args.ent_coef * entropy
            optimizer.zero_grad()
            loss.backward()
            grad_norm = nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
            if not (torch.isfinite(loss) and torch.isfinite(grad_norm)):  # before it reaches the weights
                raise cli.TrainingError(
                    f"update {update} has a NaN or infinite loss or gradient (check the env's rewards and "
                    f"observations); stopped without saving: {latest} keeps the last good checkpoint"
                )
            optimizer.step()
            lr = lr if warming_up else adapt_learning_rate(lr, kl, args.desired_kl)
            for group in optimizer.param_groups:
                group["lr"] = lr
            kls.append(kl)
    # the normalizer takes in this batch only after the update, so that the update starts from the policy that
    # collected it (the probability ratio is 1 at the first gradient step); during the critic's warm-up the
    # normalizer is frozen, so a started actor sees its inputs scaled as in its imitation fit
    if not warming_up:
        agent.obs_rms.update(batch["obs"])
    returns_var = batch["returns"].var().item()
    explained = 1 - (batch["returns"] - batch["values"]).var().item() / returns_var if returns_var > 0 else ""
    return lr, dict(
        kl=float(np.mean(kls)),
        lr=lr,
        policy_loss=policy_loss.item(),
        value_loss=value_loss.item(),
        entropy=entropy.item(),
        clipfrac=float(np.mean(clipfracs)),
        explained_variance=explained,
    )


# ---------------------------------------------------------------------------------------- run bookkeeping
class Run:
    """What a checkpoint holds of a run: the agent, its optimizer and learning rate, the counters, the best
    evaluation, the RNGs, the episodes in flight and (saved between updates) the envs' state."""

    def __init__(self, args: Args, envs: Envs, agent: Agent, optimizer, run_dir: Path):
        self.args, self.envs, self.agent, self.optimizer = args, envs, agent, optimizer
        self.checkpoints = run_dir / "checkpoints"
        self.lr, self.update, self.global_step, self.best = args.learning_rate, 0, 0, None
        self.episodes = Episodes(args.num_envs, envs.device)

    def restore(self, saved: dict, obs):
        """Continue from a checkpoint: the observation to go on from (the saved envs', or ``obs`` of envs reset)."""
        self.agent.load_state_dict(saved["agent"])
        self.optimizer.load_state_dict(saved["optimizer"])
        self.lr, self.update, self.global_step = saved["lr"], saved["update"], saved["global_step"]
        self.best = saved.get("best_eval")
        torch.set_rng_state(saved["torch_rng"])
        if saved.get("cuda_rng") is not None:
            torch.cuda.set_rng_state_all(saved["cuda_rng"])
        np.random.set_state(vec_env._thaw(saved["numpy_rng"]).get_state())
        if saved.get("env_state") is None:
            return obs
        device = self.envs.device
        e = self.episodes
        e.ret, e.length, e.success = (x.to(device) for x in saved["episode_stats"])
        return self.envs.set_state(saved["env_state"]).to(device)

    def save(self, with_env_state: bool, periodic: bool = False, name: str = "latest.pt"):
        batch_size = self.args.num_envs * self.args.num_steps
        rundir.atomic_save(
            dict(
                agent=self.agent.state_dict(),
                optimizer=self.optimizer.state_dict(),
                lr=self.lr,
                update=self.update,
                # the steps of the completed updates: an interrupt can come mid-rollout, after some steps
                global_step=self.update * batch_size,
                torch_rng=torch.get_rng_state(),
                numpy_rng=_numpy_rng(),
                cuda_rng=torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
                env_state=self.envs.get_state() if with_env_state else None,
                episode_stats=(self.episodes.ret, self.episodes.length, self.episodes.success),
                config=asdict(self.args),
                obs_dim=self.envs.obs_dim,
                act_dim=self.envs.act_dim,
                best_eval=self.best,
            ),
            self.checkpoints / name,
        )
        if periodic and self.args.keep_checkpoints > 0:
            rundir.keep_periodic(self.checkpoints, self.update, self.args.keep_checkpoints)


def _train(
    args: Args, envs: Envs, run_dir: Path, resume_state, batch_size: int, num_updates: int, on_update=None, start=None
):
    rundir.atomic_write(run_dir / "config.json", json.dumps(asdict(args), indent=1))
    # CPU runs: the learner's per-step forward passes are small and share the cores with the env workers, so they
    # run on one thread; during the update the workers wait, and the learner takes the cores they leave free: one
    # per env worker, not every core, since other runs (a grid's trials, a second training) may hold the rest, and
    # a thread pool on busy cores stalls (docs/speed.md). Set before the agent is made: its initialization's
    # rounding depends on the thread count, and a run must not depend on the caller's.
    caller_threads = torch.get_num_threads()
    cpu = args.sim_backend == "cpu"
    rollout_threads, update_threads = (1, min(os.cpu_count() or 1, args.num_envs)) if cpu else (caller_threads,) * 2
    torch.set_num_threads(update_threads)
    agent = Agent(envs.obs_dim, envs.act_dim, args).to(envs.device)
    if start is not None:  # the actor and its normalizer; the critic and the log-std start as in a fresh run
        started = {k: v for k, v in start["agent"].items() if k.startswith(("actor.", "obs_rms."))}
        agent.load_state_dict({**agent.state_dict(), **started})
    run = Run(args, envs, agent, torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5), run_dir)
    obs = envs.reset(seed=args.seed)
    if resume_state is not None:
        obs = run.restore(resume_state, obs)
    logs = rundir.Logs(run_dir, run.update, run.global_step, args)
    rollout = Rollout.zeros(args.num_steps, args.num_envs, envs.obs_dim, envs.act_dim, envs.device)
    latest = run.checkpoints / "latest.pt"
    print(
        f"[ppo] {args.env_id} | space {args.space} | alpha {args.alpha} | {args.sim_backend} sim | {args.num_envs} "
        f"envs x {args.num_steps} steps = {batch_size} env steps per update | {num_updates * batch_size} env steps "
        f"({num_updates} updates" + (f", resuming after update {run.update}" if run.update else "") + ") | run dir "
        f"{run_dir}",
        flush=True,
    )
    progress = tqdm(total=num_updates * batch_size, initial=run.update * batch_size, desc=args.exp_name, unit="step")
    between_updates = False  # where a stop signal was acted on: after an update, the envs' state is saved too
    completed = False
    try:
        with cli.stop_requests() as stop:
            while run.update < num_updates:
                started_at = time.perf_counter()
                torch.set_num_threads(rollout_threads)
                obs = collect(agent, envs, obs, rollout, run.episodes, args, stop, run.update + 1, latest)
                run.global_step += batch_size
                rollout_time = time.perf_counter() - started_at
                torch.set_num_threads(update_threads)
                warming_up = args.init_checkpoint is not None and run.update < args.critic_warmup_updates
                batch = flatten(agent, rollout, args)
                run.lr, stats = update_policy(
                    agent, run.optimizer, batch, args, run.lr, warming_up, run.update + 1, latest
                )
                run.update += 1
                row = dict(
                    global_step=run.global_step,
                    update=run.update,
                    **stats,
                    steps_per_s=batch_size / (time.perf_counter() - started_at),
                    **run.episodes.pop(),
                )
                logs.write(row, batch_size / rollout_time)
                if on_update is not None:
                    on_update(row)
                progress.set_postfix(sps=int(row["steps_per_s"]), ret=row["return"], success=row["success_once"])
                progress.update(batch_size)
                if args.eval_freq and run.update % args.eval_freq == 0:
                    result = evaluate_during_training(args, agent, run_dir, run.update)
                    logs.write_eval(run.global_step, run.update, result)
                    score = (result["success_rate"], result["mean_return"])
                    if run.best is None or score > tuple(run.best):
                        run.best = score
                        run.save(with_env_state=False, name="best.pt")
                if run.update % args.checkpoint_freq == 0:
                    run.save(with_env_state=True, periodic=True)
                if stop.signum:
                    between_updates = True
                    raise cli.Interrupted(stop.signum)
        if run.update % args.checkpoint_freq != 0:
            with cli.signals_ignored():
                run.save(with_env_state=True)
        completed = True
    except cli.Interrupted:
        with cli.signals_ignored():  # a second Ctrl-C must not break the save
            # Mid-rollout, the envs' state is not the last update's: a run resumed from it restarts its envs.
            run.save(with_env_state=between_updates)
            print(
                f"\ninterrupted: saved the state after update {run.update}; continue with --resume {run_dir}",
                flush=True,
            )
        raise
    finally:
        progress.close()
        logs.close(completed)
        torch.set_num_threads(caller_threads)


def load_agent(checkpoint) -> tuple:
    """(agent in eval mode, the run's Args) from a checkpoint."""
    state = load_checkpoint(checkpoint)
    run_args = Args(**_saved_args(state["config"]))
    agent = Agent(state["obs_dim"], state["act_dim"], run_args)
    policy_only = state.get("kind") == "policy"  # an imitation policy (asymdex_ms.imitation): no critic
    missing, unexpected = agent.load_state_dict(state["agent"], strict=not policy_only)
    if unexpected or any(not key.startswith("critic.") for key in missing):
        raise UserError(f"{checkpoint} does not hold this trainer's agent (missing {missing}, unexpected {unexpected})")
    return agent.eval(), run_args


def main(args: Args):
    if not args.evaluate:
        run_dir = train(args)
        print(f"run saved in {run_dir}")
        return run_dir
    if not args.checkpoint:
        raise UserError("--evaluate needs --checkpoint FILE")
    if args.num_eval_episodes < 1:
        raise UserError(f"--num-eval-episodes must be at least 1, got {args.num_eval_episodes}")
    agent, run_args = load_agent(args.checkpoint)
    video = str(Path(args.checkpoint).parent.parent / "videos" / "eval.mp4") if args.capture_video else None
    result = evaluate(run_args, agent, args.num_eval_episodes, video)
    print(
        f"success rate {result['success_rate']:.3f} +- {result['success_rate_se']:.3f} (SE) over "
        f"{result['episodes']} episodes, mean return {result['mean_return']:.2f}"
        + (f"; video: {video}" if video else "")
    )
    return result


def cli_main(argv=None):
    return cli.run(
        main, Args, prog="python -m asymdex_ms.ppo", description=f"{__doc__}\n{cli.env_ids_help()}", argv=argv
    )


if __name__ == "__main__":
    cli_main()
