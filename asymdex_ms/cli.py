"""What every asymdex_ms command line shares: ``python -m asymdex_ms.<tool>`` as its usage, a user error as one
line on stderr and exit status 2 (a traceback is for bugs; ``ASYMDEX_MS_TRACEBACK=1`` shows one anyway), and a run
stopped by SIGINT or SIGTERM exiting 130 or 143, as a shell reports them, so that a script or a cluster scheduler
can tell it from a finished one.
"""

import contextlib
import importlib
import os
import signal
import sys

import gymnasium as gym
import torch
import tyro


class UserError(ValueError):
    """A problem with what was asked for (a flag, a file, a run dir), named in one line."""


class TrainingError(RuntimeError):
    """A run that cannot go on (e.g. its weights became NaN); said in one line, exit status 1."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a run (after it saved what it could)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


# What a tool raises for bad input: ours (UserError), the envs' (ValueError naming the valid choices), files.
USER_ERRORS = (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError, gym.error.Error)


def run(main, spec, prog: str, description: str = None, argv=None):
    """Parse ``spec`` from the command line (tyro) and call ``main`` with it, turning errors into exit statuses
    (a function as ``spec`` is called by tyro, so its errors are handled too). Torch runs one intra-op thread: a
    control step's tensors are small, and on a busy CPU a thread pool costs ~100x the arithmetic (the trainer sets
    its learner's own count)."""
    torch.set_num_threads(1)
    try:
        return main(tyro.cli(spec, prog=prog, description=description, args=argv))
    except Interrupted as stop:
        print(f"{prog}: stopped by {signal.Signals(stop.signum).name}", file=sys.stderr)
        raise SystemExit(128 + stop.signum) from None
    except KeyboardInterrupt:
        raise SystemExit(128 + signal.SIGINT) from None
    except (TrainingError, *USER_ERRORS) as error:
        if os.environ.get("ASYMDEX_MS_TRACEBACK"):
            raise
        message = " ".join(str(error).split()) or type(error).__name__
        print(f"{prog}: error: {message}", file=sys.stderr)
        raise SystemExit(1 if isinstance(error, TrainingError) else 2) from None


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def _signals_handled_by(handler):
    """Within the block, SIGINT and SIGTERM go to ``handler`` (in the main thread; elsewhere nothing changes)."""
    try:
        previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    except ValueError:  # not the main thread
        previous = {}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


class StopRequest:
    """The stop signal received within ``stop_requests()`` (None until one comes)."""

    signum = None


@contextlib.contextmanager
def stop_requests():
    """Within the block, SIGINT and SIGTERM are noted in the yielded ``StopRequest``: a loop checks it where it can
    stop cleanly (a run never saves a half-done update)."""
    request = StopRequest()

    def note(signum, frame):
        request.signum = signum

    with _signals_handled_by(note):
        yield request


def signals_ignored():
    """Within the block, SIGINT and SIGTERM are ignored (while a stopped run saves, a second signal must not break
    the save)."""
    return _signals_handled_by(signal.SIG_IGN)


def check_asymdex_env_id(env_id: str, flag: str = "--env-id"):
    """A UserError unless ``env_id`` is a registered AsymDex task (tools that need its solution, grasps or clip)."""
    from asymdex_ms.envs.registry import asymdex_env_ids

    valid = asymdex_env_ids()
    if env_id not in valid:
        raise UserError(f"{flag}: unknown env id {env_id!r}; valid: {valid}")


def check_env_id(env_id: str):
    """A UserError unless ``env_id`` is registered (``module:EnvId`` imports the module first, as gymnasium does)."""
    module, _, name = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise UserError(f"env id {env_id!r}: cannot import {module!r} ({error})") from None
    if name not in gym.registry:
        from asymdex_ms.envs.registry import asymdex_env_ids

        raise UserError(
            f"unknown env id {env_id!r}; the AsymDex envs are {asymdex_env_ids()}"
            " (any registered gymnasium id works too)"
        )


def env_ids_help() -> str:
    from asymdex_ms.envs.registry import asymdex_env_ids

    return "AsymDex env ids: " + ", ".join(asymdex_env_ids())


def check_can_make_dir(path) -> None:
    """A UserError unless the directory ``path`` exists or can be made (checked without making it)."""
    path = os.path.abspath(os.fspath(path))
    parent = path
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK):
        raise UserError(f"cannot make {path}: {parent} is not a writable directory")


def check_writable(path) -> None:
    """A UserError unless a file can be written at ``path`` (checked before the work that would fill it)."""
    path = os.fspath(path)
    existed = os.path.exists(path)
    try:
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        with open(path, "ab"):
            pass
    except OSError as error:
        raise UserError(f"cannot write {path}: {error.strerror}") from None
    if not existed:
        os.remove(path)
