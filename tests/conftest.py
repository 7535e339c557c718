"""pytest configuration of the test suite.

Helpers shared by tests are plain modules next to this file (helpers.py, tools.py),
imported by name: pytest puts this directory on sys.path, and conftest.py itself is
not meant to be imported.
"""
