"""The compiled control path: per-step tensor functions compiled ahead of time by AOTInductor.

A control step runs a few small pure functions of tensors (Eq. 1, the base lead bound, the Shadow wrist solve).
Eagerly, each is 40-170 torch ops of a few microseconds whatever the number of rows, and on the GPU sim each op is a
kernel launch. A `Kernel` exports its function once with a dynamic number of rows, compiles it with AOTInductor into
one package of fused loops, and keeps the package in the asset cache (`asymdex_ms.assets.cache_dir()`), keyed on
torch's version, the device, the inputs' dtypes and trailing shapes and the source of the modules it is built from.
The first process of a machine pays the compile (~30 s a function on a 2-core CPU); every later process, and every
env worker of a training run, loads the package in milliseconds.

The path is chosen per env by its ``compiled`` kwarg, and where that is not given by ``$ASYMDEX_COMPILE`` (``1`` on,
``0`` off, the default). Where exporting, compiling or loading fails (e.g. no C++ compiler), the function runs
eagerly, after one warning line. Compiled and eager results agree to float32 rounding, not to the bit: the compiled
quaternion products are written out element by element so that they fuse (`asymdex_ms.geometry.se3`).
"""

import hashlib
import json
import os
import re
import sys
import warnings
from pathlib import Path

import torch

from asymdex_ms.assets import build_once

ENV_VAR = "ASYMDEX_COMPILE"
_PACKAGE = Path(__file__).resolve().parent
# The modules a kernel's graph is traced from, besides its function's own: a change to any rebuilds every kernel.
_SOURCES = ("kernels.py", "geometry/se3.py", "agents/floating_base.py", "envs/relative_control.py")
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off", "")

fell_back = set()
"""The kernels that run eagerly in this process because building or loading their package failed."""
launches = 0
"""The kernels that compiled calls have run in this process: what `asymdex_ms.bench` counts for them (one per fused
loop or library call of the package), since they dispatch no torch operator that a dispatch mode could see."""


def wanted(value=None) -> bool:
    """Whether the compiled path is chosen: ``value`` (an env's ``compiled`` kwarg), or ``$ASYMDEX_COMPILE``."""
    if value is None:
        value = os.environ.get(ENV_VAR, "0")
        if value.strip().lower() not in _TRUE + _FALSE:
            raise ValueError(f"${ENV_VAR} must be 1 or 0, got {value!r}")
        return value.strip().lower() in _TRUE
    if not isinstance(value, (bool, int)) or value not in (0, 1):
        raise ValueError(f"compiled must be True or False, got {value!r}")
    return bool(value)


class Kernel:
    """A pure function of (rows, ...) tensors that returns a tuple of them, run from its compiled package.

    Every input shares the number of rows, which is dynamic in the package (one package serves any ``num_envs`` and
    both hands' rows at once); scalars are passed as (rows, 1) columns, so that they are inputs, not constants."""

    def __init__(self, fn, name: str = None):
        self.eager, self.name = fn, name or fn.__name__
        self._runners = {}  # the inputs' signature -> the loaded package, or the eager function where it failed

    def __call__(self, *inputs: torch.Tensor) -> tuple:
        global launches
        inputs = tuple(x.contiguous() for x in inputs)  # the package assumes the strides of its example inputs
        if any(x.shape[0] != inputs[0].shape[0] for x in inputs):
            rows = [x.shape[0] for x in inputs]
            raise ValueError(f"{self.name}: every input must have the same number of rows, got {rows}")
        signature = tuple((x.device.type, x.dtype, tuple(x.shape[1:])) for x in inputs)
        if signature not in self._runners:
            self._runners[signature] = self._load(inputs, signature)
        run, count = self._runners[signature]
        launches += count
        return tuple(run(*inputs))

    def _load(self, inputs: tuple, signature: tuple):
        manifest = dict(
            kernel=self.name,
            torch=torch.__version__,
            inputs=[[d, str(t), list(s)] for d, t, s in signature],
            source=_source_digest(self.eager),
        )
        digest = hashlib.sha256(json.dumps(manifest, sort_keys=True).encode()).hexdigest()[:16]
        try:
            folder = build_once(
                f"kernel-{self.name}-{digest}",
                manifest,
                lambda staging: self._compile(inputs, staging),
                outputs=["kernel.pt2", "launches.json"],
            )
            loader = _load(folder / "kernel.pt2", inputs[0].device)
            count = json.loads((folder / "launches.json").read_text())["launches"]
            runner = lambda *tensors: loader.boxed_run(list(tensors))  # noqa: E731
        except Exception as error:  # any failure to build leaves the eager path, which always works
            reason = str(error).strip().splitlines()[0][:200] if str(error).strip() else ""
            print(
                f"asymdex_ms: warning: {self.name} runs eagerly: its compile failed ({type(error).__name__}: {reason})",
                file=sys.stderr,
                flush=True,
            )
            fell_back.add(self.name)
            return self.eager, 0
        return runner, count

    def _compile(self, inputs: tuple, staging: Path):
        """Export with a dynamic number of rows (from examples of 2 rows: export specializes a size of 1) and
        compile into ``staging/kernel.pt2``."""
        import torch._inductor  # only where a package is built: it adds 1.3 s to a process's start

        print(f"asymdex_ms: compiling {self.name} (once per machine, ~30 s)", file=sys.stderr, flush=True)
        examples = tuple(x[:1].expand(2, *x.shape[1:]).contiguous() for x in inputs)
        rows = torch.export.Dim("rows", min=1)

        class Module(torch.nn.Module):
            def forward(module, *args):
                return tuple(self.eager(*args))

        with warnings.catch_warnings():  # torch's deprecation notices about its own internals
            warnings.simplefilter("ignore", FutureWarning)
            program = torch.export.export(Module(), examples, dynamic_shapes=(tuple({0: rows} for _ in examples),))
            path = torch._inductor.aoti_compile_and_package(program, package_path=str(staging / "kernel.pt2"))
        (staging / "launches.json").write_text(json.dumps(dict(launches=_count_launches(path))))


def _load(package: Path, device: torch.device):
    """The package's loader, called with a flat list of tensors. Not through ``torch._inductor.aoti_load_package``:
    importing torch._inductor adds 1.3 s to every process's start, and its wrapper parses the package's input and
    output specs on every call (~50 us)."""
    index = -1 if device.type == "cpu" else (device.index or 0)
    return torch._C._aoti.AOTIModelPackageLoader(str(package), "model", True, 1, index)


def _source_digest(fn) -> str:
    files = {_PACKAGE / name for name in _SOURCES} | {Path(sys.modules[fn.__module__].__file__).resolve()}
    digest = hashlib.sha256()
    for path in sorted(files):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _count_launches(package: str) -> int:
    """The kernel calls in the package's wrapper: fused loops (CPU), Triton kernels (GPU) and library calls."""
    import zipfile

    with zipfile.ZipFile(package) as archive:
        wrappers = [archive.read(n).decode() for n in archive.namelist() if n.endswith(".wrapper.cpp")]
    calls = re.compile(r"^\s+(?:cpp_fused_\w+|call_triton_\w+|launchKernel|aoti_torch_\w+_(?:mm|bmm|addmm)\w*)\(", re.M)
    return sum(len(calls.findall(code)) for code in wrappers)
