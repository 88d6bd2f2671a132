"""The two-stage pipeline and its baselines: equal budgets, and a short run of each method end to end."""
import json
from pathlib import Path

import gymnasium as gym
import pytest
from mani_skill.utils.registration import REGISTERED_ENVS

from asymdex_ms.grasp import acquisition, two_stage

CONFIGS = sorted((Path(__file__).parent.parent / "baselines" / "two_stage").glob("*.json"))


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
    trained = {}
    for method in ("asymdex", "2-stage-sym", "monolithic"):
        cfg = two_stage.Train(config=config, method=method, total_timesteps=256, num_envs=1, num_steps=16, runs_dir=str(tmp_path))
        run = two_stage.train(cfg)
        record = json.loads((run / "stages.json").read_text())
        assert all(s["trained_steps"] == s["planned_steps"] for s in record["stages"])
        trained[method] = sum(s["trained_steps"] for s in record["stages"])
        result = two_stage.evaluate(two_stage.Evaluate(run=str(run), episodes=1))
        assert 0.0 <= result["success_rate"] <= 1.0 and result["total_timesteps"] == trained[method]
        if method != "monolithic":
            assert result["grasp_rate"] in (0.0, 1.0)
    assert set(trained.values()) == {256}
    # a finished run is not trained again
    latest = tmp_path / "BottleCap-v1__asymdex__1" / "interaction" / "checkpoints" / "latest.pt"
    mtime = latest.stat().st_mtime
    two_stage.train(two_stage.Train(config=config, method="asymdex", total_timesteps=256, num_envs=1, num_steps=16, runs_dir=str(tmp_path)))
    assert latest.stat().st_mtime == mtime
