"""docs/example_task.py is the one file a new task is: loaded as ``asymdex_ms/envs/tasks/touch_cap.py`` would be, its
start grasps made by the command its docstring names, it runs as a ManiSkill env. In a subprocess, so that
TouchCap-v1 is registered in no other test's process."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SCRIPT = """
import importlib.util, json, shutil, sys
from pathlib import Path

import gymnasium as gym
import torch

import asymdex_ms
from asymdex_ms.envs import grasps

shutil.copy(grasps.grasp_file("bottle_cap"), sys.argv[1])  # for the BottleCap-v1 beside it
grasps.GRASP_DIR = Path(sys.argv[1])  # the grasps it makes go to a temporary folder, not the package
spec = importlib.util.spec_from_file_location("asymdex_ms.envs.tasks.touch_cap", sys.argv[2])
module = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = module
spec.loader.exec_module(module)
made = grasps.synthesize("TouchCap-v1")
out = dict(grasps=str(made))
for space in ("sym", "asymdex"):
    env = gym.make("TouchCap-v1", num_envs=1, sim_backend="cpu", space=space)
    obs, info = env.reset(seed=0)
    rewards, distances = [], []
    g = torch.Generator().manual_seed(0)
    for _ in range(10):
        action = torch.rand(env.action_space.shape, generator=g) * 2 - 1
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(float(reward[0]))
        distances.append(float(info["tip_distance"][0]))
    out[space] = dict(obs_dim=obs.shape[-1], act_dim=env.action_space.shape[-1], rewards=rewards,
                      distances=distances, success=bool(info["success"][0]), fail=bool(info["fail"][0]))
    env.close()
    reference = gym.make("BottleCap-v1", num_envs=1, sim_backend="cpu", space=space)
    out[space]["bottle_cap_dims"] = [reference.observation_space.shape[-1], reference.action_space.shape[-1]]
    reference.close()
print(json.dumps(out))
"""


def test_the_example_task_gets_its_grasps_and_runs_in_every_space(tmp_path):
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path), str(ROOT / "docs" / "example_task.py")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert Path(out["grasps"]) == tmp_path / "touch_cap.json" and json.loads(Path(out["grasps"]).read_text())
    for space in ("sym", "asymdex"):
        run = out[space]
        assert [run["obs_dim"], run["act_dim"]] == run["bottle_cap_dims"]  # BottleCap-v1's spaces
        assert all(abs(r) < 1e3 for r in run["rewards"])
        assert min(run["distances"]) > 0.02 and not run["success"]  # random actions do not touch the cap's top
        assert not run["fail"]  # the bottle stays in its grasp
