import gymnasium as gym
import pytest
import sapien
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


@pytest.fixture(scope="session", autouse=True)
def renderer():
    """One SAPIEN renderer for the whole session. SAPIEN makes it on the first render (~7 s here) and frees it with
    the last object that uses it, so without this, every test that renders after the envs before it were closed
    would pay for a new one."""
    from mani_skill.envs.utils.system.backend import parse_sim_and_render_backend

    device = parse_sim_and_render_backend("physx_cpu", "gpu").render_device
    try:
        system = sapien.render.RenderSystem(device) if device is not None else None
    except RuntimeError:  # no Vulkan device: tests/test_setup.py says so, and the tests that need one fail
        system = None
    yield system


def make(env_id="BlockInCup-v1", **kwargs):
    kwargs.setdefault("num_envs", 1)
    kwargs.setdefault("sim_backend", "cpu")
    return gym.make(env_id, **kwargs)


def _closing_factory():
    """A ``make`` that closes every env it made when the generator is closed."""
    made = []

    def factory(env_id="BlockInCup-v1", **kwargs):
        made.append(make(env_id, **kwargs))
        return made[-1]

    yield factory
    for env in made:
        env.close()


@pytest.fixture
def env_factory():
    """Make envs and close them when the test is done (ManiSkill's close runs a full garbage collection, which
    gets slower with every env still open: closing a module's ~100 envs at its end took 38 s)."""
    yield from _closing_factory()


@pytest.fixture(scope="module")
def module_env_factory():
    """The same for a module's fixture that keeps an env for all its tests."""
    yield from _closing_factory()
