"""Tool checks: a missing tool skips a test on a developer's machine and fails it in CI."""
import os
import shutil

import pytest


def require_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        packages = {"clang": "clang libclang-rt-14-dev", "c++": "g++", "cc": "gcc", "make": "make"}.get(
            name, "gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm")
        msg = f"{name} not found (apt-get install {packages})"
        if os.environ.get("CI"):
            pytest.fail(f"CI: {msg}")
        pytest.skip(msg)
    return path
