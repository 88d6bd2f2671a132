"""The two-stage pipeline and its baselines: equal budgets, and a short run of each method end to end."""

import json

import gymnasium as gym
import pytest
import torch
from mani_skill.utils.registration import REGISTERED_ENVS

from asymdex_ms import configs, ppo
from asymdex_ms.grasp import acquisition, two_stage

CONFIGS = sorted(configs.TWO_STAGE.glob("*.json"))


def test_there_is_a_config_per_tabletop_task():
    assert [c.stem for c in CONFIGS] == ["BlockInCup-v1", "BottleCap-v1"]


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
@pytest.mark.parametrize("total,batch", [(10_000_000, 2048 * 32), (10_000, 64), (300, 16), (4096, 4096 // 3)])
def test_every_method_gets_the_same_env_steps(path, total, batch):
    config = two_stage.load_config(str(path))
    totals = {}
    for method in config["methods"]:
        stages = two_stage.plan(config, method, total, batch)
        assert all(s.timesteps % batch == 0 and s.timesteps > 0 for s in stages)
        totals[method] = sum(s.timesteps for s in stages)
    assert len(set(totals.values())) == 1, totals
    assert totals["asymdex"] == (total // batch) * batch


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_methods_are_the_papers(path):
    config = two_stage.load_config(str(path))
    env_cls = gym.spec(config["env_id"])
    table_roles = set(REGISTERED_ENVS[config["env_id"]].cls.table_starts)
    for method, space in [("asymdex", "asymdex"), ("2-stage-sym", "sym")]:
        stages = two_stage.plan(config, method, 10**6, 1000)
        grasps = [s for s in stages if s.kind == "grasp"]
        assert {s.env_kwargs["grasp_roles"] for s in grasps} == table_roles  # a grasp policy per grasping hand
        assert [s.space for s in stages if s.kind == "interaction"] == [space]
    (mono,) = two_stage.plan(config, "monolithic", 10**6, 1000)
    assert mono.kind == "monolithic" and mono.env_kwargs["start"] == "table"
    # one episode has the time of both stages: the grasp phase and the task's own length
    assert mono.env_kwargs["max_episode_steps"] == env_cls.max_episode_steps + acquisition.GRASP_STEPS


def test_bad_plans_raise(tmp_path):
    config = two_stage.load_config(str(CONFIGS[1]))
    with pytest.raises(ValueError, match="method must be one of"):
        two_stage.plan(config, "asym", 10**6, 1000)
    with pytest.raises(ValueError, match="fewer than one batch"):
        two_stage.plan(config, "asymdex", 1000, 1000)
    bad = dict(config, methods=dict(asymdex=[dict(kind="grasp", grasp_roles="facilitating", share=0.5)]))
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="add up to 1"):
        two_stage.load_config(str(tmp_path / "bad.json"))


def test_each_method_trains_its_budget_and_evaluates_from_the_table(tmp_path):
    """A short CPU run of every BottleCap-v1 method: the trained steps add up to the same total, and the
    pipeline evaluation runs grasp -> switch -> interaction (or the monolithic policy) from the table."""
    config = str(CONFIGS[1])
    small = dict(total_timesteps=256, num_envs=1, num_steps=16, runs_dir=str(tmp_path))
    trained, reported = {}, []
    for method in ("asymdex", "2-stage-sym", "monolithic"):
        run = two_stage.train(two_stage.Train(config=config, method=method, **small), on_update=reported.append)
        record = json.loads((run / "stages.json").read_text())
        # every update of every stage reaches the caller (the grid's progress display), named by its stage
        updates = [s["name"] for s in record["stages"] for _ in range(s["trained_steps"] // 16)]
        assert [r["stage"] for r in reported] == updates
        reported.clear()
        assert all(s["trained_steps"] == s["planned_steps"] for s in record["stages"])
        trained[method] = sum(s["trained_steps"] for s in record["stages"])
        result = two_stage.evaluate(two_stage.Evaluate(run=str(run), episodes=1))
        assert json.loads((run / "evaluation.json").read_text()) == result
        assert result["episodes"] == 1 and result["total_timesteps"] == trained[method]
        assert ("grasp_rate" in result) == (method != "monolithic")
    assert set(trained.values()) == {256}
    # a finished run is not trained again
    latest = tmp_path / "BottleCap-v1__asymdex__1" / "interaction" / "checkpoints" / "latest.pt"
    mtime = latest.stat().st_mtime
    two_stage.train(two_stage.Train(config=config, method="asymdex", **small))
    assert latest.stat().st_mtime == mtime


class _ScriptedGrasp:
    """Stands in for a trained grasp policy: the annotation's scripted closing, as finger-target actions."""

    def __init__(self, env_id, role):
        from asymdex_ms.grasp.pregrasp import load_pregrasps

        env = gym.make(env_id, start="table", phase="grasp", grasp_roles=role, num_envs=1, sim_backend="cpu")
        u = env.unwrapped
        self.role, self.step = role, 0
        annotation = load_pregrasps(u.grasp_name)[role]
        names = getattr(u, role).action_joint_names
        start = torch.tensor([[annotation.fingers.get(j, 0.0) for j in names]])
        closed = torch.tensor([[annotation.close.get(j, 0.0) for j in names]])
        self.actions = [
            u.acquisition.grasp_action({role: start + min(1.0, (k + 1) / acquisition.CLOSE_STEPS) * (closed - start)})
            for k in range(acquisition.GRASP_STEPS)
        ]
        env.close()

    def act(self, obs, deterministic=True):
        self.step += 1
        return self.actions[(self.step - 1) % acquisition.GRASP_STEPS]


class _StillInteraction(torch.nn.Module):
    """Stands in for an interaction policy: zero actions (hold every target)."""

    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.obs_rms = ppo.RunningMeanStd(obs_dim)
        self.act_dim = act_dim

    def act(self, obs, deterministic=True):
        return torch.zeros(len(obs), self.act_dim)


@pytest.mark.slow
def test_pipeline_switches_on_a_firm_grasp_then_runs_the_interaction_policy():
    in_hand = gym.make("BottleCap-v1", space="asymdex", num_envs=1, sim_backend="cpu")
    obs_dim, act_dim = in_hand.observation_space.shape[-1], in_hand.action_space.shape[-1]
    in_hand.close()
    grasp = {"facilitating": _ScriptedGrasp("BottleCap-v1", "facilitating")}
    kwargs = dict(space="asymdex")
    result = two_stage.run_pipeline(
        "BottleCap-v1", grasp, _StillInteraction(obs_dim, act_dim), kwargs, episodes=2, seed=0
    )
    assert result["grasp_rate"] > 0  # the scripted closing holds (the switch fires on 7 of 8 seeds tried)
    assert result["success_rate"] == 0.0  # a still dominant hand does not take the cap off
    with pytest.raises(ValueError, match="interaction policy takes"):
        two_stage.run_pipeline(
            "BottleCap-v1", grasp, _StillInteraction(obs_dim + 1, act_dim), kwargs, episodes=1, seed=0
        )
    with pytest.raises(ValueError, match="grasps with"):
        two_stage.run_pipeline("BottleCap-v1", {}, _StillInteraction(obs_dim, act_dim), kwargs, episodes=1, seed=0)


def test_stage_ppo_arguments_reach_the_trainer(tmp_path):
    config = two_stage.load_config(str(CONFIGS[1]))
    (grasp, _) = two_stage.plan(config, "asymdex", 10**6, 1000)
    assert grasp.ppo == {"init_log_std": -2.0}  # finger-target actions explore with a smaller std
    bad = dict(config, methods=dict(asymdex=[dict(kind="interaction", space="asymdex", share=1.0, ppo=dict(lr=1))]))
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"unknown PPO arguments \['lr'\]"):
        two_stage.load_config(str(tmp_path / "bad.json"))
