"""pytest configuration of the test suite.

Helpers shared by tests are plain modules next to this file (helpers.py, tools.py),
imported by name: pytest puts this directory on sys.path, and conftest.py itself is
not meant to be imported.
"""
import fcntl
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import pytest

from tools import require_tool

sys.path.insert(0, str(Path(__file__).resolve().parent / "fuzz"))


def pytest_configure(config):
    config.addinivalue_line("markers", "alone: the test runs the firmware on a clock of its own (the "
                            "host's, or QEMU's paced by it): no other test runs beside it")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Under pytest-xdist each test holds a shared turn, a test marked `alone` the whole machine: it
    waits for the others' tests to end and holds off new ones (their module fixtures included, set up
    and torn down within a test's protocol). A real-time run on the host build that shares two cores
    with another worker's build or QEMU is stalled for tens of periods, and the tests assert less of it."""
    with _turn(item.config, item.get_closest_marker("alone") is not None):
        yield


@contextmanager
def _turn(config, alone: bool):
    if not os.environ.get("PYTEST_XDIST_WORKER"):     # one process: nothing runs beside a test
        yield
        return
    # the workers' temporary directories share a parent (pytest-of-USER/pytest-N), pytest's to clean
    base = Path(config.option.basetemp).parent
    # a gate in front of the turn: a test waiting to be alone stops new shared turns at the gate
    # (flock alone would let them pass a waiting exclusive one for ever)
    with open(base / "gate", "a") as gate, open(base / "turn", "a") as turn:
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(turn, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            if not alone:
                fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(turn, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(gate, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def build_cache(tmp_path_factory):
    """One firmware build cache for the whole session: tests of the same config share builds."""
    return tmp_path_factory.mktemp("build-cache")


@pytest.fixture(scope="session")
def fuzz_built(tmp_path_factory):
    """The four libFuzzer targets of tests/fuzz/ (targets.py), built once: (directory, name -> path)."""
    import targets
    require_tool("clang")
    out = tmp_path_factory.mktemp("fuzz")
    for real in ("float", "double"):
        targets.generate(real, out)
    with ThreadPoolExecutor(2) as pool:
        exes = list(pool.map(lambda t: targets.build(t, out), targets.TARGETS.values()))
    return out, dict(zip(targets.TARGETS, exes))
