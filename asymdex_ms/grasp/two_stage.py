"""Grasp, then interact (Sec. 4.4 and 5.3): train each method's stages with the same total number of env
interactions, and evaluate the whole pipeline from the table.

A config (a file, or a packaged one by env id: ``asymdex_ms/configs/two_stage/<env-id>.json``) gives the total
budget and, per method, its stages and their shares of it:

- ``grasp``: a grasp policy for one hand (``grasp_roles``), in the env's grasp phase (Appendix B);
  its actions are finger targets, so it explores with a smaller initial std (``"ppo": {"init_log_std": -2.0}``:
  a stage may set any PPO argument that way);
- ``interaction``: the interaction policy in a space (``space``), trained from the in-hand start, which is
  where the grasp phase's scripted lift brings the objects;
- ``monolithic``: one policy from the table, with the task reward only (hands start at their pre-grasps).

Each stage's budget is a whole number of PPO batches; the last stage takes what the others leave, so every
method trains for exactly the same number of env steps.

Pipeline evaluation: reset from the table; run the grasp policies (all grasping hands at once) through the
grasp phase; switch to the interaction policy where the firm-grasp test passes (``Acquisition.grasp_firm``:
the lift finished, each object 5 cm above where it rested and steady in its hand for 10 steps); an episode
succeeds if it switched and the task then succeeds within the task's episode length. A monolithic run is
evaluated on its own env (success at any step of ``GRASP_STEPS`` + the task's length).

    python -m asymdex_ms.grasp.two_stage train --config BottleCap-v1 --method asymdex
    python -m asymdex_ms.grasp.two_stage evaluate --run runs/two_stage/BottleCap-v1__asymdex__1
"""

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import gymnasium as gym
import numpy as np
import torch

from asymdex_ms import cli, configs, ppo
from asymdex_ms.grasp import acquisition

STAGE_KINDS = ("grasp", "interaction", "monolithic")


@dataclass(frozen=True)
class Stage:
    name: str
    kind: str
    timesteps: int
    space: str | None = None  # the space of an interaction or monolithic stage (the grasp phase has its own)
    env_kwargs: dict = field(default_factory=dict)
    ppo: dict = field(default_factory=dict)  # PPO arguments of this stage that differ from the trainer's defaults


def load_config(config: str) -> dict:
    """A two-stage config from a file, or a packaged one by its env id (``asymdex_ms/configs/two_stage/``)."""
    try:
        path = configs.resolve(config, configs.TWO_STAGE)
    except FileNotFoundError as error:
        raise cli.UserError(f"--config {error}") from None
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise cli.UserError(f"--config {path} is not valid JSON ({error})") from None
    for method, stages in config["methods"].items():
        for stage in stages:
            if stage["kind"] not in STAGE_KINDS:
                raise ValueError(f"{path}: stage kind must be one of {list(STAGE_KINDS)}, got {stage['kind']!r}")
            if stage["kind"] == "grasp" and stage.get("grasp_roles") not in ("dominant", "facilitating"):
                raise ValueError(f"{path}: a grasp stage trains one hand: grasp_roles 'dominant' or 'facilitating'")
            if stage["kind"] != "grasp" and stage.get("space") not in ("sym", "asym", "rel", "asymdex"):
                raise ValueError(f"{path}: a {stage['kind']} stage needs a space: sym, asym, rel or asymdex")
            unknown = sorted(set(stage.get("ppo", {})) - set(ppo.Args.__dataclass_fields__))
            if unknown:
                raise ValueError(f"{path}: unknown PPO arguments {unknown}")
        if abs(sum(s["share"] for s in stages) - 1.0) > 1e-9:
            raise ValueError(f"{path}: the shares of {method!r} must add up to 1")
    return config


def plan(config: dict, method: str, total_timesteps: int, batch_size: int) -> list:
    """The method's stages with their env steps: whole batches, summing to the same total for every method."""
    if method not in config["methods"]:
        raise ValueError(f"method must be one of {sorted(config['methods'])}, got {method!r}")
    batches = total_timesteps // batch_size
    if batches < len(config["methods"][method]):
        raise ValueError(f"{total_timesteps} steps are fewer than one batch ({batch_size}) per stage")
    stages, used = [], 0
    specs = config["methods"][method]
    for i, spec in enumerate(specs):
        later = len(specs) - 1 - i  # each later stage keeps at least one batch
        n = batches - used if later == 0 else min(max(1, int(spec["share"] * batches)), batches - used - later)
        used += n
        env_kwargs, space = {}, spec.get("space")
        if spec["kind"] == "grasp":
            env_kwargs = dict(start="table", phase="grasp", grasp_roles=spec["grasp_roles"])
            name = f"grasp_{spec['grasp_roles']}"
        elif spec["kind"] == "monolithic":
            steps = gym.spec(config["env_id"]).max_episode_steps + acquisition.GRASP_STEPS
            env_kwargs = dict(start="table", max_episode_steps=steps)
            name = "monolithic"
        else:
            name = "interaction"
        stages.append(Stage(name, spec["kind"], n * batch_size, space, env_kwargs, spec.get("ppo", {})))
    return stages


@dataclass
class Train:
    """Train every stage of one method (a stage already trained is skipped; an interrupted one resumes)."""

    config: str
    """the method's config: a file, or a packaged one by env id (BottleCap-v1, BlockInCup-v1)"""
    method: str = "asymdex"
    """a method of the config: asymdex, 2-stage-sym or monolithic in the shipped ones"""
    total_timesteps: int | None = None
    """env steps for all the method's stages together; default: the config's"""
    num_envs: int | None = None
    """parallel envs per stage; default as in asymdex_ms.ppo"""
    num_steps: int = 32
    """PPO rollout length per env per update"""
    seed: int = 1
    """the seed of every stage"""
    runs_dir: str = "runs/two_stage"
    """the run is <runs-dir>/<env-id>__<method>__<seed>"""
    sim_backend: Literal["auto", "cpu", "gpu"] = "auto"
    """ManiSkill's sim for every stage, as in asymdex_ms.ppo"""
    track: bool = False
    """log every stage to Weights & Biases too (asymdex_ms.ppo's --track), grouped by the run"""
    wandb_project: str = "asymdex_ms"
    """with --track: the W&B project"""
    wandb_entity: str | None = None
    """with --track: the W&B entity"""
    wandb_group: str | None = None
    """with --track: the stages' W&B group is <wandb-group>/<run name> (default: the run's name)"""


@dataclass
class Evaluate:
    """Evaluate a trained method from the table."""

    run: str
    """a two-stage run dir (with its stages.json)"""
    episodes: int = 20
    """evaluation episodes (seeds seed+10000, ...)"""
    seed: int = 1
    """the evaluation seed"""


def train(cfg: Train, on_update=None) -> Path:
    """Train the method's stages in order; ``on_update`` gets each update's progress row with its ``stage``."""
    config = load_config(cfg.config)
    budget = cfg.total_timesteps or config["total_timesteps"]
    checked = ppo.Args(env_id=config["env_id"], num_envs=cfg.num_envs, sim_backend=cfg.sim_backend, track=cfg.track)
    num_envs = ppo.resolved(checked)
    num_envs = num_envs.num_envs
    stages = plan(config, cfg.method, budget, num_envs * cfg.num_steps)
    run_dir = Path(cfg.runs_dir) / f"{config['env_id']}__{cfg.method}__{cfg.seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    total = sum(s.timesteps for s in stages)  # the budget in whole batches
    record = dict(env_id=config["env_id"], method=cfg.method, total_timesteps=total, stages=[])
    for stage in stages:
        stage_dir = run_dir / stage.name
        args = ppo.Args(
            env_id=config["env_id"],
            space=stage.space or "asymdex",
            env_kwargs=stage.env_kwargs,
            total_timesteps=stage.timesteps,
            num_envs=num_envs,
            num_steps=cfg.num_steps,
            seed=cfg.seed,
            exp_name=stage.name,
            runs_dir=str(run_dir),
            sim_backend=cfg.sim_backend,
            track=cfg.track,
            wandb_project=cfg.wandb_project,
            wandb_entity=cfg.wandb_entity,
            wandb_group=run_dir.name if cfg.wandb_group is None else f"{cfg.wandb_group}/{run_dir.name}",
            **stage.ppo,
        )
        latest = stage_dir / "checkpoints" / "latest.pt"
        done = latest.exists() and ppo.load_checkpoint(latest)["global_step"] >= stage.timesteps
        if not done:  # an interrupted stage raises cli.Interrupted here, and the same command resumes it
            report = None if on_update is None else (lambda row, name=stage.name: on_update({**row, "stage": name}))
            resume = ppo.Args(resume=str(stage_dir), total_timesteps=stage.timesteps)
            ppo.train(resume if latest.exists() else args, on_update=report)
        trained = ppo.load_checkpoint(latest)["global_step"]
        record["stages"].append(
            dict(
                name=stage.name,
                kind=stage.kind,
                space=stage.space,
                env_kwargs=stage.env_kwargs,
                planned_steps=stage.timesteps,
                trained_steps=trained,
            )
        )
        (run_dir / "stages.json").write_text(json.dumps(record, indent=1))
    return run_dir


def run_pipeline(
    env_id: str, grasp_agents: dict, interaction_agent, interaction_kwargs: dict, episodes: int, seed: int
):
    """Episodes from the table: grasp policies, the firm-grasp switch, then the interaction policy (CPU sim,
    one env; ``interaction_kwargs``: the env kwargs the interaction policy trained with, e.g. its space).
    Returns the grasp (switch) rate, the pipeline success rate and its standard error."""
    kwargs = dict(interaction_kwargs, start="table", phase="grasp", num_envs=1, sim_backend="cpu", obs_mode="state")
    env = gym.make(env_id, **kwargs)
    u = env.unwrapped
    grasping = u.acquisition
    if set(grasp_agents) != set(grasping.grasp_roles):
        raise ValueError(
            f"{env_id} grasps with {list(grasping.grasp_roles)}; got grasp policies for {sorted(grasp_agents)}"
        )
    u.reset(seed=seed)
    u.hand_over()  # check, before any episode, that the interaction policy fits the interaction phase
    if u.get_obs().shape[-1] != interaction_agent.obs_rms.mean.shape[0]:
        raise ValueError(
            f"the interaction policy takes {interaction_agent.obs_rms.mean.shape[0]} observations; "
            f"{env_id} with {interaction_kwargs} gives {u.get_obs().shape[-1]}"
        )
    task_steps = gym.spec(env_id).max_episode_steps
    switched, succeeded = [], []
    for episode in range(episodes):
        u.reset(seed=seed + 10_000 + episode)
        with torch.no_grad():
            for _ in range(acquisition.GRASP_STEPS):
                action = [
                    grasp_agents[r].act(grasping.grasp_observation(r), deterministic=True) for r in grasping.grasp_roles
                ]
                u.step(torch.cat(action, dim=-1))
            firm = bool(grasping.grasp_firm().all())
            success = False
            if firm:
                u.hand_over()
                obs = u.get_obs()
                for _ in range(task_steps):
                    obs, _, terminated, _, info = u.step(interaction_agent.act(obs, deterministic=True))
                    success |= bool(info["success"].any())
                    if terminated.any():
                        break
        switched.append(firm)
        succeeded.append(success)
    env.close()
    return dict(grasp_rate=float(np.mean(switched)), **ppo.success_rate(succeeded), episodes=episodes)


def evaluate(cfg: Evaluate) -> dict:
    run_dir = Path(cfg.run)
    if not (run_dir / "stages.json").is_file():
        raise cli.UserError(f"--run {run_dir}: no two-stage run there (no stages.json)")
    record = json.loads((run_dir / "stages.json").read_text())
    checkpoint = lambda stage: run_dir / stage["name"] / "checkpoints" / "latest.pt"  # noqa: E731
    stages = {s["kind"]: s for s in record["stages"] if s["kind"] != "grasp"}
    if "monolithic" in stages:
        agent, args = ppo.load_agent(checkpoint(stages["monolithic"]))
        args.seed = cfg.seed
        result = ppo.evaluate(args, agent, cfg.episodes)
    else:
        grasp_stages = [s for s in record["stages"] if s["kind"] == "grasp"]
        grasps = {s["env_kwargs"]["grasp_roles"]: ppo.load_agent(checkpoint(s))[0] for s in grasp_stages}
        interaction, interaction_args = ppo.load_agent(checkpoint(stages["interaction"]))
        trained_with = ppo.make_env_kwargs(interaction_args)  # space, alpha, env kwargs
        result = run_pipeline(record["env_id"], grasps, interaction, trained_with, cfg.episodes, cfg.seed)
    result = dict(method=record["method"], env_id=record["env_id"], total_timesteps=record["total_timesteps"], **result)
    (run_dir / "evaluation.json").write_text(json.dumps(result, indent=1))
    return result


def main(cmd: Train | Evaluate):
    if isinstance(cmd, Train):
        print(f"trained in {train(cmd)}")
    else:
        print(json.dumps(evaluate(cmd), indent=1))


def cli_main(argv=None):
    return cli.run(main, Train | Evaluate, prog="python -m asymdex_ms.grasp.two_stage", description=__doc__, argv=argv)


if __name__ == "__main__":
    cli_main()
