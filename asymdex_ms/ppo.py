"""PPO for the AsymDex spaces: ``python -m asymdex_ms.ppo --env-id BlockInCup-v1 --space asymdex``.

One readable file in the CleanRL / ManiSkill-PPO-baseline style: arguments -> envs -> agent ->
rollout -> GAE -> clipped update, top to bottom. The paper's settings (Appendix A) are the defaults:
separate actor (256, 256, 128) and critic (512, 512, 512) MLPs with ELU, gamma 0.98, lambda 0.95,
clip 0.2, minibatch 8092, and a learning rate adapted to keep the policy's KL near 0.016
(rl_games / Bi-DexHands). Observations are normalized with running statistics; the log-std is a
state-independent parameter.

The same code runs ManiSkill's GPU sim (thousands of envs in one process) or, without a GPU, N CPU
envs in N worker processes. A run lives in ``runs/<exp-name>/``: ``config.json``, ``progress.csv``,
TensorBoard events, ``checkpoints/`` (written atomically), ``videos/``.

    python -m asymdex_ms.ppo --env-id BlockInCup-v1                     # train
    python -m asymdex_ms.ppo --resume runs/BlockInCup-v1__asymdex__1    # continue a run
    python -m asymdex_ms.ppo --evaluate --checkpoint runs/.../checkpoints/latest.pt
"""
import csv
import json
import os
import random
import signal
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import tyro
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms.vec_env import Envs


@dataclass
class Args:
    env_id: str = "BlockInCup-v1"
    """any registered env id (ManiSkill or plain gymnasium)"""
    space: str = "asymdex"
    """sym | asym | rel | asymdex (passed to AsymDex envs only)"""
    alpha: Optional[float] = None
    """Eq. 1's share of the dominant hand (AsymDex envs only; None: the env's default)"""
    exp_name: Optional[str] = None
    """run name; default <env-id>__<space>__<seed>"""
    runs_dir: str = "runs"
    seed: int = 1
    torch_deterministic: bool = True
    sim_backend: str = "auto"
    """auto (GPU sim if CUDA is available, else CPU) | cpu | gpu"""
    num_envs: Optional[int] = None
    """parallel envs; default: 2048 on the GPU sim, the number of CPU cores on the CPU"""
    total_timesteps: Optional[int] = None
    """env steps to train for; default 10M (on --resume: the saved run's, unless given)"""
    num_steps: int = 32
    """rollout length per env per update"""
    learning_rate: float = 5e-4
    desired_kl: float = 0.016
    """adaptive learning rate: /1.5 when KL > 2x this, x1.5 when KL < this/2 (0 disables)"""
    gamma: float = 0.98
    gae_lambda: float = 0.95
    minibatch_size: int = 8092
    """clamped to the batch size (num_envs * num_steps) when larger"""
    update_epochs: int = 5
    clip_coef: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 1.0
    max_grad_norm: float = 1.0
    init_log_std: float = -0.5
    actor_hidden: tuple = (256, 256, 128)
    critic_hidden: tuple = (512, 512, 512)
    checkpoint_freq: int = 20
    """write checkpoints/latest.pt every this many updates (and at the end)"""
    capture_video: bool = False
    """also record a video when evaluating"""
    resume: Optional[str] = None
    """a run directory to continue with its saved config (only --total-timesteps may be changed)"""
    evaluate: bool = False
    checkpoint: Optional[str] = None
    """with --evaluate: the checkpoint to evaluate"""
    num_eval_episodes: int = 20
    env_kwargs: dict = field(default_factory=dict)
    """extra kwargs for gym.make, e.g. --env-kwargs obs_mode state"""


# ---------------------------------------------------------------------------------------- envs
def _env_kwargs(args: Args) -> dict:
    """gym.make kwargs: space/alpha only for AsymDex envs, so the trainer works for any env id."""
    from asymdex_ms.envs.bimanual import BimanualEnv
    from mani_skill.utils.registration import REGISTERED_ENVS

    kwargs = dict(args.env_kwargs)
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
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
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
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def act(self, obs, deterministic: bool = False):
        return self.actor(self.obs_rms(obs)) if deterministic else self.dist(obs).sample()


# ---------------------------------------------------------------------------------------- PPO pieces
def compute_gae(rewards, values, terminated, ended, next_values, gamma: float, lam: float):
    """Advantages and returns over a rollout (time first).

    ``next_values[t]`` is V of the state after step t: for an episode cut by the time limit, its
    final state. ``terminated[t]``: a true end, nothing to bootstrap. ``ended[t]``: the episode
    ended either way, so the lambda-trace does not run into the next episode.
    """
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * next_values[t] * (1.0 - terminated[t]) - values[t]
        last = delta + gamma * lam * (1.0 - ended[t]) * last
        advantages[t] = last
    return advantages, advantages + values


def adapt_learning_rate(lr: float, kl: float, desired_kl: float, low=1e-6, high=1e-2) -> float:
    """rl_games' adaptive schedule: keep the measured KL within [desired/2, 2 desired]."""
    if desired_kl <= 0:
        return lr
    if kl > 2.0 * desired_kl:
        return max(lr / 1.5, low)
    if kl < 0.5 * desired_kl:
        return min(lr * 1.5, high)
    return lr


def atomic_save(obj, path: Path):
    """Write then rename, so an interrupted save never leaves a broken checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------- evaluation
def evaluate(args: Args, agent: Agent, episodes: int, video_path: Optional[str] = None) -> dict:
    """Deterministic episodes (the actor's mean) in one CPU env: the success rate (success at any
    step) with its standard error, and the mean return. Records the first episode if asked."""
    kwargs = _env_kwargs(args)
    maniskill = "obs_mode" in kwargs
    if maniskill:
        kwargs.update(sim_backend="cpu", num_envs=1)
    if video_path:
        kwargs["render_mode"] = "rgb_array"
    env = gym.make(args.env_id, **kwargs)
    frames, successes, returns = [], [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=args.seed + 10_000 + episode)
        done, episode_return, success = False, 0.0, False
        while not done:
            with torch.no_grad():
                action = agent.act(torch.as_tensor(np.asarray(obs), dtype=torch.float32).view(1, -1), deterministic=True)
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

        Path(video_path).parent.mkdir(parents=True, exist_ok=True)
        imageio.mimwrite(video_path, frames, fps=30, macro_block_size=1)
    s = np.asarray(successes, dtype=float)
    return dict(
        success_rate=float(s.mean()),
        success_rate_se=float(s.std(ddof=1) / np.sqrt(len(s))) if len(s) > 1 else 0.0,
        mean_return=float(np.mean(returns)),
        episodes=episodes,
    )


# ---------------------------------------------------------------------------------------- training
def _saved_args(config: dict) -> dict:
    """A config.json / checkpoint config back into Args fields (JSON turns tuples into lists)."""
    return {**config, "actor_hidden": tuple(config["actor_hidden"]), "critic_hidden": tuple(config["critic_hidden"])}


def _resolve(args: Args):
    gpu = args.sim_backend == "gpu" or (args.sim_backend == "auto" and torch.cuda.is_available())
    if args.sim_backend not in ("auto", "cpu", "gpu"):
        raise ValueError(f"sim_backend must be one of ['auto', 'cpu', 'gpu'], got {args.sim_backend!r}")
    num_envs = args.num_envs or (2048 if gpu else os.cpu_count() or 1)
    exp_name = args.exp_name or f"{args.env_id}__{args.space}__{args.seed}"
    return gpu, num_envs, exp_name


def train(args: Args) -> Path:
    """Train (or continue, with ``args.resume``) and return the run directory."""
    resume_state = None
    if args.resume:
        run_dir = Path(args.resume)
        saved = _saved_args(json.loads((run_dir / "config.json").read_text()))
        args = Args(**{**saved, "resume": str(run_dir), "total_timesteps": args.total_timesteps or saved["total_timesteps"]})
        resume_state = torch.load(run_dir / "checkpoints" / "latest.pt", weights_only=False)
    args.total_timesteps = args.total_timesteps or 10_000_000
    gpu, num_envs, exp_name = _resolve(args)
    run_dir = Path(args.resume) if args.resume else Path(args.runs_dir) / exp_name
    if not args.resume and (run_dir / "checkpoints" / "latest.pt").exists():
        raise ValueError(f"{run_dir} already holds a run: continue it with --resume {run_dir}, or pick another --exp-name")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(asdict(args), indent=1))

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    envs = Envs(args.env_id, _env_kwargs(args), num_envs, gpu)
    device = envs.device
    agent = Agent(envs.obs_dim, envs.act_dim, args).to(device)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    batch_size = num_envs * args.num_steps
    minibatch_size = min(args.minibatch_size, batch_size)
    num_updates = args.total_timesteps // batch_size
    lr, update, global_step = args.learning_rate, 0, 0
    obs = envs.reset(seed=args.seed)
    ep_return = torch.zeros(num_envs, device=device)
    ep_length = torch.zeros(num_envs, device=device)
    ep_success = torch.zeros(num_envs, dtype=torch.bool, device=device)
    if resume_state is not None:
        agent.load_state_dict(resume_state["agent"])
        optimizer.load_state_dict(resume_state["optimizer"])
        lr, update, global_step = resume_state["lr"], resume_state["update"], resume_state["global_step"]
        torch.set_rng_state(resume_state["torch_rng"])
        if resume_state.get("cuda_rng") is not None:
            torch.cuda.set_rng_state_all(resume_state["cuda_rng"])
        np.random.set_state(resume_state["numpy_rng"])
        if resume_state.get("env_state") is not None:
            obs = envs.set_state(resume_state["env_state"]).to(device)
            ep_return, ep_length, ep_success = (x.to(device) for x in resume_state["episode_stats"])

    def checkpoint(with_env_state: bool):
        atomic_save(
            dict(
                agent=agent.state_dict(), optimizer=optimizer.state_dict(), lr=lr, update=update,
                # the steps of the completed updates: an interrupt can come mid-rollout, after some steps
                global_step=update * batch_size, torch_rng=torch.get_rng_state(), numpy_rng=np.random.get_state(),
                cuda_rng=torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
                env_state=envs.get_state() if with_env_state else None,
                episode_stats=(ep_return, ep_length, ep_success), config=asdict(args),
                obs_dim=envs.obs_dim, act_dim=envs.act_dim,
            ),
            run_dir / "checkpoints" / "latest.pt",
        )  # fmt: skip

    writer = SummaryWriter(str(run_dir))
    csv_path = run_dir / "progress.csv"
    fields = ["global_step", "update", "return", "success_once", "episode_length", "episodes", "kl", "lr",
              "policy_loss", "value_loss", "steps_per_s"]  # fmt: skip
    new_csv = not csv_path.exists()
    csv_file = open(csv_path, "a", newline="")
    log = csv.DictWriter(csv_file, fieldnames=fields)
    if new_csv:
        log.writeheader()

    b_obs = torch.zeros(args.num_steps, num_envs, envs.obs_dim, device=device)
    b_actions = torch.zeros(args.num_steps, num_envs, envs.act_dim, device=device)
    b_logprobs, b_rewards, b_terminated, b_ended, b_values, b_next_values = (
        torch.zeros(args.num_steps, num_envs, device=device) for _ in range(6)
    )
    progress = tqdm(total=num_updates, initial=update, desc=exp_name, unit="update")
    # Ctrl-C raises KeyboardInterrupt here even if SIGINT came in ignored (e.g. a background job).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    interrupted = False
    try:
        while update < num_updates:
            start = time.perf_counter()
            finished = dict(ret=[], length=[], success=[])
            # ---- rollout
            for t in range(args.num_steps):
                with torch.no_grad():
                    dist = agent.dist(obs)
                    action = dist.sample()
                    b_logprobs[t] = dist.log_prob(action).sum(-1)
                    b_values[t] = agent.value(obs)
                b_obs[t], b_actions[t] = obs, action
                obs, reward, terminated, truncated, done, final_obs, success = envs.step(action)
                obs, reward, final_obs = obs.to(device), reward.to(device), final_obs.to(device)
                with torch.no_grad():
                    # bootstrap from the state after the step; the episode's final state if it was cut by time
                    b_next_values[t] = agent.value(final_obs)
                b_rewards[t], b_terminated[t], b_ended[t] = reward, terminated.to(device).float(), done.to(device).float()
                ep_return += reward
                ep_length += 1
                ep_success |= success.to(device)
                done = done.to(device)
                if done.any():
                    finished["ret"] += ep_return[done].tolist()
                    finished["length"] += ep_length[done].tolist()
                    finished["success"] += ep_success[done].float().tolist()
                    ep_return[done], ep_length[done], ep_success[done] = 0.0, 0.0, False
                global_step += num_envs
            rollout_time = time.perf_counter() - start
            # ---- GAE (time-limit truncations bootstrap from next_values; terminations do not)
            advantages, returns = compute_gae(
                b_rewards, b_values, b_terminated, b_ended, b_next_values, args.gamma, args.gae_lambda
            )
            agent.obs_rms.update(b_obs.view(-1, envs.obs_dim))
            flat = dict(
                obs=b_obs.view(-1, envs.obs_dim), actions=b_actions.view(-1, envs.act_dim),
                logprobs=b_logprobs.view(-1), advantages=advantages.view(-1), returns=returns.view(-1),
            )  # fmt: skip
            # ---- clipped update, learning rate adapted per minibatch to the measured KL
            kls = []
            for _ in range(args.update_epochs):
                order = torch.randperm(batch_size, device=device)
                for mb in order.split(minibatch_size):
                    dist = agent.dist(flat["obs"][mb])
                    logratio = dist.log_prob(flat["actions"][mb]).sum(-1) - flat["logprobs"][mb]
                    ratio = logratio.exp()
                    with torch.no_grad():
                        kl = ((ratio - 1) - logratio).mean().item()
                    adv = flat["advantages"][mb]
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8) if len(mb) > 1 else adv
                    policy_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)).mean()
                    value_loss = 0.5 * ((agent.value(flat["obs"][mb]) - flat["returns"][mb]) ** 2).mean()
                    entropy = dist.entropy().sum(-1).mean()
                    loss = policy_loss + args.vf_coef * value_loss - args.ent_coef * entropy
                    optimizer.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                    optimizer.step()
                    lr = adapt_learning_rate(lr, kl, args.desired_kl)
                    for group in optimizer.param_groups:
                        group["lr"] = lr
                    kls.append(kl)
            update += 1
            # ---- logging
            row = dict(
                global_step=global_step, update=update, kl=float(np.mean(kls)), lr=lr,
                policy_loss=policy_loss.item(), value_loss=value_loss.item(),
                steps_per_s=batch_size / (time.perf_counter() - start), episodes=len(finished["ret"]),
                **{k: float(np.mean(v)) if v else "" for k, v in
                   (("return", finished["ret"]), ("success_once", finished["success"]), ("episode_length", finished["length"]))},
            )  # fmt: skip
            log.writerow(row)
            csv_file.flush()
            for k, v in row.items():
                if v != "" and k not in ("global_step", "update"):
                    writer.add_scalar(f"train/{k}", v, global_step)
            writer.add_scalar("train/rollout_steps_per_s", batch_size / rollout_time, global_step)
            progress.set_postfix(sps=int(row["steps_per_s"]), ret=row["return"], success=row["success_once"])
            progress.update(1)
            if update % args.checkpoint_freq == 0:
                checkpoint(with_env_state=True)
    except KeyboardInterrupt:
        interrupted = True
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not break the save
        print(f"\ninterrupted: saving the state after update {update} (resume restarts the envs)")
    finally:
        progress.close()
        # After an interrupt the envs are mid-rollout, so their state is not saved with the last update.
        checkpoint(with_env_state=not interrupted)
        writer.close()
        csv_file.close()
        envs.close(terminate=interrupted)
        signal.signal(signal.SIGINT, signal.default_int_handler)
    return run_dir


def load_agent(checkpoint) -> tuple:
    """(agent in eval mode, the run's Args) from a checkpoint."""
    state = torch.load(checkpoint, weights_only=False)
    run_args = Args(**_saved_args(state["config"]))
    agent = Agent(state["obs_dim"], state["act_dim"], run_args)
    agent.load_state_dict(state["agent"])
    return agent.eval(), run_args


def main(args: Args):
    if not args.evaluate:
        run_dir = train(args)
        print(f"run saved in {run_dir}")
        return run_dir
    if not args.checkpoint:
        raise ValueError("--evaluate needs --checkpoint FILE")
    agent, run_args = load_agent(args.checkpoint)
    video = str(Path(args.checkpoint).parent.parent / "videos" / "eval.mp4") if args.capture_video else None
    result = evaluate(run_args, agent, args.num_eval_episodes, video)
    print(
        f"success rate {result['success_rate']:.3f} +- {result['success_rate_se']:.3f} (SE) over "
        f"{result['episodes']} episodes, mean return {result['mean_return']:.2f}" + (f"; video: {video}" if video else "")
    )
    return result


if __name__ == "__main__":
    main(tyro.cli(Args))
