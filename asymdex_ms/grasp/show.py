"""Show the pre-grasp annotations: ``python -m asymdex_ms.grasp.show --env-id BlockInCup-v1``.

For each annotated hand, one image: the pre-grasp on the table (left) and the end of the scripted closing and
lift (right, ``pregrasp.close_and_lift``), with the firm-grasp test's verdict printed. Edit
``asymdex_ms/grasp/annotations/<task>.json`` and rerun to check an annotation of your own.
"""

from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import imageio
import numpy as np
import torch
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import REGISTERED_ENVS

import asymdex_ms  # noqa: F401  (registers the envs)
from asymdex_ms import cli
from asymdex_ms.geometry import se3
from asymdex_ms.grasp.pregrasp import close_and_lift


@dataclass
class Args:
    env_id: str = "BlockInCup-v1"
    """a task with a tabletop start: BlockInCup-v1 or BottleCap-v1"""
    out_dir: Path = Path("pregrasps")
    """where the images are written (<env-id>_<role>.png)"""
    seed: int = 0
    """the episode's seed"""


def _render_at(env, role: str) -> np.ndarray:
    """An image from the render camera turned to the role's object, seen from the front (+x), above and
    beyond the fingertips (the forearm would hide it from behind)."""
    u = env.unwrapped
    target = getattr(u, f"{role}_object").pose.p[0]
    fingers = se3.quaternion_apply(getattr(u, role).base_link.pose.q, torch.tensor([[0.0, 0.0, 1.0]]))[0]
    fingers[2] = 0.0  # their horizontal direction (0 if they point down)
    eye = target + 0.3 * fingers + torch.tensor([0.35, 0.0, 0.3])
    camera = env.unwrapped._human_render_cameras["render_camera"].camera
    camera.set_local_pose(sapien_utils.look_at(eye.tolist(), target.tolist()).sp)
    return np.asarray(env.render())[0]


def show(args: Args) -> list:
    paths = []
    cli.check_asymdex_env_id(args.env_id)
    roles = list(REGISTERED_ENVS[args.env_id].cls.table_starts)
    if not roles:
        raise cli.UserError(f"{args.env_id} has no tabletop start (no pre-grasp annotations)")
    cli.check_can_make_dir(args.out_dir)
    for role in roles:
        env = gym.make(
            args.env_id,
            start="table",
            phase="grasp",
            grasp_roles=role,
            num_envs=1,
            render_mode="rgb_array",
            human_render_camera_configs=dict(width=512, height=512),
        )
        env.reset(seed=args.seed)
        before = _render_at(env, role)
        firm = bool(close_and_lift(env)[0, 0])
        after = _render_at(env, role)
        env.close()
        path = args.out_dir / f"{args.env_id}_{role}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        imageio.imwrite(path, np.concatenate([before, after], axis=1))
        print(f"{path}: {role} pre-grasp | after the scripted closing and lift (firm grasp: {firm})")
        paths.append(path)
    return paths


def cli_main(argv=None):
    return cli.run(show, Args, prog="python -m asymdex_ms.grasp.show", description=__doc__, argv=argv)


if __name__ == "__main__":
    cli_main()
