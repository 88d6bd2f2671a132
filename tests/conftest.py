import gymnasium as gym
import pytest

import asymdex_ms  # noqa: F401  (registers the envs)

# The floating Shadow-hand tasks and the Kinova arm tasks; the suite-wide tests run on each of them.
SHADOW_TASKS = ["BlockInCup-v1", "Stack-v1", "BottleCap-v1", "Switch-v1"]
ARM_TASKS = ["BlockInCupArm-v1", "Pour-v1", "TwistLid-v1"]
ALL_TASKS = SHADOW_TASKS + ARM_TASKS
NO_RANDOMIZATION = dict(observation_noise=False, action_noise=False, randomize_friction=False)


def make(env_id="BlockInCup-v1", **kwargs):
    kwargs.setdefault("num_envs", 1)
    kwargs.setdefault("sim_backend", "cpu")
    return gym.make(env_id, **kwargs)


@pytest.fixture(scope="module")
def env_factory():
    """Make envs and close them when the module's tests are done."""
    made = []

    def factory(env_id="BlockInCup-v1", **kwargs):
        env = make(env_id, **kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()
