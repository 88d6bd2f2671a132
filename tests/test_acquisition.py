"""The acquisition phase: the tabletop start, the pre-grasp annotations, the grasp env and the firm-grasp switch."""

import json
import re

import gymnasium as gym
import pytest
import torch
from conftest import TABLE_TASKS

from asymdex_ms.envs.relative_control import relative_pose
from asymdex_ms.geometry import se3
from asymdex_ms.grasp import acquisition
from asymdex_ms.grasp.pregrasp import close_and_lift, load_pregrasps


def _grasp_env(env_factory, env_id, roles, **kwargs):
    return env_factory(env_id, start="table", phase="grasp", grasp_roles=",".join(roles), **kwargs)


@pytest.mark.parametrize("env_id,roles", TABLE_TASKS)
def test_objects_rest_on_the_table_with_each_hand_at_its_pregrasp(env_factory, env_id, roles):
    env = _grasp_env(env_factory, env_id, roles)
    u = env.unwrapped
    annotations = load_pregrasps(u.grasp_name)
    positions = []
    for seed in (0, 1):
        env.reset(seed=seed)
        hold = u.acquisition.grasp_action({r: u._finger_target[r].clone() for r in u.acquisition.grasp_roles})
        for _ in range(10):  # the open hands wait at their pre-grasps: nothing should move
            env.step(hold)
        for role in roles:
            obj = getattr(u, f"{role}_object").pose
            on_table = u.table_top + u.table_starts[role].height
            assert abs(obj.p[0, 2].item() - on_table) < 2e-3, f"{role}'s object is not resting on the table"
            base = getattr(u, role).base_link.pose
            p, q = relative_pose(base.p, base.q, obj.p, obj.q)
            expected = torch.tensor(annotations[role].object_in_base)
            assert torch.linalg.norm(p[0] - expected[:3]) < 5e-3, f"{role} is not at its pre-grasp"
            assert se3.rotation_error(expected[None, 3:], q).norm() < 0.05
            positions.append(obj.p[0, :2].clone())
    assert torch.linalg.norm(positions[0] - positions[len(roles)]) > 1e-3, "table positions are not randomized"


@pytest.mark.parametrize("env_id,roles", TABLE_TASKS)
@pytest.mark.slow
def test_annotated_pregrasp_and_a_closing_lift_every_object(env_factory, env_id, roles):
    """Sanity of the annotations and the physics: the scripted closing lifts each object and holds it through
    the lift on every seed, and the firm-grasp test passes on at least 3 of 4 (where it does not, the object
    still moves in the hand after the lift: the bottle, seed 0)."""
    env = _grasp_env(env_factory, env_id, roles)
    u = env.unwrapped
    firm_episodes = 0
    for seed in range(4):
        env.reset(seed=seed)
        rest = {r: getattr(u, f"{r}_object").pose.p[0, 2].item() for r in roles}
        firm = close_and_lift(env)
        for role in roles:
            raised = getattr(u, f"{role}_object").pose.p[0, 2].item() - rest[role]
            assert raised > 0.1, f"seed {seed}: {role}'s object was not lifted ({raised:.3f} m)"
        firm_episodes += bool(firm.all())
        assert bool(u.get_info()["success"].all()) == bool(firm.all())
    assert firm_episodes >= 3


def test_without_closing_the_object_stays_and_the_switch_never_fires(env_factory):
    env = _grasp_env(env_factory, "BottleCap-v1", ("facilitating",))
    u = env.unwrapped
    env.reset(seed=0)
    rest = u.bottle.pose.p[0, 2].item()
    fired = False
    hold_open = u.acquisition.grasp_action(
        dict(facilitating=u._finger_target["facilitating"].clone())
    )  # the pre-grasp's targets
    for _ in range(acquisition.GRASP_STEPS):
        _, _, terminated, _, info = env.step(hold_open)
        fired |= bool(u.acquisition.grasp_firm().any())
    assert not fired
    assert u.bottle.pose.p[0, 2].item() - rest < 0.02  # not lifted
    assert info["fail"].all() and not info["success"].any() and terminated.all()


def test_switch_waits_for_the_lift_and_a_steady_grasp(env_factory):
    env = _grasp_env(env_factory, "BottleCap-v1", ("facilitating",))
    u = env.unwrapped
    env.reset(seed=1)
    before_end = []

    def record(step):
        if step < acquisition.LIFT_STEPS - 1:
            before_end.append(bool(u.acquisition.grasp_firm().any()))

    close_and_lift(env, on_step=record)
    assert not any(before_end), "the switch fired before the lift had finished"
    assert u.acquisition.grasp_firm().all()
    # open the hand: the bottle drops, so its pose in the hand changes and the switch goes off
    low, _ = u.finger_limits["facilitating"]
    for _ in range(5):
        env.step(u.acquisition.grasp_action(dict(facilitating=low.expand(1, -1))))
    assert not u.acquisition.grasp_firm().any()


@pytest.mark.parametrize("env_id,roles", TABLE_TASKS)
def test_grasp_env_spaces_and_reward(env_factory, env_id, roles):
    for role in roles:
        env = _grasp_env(env_factory, env_id, (role,))
        u = env.unwrapped
        agent = getattr(u, role)
        obs, _ = env.reset(seed=0)
        # Appendix B: hand joint positions and velocities, and the object's pose in the hand base frame
        assert obs.shape[-1] == 2 * len(agent.hand_joint_names) + 7
        assert torch.allclose(obs[0], u.acquisition.grasp_observation(role)[0])
        assert env.action_space.shape[-1] == len(agent.action_joint_names)
        _, reward, *_ = env.step(u.acquisition.grasp_action({role: u._finger_target[role].clone()}))
        # both terms are at their maximum, 1 + 1, while the object has not moved in the hand (the default
        # normalized_dense reward divides by that maximum)
        assert reward.item() == pytest.approx(1.0, abs=0.03)
        assert u.compute_dense_reward(None, None, None).item() == pytest.approx(2.0, abs=0.06)
        assert u.get_state_dict()["task"]["_lift_step"].item() == 1


def test_grasp_reward_falls_as_the_object_leaves_the_hand():
    x0 = torch.zeros(1, 3)
    u = torch.tensor([[0.0, 0.0, 1.0]])
    held = acquisition.grasp_reward(x0, x0, u, u)
    slipped = acquisition.grasp_reward(x0 + torch.tensor([[0.05, 0, 0]]), x0, u, u)
    turned = acquisition.grasp_reward(x0, x0, torch.tensor([[1.0, 0.0, 0.0]]), u)
    assert held.item() == pytest.approx(2.0)
    assert slipped.item() == pytest.approx(1.5)  # (0.1 - 0.05) * 10 + 1
    assert turned.item() == pytest.approx(1.0)


def test_lift_script_starts_rises_then_reaches_its_goal():
    start = (torch.tensor([[0.5, 0.2, 0.35]]), torch.tensor([[1.0, 0.0, 0.0, 0.0]]))
    goal_p = torch.tensor([[0.5, 0.6, 0.8]])
    goal_q = se3.axis_angle_to_quaternion(torch.tensor([[0.0, 0.0, 3.0]]))
    nominal = torch.tensor([[0.0, 0.0, -3.2]])  # the long way round, as a turn_sign can ask
    correction = acquisition.lift_turn(start[1], goal_q, nominal)
    assert correction.norm() < 0.2  # only what is left after the nominal turn
    at = lambda step: acquisition.lift_pose(start, goal_p, nominal, correction, torch.tensor([step]))  # noqa: E731
    p, q = at(acquisition.CLOSE_STEPS)
    assert torch.allclose(p, start[0]) and torch.allclose(q, start[1])  # still while the fingers close
    p, q = at(acquisition.CLOSE_STEPS + acquisition.RISE_STEPS)
    assert torch.allclose(p, start[0] + torch.tensor([0, 0, acquisition.LIFT_CLEARANCE]), atol=1e-6)
    assert torch.allclose(q, start[1], atol=1e-6)  # straight up, not turned yet
    _, q_mid = at(acquisition.CLOSE_STEPS + acquisition.RISE_STEPS + acquisition.CARRY_STEPS // 2)
    assert se3.axis_angle(q_mid)[0, 2] < -1.4  # halfway, turned halfway the nominal (negative) way
    p, q = at(acquisition.LIFT_STEPS)
    assert torch.allclose(p, goal_p, atol=1e-6) and se3.rotation_error(goal_q, q).norm() < 1e-5


def test_tabletop_state_round_trip(env_factory):
    """The grasp phase's buffers (lift path and step, steadiness) are part of the state: restored mid-lift,
    the env carries on exactly as it would have."""
    env = _grasp_env(env_factory, "BottleCap-v1", ("facilitating",))
    u = env.unwrapped
    env.reset(seed=1)
    recorded, at = [], acquisition.LIFT_STEPS - 5  # mid-lift
    close_and_lift(env, on_step=lambda step: recorded.append(u.get_state_dict()) if step == at else None)
    after = (u.get_obs().clone(), u.acquisition.grasp_firm().clone())
    assert after[1].all()
    env.reset(seed=3)
    u.set_state_dict(recorded[0])
    for name in ("_lift_step", "_steady_steps", "_lift_path"):
        buffer = getattr(u.acquisition, name)
        assert torch.equal(buffer.reshape(len(buffer), -1), recorded[0]["task"][name])  # saved as (N, k) rows
    hold = u.acquisition.grasp_action(dict(facilitating=u._finger_target["facilitating"].clone()))
    for _ in range(acquisition.GRASP_STEPS - 1 - at):  # the steps the scripted episode had left
        env.step(hold)
    assert torch.equal(u.acquisition.grasp_firm(), after[1])
    # joint positions and the object's pose in the hand: PhysX does not save its contact caches, so 14 steps
    # of a grasp later they differ (velocities by more), by how much depends on the CPU: up to 7 mrad and 0.2 mm
    # on one machine here, 10.3 mrad and 4.9e-3 on another (AMD EPYC). A lift path restored 10% short moves
    # them by 50 mrad and 1.6 (a lift step not restored fails the buffer check above).
    n = len(u.facilitating.hand_joint_names)
    obs = u.get_obs()
    assert torch.allclose(obs[:, :n], after[0][:, :n], atol=2e-2)
    assert torch.allclose(obs[:, 2 * n :], after[0][:, 2 * n :], atol=1e-2)


def test_monolithic_env_starts_at_the_pregrasps_with_the_task_space(env_factory):
    """The Monolithic baseline's env: the interaction space and task reward, from the table."""
    table = env_factory("BlockInCup-v1", start="table", space="sym")
    in_hand = env_factory("BlockInCup-v1", space="sym")
    obs, _ = table.reset(seed=0)
    assert obs.shape == in_hand.reset(seed=0)[0].shape
    assert table.action_space.shape == in_hand.action_space.shape
    _, _, _, _, info = table.step(torch.zeros(table.action_space.shape))
    assert "block_cup_distance" in info and not info["success"].any() and not info["fail"].any()


def test_hand_over_switches_to_the_interaction_space_until_reset(env_factory):
    env = _grasp_env(env_factory, "BottleCap-v1", ("facilitating",), space="asymdex")
    u = env.unwrapped
    grasp_obs, _ = env.reset(seed=1)
    close_and_lift(env)
    targets = (u._finger_target["facilitating"].clone(), torch.cat(u._base_target["facilitating"], -1).clone())
    u.hand_over()
    in_hand = env_factory("BottleCap-v1", space="asymdex")
    assert u.get_obs().shape == in_hand.reset(seed=0)[0].shape
    assert u.single_observation_space.shape == in_hand.unwrapped.single_observation_space.shape
    assert u.single_action_space.shape == in_hand.unwrapped.single_action_space.shape
    # the grasp's targets are kept: a zero interaction action holds them
    _, _, _, _, info = u.step(torch.zeros(1, u.single_action_space.shape[0]))
    assert torch.equal(u._finger_target["facilitating"], targets[0])
    assert torch.allclose(torch.cat(u._base_target["facilitating"], -1), targets[1], atol=1e-6)
    assert "cap_off_seat" in info and not info["fail"].any()  # the task's evaluation; the bottle is held
    with pytest.raises(ValueError, match="already in the interaction phase"):
        u.hand_over()
    obs, _ = u.reset(seed=1)  # back in the grasp phase
    assert u.phase == "grasp" and obs.shape == grasp_obs.shape
    assert u.single_observation_space.shape == grasp_obs.shape[1:]


def test_a_partial_reset_after_hand_over_is_refused_and_changes_nothing(env_factory, monkeypatch):
    """hand_over switches every env; a partial reset would switch the others back to the grasp phase mid-episode.
    The CPU sim holds one env, so the env is told it has two (the check runs before anything is reset)."""
    env = _grasp_env(env_factory, "BottleCap-v1", ("facilitating",), space="asymdex")
    u = env.unwrapped
    env.reset(seed=1)
    u.hand_over()
    state = u.get_state()
    with monkeypatch.context() as m:
        m.setattr(u, "num_envs", 2)
        with pytest.raises(ValueError, match="partial reset after hand_over"):
            u.reset(options=dict(env_idx=[0]))
    assert u.phase == "interact" and torch.equal(u.get_state(), state)
    u.reset(options=dict(env_idx=[0]))  # every env: back in the grasp phase
    assert u.phase == "grasp"


@pytest.mark.parametrize(
    "env_id,kwargs,message",
    [
        ("Stack-v1", dict(start="table"), "only the in-hand start"),
        ("BlockInCupArm-v1", dict(start="table"), "only the in-hand start"),
        ("BlockInCup-v1", dict(start="shelf"), r"start must be one of \['in_hand', 'table'\]"),
        ("BlockInCup-v1", dict(phase="grasp"), "needs start='table'"),
        ("BlockInCup-v1", dict(phase="lift"), r"phase must be one of \['interact', 'grasp'\]"),
        (
            "BottleCap-v1",
            dict(start="table", grasp_roles="dominant"),
            r"grasp_roles must be some of \['facilitating'\]",
        ),
        ("BottleCap-v1", dict(grasp_roles="facilitating"), "grasp_roles needs start='table'"),
    ],
)
def test_bad_acquisition_kwargs_raise(env_id, kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make(env_id, num_envs=1, sim_backend="cpu", **kwargs)


def test_grasp_actions_are_finger_targets(env_factory):
    """Appendix B: the grasp policy's action is the target joint positions (each range mapped onto [-1, 1])."""
    env = _grasp_env(env_factory, "BottleCap-v1", ("facilitating",))
    u = env.unwrapped
    env.reset(seed=0)
    low, high = u.finger_limits["facilitating"]
    for a, expected in [(-1.0, low), (1.0, high), (0.0, (low + high) / 2)]:
        env.step(torch.full(env.action_space.shape, a))
        assert torch.allclose(u._finger_target["facilitating"][0], expected, atol=1e-6)
    target = low + 0.3 * (high - low)
    assert torch.allclose(
        u.acquisition.grasp_action(dict(facilitating=target[None])), torch.full((1, len(low)), -0.4), atol=1e-6
    )


@pytest.mark.slow
def test_show_renders_an_image_per_annotation(tmp_path):
    import imageio.v2 as imageio

    from asymdex_ms.grasp import show

    (path,) = show.show(show.Args(env_id="BottleCap-v1", out_dir=tmp_path))
    image = imageio.imread(path)
    assert image.shape == (512, 1024, 3)
    left, right = image[:, :512].astype(float), image[:, 512:].astype(float)
    assert left.std() > 10 and abs(left - right).mean() > 1  # a scene, and the lift changed it
    with pytest.raises(ValueError, match="no tabletop start"):
        show.show(show.Args(env_id="Stack-v1", out_dir=tmp_path))


@pytest.mark.slow
def test_search_reports_the_score_of_the_candidate_it_saves(tmp_path, capsys):
    from asymdex_ms.grasp import search
    from asymdex_ms.grasp.pregrasp import PreGrasp

    out = search.search(search.Args(env_id="BottleCap-v1", candidates=3, seeds=1, out=tmp_path / "s.json"))
    saved = json.loads((tmp_path / "s.json").read_text())
    assert saved == out and saved["seeds"] == 1
    printed = re.findall(r"candidate \d: (\d)/1 firm, lowest lift (-?[\d.]+) m", capsys.readouterr().out)
    scores = [(int(firm), float(lift)) for firm, lift in printed]
    assert len(scores) == 3 and (saved["firm"], round(saved["lowest_lift"], 3)) == max(scores)  # the best is kept
    # and the saved annotation scores what the search says when it is run again
    env = gym.make("BottleCap-v1", start="table", phase="grasp", num_envs=1, sim_backend="cpu")
    again = search.score(env, "facilitating", PreGrasp(**saved["annotation"]), 1)
    env.close()
    assert again[0] == saved["firm"] and again[1] == pytest.approx(saved["lowest_lift"], abs=1e-6)
