import gymnasium as gym
import pytest
from mani_skill.utils.registration import REGISTERED_ENVS

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms.envs.arm_bimanual import ArmBimanualEnv
from asymdex_ms.envs.bimanual import BimanualEnv

# The floating Shadow-hand tasks and the Kinova arm tasks, in the order they are registered, found from the
# registry: a new task file is tested by the suite-wide tests without touching a list.
_TASKS = {env_id: spec.cls for env_id, spec in REGISTERED_ENVS.items() if issubclass(spec.cls, BimanualEnv)}
SHADOW_TASKS = [env_id for env_id, cls in _TASKS.items() if not issubclass(cls, ArmBimanualEnv)]
ARM_TASKS = [env_id for env_id, cls in _TASKS.items() if issubclass(cls, ArmBimanualEnv)]
ALL_TASKS = SHADOW_TASKS + ARM_TASKS
# the tasks with a tabletop start, and the hands that grasp from the table
TABLE_TASKS = [(env_id, tuple(cls.table_starts)) for env_id, cls in _TASKS.items() if cls.table_starts]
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
