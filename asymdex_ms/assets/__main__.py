"""Build all assets into the cache: `python -m asymdex_ms.assets [--force]`.

A command sits above every layer: it asks the env registry which tasks have procedural objects to build.
"""

import argparse

from asymdex_ms.assets import cache_dir
from asymdex_ms.assets.arm_hand import HANDS, ensure_arm_hand
from asymdex_ms.assets.kinova_gen3 import ensure_kinova_gen3
from asymdex_ms.assets.shadow_hand import ensure_shadow_hand
from asymdex_ms.envs.registry import build_task_objects


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m asymdex_ms.assets", description=__doc__)
    parser.add_argument("--force", action="store_true", help="rebuild generated assets even if they are up to date")
    args = parser.parse_args()
    print(f"asset cache: {cache_dir()}")
    for side, path in ensure_shadow_hand(force=args.force).items():
        print(f"shadow hand ({side}): {path}")
    print(f"kinova gen3 arm: {ensure_kinova_gen3(force=args.force)}")
    for hand in HANDS:
        print(f"kinova gen3 arm with {hand} hand: {ensure_arm_hand(hand, force=args.force)}")
    for name, paths in build_task_objects().items():
        print(f"{name}: {paths['collision'].parent}")


if __name__ == "__main__":
    main()
