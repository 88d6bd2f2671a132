"""Reference solutions: scripted, privileged controllers that show a task is solvable for the right reason.

A solution reads any simulated state it needs from ``env.unwrapped`` but acts only through the env's public flat
action, in the ``asymdex`` space at the default alpha and randomization. Each is a class with ``reset(env)``
(after every ``env.reset``) and ``act(env) -> action`` (batched over the env's ``num_envs``), listed in
``SOLUTIONS`` by env id. ``python -m asymdex_ms.solve`` runs them and records demonstrations.
"""

from asymdex_ms.solutions.block_in_cup import BlockInCupSolution
from asymdex_ms.solutions.bottle_cap import BottleCapSolution
from asymdex_ms.solutions.pour import PourSolution
from asymdex_ms.solutions.stack import StackSolution
from asymdex_ms.solutions.switch import SwitchSolution
from asymdex_ms.solutions.twist_lid import TwistLidSolution

SOLUTIONS = {
    "BlockInCup-v1": BlockInCupSolution,
    "BlockInCupArm-v1": BlockInCupSolution,  # the same plan: it reads only the objects and the hands' bases
    "BottleCap-v1": BottleCapSolution,
    "Pour-v1": PourSolution,
    "Stack-v1": StackSolution,
    "Switch-v1": SwitchSolution,
    "TwistLid-v1": TwistLidSolution,
}
