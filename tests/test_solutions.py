"""Reference solutions: each solves its task on a few seeds for the right reason, and ``asymdex_ms.solve`` records
demonstrations that ManiSkill's own replay tool replays with their success.

Episodes run as ``solve`` runs them: seeds 0, 1, ... one after the other in one env. The order matters a little, as
PhysX keeps contact caches across resets (BottleCap-v1's seed 1 fails as the first episode of a fresh env)."""

import json

import h5py
import pytest
import torch
from conftest import make
from mani_skill.trajectory import replay_trajectory

from asymdex_ms import solve
from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3
from asymdex_ms.solutions import SOLUTIONS
from asymdex_ms.solutions.approach import within_step


@pytest.mark.parametrize("env_id", sorted(SOLUTIONS))
@pytest.mark.slow
def test_the_reference_solution_succeeds(env_id, capsys):
    result = solve.main(solve.Args(env_id=env_id, episodes=2, seed=0))
    assert result["successes"] == 2
    assert capsys.readouterr().out.splitlines()[-1] == "success rate 1.00 (2/2)"


def _solved(env_id, seed):
    """Run the solution for one episode; the env (to inspect, then close) and the last step's info."""
    env = make(env_id)
    solution = SOLUTIONS[env_id](env)
    env.reset(seed=seed)
    solution.reset(env)
    while True:
        _, _, terminated, truncated, info = env.step(solution.act(env))
        if (terminated | truncated).any():
            return env, info


def test_the_solution_ends_with_the_cap_gripped_by_two_fingers():
    """The success is a grip (a cap pulled off by a force alone is no success: tests/test_tasks.py)."""
    env, info = _solved("BottleCap-v1", seed=0)
    u = env.unwrapped
    links = u.dominant.robot.links_map
    index, middle = (
        sum(
            u.scene.get_pairwise_contact_forces(links[f"{f}{part}"], u.cap).norm(dim=-1)
            for part in ("proximal", "middle", "distal")
        )
        for f in ("ff", "mf")
    )
    env.close()
    assert info["success"][0] and info["cap_held"][0]
    assert index[0] > u.held_force and middle[0] > u.held_force  # the scissor grip: index and middle on the cap


def test_the_block_is_dropped_into_the_cup():
    """The success is a drop: the block rests inside the cup's walls and the dominant hand no longer touches it."""
    env, info = _solved("BlockInCup-v1", seed=0)
    u = env.unwrapped
    block = se3.quaternion_apply(se3.quaternion_invert(u.cup.pose.q), u.block.pose.p - u.cup.pose.p)[0]
    touch = sum(u.scene.get_pairwise_contact_forces(link, u.block).norm(dim=-1) for link in u.dominant.robot.links)
    env.close()
    assert info["success"][0]
    assert block[:2].norm() < u.cup_dims["inner_radius"] and block[2] < u.cup_dims["height"] / 2  # below the rim
    assert touch[0] == 0.0


def test_a_command_too_large_for_a_step_is_scaled_down_with_its_direction_kept():
    command = torch.tensor([[3.0, -1.5, 0.3], [0.2, -0.1, 0.05], [0.0, 0.0, -2.0]])
    fitted = within_step(command)
    assert torch.allclose(fitted, torch.tensor([[1.0, -0.5, 0.1], [0.2, -0.1, 0.05], [0.0, 0.0, -1.0]]))


@pytest.mark.parametrize("env_id", ["BlockInCup-v1", "BottleCap-v1"])
def test_the_solution_acts_on_the_state_not_on_where_its_episode_started(env_id):
    """What a student imitating the solution needs: from the same state, a solution reset on another episode's start
    acts the same (these two once held an orientation taken at reset, which the student does not observe)."""
    env = make(env_id)
    first, second = SOLUTIONS[env_id](env), SOLUTIONS[env_id](env)
    env.reset(seed=1)
    second.reset(env)
    env.reset(seed=0)
    first.reset(env)
    for _ in range(5):
        env.step(first.act(env))
    actions = first.act(env), second.act(env)
    env.close()
    assert torch.equal(first.phase, second.phase)
    torch.testing.assert_close(*actions)


def _beside_fresh_solutions(env_id: str, steps: int) -> tuple:
    """Run a task's solution from episode seed 0 for up to ``steps`` steps, checking at every step that a solution
    made there acts as the running one (a step counter, a latch or a reference taken at reset would not): the running
    solution's phase at each step (where it has one) and the last step's info."""
    env = make(env_id)
    running = SOLUTIONS[env_id](env)
    env.reset(seed=0)
    running.reset(env)
    phases = []
    for _ in range(steps):
        action = running.act(env)
        fresh = SOLUTIONS[env_id](env)
        fresh.reset(env)
        torch.testing.assert_close(fresh.act(env), action)
        if hasattr(running, "phase"):
            assert torch.equal(fresh.phase, running.phase)
            phases.append(int(running.phase[0]))
        _, _, terminated, _, info = env.step(action)
        if bool(terminated[0]):
            break
    env.close()
    return phases, info


def test_the_cap_solution_reads_its_phase_from_the_state():
    """BottleCap-v1's phases (align, insert, squeeze, pull) follow from the state alone, through every phase."""
    phases, _ = _beside_fresh_solutions("BottleCap-v1", 70)
    assert set(phases) == {0, 1, 2, 3}


def test_the_switch_solution_reads_its_goals_from_the_state():
    """Switch-v1's goals follow from the state alone, the press included, to the success."""
    _, info = _beside_fresh_solutions("Switch-v1", 125)
    assert bool(info["success"][0])


@pytest.mark.parametrize("env_id", ["BlockInCup-v1", "Stack-v1", "Pour-v1"])
def test_a_solution_carrying_an_object_labels_the_way_back_to_its_grasp(env_id):
    """Where a student's fingers have drifted open, the solution's finger action takes them back (a zero action, as
    on the solution's own episodes, would leave them open)."""
    env = make(env_id)
    solution = SOLUTIONS[env_id](env)
    env.reset(seed=0)
    solution.reset(env)
    u = env.unwrapped
    grasp = u.finger_targets("dominant").clone()
    k = grasp.shape[-1]
    assert solution.act(env)[:, :k].abs().max() == 0.0
    drift = torch.zeros(env.action_space.shape)
    drift[:, :k] = -0.5  # a student's step that moves every dominant finger target 0.05 rad
    env.step(drift)
    back = grasp - u.finger_targets("dominant")
    fingers = solution.act(env)[:, :k]
    env.close()
    assert back.abs().max() > 0.04
    torch.testing.assert_close(fingers, back / u.finger_action_scale)


def test_the_small_cup_is_nested_and_the_big_one_stays_in_its_grasp():
    """Stack-v1's success is a nesting: the small cup upright down inside the big one, which the facilitating hand
    still holds where its grasp put it (within 1 cm)."""
    env, info = _solved("Stack-v1", seed=0)
    u = env.unwrapped
    small = se3.quaternion_apply(se3.quaternion_invert(u.cup_f.pose.q), u.cup_d.pose.p - u.cup_f.pose.p)[0]
    slip = u.slip("facilitating")[0]
    env.close()
    assert info["success"][0]
    assert small[:2].norm() < 0.005 and small[2] < 0.02  # on the axis, down at the bottom
    assert slip < 0.01


@pytest.mark.slow
def test_the_beans_are_poured_and_a_dip_does_not_count(monkeypatch):
    """Pour-v1's success is a pour: the small cup ends tipped past horizontal with the beans in the big cup, which
    stays upright. The same solution without its tip lowers the upright small cup into the big one's mouth: that
    meets the paper's rim test (rims within 3.5 cm, the big cup upright) with at most a spilled bean or two, far
    from the share a pour needs, and is no success."""
    from asymdex_ms.solutions import pour

    env, info = _solved("Pour-v1", seed=0)
    tilt = torch.arccos(se3.quaternion_apply(env.unwrapped.cup_d.pose.q, torch.tensor([[0.0, 0.0, 1.0]]))[0, 2])
    env.close()
    assert info["success"][0] and info["beans_transferred"][0] >= 14 and info["cup_f_upright"][0] > 0.9
    assert tilt > torch.pi / 2

    monkeypatch.setattr(pour, "TIP_ANGLE", 0.0)
    env = make("Pour-v1")
    solution = SOLUTIONS["Pour-v1"](env)
    env.reset(seed=DIP_SEED)
    solution.reset(env)
    rims_met, poured = False, 0
    while True:
        _, _, terminated, truncated, info = env.step(solution.act(env))
        rims_met |= bool((info["rim_distance"] < 0.035) & (info["cup_f_upright"] > 0.9))
        poured = max(poured, int(info["beans_transferred"][0]))
        assert not info["success"][0]
        if (terminated | truncated).any():
            break
    needed = env.unwrapped.poured_share * len(env.unwrapped.beans)
    env.close()
    assert rims_met and poured <= 2 < needed


DIP_SEED = 1  # a seed where the dip meets the paper's rim test, as the first episode of a fresh env


def test_the_index_fingertip_presses_the_rocker_and_the_switch_stays_in_its_grasp():
    """Switch-v1's success is a press of the rocker's raised end by the index finger alone (no other dominant link
    on the button), under which the facilitating grasp keeps the switch within 1 cm of where it put it."""
    env, info = _solved("Switch-v1", seed=0)
    u = env.unwrapped
    on_button = {
        link.name: u.scene.get_pairwise_contact_forces(link, u.button).norm(dim=-1)[0]
        for link in u.dominant.robot.links
    }
    slip = u.slip("facilitating")[0]
    env.close()
    assert info["success"][0]
    assert {name for name, force in on_button.items() if force > 0} == {"ffdistal"}
    assert slip < 0.01


def test_the_lid_is_turned_by_the_middle_fingertip_alone_not_the_wrist():
    """TwistLid-v1's 3 pi comes from finger gaiting: over the whole episode the middle fingertip is the only dominant
    link that touches the lid, and the wrist's relative orientation turns less than 0.1 rad (its cap, 0.02 rad per
    step, would give 6 rad in the episode). The finger contact reward sees the touch."""
    env = make("TwistLid-v1")
    u = env.unwrapped
    solution = SOLUTIONS["TwistLid-v1"](env)
    env.reset(seed=0)
    solution.reset(env)
    start, touching, fingertip = None, set(), u.dominant.tip_links["mftip"].name
    first_reward, reward_in_contact = None, []  # the finger contact reward: no tip near the lid, then one on it
    while True:
        _, _, terminated, truncated, info = env.step(solution.act(env))
        in_contact = {
            link.name
            for link in u.dominant.robot.links
            if u.scene.get_pairwise_contact_forces(link, u.lid).norm(dim=-1)[0] > 0
        }
        touching |= in_contact
        first_reward = float(u.finger_reward()[0]) if first_reward is None else first_reward
        reward_in_contact += [float(u.finger_reward()[0])] if in_contact else []
        P_f, base = u.jar.pose, u.dominant.base_link.pose
        q_rel = relative_pose(P_f.p, P_f.q, base.p, base.q)[1]
        start = q_rel if start is None and solution.phase[0] != 0 else start  # once aligned over the lid
        if (terminated | truncated).any():
            break
    env.close()
    assert info["success"][0] and info["lid_turned"][0] > 3 * torch.pi
    assert touching == {fingertip}
    assert se3.rotation_error(q_rel, start).norm() < 0.1
    assert first_reward < 1e-3 and min(reward_in_contact) > 0.05  # seed 0: 3e-9, then 0.074-0.080


@pytest.mark.slow
def test_solve_records_successful_demonstrations_that_replay(tmp_path):
    solve.main(solve.Args(env_id="BottleCap-v1", episodes=2, seed=0, record_dir=tmp_path))
    trajectory = tmp_path / "BottleCap-v1.h5"
    meta = json.loads(trajectory.with_suffix(".json").read_text())
    assert [e["episode_seed"] for e in meta["episodes"]] == [0, 1]
    with h5py.File(trajectory, "r") as f:
        assert sorted(f.keys()) == ["traj_0", "traj_1"] and f["traj_0"]["success"][-1]
    for by_states in (True, False):
        replay_trajectory.main(
            replay_trajectory.Args(traj_path=str(trajectory), save_traj=True, use_env_states=by_states)
        )
        replayed = tmp_path / "BottleCap-v1.state.pd_joint_pos.physx_cpu.h5"
        with h5py.File(replayed, "r") as f:  # allow_failure is off: only episodes that succeed again are saved
            assert sorted(f.keys()) == ["traj_0", "traj_1"] and all(f[k]["success"][-1] for k in f)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env-id", "Nope-v1"], f"no reference solution for 'Nope-v1'; solved tasks: {sorted(SOLUTIONS)}"),
        (["--episodes", "0"], "--episodes must be at least 1, got 0"),
        (["--render-video"], "--render-video writes into --record-dir: give one"),
    ],
)
def test_solve_user_errors_are_one_line(capsys, argv, message):
    with pytest.raises(SystemExit) as stopped:
        solve.cli_main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert stopped.value.code == 2 and err == [f"python -m asymdex_ms.solve: error: {message}"]
