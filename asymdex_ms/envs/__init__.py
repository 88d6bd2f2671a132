"""AsymDex environments: the shared bimanual base, the four spaces, Eq. 1, and the tasks."""

from asymdex_ms.envs import tasks  # noqa: F401  (registers the envs)
