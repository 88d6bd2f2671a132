"""Base targets: a blocked base keeps its target within ``max_base_lead`` (no wind-up), counted in info; the
``base_targets`` kwarg picks what a command moves (the previous target, or the current pose as in Eq. 1)."""

import pytest
import torch
from conftest import NO_RANDOMIZATION, make

from asymdex_ms.geometry import se3

PUSH_STEPS = 100  # at 0.01 m a step: 1 m of commanded motion, the hand meets the cup or the ground long before


def _push_down(env) -> tuple:
    """Drive the dominant base straight down at full speed; (largest lead (m, rad), blocked count, last info)."""
    u = env.unwrapped
    env.reset(seed=0)
    parts = {name: torch.zeros(1, size) for name, size in u._action_sizes.items()}
    parts["dominant_base"][0, 2] = -1.0
    action = torch.cat(list(parts.values()), dim=-1)
    lead, rotation, blocked = 0.0, 0.0, 0
    for _ in range(PUSH_STEPS):
        _, _, _, _, info = env.step(action)
        p, q = u._base_target["dominant"]
        base_p, base_q = u.base_pose("dominant")
        lead = max(lead, (p - base_p).norm().item())
        rotation = max(rotation, se3.rotation_error(q, base_q).norm().item())
        blocked += int(info["blocked_base_targets"][0])
    return lead, rotation, blocked


@pytest.mark.parametrize("base_targets", ["target", "pose"])
def test_a_blocked_base_target_does_not_wind_up(base_targets):
    """Pushed into the cup for 1 m of commands, the dominant base stops and its target stays at most the bound
    (plus one step) ahead; without the bound it ran 0.66 m ahead."""
    env = make("BlockInCup-v1", space="sym", base_targets=base_targets, **NO_RANDOMIZATION)
    u = env.unwrapped
    env.reset(seed=0)
    start_z = u.base_pose("dominant")[0][0, 2].item()
    lead, rotation, blocked = _push_down(env)
    travelled = start_z - u.base_pose("dominant")[0][0, 2].item()
    env.close()
    assert travelled < 0.6 * PUSH_STEPS * u.base_position_scale  # the base was stopped: the test has a blocked base
    max_p, max_r = u.max_base_lead  # held at the bound when set; the base may move back within the step
    assert lead <= max_p + u.base_position_scale and rotation <= max_r + u.base_rotation_scale
    if base_targets == "target":  # the accumulated target reaches the bound and is held there, counted
        assert lead > 0.9 * max_p and blocked > 10
    else:  # Eq. 1 as written: the target is one command ahead of the base at most
        assert lead < 2 * u.base_position_scale and blocked == 0


def test_the_pose_form_moves_the_base_from_where_it_is():
    """With zero actions the target stays where it was in the "target" form, and follows the base in "pose"."""
    leads = {}
    for form in ("target", "pose"):
        env = make("BlockInCup-v1", space="asymdex", base_targets=form, **NO_RANDOMIZATION)
        u = env.unwrapped
        env.reset(seed=0)
        start = u._base_target["facilitating"][0].clone()
        for _ in range(30):
            env.step(torch.zeros(env.action_space.shape))
        leads[form] = (u._base_target["facilitating"][0] - start).norm().item()
        env.close()
    assert leads["target"] < 1e-4  # the target stays (Eq. 1's exp(log(identity)) rounds to 1e-5)
    assert leads["pose"] > 10 * leads["target"]  # it follows the hand, which the held cup's weight pulls down


def test_an_unknown_base_targets_value_names_the_choices():
    with pytest.raises(ValueError, match="base_targets 'world' is not known; valid: \\['target', 'pose'\\]"):
        make("BlockInCup-v1", base_targets="world")
