"""What is particular to each task: its objects behave physically and its success reads simulated state."""
import sapien
import torch


def _clear_the_hands(u):
    """Move both hand bases (and so the hands) 1 m up, out of the objects' way."""
    for role in ("dominant", "facilitating"):
        u._base_target[role][0][:, 2] += 1.0
    u.start_in_grasps(u.grasps)


def test_stack_cups_nest(env_factory):
    """Dropped over the big cup, the small one slides in to its bottom (concave collision) and that
    is a success; dropped beside it, it is not."""
    env = env_factory("Stack-v1")
    u = env.unwrapped
    for offset, nested in (([0.0, 0.0, 0.06], True), ([0.12, 0.0, 0.06], False)):
        env.reset(seed=0)
        _clear_the_hands(u)
        u.cup_f.set_pose(sapien.Pose([0.5, 0.0, 0.046]))
        u.cup_d.set_pose(sapien.Pose([0.5 + offset[0], offset[1], 0.046 + offset[2] + 0.01]))
        for obj in (u.cup_f, u.cup_d):
            obj.set_linear_velocity(torch.zeros(1, 3))
            obj.set_angular_velocity(torch.zeros(1, 3))
        for _ in range(60):
            env.step(torch.zeros(env.action_space.shape))
        info = u.evaluate()
        assert bool(info["success"]) == nested, (offset, info["cup_distance"])
        # Appendix C's reward, from the same simulated state (zero action: no action penalty)
        mouth = u.cup_f.pose.p + torch.tensor([0, 0, 0.045])  # the upright cup's rim centre
        expected = torch.exp(-(u.dominant.palm_link.pose.p - mouth).norm(dim=-1)) - 2 * info["cup_distance"] + 10 * nested
        reward = u.compute_dense_reward(None, torch.zeros(env.action_space.shape), info)
        assert torch.allclose(reward, expected, atol=1e-3)
        assert torch.allclose(u.compute_normalized_dense_reward(None, torch.zeros(env.action_space.shape), info), reward / 11)
