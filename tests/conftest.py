"""pytest configuration of the test suite.

Helpers shared by tests are plain modules next to this file (helpers.py, tools.py),
imported by name: pytest puts this directory on sys.path, and conftest.py itself is
not meant to be imported.
"""
import pytest


@pytest.fixture(scope="session")
def build_cache(tmp_path_factory):
    """One firmware build cache for the whole session: tests of the same config share builds."""
    return tmp_path_factory.mktemp("build-cache")
