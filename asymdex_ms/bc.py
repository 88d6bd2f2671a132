"""Behaviour cloning from demonstration files: ``python -m asymdex_ms.bc --env-id Switch-v1 --demos DIR/Switch-v1.h5``.

The demos are ManiSkill trajectory files (``python -m asymdex_ms.solve --record-dir DIR``: env states and actions of
each step). The observations are made anew from the recorded env states in the requested space, and each recorded
action becomes that space's action from the same state (``envs.convert``), so one file serves every space; the
previous action a Shadow task observes is the converted one, and the observation noise is the recorded one in the
file's own space, a fresh draw in another. The last ``--val-fraction`` of the demos are held out for a validation
loss; the actor is trained on the rest (``imitation.fit``), evaluated as ``ppo --evaluate`` evaluates a checkpoint,
and written as a policy checkpoint (``runs/<exp-name>/checkpoints/latest.pt``, with ``bc.json`` beside it).
"""

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import gymnasium as gym
import h5py
import numpy as np
import torch

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli, imitation, ppo
from asymdex_ms.envs import spaces
from asymdex_ms.envs.convert import convert


@dataclass
class Args:
    env_id: str = "Switch-v1"
    """the task the demos are of"""
    demos: Path | None = None
    """a ManiSkill trajectory file (.h5, its .json beside it)"""
    space: Literal["sym", "asym", "rel", "asymdex"] = "asymdex"
    """the space the policy observes and acts in"""
    num_demos: int | None = None
    """use the file's first K demos (default: all)"""
    val_fraction: float = 0.1
    """the share of the demos held out for the validation loss (at least one)"""
    train_steps: int = 4000
    batch_size: int = 256
    learning_rate: float = 1e-3
    """Adam's learning rate at the start of each fit; it anneals to zero on a cosine"""
    eval_episodes: int = 50
    seed: int = 1
    exp_name: str | None = None
    """run name; default <env-id>__<space>__bc<K>__<seed>"""
    runs_dir: str = "runs"
    previous_action: bool = False
    """the student observes its previous action (the Shadow tasks' observation holds it, as in the paper); a student
    that sees it learns to repeat it"""
    env_kwargs: dict = field(default_factory=dict)
    """extra kwargs for gym.make as NAME VALUE pairs, as ppo's"""


def read_demos(path: Path, env_id: str, space: str) -> tuple:
    """The trajectory file's metadata and its HDF5 file, or a UserError naming what is wrong."""
    if path is None:
        raise cli.UserError("--demos FILE is needed: a trajectory file of python -m asymdex_ms.solve --record-dir")
    path, meta_path = Path(path), Path(path).with_suffix(".json")
    if not path.is_file():
        raise cli.UserError(f"no demos at {path}")
    if not meta_path.is_file():
        raise cli.UserError(f"{path} has no {meta_path.name} beside it (ManiSkill writes the two together)")
    try:
        meta = json.loads(meta_path.read_text())
        demos = h5py.File(path, "r")
        names = [f"traj_{e['episode_id']}" for e in meta["episodes"]]
        missing = [n for n in names if n not in demos]
        incomplete = [n for n in names if n in demos and not {"actions", "env_states"} <= set(demos[n])]
        recorded_id = meta["env_info"]["env_id"]
        source = meta["env_info"]["env_kwargs"].get("space", imitation.SOURCE_SPACE)
        spaces.get_space(source)
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise cli.UserError(f"{path} is damaged ({type(error).__name__}: {error})") from None
    if missing or incomplete:
        raise cli.UserError(f"{path} is damaged: {(missing + incomplete)[:3]} missing or without actions and states")
    if recorded_id != env_id:
        raise cli.UserError(f"{path} holds demos of {recorded_id}, not {env_id}")
    relative = "relative_base" in spaces.get_space(space).action
    if relative and "relative_base" not in spaces.get_space(source).action:
        raise cli.UserError(
            f"{path} acts in space {source!r}, whose world base actions the {space!r} space cannot take"
        )
    return meta, demos, source


def _state_at(group, t: int):
    return {
        k: _state_at(v, t) if isinstance(v, h5py.Group) else torch.from_numpy(np.asarray(v[t]))
        for k, v in group.items()
    }


def regenerate(env, demo, source: str) -> tuple:
    """A demo's observations in the env's space and its actions as that space's: (obs (T, d), actions (T, k),
    steps a space could not express exactly)."""
    u = env.unwrapped
    same = u.space.name == source
    prev = torch.zeros(1, env.action_space.shape[-1])
    observed, labels, inexact = [], [], 0
    for t in range(len(demo["actions"])):
        state = _state_at(demo["env_states"], t)
        state["task"]["prev_action"] = prev
        if not same and "observation_noise" in state["task"]:
            u._draw_observation_noise()
            state["task"]["observation_noise"] = {k: v.clone() for k, v in u._observation_noise.items()}
        u.set_state_dict(state)
        observed.append(u.get_obs().reshape(-1))
        prev, exact = convert(u, torch.from_numpy(np.asarray(demo["actions"][t]))[None], source, u.space.name)
        labels.append(prev[0])
        inexact += int(not bool(exact[0]))
    return torch.stack(observed), torch.stack(labels), inexact


def main(args: Args) -> dict:
    for name in ("train_steps", "batch_size", "eval_episodes"):
        if getattr(args, name) < 1:
            raise cli.UserError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if not 0.0 < args.val_fraction < 1.0:
        raise cli.UserError(f"--val-fraction must be in (0, 1), got {args.val_fraction}")
    cli.check_env_id(args.env_id)
    imitation.check_env_kwargs(args.env_kwargs)
    meta, demos, source = read_demos(args.demos, args.env_id, args.space)
    available = len(meta["episodes"])
    k = available if args.num_demos is None else args.num_demos
    if k < 2 or k > available:
        raise cli.UserError(
            f"--num-demos {k}: the file holds {available} demos, and at least 2 are needed (one held out)"
        )
    run_dir = Path(args.runs_dir) / (args.exp_name or f"{args.env_id}__{args.space}__bc{k}__{args.seed}")
    cli.check_can_make_dir(run_dir)
    student = imitation.student_env_kwargs(args.env_kwargs, args.previous_action)
    kwargs = ppo.make_env_kwargs(ppo.Args(env_id=args.env_id, space=args.space, env_kwargs=student))
    env = gym.make(args.env_id, num_envs=1, sim_backend="cpu", render_backend="none", **kwargs)
    env.reset(seed=args.seed)
    held_out = max(1, math.ceil(args.val_fraction * k))
    parts = dict(train=[], val=[])
    inexact = steps = 0
    try:
        for i, episode in enumerate(meta["episodes"][:k]):
            obs, actions, off = regenerate(env, demos[f"traj_{episode['episode_id']}"], source)
            parts["train" if i < k - held_out else "val"].append((obs, actions))
            inexact, steps = inexact + off, steps + len(obs)
    finally:
        env.close()
        demos.close()
    train_obs, train_actions = (torch.cat(x) for x in zip(*parts["train"], strict=True))
    val_obs, val_actions = (torch.cat(x) for x in zip(*parts["val"], strict=True))
    run_args = imitation.policy_args(args.env_id, args.space, args.seed, student)
    torch.manual_seed(args.seed)
    agent = ppo.Agent(train_obs.shape[1], train_actions.shape[1], run_args)
    loss = imitation.fit(
        agent, train_obs, train_actions, args.train_steps, args.batch_size, args.learning_rate, args.seed
    )
    result = dict(
        env_id=args.env_id,
        space=args.space,
        demos=str(args.demos),
        source_space=source,
        num_demos=k,
        held_out=held_out,
        train_samples=len(train_obs),
        inexact_share=inexact / steps,
        train_loss=loss,
        val_loss=imitation.mse(agent.eval(), val_obs, val_actions),
    )
    result.update(ppo.evaluate(run_args, agent, args.eval_episodes))
    imitation.save_policy(run_dir / "checkpoints" / "latest.pt", agent, run_args, dict(method="bc", **result))
    (run_dir / "bc.json").write_text(
        json.dumps(dict(result, args=asdict(args) | dict(demos=str(args.demos))), indent=1)
    )
    print(
        f"[bc] {args.env_id} | space {args.space} | {k} demos ({held_out} held out, {len(train_obs)} steps): "
        f"train loss {loss:.4f}, validation loss {result['val_loss']:.4f}; success {result['success_rate']:.2f} +- "
        f"{result['success_rate_se']:.2f} over {args.eval_episodes} episodes; {run_dir}/checkpoints/latest.pt"
    )
    return result


def cli_main(argv=None):
    return cli.run(main, Args, prog="python -m asymdex_ms.bc", description=__doc__, argv=argv)


if __name__ == "__main__":
    cli_main()
