"""The registered AsymDex tasks, asked of ManiSkill's registry (the query every command line and tool shares)."""

from mani_skill.utils.registration import REGISTERED_ENVS


def asymdex_env_ids() -> list:
    """The registered AsymDex env ids (every subclass of ``BimanualEnv``), sorted."""
    from asymdex_ms.envs.bimanual import BimanualEnv

    return sorted(i for i, spec in REGISTERED_ENVS.items() if issubclass(spec.cls, BimanualEnv))


def build_task_objects() -> dict:
    """Build (or find in the asset cache) the procedural objects of every registered task that has them (its
    ``cup_paths``: one cup, or one per role): {name: paths}."""
    built = {}
    for env_id in asymdex_env_ids():
        task = REGISTERED_ENVS[env_id].cls
        if not hasattr(task, "cup_paths"):
            continue
        paths = task.cup_paths()
        if set(paths) <= {"dominant", "facilitating"}:
            built.update({f"{env_id} {role} cup": role_paths for role, role_paths in paths.items()})
        else:
            built[f"{env_id} cup"] = paths
    return built
