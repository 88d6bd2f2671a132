"""One file per task, each registered with ManiSkill under its env id. Every module here is imported (in name
order), so a new task file registers its env without being listed anywhere; ``common.py`` holds what several
tasks share."""

import importlib
import pkgutil

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")
