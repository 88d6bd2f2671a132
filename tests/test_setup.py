"""The Vulkan check that scripts/setup.sh relies on."""

import os
import subprocess
import sys

from asymdex_ms.vulkan_check import vulkan_ok


def test_vulkan_device_is_usable():
    ok, message = vulkan_ok()
    assert ok, message
    assert message.startswith("Vulkan device: ")


def test_no_vulkan_driver_gives_a_clear_message():
    # Point the Vulkan loader at a driver list that does not exist (old and new variable names).
    env = dict(os.environ, VK_ICD_FILENAMES="/nonexistent/icd.json", VK_DRIVER_FILES="/nonexistent/icd.json")
    ok, message = vulkan_ok(env=env)
    assert not ok
    assert "failed to find a rendering device" in message  # SAPIEN's own error, passed on
    assert "Mesa >= 24.3" in message  # and what to install


def test_command_line_exit_code():
    env = dict(os.environ, VK_ICD_FILENAMES="/nonexistent/icd.json", VK_DRIVER_FILES="/nonexistent/icd.json")
    bad = subprocess.run([sys.executable, "-m", "asymdex_ms.vulkan_check"], env=env, capture_output=True, text=True)
    assert bad.returncode == 1
    assert "[vulkan] NOT OK" in bad.stdout
