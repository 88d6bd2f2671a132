"""Is there a Vulkan device that SAPIEN can use?

SAPIEN needs one even for physics-only simulation (building a render material
fails without it). On a machine without a GPU, Mesa's software driver lavapipe
works from Mesa 24.3 on; older lavapipe (Debian 12's own Mesa 22.3) is rejected
with "Failed to find a supported physical device".

The probe runs in a child process with a timeout, so a driver that crashes or
hangs cannot take the caller down. Importing this module imports nothing from
SAPIEN.

    python -m asymdex_ms.vulkan_check     # exit 0 if usable, 1 if not
"""

from __future__ import annotations

import os
import subprocess
import sys

# Creating a render system is the step that fails without a usable device.
PROBE = """
import sapien
device = sapien.render.RenderSystem().device
print(device.name)
"""

HOW_TO_FIX = (
    "SAPIEN needs a Vulkan device, even for physics only. Install either a GPU "
    "Vulkan driver (e.g. NVIDIA's, with its Vulkan ICD file) or Mesa >= 24.3 "
    "lavapipe for the CPU: on Debian 12, `apt-get install -t bookworm-backports "
    "mesa-vulkan-drivers libvulkan1` (after adding the bookworm-backports suite); "
    "on Debian 13 or Ubuntu 24.10+, `apt-get install mesa-vulkan-drivers libvulkan1`. "
    "`bash scripts/setup.sh` does this itself on Debian as root."
)


def vulkan_ok(timeout: float = 120.0, env: dict[str, str] | None = None) -> tuple[bool, str]:
    """Return (True, device name) if SAPIEN can create a render system, else (False, why).

    `env` replaces the child's environment (default: this process's).
    """
    try:
        result = subprocess.run(
            [sys.executable, "-c", PROBE],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=os.environ.copy() if env is None else env,
        )
    except subprocess.TimeoutExpired:
        return False, f"the Vulkan probe hung for more than {timeout:.0f} s. {HOW_TO_FIX}"

    if result.returncode == 0:
        lines = result.stdout.strip().splitlines()
        return True, f"Vulkan device: {lines[-1] if lines else '?'}"

    output = (result.stdout + result.stderr).strip().splitlines()
    if result.returncode < 0:
        what = f"the Vulkan probe crashed (signal {-result.returncode})"
    else:
        what = "the Vulkan probe failed"
    if any("No module named 'sapien'" in line for line in output):
        return False, f"sapien is not installed in {sys.executable}; run `bash scripts/setup.sh`."
    # The last lines hold the exception, and above it SAPIEN's own log (e.g. which device it rejected).
    tail = "\n    ".join(output[-6:]) or "(no output)"
    return False, f"{what}:\n    {tail}\n{HOW_TO_FIX}"


def main() -> int:
    ok, message = vulkan_ok()
    print(("[vulkan] OK: " if ok else "[vulkan] NOT OK: ") + message)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
