"""Learning from the reference solutions: actions converted between spaces, behaviour cloning from demo files,
DAgger with the solution as the expert, PPO from an imitation start, and checkpoints loaded as tensors only."""

import csv
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from conftest import NO_RANDOMIZATION
from torch.optim.optimizer import register_optimizer_step_post_hook

from asymdex_ms import bc, cli, dagger, imitation, ppo, rundir, solve
from asymdex_ms.envs.convert import NotExpressible, convert
from asymdex_ms.envs.spaces import ROLES, SPACES
from asymdex_ms.solutions import SOLUTIONS


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Three Switch-v1 demos of the solution (asymdex space), as ManiSkill trajectory files."""
    folder = tmp_path_factory.mktemp("demos")
    solve.main(solve.Args(env_id="Switch-v1", episodes=3, record_dir=folder))
    return folder / "Switch-v1.h5"


def _targets(u) -> list:
    return [t.clone() for role in ROLES for t in (*u._base_target[role], u._finger_target[role])]


@pytest.mark.parametrize("space", [s for s in SPACES if s != "asymdex"])
def test_a_state_labelled_in_two_spaces_moves_the_targets_the_same_way(env_factory, space):
    source = env_factory("Switch-v1", space="asymdex", render_backend="none", **NO_RANDOMIZATION)
    target = env_factory("Switch-v1", space=space, render_backend="none", **NO_RANDOMIZATION)
    u, v = source.unwrapped, target.unwrapped
    source.reset(seed=3)
    target.reset(seed=3)
    solution = SOLUTIONS["Switch-v1"](source)
    solution.reset(source)
    for t in range(30):
        action = solution.act(source)
        if t % 10 == 9:  # the target env in the source's state, its own previous action
            state = u.get_state_dict()
            v.set_state_dict(dict(state, task=dict(state["task"], prev_action=v._prev_action)))
            converted, exact = convert(v, action, "asymdex", space)
            assert converted.shape == target.action_space.shape and bool(exact.all())
            v._step_action(converted)
            u._step_action(action)
            for a, b in zip(_targets(u), _targets(v), strict=True):
                assert torch.allclose(a, b, atol=2e-6), (t, float((a - b).abs().max()))
        else:
            source.step(action)


def test_a_relative_space_takes_no_world_base_actions(env_factory):
    env = env_factory("Switch-v1", space="asymdex", render_backend="none")
    env.reset(seed=0)
    with pytest.raises(NotExpressible, match="relative command"):
        convert(env.unwrapped, torch.zeros(1, 46), "sym", "asymdex")


def _positions(state: dict) -> torch.Tensor:
    """Every body's pose and joint position in a state dict (not the velocities, which contacts make chaotic)."""
    rows = [x[..., :7] for x in state.get("actors", {}).values()]
    for x in state["articulations"].values():
        dof = (x.shape[-1] - 13) // 2
        rows += [x[..., :7], x[..., 13 : 13 + dof]]
    return torch.cat([torch.as_tensor(np.asarray(r)).reshape(len(r), -1) for r in rows], -1)


def _recorded_states(demo) -> dict:
    def read(group):
        return {k: read(v) if isinstance(v, h5py.Group) else np.asarray(v) for k, v in group.items()}

    return read(demo["env_states"])


@pytest.mark.parametrize("space", list(SPACES))
@pytest.mark.slow
def test_converted_actions_replay_the_recorded_episodes(env_factory, demos, space):
    meta = json.loads(demos.with_suffix(".json").read_text())
    with h5py.File(demos) as file:
        for episode in meta["episodes"][:2]:
            env = env_factory("Switch-v1", space=space, render_backend="none")  # fresh: PhysX's caches are empty
            u = env.unwrapped
            demo = file[f"traj_{episode['episode_id']}"]
            recorded = _positions(_recorded_states(demo))
            env.reset(**episode["reset_kwargs"])
            success = False
            for t, action in enumerate(np.asarray(demo["actions"])):
                converted, exact = convert(u, torch.from_numpy(action)[None], "asymdex", space)
                *_, info = env.step(converted)
                success |= bool(info["success"].any())
                error = float((_positions(u.get_state_dict())[0] - recorded[t + 1]).abs().max())
                # the same targets to float32 rounding: the same motion, until contacts amplify the rounding (in
                # sym and asym, from 2e-7 m after the first step of Switch-v1's seed 1 by ~15x a step)
                assert bool(exact.all()) and error < (1e-6 if t < 2 else np.inf), (t, error)
            assert success == episode["success"]


def test_bc_regenerates_the_recorded_observations_in_the_demos_own_space(env_factory, demos):
    env = env_factory("Switch-v1", space="asymdex", render_backend="none")
    env.reset(seed=0)
    meta, file, source = bc.read_demos(demos, "Switch-v1", "asymdex")
    with file:
        demo = file["traj_0"]
        obs, actions, inexact = bc.regenerate(env, demo, source)
        # link poses set from joint positions, not integrated: the same to float32 rounding
        assert torch.allclose(obs, torch.from_numpy(np.asarray(demo["obs"][:-1])), atol=1e-6)
        assert torch.equal(actions, torch.from_numpy(np.asarray(demo["actions"]))) and inexact == 0


@pytest.mark.slow
def test_fitting_lowers_the_loss_on_labelled_states():
    generator = torch.Generator().manual_seed(0)
    obs = torch.randn(512, 6, generator=generator)
    actions = torch.tanh(obs[:, :3] * 2 - obs[:, 3:])
    agent = ppo.Agent(6, 3, ppo.Args())
    agent.obs_rms.mean.copy_(obs.mean(0))
    agent.obs_rms.var.copy_(obs.var(0, unbiased=False))
    before = imitation.mse(agent, obs, actions)
    imitation.fit(agent, obs, actions, steps=300, batch_size=64, lr=1e-3, seed=0)
    assert imitation.mse(agent, obs, actions) < before / 5


def test_a_fit_anneals_its_learning_rate_to_zero():
    obs, actions = torch.randn(64, 6), torch.zeros(64, 3)
    rates = []
    hook = register_optimizer_step_post_hook(lambda optimizer, *_: rates.append(optimizer.param_groups[0]["lr"]))
    try:
        imitation.fit(ppo.Agent(6, 3, ppo.Args()), obs, actions, steps=100, batch_size=16, lr=1e-3, seed=0)
    finally:
        hook.remove()
    # the rate each step used: full at the first, then falling, near zero at the last
    assert rates[0] == 1e-3 and rates == sorted(rates, reverse=True) and rates[-1] < 1e-5


@pytest.fixture(scope="module")
def bc_policy(demos, tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    args = bc.Args(env_id="Switch-v1", demos=demos, space="sym", train_steps=200, eval_episodes=1, runs_dir=str(runs))
    result = bc.main(args)
    return result, runs / "Switch-v1__sym__bc3__1" / "checkpoints" / "latest.pt"


@pytest.mark.slow
def test_bc_writes_a_policy_that_ppo_evaluates(bc_policy):
    result, checkpoint = bc_policy
    assert result["num_demos"] == 3 and result["held_out"] == 1 and np.isfinite(result["val_loss"])
    assert checkpoint.stat().st_size < 1_000_000  # no critic
    evaluated = ppo.cli_main(["--evaluate", "--checkpoint", str(checkpoint), "--num-eval-episodes", "1"])
    assert evaluated["episodes"] == 1 and evaluated["success_rate"] in (0.0, 1.0)


@pytest.mark.slow
def test_ppo_from_an_imitation_start_fits_the_critic_before_the_actor_moves(bc_policy, tmp_path):
    _, checkpoint = bc_policy
    start = torch.load(checkpoint, weights_only=True)["agent"]
    common = dict(env_id="Switch-v1", space="sym", sim_backend="cpu", num_envs=1, num_steps=16, runs_dir=str(tmp_path))
    run = ppo.train(ppo.Args(**common, init_checkpoint=str(checkpoint), critic_warmup_updates=2, total_timesteps=32))
    warmed = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)["agent"]
    actor = [k for k in start if k.startswith(("actor.", "obs_rms."))]
    assert all(torch.equal(start[k], warmed[k]) for k in actor)  # two updates of the critic alone
    fresh = ppo.Agent(start["actor.0.weight"].shape[1], start["log_std"].numel(), ppo.Args(seed=1))
    assert not torch.equal(warmed["critic.0.weight"], fresh.critic[0].weight.detach())
    ppo.train(ppo.Args(resume=str(run), total_timesteps=48))  # resumes; the third update moves the actor
    moved = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)["agent"]
    assert any(not torch.equal(start[k], moved[k]) for k in actor)


def test_a_dagger_round_then_a_resumed_one(tmp_path):
    common = dict(env_id="Switch-v1", episodes_per_round=2, eval_episodes=1, train_steps=50, runs_dir=str(tmp_path))
    first = dagger.main(dagger.Args(**common, rounds=0))
    run = tmp_path / "Switch-v1__asymdex__dagger__1"
    assert first["run_dir"] == str(run) and [r["round"] for r in first["rows"]] == [0]
    steps = first["rows"][0]["labelled_steps"]
    assert first["rows"][0]["expert_share"] == 1.0 and steps > 0
    resumed = dagger.main(dagger.Args(resume=str(run), rounds=1))
    rows = list(csv.DictReader(Path(run / "dagger.csv").read_text().splitlines()))
    assert [int(r["round"]) for r in rows] == [0, 1] and int(rows[1]["labelled_steps"]) > steps
    assert resumed["rows"][-1]["expert_share"] == pytest.approx(0.5, abs=0.25)  # beta 0.5 in round 1
    state = torch.load(run / "checkpoints" / "latest.pt", weights_only=True)
    assert state["kind"] == "policy" and state["imitation"]["round"] == 1
    # the student does not observe its previous action (asymdex: 88 dims with it), in both rounds
    assert state["config"]["env_kwargs"] == {"obs_previous_action": False} and state["obs_dim"] == 62
    round_0 = ["--evaluate", "--checkpoint", str(run / "checkpoints" / "round_0.pt"), "--num-eval-episodes", "1"]
    assert ppo.cli_main(round_0)["episodes"] == 1 and (run / "config.json").is_file()


def test_a_second_dagger_on_a_run_dir_in_use_is_refused(tmp_path):
    run = tmp_path / "Switch-v1__asymdex__dagger__1"
    run.mkdir()
    lock = rundir.RunLock(run)  # as a DAgger run in its round 0 holds it
    try:
        with pytest.raises(cli.UserError, match="is in use by another trainer"):
            small = dict(rounds=0, episodes_per_round=1, eval_episodes=1, train_steps=1)  # short, were it let run
            dagger.main(dagger.Args(env_id="Switch-v1", runs_dir=str(tmp_path), **small))
    finally:
        lock.release()


def _one_line_error(capsys, main, argv) -> str:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert stop.value.code == 2 and len(err.splitlines()) == 1, err
    return err


def test_bad_inputs_get_one_line(capsys, demos, tmp_path, bc_policy):
    damaged = tmp_path / "damaged.h5"
    damaged.write_bytes(b"not hdf5")
    shutil.copy(demos.with_suffix(".json"), damaged.with_suffix(".json"))
    sym = tmp_path / "sym.h5"
    shutil.copy(demos, sym)
    meta = json.loads(demos.with_suffix(".json").read_text())
    meta["env_info"]["env_kwargs"]["space"] = "sym"
    sym.with_suffix(".json").write_text(json.dumps(meta))
    no_info = tmp_path / "no_info.h5"
    shutil.copy(demos, no_info)
    no_info.with_suffix(".json").write_text(json.dumps(dict(episodes=meta["episodes"])))
    runs = ["--runs-dir", str(tmp_path / "runs")]
    cases = {
        "no demos at": ["--demos", str(tmp_path / "missing.h5")],
        "is damaged": ["--demos", str(damaged)],
        "holds demos of Switch-v1, not BottleCap-v1": ["--env-id", "BottleCap-v1", "--demos", str(demos)],
        "at least 2 are needed": ["--demos", str(demos), "--num-demos", "1"],
        "the file holds 3 demos": ["--demos", str(demos), "--num-demos", "4"],
        "cannot take": ["--demos", str(sym), "--space", "rel"],
        "no_info.h5 is damaged (KeyError": ["--demos", str(no_info)],
    }
    for expected, argv in cases.items():
        assert expected in _one_line_error(capsys, bc.cli_main, argv + runs)
    assert "no reference solution" in _one_line_error(capsys, dagger.cli_main, ["--env-id", "PickCube-v1", *runs])
    assert "--episodes-per-round must be at least 1" in _one_line_error(
        capsys, dagger.cli_main, ["--episodes-per-round", "0", *runs]
    )
    assert "--[no-]previous-action" in _one_line_error(
        capsys, dagger.cli_main, ["--env-kwargs", "obs_previous_action", "true", *runs]
    )
    _, checkpoint = bc_policy
    other_space = ["--env-id", "Switch-v1", "--space", "asymdex", "--init-checkpoint", str(checkpoint), *runs]
    assert "not of Switch-v1 in 'asymdex'" in _one_line_error(capsys, ppo.cli_main, other_space)
    other_layers = ["--env-id", "Switch-v1", "--space", "sym", "--init-checkpoint", str(checkpoint), "--actor-hidden"]
    assert "has actor layers (256, 256, 128)" in _one_line_error(
        capsys, ppo.cli_main, [*other_layers, "64", "64", *runs]
    )
    other_obs = torch.load(checkpoint, weights_only=True)
    other_obs["config"]["env_kwargs"] = {}  # the env then observes the previous action, which the policy did not
    torch.save(other_obs, tmp_path / "other_obs.pt")
    assert "the policy observes 124 dims, Switch-v1 with env kwargs {} gives 176" in _one_line_error(
        capsys, ppo.cli_main, ["--evaluate", "--checkpoint", str(tmp_path / "other_obs.pt")]
    )
    policy_as_run = tmp_path / "policy_run"
    policy_as_run.mkdir()
    shutil.copy(checkpoint, policy_as_run / "data.pt")
    assert "not a DAgger run's data" in _one_line_error(capsys, dagger.cli_main, ["--resume", str(policy_as_run)])


def test_a_checkpoint_holding_code_is_refused(capsys, bc_policy, tmp_path):
    _, checkpoint = bc_policy
    state = torch.load(checkpoint, weights_only=True)
    state["config"]["seed"] = np.random.RandomState(0)  # an object torch.load would rebuild by running its code
    unsafe = tmp_path / "unsafe.pt"
    torch.save(state, unsafe)
    err = _one_line_error(capsys, ppo.cli_main, ["--evaluate", "--checkpoint", str(unsafe)])
    assert "holds more than tensors and plain values (numpy.random" in err and "refused" in err


def test_render_shows_a_checkpoints_policy(bc_policy, tmp_path, capsys):
    from asymdex_ms import render

    _, checkpoint = bc_policy
    summary = render.record(render.Args(env_id="Switch-v1", checkpoint=checkpoint, steps=3, out=tmp_path / "p.mp4"))
    assert summary["frames"] == 4 and summary["success"] is not None and (tmp_path / "p.mp4").stat().st_size > 0
    other = ["--env-id", "BlockInCup-v1", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "q.mp4")]
    assert "is a policy of Switch-v1, not BlockInCup-v1" in _one_line_error(capsys, render.cli_main, other)


@pytest.mark.parametrize(
    "policy", sorted((Path(__file__).parent.parent / "policies").glob("*.pt")), ids=lambda p: p.stem
)
def test_a_shipped_policy_loads_as_tensors_and_fits_its_task(env_factory, policy):
    agent, args = ppo.load_agent(policy)
    assert args.env_id == policy.stem and torch.load(policy, weights_only=True)["kind"] == "policy"
    env = env_factory(args.env_id, render_backend="none", **ppo.make_env_kwargs(args))
    obs, _ = env.reset(seed=0)
    with torch.no_grad():
        action = agent.act(obs.view(1, -1), deterministic=True)
    assert action.shape == env.action_space.shape and bool(torch.isfinite(action).all())
