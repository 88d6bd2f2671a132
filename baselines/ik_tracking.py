"""IK tracking error of the arm-carried hand bases: `python baselines/ik_tracking.py`.

For random feasible targets (the base pose at the task's start joint angles plus U(-0.3, 0.3) rad on every
joint), the base target is set and the env runs 90 control steps (1.5 s) with zero actions. Reported per hand:
the error between the simulated hand base (its link pose) and the target, median and 95th percentile, and how
many control steps the IK counted a target unreachable. Targets where the arm ends up blocked by contact (a
joint more than 0.1 rad from its target, e.g. a hand pushed into the other hand) are counted and reported
apart: that error is the collision's, not the IK's. The env's bound on how far a base target may lead the base
(``max_base_lead``) is lifted: it would pull these targets back, and the base would stop short of them.
"""

import json
import sys

import gymnasium as gym
import torch

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms.geometry import se3


def measure(env_id="BlockInCupArm-v1", targets=30, steps=90, seed=0) -> dict:
    env = gym.make(
        env_id, space="sym", num_envs=1, observation_noise=False, action_noise=False, randomize_friction=False
    )
    u = env.unwrapped
    u.max_base_lead = (float("inf"), float("inf"))  # the targets jump 0.3 rad per joint: no lead bound here
    g = torch.Generator().manual_seed(seed)
    rows = {}
    for role in ("dominant", "facilitating"):
        agent = getattr(u, role)
        position, rotation, unreachable, blocked = [], [], 0, 0
        for k in range(targets):
            env.reset(seed=seed + k)
            start = u.hand_starts[role].nominal()
            goal_p, goal_q = agent.base_pose(start + (torch.rand(1, 7, generator=g) * 2 - 1) * 0.3)
            u._base_target[role] = (goal_p, goal_q)
            for _ in range(steps):
                _, _, _, _, info = env.step(torch.zeros(env.action_space.shape))
                unreachable += int(info["unreachable_base_targets"][0])
            lag = (u._base_joint_target[role] - agent.robot.get_qpos()[:, agent.root_qpos_index]).abs().max()
            if lag > 0.1:
                blocked += 1
                continue
            link = agent.base_link.pose
            position.append((link.p - goal_p).norm().item())
            rotation.append(se3.rotation_error(link.q, goal_q).norm().item())
        p, r = torch.tensor(position), torch.tensor(rotation)
        rows[role] = dict(
            agent=agent.uid,
            targets=targets,
            blocked_by_contact=blocked,
            position_median_mm=1000 * p.median().item(),
            position_p95_mm=1000 * p.quantile(0.95).item(),
            rotation_median_deg=float(torch.rad2deg(r.median())),
            rotation_p95_deg=float(torch.rad2deg(r.quantile(0.95))),
            unreachable_steps=unreachable,
        )
    env.close()
    return rows


if __name__ == "__main__":
    result = measure(*sys.argv[1:2])
    print(json.dumps(result, indent=1))
