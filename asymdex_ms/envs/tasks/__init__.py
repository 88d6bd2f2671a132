"""One file per task, each registered with ManiSkill under its env id."""
from asymdex_ms.envs.tasks.block_in_cup import BlockInCupEnv  # noqa: F401
from asymdex_ms.envs.tasks.stack import StackEnv  # noqa: F401
from asymdex_ms.envs.tasks.bottle_cap import BottleCapEnv  # noqa: F401
from asymdex_ms.envs.tasks.switch import SwitchEnv  # noqa: F401
from asymdex_ms.envs.tasks.block_in_cup_arm import BlockInCupArmEnv  # noqa: F401
from asymdex_ms.envs.tasks.pour import PourEnv  # noqa: F401
from asymdex_ms.envs.tasks.twist_lid import TwistLidEnv  # noqa: F401
