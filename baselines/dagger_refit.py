"""Refit a DAgger run's labelled states from scratch with more minibatches, then evaluate: whether the loss a run's
rounds end at is too little training or labels that conflict for similar observations.

    python baselines/dagger_refit.py RUN_DIR STEPS EPISODES
"""

import sys
import time

import torch

from asymdex_ms import imitation, ppo


def main(run: str, steps: int, episodes: int):
    data = torch.load(f"{run}/data.pt", weights_only=True)
    saved = data["args"]
    args = imitation.policy_args(saved["env_id"], saved["space"], saved["seed"], saved["env_kwargs"])
    torch.manual_seed(0)
    agent = ppo.Agent(data["obs"].shape[1], data["actions"].shape[1], args)
    start = time.perf_counter()
    loss = imitation.fit(agent, data["obs"], data["actions"], steps, 256, 1e-3, 0)
    print(f"samples {len(data['obs'])} round {data['round']} steps {steps} loss {loss:.5f}", end=" ")
    print(f"fit s {time.perf_counter() - start:.0f}")
    result = ppo.evaluate(args, agent.eval(), episodes)
    print(f"success {result['success_rate']} episodes {result['episodes']}")


if __name__ == "__main__":
    torch.set_num_threads(1)
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
