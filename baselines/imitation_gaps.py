"""Where an imitation policy leaves its expert: roll the policy out (deterministic, one CPU env, the test seeds
``seed + 20000 + i`` of ``docs/results/imitation.md``) with the reference solution labelling every state it visits,
and print per episode whether it succeeded, the step at which the solution entered each of its phases along the
policy's own trajectory, and the mean gap |policy action - label| per part of the action (the fingers, the move,
the turn; action units, the box is [-1, 1]).

    python baselines/imitation_gaps.py CHECKPOINT EPISODES

A policy that never reaches a phase the solution enters by a test (an alignment), or a gap that is large on one
part only, says what the student misses: a reference it cannot observe, a drift its labels do not correct, a
precision it does not reach.
"""

import sys

import gymnasium as gym
import numpy as np
import torch

from asymdex_ms import imitation, ppo


def main(checkpoint: str, episodes: int):
    agent, args = ppo.load_agent(checkpoint)
    if args.space != "asymdex":
        raise SystemExit(f"{checkpoint}: a policy of the {args.space} space; the parts are those of asymdex")
    env = gym.make(args.env_id, num_envs=1, sim_backend="cpu", render_backend="none", **ppo.make_env_kwargs(args))
    expert = imitation.Expert(env)
    fingers = env.action_space.shape[-1] - 6  # the asymdex space: the fingers, then the move and the turn
    for episode in range(episodes):
        obs, _ = env.reset(seed=args.seed + 20_000 + episode)
        expert.reset(env)
        phases, gaps, success = [], [], False
        while True:
            obs = torch.as_tensor(obs, dtype=torch.float32).view(1, -1)
            label, _ = expert.label(env)
            with torch.no_grad():
                action = agent.act(obs, deterministic=True)
            phases.append(int(getattr(expert.solution, "phase", torch.zeros(1))[0]))
            gaps.append((action - label.clamp(-1, 1)).abs()[0].numpy())
            obs, _, terminated, truncated, info = env.step(action)
            success |= bool(info["success"].any())
            if bool((terminated | truncated).any()):
                break
        phases, gaps = np.array(phases), np.array(gaps)
        entered = {int(p): int(np.argmax(phases == p)) for p in np.unique(phases)}
        print(
            f"seed {args.seed + 20_000 + episode}: success {int(success)}, {len(phases)} steps, phases entered at "
            f"steps {entered}, gap fingers {gaps[:, :fingers].mean():.3f} move {gaps[:, fingers:-3].mean():.3f} "
            f"turn {gaps[:, -3:].mean():.3f}",
            flush=True,
        )
    env.close()


if __name__ == "__main__":
    torch.set_num_threads(1)
    main(sys.argv[1], int(sys.argv[2]))
