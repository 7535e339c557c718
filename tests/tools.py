"""Test helpers for external tools (compilers, emulators)."""
import os
import shutil

import pytest


def require_tool(name: str) -> str:
    """Path of the program `name`; skips the test when it is missing, or fails it
    when the CI environment variable is set, where a missing tool is a broken setup."""
    path = shutil.which(name)
    if path is None:
        message = f"{name} not found on PATH"
        if os.environ.get("CI"):
            pytest.fail(f"{message} (CI is set, so this is a failure, not a skip)")
        pytest.skip(message)
    return path
