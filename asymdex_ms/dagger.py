"""DAgger with the reference solution as the expert: ``python -m asymdex_ms.dagger --env-id Switch-v1 --space asymdex``.

A policy cloned from the expert's own episodes drifts off them and compounds its errors; DAgger (Ross et al., 2011)
lets the learner drive and has the expert label every state the learner visits. Round 0 runs the expert's episodes;
each later round r runs episodes in which the expert's action is executed with probability ``--beta-decay``^r per
step (the learner's deterministic action otherwise), labels every visited state with the expert's action, adds the
states to all earlier ones and trains the actor further on the whole set (``imitation.fit``). After every round the
policy is evaluated as ``ppo --evaluate`` evaluates a checkpoint: deterministic, in one CPU env, on episode seeds
``seed + 10000 + i`` (the rounds' episodes use seeds from 1,000,000 up, never those).

The student sees the env's observation in its space, with the task's observation noise (on in the arm tasks), while
the expert reads the true state: the teacher-student setting of sim-to-real work. A run lives in
``runs/<exp-name>/``: ``dagger.csv`` (a row a round), TensorBoard events (``eval/success_rate`` against labelled
steps), ``checkpoints/latest.pt`` and ``round_<r>.pt`` (policy checkpoints, see ``imitation``), and ``data.pt``
(the labelled states, the round and the optimizer-free learner), from which ``--resume`` continues.
"""

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal

import gymnasium as gym
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli, imitation, ppo, rundir
from asymdex_ms.solutions import SOLUTIONS

TRAIN_SEEDS = 1_000_000  # the rounds' episode seeds start here; evaluation uses seed + 10000 + i
FIELDS = [
    "round",
    "episodes",
    "labelled_steps",
    "expert_share",
    "inexact_share",
    "train_loss",
    "success_rate",
    "success_rate_se",
    "eval_return",
    "seconds",
]


@dataclass
class Args:
    env_id: str = "Switch-v1"
    """a task with a reference solution"""
    space: Literal["sym", "asym", "rel", "asymdex"] = "asymdex"
    """the space the policy observes and acts in"""
    rounds: int | None = None
    """rounds after round 0 (the expert's own episodes); default 4, on --resume the saved run's"""
    episodes_per_round: int = 30
    """episodes run (and labelled) in each round"""
    beta_decay: float = 0.5
    """in round r the expert's action is executed with probability beta_decay**r per step (round 0: always)"""
    train_steps: int = 2000
    """minibatches the actor trains on after each round (on all labelled states so far)"""
    from_scratch: bool = False
    """train a new actor each round instead of training the last one further"""
    batch_size: int = 256
    learning_rate: float = 1e-3
    """Adam's learning rate at the start of each fit; it anneals to zero on a cosine"""
    eval_episodes: int = 50
    """deterministic evaluation episodes after each round"""
    seed: int = 1
    exp_name: str | None = None
    """run name; default <env-id>__<space>__dagger__<seed>"""
    runs_dir: str = "runs"
    resume: str | None = None
    """a run directory to continue (more --rounds may be given)"""
    previous_action: bool = False
    """the student observes its previous action (the Shadow tasks' observation holds it, as in the paper); a student
    that sees it learns to repeat it"""
    env_kwargs: dict = field(default_factory=dict)
    """extra kwargs for gym.make as NAME VALUE pairs, as ppo's"""


def check_args(args: Args):
    if args.env_id not in SOLUTIONS:
        raise cli.UserError(
            f"--env-id {args.env_id!r} has no reference solution to label with; solved: {sorted(SOLUTIONS)}"
        )
    for name in ("episodes_per_round", "train_steps", "batch_size", "eval_episodes"):
        if getattr(args, name) < 1:
            raise cli.UserError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if args.rounds < 0:
        raise cli.UserError(f"--rounds must be 0 or more, got {args.rounds}")
    if not 0.0 <= args.beta_decay <= 1.0:
        raise cli.UserError(f"--beta-decay must be in [0, 1], got {args.beta_decay}")
    if not args.learning_rate > 0:
        raise cli.UserError(f"--learning-rate must be positive, got {args.learning_rate}")
    imitation.check_env_kwargs(args.env_kwargs)


def run_episode(env, expert: imitation.Expert, agent: ppo.Agent, beta: float, seed: int) -> dict:
    """One episode from ``seed``, each step driven by the expert with probability ``beta`` (else the learner), every
    state labelled by the expert: the observations, labels, and what happened."""
    generator = torch.Generator().manual_seed(seed)
    obs, _ = env.reset(seed=seed)
    expert.reset(env)
    observed, labels, inexact, by_expert = [], [], 0, 0
    while True:
        obs = torch.as_tensor(obs, dtype=torch.float32).view(1, -1)
        label, exact = expert.label(env)
        observed.append(obs[0])
        labels.append(label[0])
        inexact += int(not bool(exact[0]))
        if beta >= 1.0 or float(torch.rand((), generator=generator)) < beta:
            action, by_expert = label, by_expert + 1
        else:
            with torch.no_grad():
                action = agent.act(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(action)
        if bool((terminated | truncated).any()):
            break
    return dict(obs=torch.stack(observed), actions=torch.stack(labels), inexact=inexact, by_expert=by_expert)


def _run_dir(args: Args) -> Path:
    return (
        Path(args.resume)
        if args.resume
        else Path(args.runs_dir) / (args.exp_name or f"{args.env_id}__{args.space}__dagger__{args.seed}")
    )


def _load(run_dir: Path) -> dict:
    path = run_dir / "data.pt"
    if not path.is_file():
        raise cli.UserError(f"--resume {run_dir}: no DAgger run there (no {path})")
    try:
        saved = torch.load(path, weights_only=True)
    except Exception as error:
        raise cli.UserError(f"{path} is damaged or not a DAgger run's ({type(error).__name__})") from None
    if not isinstance(saved, dict) or not {"args", "round", "agent", "obs", "actions"} <= set(saved):
        raise cli.UserError(f"{path} is not a DAgger run's data (it lacks its args, round, agent or states)")
    return saved


def main(args: Args) -> dict:
    run_dir = _run_dir(args)
    saved = _load(run_dir) if args.resume else None
    if saved is not None:  # the saved run's settings, with this call's number of rounds if given
        rounds = saved["args"]["rounds"] if args.rounds is None else args.rounds
        # a run saved without ``previous_action`` is one whose student observed it
        args = Args(**{"previous_action": True, **saved["args"], "rounds": rounds, "resume": str(run_dir)})
    args = replace(args, rounds=4 if args.rounds is None else args.rounds)
    check_args(args)
    if saved is None:
        if (run_dir / "data.pt").exists():
            raise cli.UserError(f"{run_dir} already holds a DAgger run: continue it with --resume {run_dir}")
        cli.check_can_make_dir(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = rundir.RunLock(run_dir)  # a second DAgger (or PPO) writing this run dir is refused
    try:
        return _rounds(args, saved, run_dir)
    finally:
        lock.release()


def _rounds(args: Args, saved: dict | None, run_dir: Path) -> dict:
    """Round 0 (or the round after the saved one) to ``args.rounds``, each saved as it ends."""
    student = imitation.student_env_kwargs(args.env_kwargs, args.previous_action)
    kwargs = ppo.make_env_kwargs(ppo.Args(env_id=args.env_id, space=args.space, env_kwargs=student))
    env = gym.make(args.env_id, num_envs=1, sim_backend="cpu", render_backend="none", **kwargs)
    expert = imitation.Expert(env)
    obs_dim, act_dim = env.observation_space.shape[-1], env.action_space.shape[-1]
    run_args = imitation.policy_args(args.env_id, args.space, args.seed, student)
    torch.manual_seed(args.seed)
    agent = ppo.Agent(obs_dim, act_dim, run_args)
    data = dict(obs=torch.zeros(0, obs_dim), actions=torch.zeros(0, act_dim))
    first = 0
    if saved is not None:
        agent.load_state_dict(saved["agent"])
        data, first = dict(obs=saved["obs"], actions=saved["actions"]), saved["round"] + 1
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(asdict(args), indent=1))
    log = rundir.CsvLog(run_dir / "dagger.csv", FIELDS, "round", first)  # drops rows a kill left after the saved round
    rows, writer = log.kept, SummaryWriter(str(run_dir), purge_step=len(data["obs"]) + 1 if first else None)
    print(
        f"[dagger] {args.env_id} | space {args.space} | rounds {first}..{args.rounds} x {args.episodes_per_round} "
        f"episodes | run dir {run_dir}",
        flush=True,
    )
    try:
        for r in range(first, args.rounds + 1):
            start, beta = time.perf_counter(), args.beta_decay**r if r else 1.0
            episodes = []
            for i in tqdm(range(args.episodes_per_round), desc=f"round {r}", unit="episode", leave=False):
                episodes.append(run_episode(env, expert, agent, beta, TRAIN_SEEDS + 100_000 * args.seed + 1000 * r + i))
            steps = sum(len(e["obs"]) for e in episodes)
            data = {k: torch.cat([data[k], *(e[k] for e in episodes)]) for k in data}
            if args.from_scratch:
                torch.manual_seed(args.seed * 1000 + r)
                agent = ppo.Agent(obs_dim, act_dim, run_args)
            loss = imitation.fit(
                agent,
                data["obs"],
                data["actions"],
                args.train_steps,
                args.batch_size,
                args.learning_rate,
                args.seed * 1000 + r,
            )
            result = ppo.evaluate(run_args, agent.eval(), args.eval_episodes)
            agent.train()
            row = dict(
                round=r,
                episodes=args.episodes_per_round,
                labelled_steps=len(data["obs"]),
                expert_share=sum(e["by_expert"] for e in episodes) / steps,
                inexact_share=sum(e["inexact"] for e in episodes) / steps,
                train_loss=loss,
                success_rate=result["success_rate"],
                success_rate_se=result["success_rate_se"],
                eval_return=result["mean_return"],
                seconds=time.perf_counter() - start,
            )
            log.write(row)
            rows.append(row)
            writer.add_scalar("eval/success_rate", row["success_rate"], row["labelled_steps"])
            writer.add_scalar("eval/return", row["eval_return"], row["labelled_steps"])
            writer.add_scalar("train/loss", loss, row["labelled_steps"])
            meta = dict(
                method="dagger",
                round=r,
                labelled_steps=row["labelled_steps"],
                success_rate=row["success_rate"],
                eval_episodes=args.eval_episodes,
            )
            for name in (f"round_{r}.pt", "latest.pt"):
                imitation.save_policy(run_dir / "checkpoints" / name, agent, run_args, meta)
            rundir.atomic_save(dict(args=asdict(args), round=r, agent=agent.state_dict(), **data), run_dir / "data.pt")
            print(
                f"[dagger] round {r}: {row['labelled_steps']} labelled steps (expert drove {row['expert_share']:.2f}, "
                f"inexact {row['inexact_share']:.3f}), loss {loss:.4f}, success {row['success_rate']:.2f} +- "
                f"{row['success_rate_se']:.2f} over {args.eval_episodes} episodes ({row['seconds']:.0f} s)",
                flush=True,
            )
    finally:
        log.close()
        writer.close()
        env.close()
    return dict(run_dir=str(run_dir), rows=rows)


def cli_main(argv=None):
    return cli.run(main, Args, prog="python -m asymdex_ms.dagger", description=__doc__, argv=argv)


if __name__ == "__main__":
    cli_main()
