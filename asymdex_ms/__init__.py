"""AsymDex tasks for ManiSkill 3. Importing this package registers every agent and env with ManiSkill."""

from asymdex_ms import agents, envs  # noqa: F401  (registration side effects)

__version__ = "0.1.0"
