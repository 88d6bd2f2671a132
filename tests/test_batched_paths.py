"""The paths that only matter at num_envs > 1 (ManiSkill's GPU sim), tested here where the CPU sim has one env: the
functions are fed batched rows and env indices of several sizes, and a step's torch calls are watched for the ones
that would make the host wait for the GPU."""

import collections
import os
import sys
from types import SimpleNamespace

import pytest
import torch
from conftest import ALL_TASKS, NO_RANDOMIZATION, TABLE_TASKS
from mani_skill.envs.scene import ManiSkillScene
from mani_skill.utils.registration import REGISTERED_ENVS
from torch.overrides import TorchFunctionMode

import asymdex_ms
from asymdex_ms import vec_env
from asymdex_ms.agents import kinova_gen3
from asymdex_ms.envs.bimanual import BimanualEnv, bounded_lead
from asymdex_ms.envs.episode import ArmStart
from asymdex_ms.geometry import se3
from asymdex_ms.solutions import SOLUTIONS

PACKAGE, TORCH = os.path.dirname(asymdex_ms.__file__), os.path.dirname(torch.__file__)
# torch calls that wait for the device (a tensor read on the host) or copy host numbers to it
WAITS = {
    torch.Tensor.__bool__,
    torch.Tensor.item,
    torch.Tensor.tolist,
    torch.Tensor.cpu,
    torch.Tensor.numpy,
    torch.Tensor.__int__,
    torch.Tensor.__float__,
    torch.Tensor.nonzero,
    torch.nonzero,
    torch.linalg.solve,  # checks for errors on the host; solve_ex does not
    torch.tensor,
    torch.as_tensor,
}  # and a copy to a device (Tensor.to, copy_): from the host, it waits for the GPU's queue
# The functions of the package that may do so, each for a reason that holds on the GPU sim:
ALLOWED = {
    ("geometry/se3.py", "on"),  # once per constant and device
    ("geometry/se3.py", "constant"),  # once per constant and device
    ("agents/hand_agent.py", "set_drive_targets"),  # the CPU sim's branch; the GPU sim's is ManiSkill's
    ("agents/arm_kinematics.py", "_solve_one"),  # the CPU sim's single env (pinocchio)
    ("agents/arm_kinematics.py", "<genexpr>"),  # in _solve_one
    ("geometry/se3.py", "maybe_any"),  # asks only on the CPU
    ("envs/bimanual.py", "_refuse_nan"),  # on the host for a host action; the GPU check measures it for a GPU one
    ("envs/bimanual.py", "_checked_action"),  # a host action's one copy to the sim device
}


class HostWaits(TorchFunctionMode):
    """Counts the ``WAITS`` calls made from the package's code, by file, line and function."""

    def __init__(self):
        super().__init__()
        self.calls = collections.Counter()

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        moves = func in (torch.Tensor.to, torch.Tensor.copy_) and (
            "device" in kwargs or any(isinstance(a, (torch.device, str, torch.Tensor)) for a in args[1:])
        )
        if func in WAITS or moves:
            frame = sys._getframe(1)
            while frame is not None and frame.f_code.co_filename.startswith(TORCH):
                frame = frame.f_back
            if frame is not None and frame.f_code.co_filename.startswith(PACKAGE):
                where = (os.path.relpath(frame.f_code.co_filename, PACKAGE), frame.f_code.co_name)
                if where not in ALLOWED:
                    self.calls[(*where, frame.f_lineno, func.__name__)] += 1
        return func(*args, **kwargs)


@pytest.mark.parametrize("env_id", ALL_TASKS)
def test_a_step_and_its_solution_never_wait_for_the_device(env_factory, env_id):
    env = env_factory(env_id)
    env.reset(seed=0)
    solution = SOLUTIONS[env_id](env)
    solution.reset(env)
    env.step(solution.act(env))
    with HostWaits() as waits:
        for _ in range(5):
            env.step(solution.act(env))
    assert not waits.calls, dict(waits.calls)


@pytest.mark.parametrize("env_id", [env_id for env_id, _ in TABLE_TASKS])
def test_a_step_of_the_grasp_phase_never_waits_for_the_device(env_factory, env_id):
    env = env_factory(env_id, start="table", phase="grasp")
    env.reset(seed=0)
    generator = torch.Generator().manual_seed(0)
    actions = [torch.rand(env.action_space.shape, generator=generator) * 2 - 1 for _ in range(6)]
    env.step(actions[0])
    with HostWaits() as waits:
        for action in actions[1:]:
            env.step(action)
    assert not waits.calls, dict(waits.calls)


def test_maybe_any_asks_only_on_the_cpu():
    class OnTheGPU:
        is_cuda = True

        def any(self):
            raise AssertionError("asked the GPU")

    assert se3.maybe_any(OnTheGPU())
    assert se3.maybe_any(torch.tensor([False, True])) and not se3.maybe_any(torch.zeros(3, dtype=torch.bool))


@pytest.fixture(scope="module")
def arm_env(module_env_factory):
    env = module_env_factory("BlockInCupArm-v1", **NO_RANDOMIZATION)
    env.reset(seed=0)
    return env.unwrapped


def _root_frames(n: int, generator: torch.Generator):
    """n different arm root poses (p, q)."""
    p = torch.rand(n, 3, generator=generator)
    q = torch.randn(n, 4, generator=generator)
    return p, q / q.norm(dim=-1, keepdim=True)


@pytest.mark.parametrize("env_idx", [[4], [0, 2, 5], list(range(6))])
def test_an_arm_start_takes_the_root_frames_of_the_reset_envs(arm_env, monkeypatch, env_idx):
    generator = torch.Generator().manual_seed(1)
    P, Q = _root_frames(6, generator)
    agent = arm_env.dominant
    monkeypatch.setattr(kinova_gen3, "world_pose", lambda link: (P, Q))  # the sim's 6 envs' root frames
    env_idx = torch.tensor(env_idx)
    start = ArmStart(q=(0.0, 0.6, 0.0, 1.8, 0.0, 0.6, 0.0), low=(-0.2,) * 7, high=(0.2,) * 7).sample(len(env_idx))
    root, p, q = agent.root_qpos_for_start(start, env_idx)
    assert root.shape == (len(env_idx), 7) and p.shape == (len(env_idx), 3) and q.shape == (len(env_idx), 4)
    want_p, want_q = se3.pose_mul(P[env_idx], Q[env_idx], *agent.chain.pose(start))
    assert torch.allclose(p, want_p) and torch.allclose(q, want_q)


def test_arm_tracking_of_many_envs_runs_batched_without_waiting(arm_env, monkeypatch):
    generator = torch.Generator().manual_seed(2)
    n, agent = 6, arm_env.dominant
    P, Q = _root_frames(n, generator)
    monkeypatch.setattr(kinova_gen3, "world_pose", lambda link: (P, Q))
    arm_q = torch.tensor([0.0, 0.6, 0.0, 1.8, 0.0, 0.6, 0.0]) + 0.2 * torch.rand(n, 7, generator=generator)
    base_p, base_q = agent.base_pose(arm_q)
    far = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 3.0])[:, None]  # env 5's target 3 m away: unreachable
    with HostWaits() as waits:
        root, p, q, unreachable = agent.track_base(arm_q, base_p + far, base_q)
    assert not waits.calls, dict(waits.calls)
    assert root.shape == (n, 7) and unreachable.tolist() == [False] * 5 + [True]
    assert torch.allclose(p[:5], base_p[:5], atol=1e-6) and (p[5] - (base_p + far)[5]).norm() > 1.0


def test_the_batched_ik_gives_each_env_what_it_gives_that_env_alone(arm_env):
    generator = torch.Generator().manual_seed(3)
    chain, n = arm_env.dominant.chain, 8
    q = torch.tensor([0.0, 0.6, 0.0, 1.8, 0.0, 0.6, 0.0]) + 0.3 * torch.rand(n, 7, generator=generator)
    goal_p, goal_R, _, _ = chain.forward(q + 0.05 * torch.randn(n, 7, generator=generator))
    goal_p[3] += 0.5  # one far target keeps iterating while the others stop
    with HostWaits() as waits:
        batched = chain._solve_batched(q, goal_p, goal_R, 5, (0.0005, 0.002), 0.05)
    assert not waits.calls, dict(waits.calls)
    for i in range(n):
        alone = chain._solve_batched(q[i : i + 1], goal_p[i : i + 1], goal_R[i : i + 1], 5, (0.0005, 0.002), 0.05)
        for a, b in zip(batched, alone, strict=True):
            assert torch.allclose(a[i : i + 1], b, atol=1e-6), i


def test_a_bounded_lead_of_many_envs_bounds_only_the_rows_ahead():
    generator = torch.Generator().manual_seed(4)
    base_p, base_q = _root_frames(5, generator)
    p = base_p + torch.tensor([[0.0, 0.0, 0.01], [0.0, 0.0, 0.2], [0.0] * 3, [0.0] * 3, [0.0] * 3])
    turn = torch.tensor([[0.0] * 3, [0.0] * 3, [0.0, 0.0, 1.0], [0.0, 0.0, 0.1], [0.0] * 3])
    q = se3.quaternion_multiply(se3.axis_angle_to_quaternion(turn), base_q)
    (bp, bq), blocked = bounded_lead(p, q, base_p, base_q, 0.05, 0.3)
    assert blocked.tolist() == [False, True, True, False, False]
    assert torch.allclose((bp - base_p).norm(dim=-1), torch.tensor([0.01, 0.05, 0.0, 0.0, 0.0]), atol=1e-6)
    angle = se3.rotation_error(bq, base_q).norm(dim=-1)
    assert torch.allclose(angle, torch.tensor([0.0, 0.0, 0.3, 0.1, 0.0]), atol=1e-5)


def test_a_restored_step_counter_is_back_on_the_envs_device():
    """Checkpoints load onto the CPU; a GPU env's counters must return to its device ("meta" stands in for it)."""
    written = {}
    env = SimpleNamespace(device=torch.device("meta"), set_state_dict=written.update, get_obs=lambda: None)
    env.unwrapped = env
    state = dict(sim={}, bookkeeping=dict(_elapsed_steps=torch.tensor([3, 7])), time_limits=[], torch_rng=None)
    vec_env.restore(env, state)
    assert env._elapsed_steps.device.type == "meta" and env._elapsed_steps.shape == (2,)


@pytest.mark.parametrize("env_id", ALL_TASKS)
@pytest.mark.slow
def test_the_gpu_contact_buffers_hold_what_an_env_makes_at_any_num_envs(env_factory, env_id):
    cls = REGISTERED_ENVS[env_id].cls
    for n in (1, 4096):
        task = SimpleNamespace(num_envs=n, gpu_contacts_per_env=cls.gpu_contacts_per_env)
        memory = cls._default_sim_config.fget(task).gpu_memory_config
        assert memory.max_rigid_contact_count >= n * cls.gpu_contacts_per_env
        assert memory.max_rigid_patch_count >= n * cls.gpu_contacts_per_env // 2
    # one env of the task under its solution: the most contact points of any physics step, against the buffers
    env = env_factory(env_id, render_backend="none")
    u, most = env.unwrapped, [0]
    step_scene = u.scene.step

    def counted():
        step_scene()
        most[0] = max(most[0], sum(len(c.points) for c in u.scene.px.get_contacts()))

    u.scene.step = counted
    env.reset(seed=0)
    solution = SOLUTIONS[env_id](env)
    solution.reset(env)
    for _ in range(120):
        *_, terminated, truncated, _ = env.step(solution.act(env))
        if (terminated | truncated).any():
            break
    assert 0 < most[0] <= cls.gpu_contacts_per_env // 2, most[0]


@pytest.mark.parametrize("env_id", ALL_TASKS)
def test_the_robots_overlap_nothing_when_the_sim_is_set_up(env_factory, monkeypatch, env_id):
    """The GPU sim's initialisation steps the scene as it was built: a physics step there (here on the CPU sim)
    finds nothing inside anything; the robots then stand at ``robot_poses``."""
    setup, overlaps = ManiSkillScene._setup, []

    def stepped_first(scene, enable_gpu):
        scene.px.step()
        for contact in scene.px.get_contacts():
            if contact.points and min(point.separation for point in contact.points) < 0:
                overlaps.append(tuple(body.entity.name for body in contact.bodies))
        return setup(scene, enable_gpu)

    monkeypatch.setattr(ManiSkillScene, "_setup", stepped_first)
    env = env_factory(env_id, render_backend="none")
    assert not overlaps, overlaps[:10]
    env.reset(seed=0)
    u = env.unwrapped
    for agent, pose in zip(u.agent.agents, u.robot_poses, strict=True):
        root = agent.robot.root.pose
        assert torch.allclose(root.p, torch.tensor(pose.p)) and torch.allclose(root.q, torch.tensor(pose.q))


def test_cap_held_reads_every_finger_in_one_contact_query(env_factory, monkeypatch):
    env = env_factory("BottleCap-v1", render_backend="none", **NO_RANDOMIZATION)
    u = env.unwrapped
    env.reset(seed=0)
    solution = SOLUTIONS["BottleCap-v1"](env)
    solution.reset(env)
    for _ in range(120):
        *_, info = env.step(solution.act(env))
        if info["cap_held"].any():
            break
    assert info["cap_held"].all(), "the solution never held the cap"
    links = u.dominant.robot.links_map
    pairs = [(links[f"{f}{part}"], u.cap) for f in u.fingers for part in ("proximal", "middle", "distal")]
    one_by_one = torch.stack([u.scene.get_pairwise_contact_forces(a, b) for a, b in pairs], 1)
    reads = [0]

    class CountedReads:  # the scene's PhysX system, counting its reads of the contacts
        def __init__(self, px):
            self.px = px

        def __getattr__(self, name):
            return getattr(self.px, name)

        def get_contacts(self):
            reads[0] += 1
            return self.px.get_contacts()

    monkeypatch.setattr(u.scene, "px", CountedReads(u.scene.px))
    forces = u.pairwise_contact_forces(pairs)
    assert reads[0] == 1 and forces.shape == (1, 15, 3)
    assert torch.allclose(forces, one_by_one) and (forces.norm(dim=-1) > u.held_force).sum() >= 2
    reads[0] = 0
    assert u.evaluate()["cap_held"].all() and reads[0] == 1


@pytest.mark.parametrize("env_id", ALL_TASKS)
@pytest.mark.slow
def test_the_gpu_sims_branches_give_what_the_cpu_sims_give(env_factory, monkeypatch, env_id):
    """Where the CPU sim skips work that nothing needs (``se3.maybe_any`` false), the GPU sim always does it, as a
    ``torch.where``: forced here, the same episode gives the same observations, rewards and infos, to the bit."""

    def episode():
        env = env_factory(env_id, render_backend="none")
        env.reset(seed=2)
        solution = SOLUTIONS[env_id](env)
        solution.reset(env)
        steps = [env.step(solution.act(env)) for _ in range(40)]
        return [(obs, reward, {k: v for k, v in info.items() if torch.is_tensor(v)}) for obs, reward, *_, info in steps]

    on_the_cpu = episode()
    monkeypatch.setattr(se3, "maybe_any", lambda mask: True)
    on_the_gpu = episode()
    for t, ((obs, reward, info), (obs_g, reward_g, info_g)) in enumerate(zip(on_the_cpu, on_the_gpu, strict=True)):
        assert torch.equal(obs, obs_g) and torch.equal(reward, reward_g), t
        assert all(torch.equal(info[k], info_g[k]) for k in info), (
            t,
            [k for k in info if not torch.equal(info[k], info_g[k])],
        )


def test_a_gpu_contact_query_holds_every_pair_of_every_env():
    """``pairwise_contact_forces`` on the GPU sim: one query of P pairs x N envs, read back as (N, P, 3)."""
    n, pairs = (
        4,
        [
            (
                SimpleNamespace(_bodies=[f"a{k}_{i}" for i in range(4)]),
                SimpleNamespace(_bodies=[f"b{i}" for i in range(4)]),
            )
            for k in range(3)
        ],
    )

    class Query:
        def __init__(self, bodies):
            self.bodies = bodies  # pair-major: (pair k of env i) at row k * n + i
            self.cuda_impulses = SimpleNamespace(torch=lambda: self.impulses)

    class PhysX:
        timestep, made = 0.5, []

        def gpu_create_contact_pair_impulse_query(self, bodies):
            self.made.append(Query(bodies))
            return self.made[-1]

        def gpu_query_contact_pair_impulses(self, query):  # impulse (k, i, 0) for pair k of env i
            rows = [(int(a[1]), int(a.split("_")[1])) for a, _ in query.bodies]
            query.impulses = torch.tensor([[float(k), float(i), 0.0] for k, i in rows])

    env = SimpleNamespace(scene=SimpleNamespace(gpu_sim_enabled=True, px=PhysX()), num_envs=n, _contact_queries={})
    forces = BimanualEnv.pairwise_contact_forces(env, pairs)
    again = BimanualEnv.pairwise_contact_forces(env, pairs)
    assert forces.shape == (n, 3, 3) and len(env.scene.px.made) == 1 and torch.equal(forces, again)
    for i in range(n):
        for k in range(3):
            assert forces[i, k].tolist() == [2.0 * k, 2.0 * i, 0.0]  # impulse / timestep
