"""The compiled control path (`asymdex_ms.kernels`): it steps as the eager one to float32 rounding, it is chosen by
the ``compiled`` kwarg or ``$ASYMDEX_COMPILE``, and where compiling fails it runs eagerly after one warning line.

The packages are built once per machine into the asset cache (~30 s each here), so only the first test that needs
one pays for it."""

import gymnasium as gym
import pytest
import torch
from conftest import ALL_TASKS, NO_RANDOMIZATION, TABLE_TASKS

from asymdex_ms import kernels
from asymdex_ms.envs.relative_control import compiled_relative_pose, relative_pose
from asymdex_ms.envs.spaces import SPACES

CASES = [(env_id, dict(space=space)) for env_id in ALL_TASKS for space in SPACES]
CASES += [(env_id, dict(start="table", phase=phase)) for env_id, _ in TABLE_TASKS for phase in ("grasp", "interact")]


def _on_path(env, compiled: bool):
    u = env.unwrapped
    u.compiled = compiled
    for agent in u.agent.agents:
        agent.compiled = compiled


def _targets(env) -> torch.Tensor:
    task = env.unwrapped.get_state_dict()["task"]
    return torch.cat([task[k].float() for k in sorted(task) if "target" in k], dim=-1)


@pytest.mark.slow
@pytest.mark.parametrize("env_id, kwargs", CASES, ids=[f"{e}-{'-'.join(k.values())}" for e, k in CASES])
def test_a_compiled_step_is_the_eager_step_to_float32_rounding(env_factory, env_id, kwargs):
    """From the same state and action, both paths set the same joint and base targets, and from the same state
    they observe and reward the same. (PhysX does not step a restored state as it stepped the first time, since
    its solver keeps contact caches, so the physics after the step is not compared.)"""
    env = env_factory(env_id, obs_mode="state", compiled=False, **NO_RANDOMIZATION, **kwargs)  # no noise to redraw
    u, generator = env.unwrapped, torch.Generator().manual_seed(0)
    env.reset(seed=0)
    for step in range(12):
        action = torch.rand(env.action_space.shape, generator=generator) * 2 - 1
        if step % 3 < 2:
            env.step(action)
            continue
        state = u.get_state_dict()
        env.step(action)
        targets = _targets(env)
        u.set_state_dict(state)
        _on_path(env, True)
        env.step(action)
        # the Shadow wrist solve's finite-difference slope (h = 1e-3) scales a rounding of its input by 1/h
        torch.testing.assert_close(_targets(env), targets, atol=5e-4, rtol=1e-5)
        observed = {}
        for compiled in (True, False):
            _on_path(env, compiled)
            info = u.get_info()
            observed[compiled] = (u._get_obs_extra(info), u.compute_dense_reward(None, action, info))
        torch.testing.assert_close(observed[True], observed[False], atol=1e-5, rtol=1e-5)


@pytest.mark.slow
def test_the_kwarg_and_the_environment_variable_choose_the_path(env_factory, monkeypatch):
    monkeypatch.setenv(kernels.ENV_VAR, "1")
    assert env_factory("Switch-v1").unwrapped.compiled
    assert not env_factory("Switch-v1", compiled=False).unwrapped.compiled
    monkeypatch.setenv(kernels.ENV_VAR, "0")
    env = env_factory("Switch-v1", compiled=True)
    assert env.unwrapped.compiled and all(agent.compiled for agent in env.unwrapped.agent.agents)


@pytest.mark.parametrize("value", ["maybe", "2"])
def test_a_bad_choice_of_path_is_refused_with_one_line(monkeypatch, value):
    monkeypatch.setenv(kernels.ENV_VAR, value)
    with pytest.raises(ValueError, match=r"\$ASYMDEX_COMPILE must be 1 or 0"):
        gym.make("Switch-v1", num_envs=1, sim_backend="cpu")
    monkeypatch.delenv(kernels.ENV_VAR)
    with pytest.raises(ValueError, match="compiled must be True or False"):
        gym.make("Switch-v1", num_envs=1, sim_backend="cpu", compiled=value)


def test_where_compiling_fails_the_kernel_runs_eagerly_after_one_warning_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("ASYMDEX_MS_CACHE", str(tmp_path))  # no package built yet

    def no_compiler(*args, **kwargs):
        raise RuntimeError("no C++ compiler found\nthe compiler's log")

    def double(x):
        return (x * 2,)

    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", no_compiler)
    kernel = kernels.Kernel(double)
    assert torch.equal(kernel(torch.ones(3, 1))[0], torch.full((3, 1), 2.0))
    assert torch.equal(kernel(torch.ones(5, 1))[0], torch.full((5, 1), 2.0))
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    reason = "(RuntimeError: no C++ compiler found)"
    assert warnings == [f"asymdex_ms: warning: double runs eagerly: its compile failed {reason}"]
    assert not list(tmp_path.glob("kernel-double-*"))  # nothing that looks built


def test_a_kernel_refuses_inputs_of_different_row_counts():
    with pytest.raises(ValueError, match="the same number of rows"):
        compiled_relative_pose(torch.zeros(2, 3), torch.zeros(2, 4), torch.zeros(3, 3), torch.zeros(3, 4))


@pytest.mark.slow
@pytest.mark.parametrize("rows", [1, 2, 7])
def test_one_package_serves_any_number_of_rows(rows):
    generator = torch.Generator().manual_seed(rows)
    q = torch.randn(2 * rows, 4, generator=generator)
    q = q / q.norm(dim=-1, keepdim=True)
    p = torch.randn(2 * rows, 3, generator=generator)
    inputs = (p[:rows], q[:rows], p[rows:], q[rows:])
    for got, want in zip(compiled_relative_pose(*inputs), relative_pose(*inputs), strict=True):
        torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-5)
    assert len(compiled_relative_pose._runners) == 1  # one package, whatever the rows
