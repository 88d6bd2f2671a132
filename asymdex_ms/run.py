"""Run a ManiSkill tool on our env ids: ``python -m asymdex_ms.run MODULE [ARGS...]``.

ManiSkill's scripts import only ``mani_skill.envs``; this registers our agents and envs first and
then runs the named module as ``__main__`` with the remaining arguments, e.g.

    python -m asymdex_ms.run mani_skill.examples.demo_random_action -e BlockInCup-v1
    python -m asymdex_ms.run mani_skill.examples.benchmarking.gpu_sim -e BlockInCup-v1 --cpu-sim -n 1 -c pd_joint_pos
"""

import runpy
import sys

import asymdex_ms  # noqa: F401  (registers our agents and envs)


def main(argv: list) -> None:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        raise SystemExit(0 if argv else 2)
    module, sys.argv = argv[0], argv
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
