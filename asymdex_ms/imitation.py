"""Learning the trainer's actor from labelled states: what ``python -m asymdex_ms.bc`` and ``asymdex_ms.dagger`` share.

The policy is ``ppo.Agent``'s actor (the same MLP and observation normalizer), fitted by mean squared error to the
expert's actions (the reference solutions', in the run's space) on the observations the student sees: the
normalizer takes the data's mean and variance, then minibatches of the data train the actor's mean. The result is
a *policy checkpoint*: ``ppo``'s format without the critic (a few hundred KB), which ``ppo --evaluate
--checkpoint``, ``render`` and the grids load as they load a PPO run's, and which ``ppo --init-checkpoint`` starts
a PPO run from.
"""

from dataclasses import asdict
from pathlib import Path

import torch

from asymdex_ms import ppo, rundir
from asymdex_ms.envs.convert import convert
from asymdex_ms.solutions import SOLUTIONS

SOURCE_SPACE = "asymdex"  # the space the reference solutions act in


def policy_args(env_id: str, space: str, seed: int, env_kwargs: dict) -> ppo.Args:
    """The trainer's arguments a policy checkpoint carries: what ``ppo.evaluate`` and ``--init-checkpoint`` read."""
    return ppo.Args(env_id=env_id, space=space, seed=seed, env_kwargs=dict(env_kwargs), exp_name=f"{env_id}__{space}")


def student_env_kwargs(env_kwargs: dict, previous_action: bool) -> dict:
    """The student's env kwargs: ``env_kwargs`` with the previous action in its observation or not
    (``obs_previous_action``). A student that observes its previous action learns to repeat it, as the expert's
    actions change little from step to step, and once stopped it keeps still: Switch-v1's round-0 DAgger student
    (the expert's 30 episodes) succeeds in 0.38 of its episodes with it, 0.76 without."""
    return {**env_kwargs, "obs_previous_action": previous_action}


def check_env_kwargs(env_kwargs: dict):
    if "obs_previous_action" in env_kwargs:
        raise ppo.UserError("--env-kwargs obs_previous_action: set the student's with --[no-]previous-action")


class Expert:
    """The task's reference solution as an expert in any space: ``label(env)`` is its action for the env's current
    state, in the env's space, and whether that space expresses it exactly (see ``envs.convert``). Call ``reset``
    after every reset: the solution plans its phases from there."""

    def __init__(self, env):
        u = env.unwrapped
        if u.spec.id not in SOLUTIONS:
            raise ppo.UserError(f"{u.spec.id} has no reference solution to label with; solved: {sorted(SOLUTIONS)}")
        self.solution, self.space = SOLUTIONS[u.spec.id](env), u.space.name

    def reset(self, env):
        self.solution.reset(env)

    def label(self, env) -> tuple:
        return convert(env.unwrapped, self.solution.act(env), SOURCE_SPACE, self.space)


def fit(agent: ppo.Agent, obs: torch.Tensor, actions: torch.Tensor, steps: int, batch_size: int, lr: float, seed: int):
    """Fit the actor's mean to ``actions`` on ``obs`` (M rows each), from the actor's current weights; the
    normalizer is set to the data's statistics first. The learning rate anneals from ``lr`` to zero on a cosine, so
    the fit ends at a settled point rather than wherever a step of Adam at full rate left it (a round-0 DAgger
    student of Switch-v1 in docs/results/imitation.md: 0.06 success at a constant 1e-3, 0.48 annealed). Returns the
    mean loss of the last tenth of the steps."""
    with torch.no_grad():
        agent.obs_rms.mean.copy_(obs.mean(0))
        agent.obs_rms.var.copy_(obs.var(0, unbiased=False))
        agent.obs_rms.count.fill_(float(len(obs)))
    optimizer = torch.optim.Adam(agent.actor.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    generator = torch.Generator().manual_seed(seed)
    normalized, targets, losses = agent.obs_rms(obs), actions.clamp(-1.0, 1.0), []
    for _ in range(steps):
        rows = torch.randint(len(obs), (min(batch_size, len(obs)),), generator=generator)
        loss = ((agent.actor(normalized[rows]) - targets[rows]) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
        losses.append(loss.item())
    tail = losses[-max(1, steps // 10) :]
    return sum(tail) / len(tail)


def mse(agent: ppo.Agent, obs: torch.Tensor, actions: torch.Tensor) -> float:
    with torch.no_grad():
        return float(((agent.act(obs, deterministic=True) - actions.clamp(-1.0, 1.0)) ** 2).mean())


def save_policy(path: Path, agent: ppo.Agent, args: ppo.Args, meta: dict):
    """A policy checkpoint: the actor, its normalizer and log-std (no critic), the run's trainer arguments, and what
    made it (``meta``: plain types)."""
    policy = {k: v for k, v in agent.state_dict().items() if not k.startswith("critic.")}
    rundir.atomic_save(
        dict(
            kind="policy",
            agent=policy,
            optimizer=None,
            config=asdict(args),
            update=0,
            global_step=0,
            obs_dim=agent.actor[0].in_features,
            act_dim=agent.log_std.numel(),
            imitation=meta,
        ),
        Path(path),
    )
