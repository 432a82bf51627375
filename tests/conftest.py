"""Test-wide setup.

This folder is on sys.path, so suites share helpers such as ``bundle_factory``; every test
file has a unique basename (pytest's default import mode needs it).
"""

import logging

import pytest


@pytest.fixture(autouse=True)
def _root_logger_restored():
    """Put the root logger's handlers and level back after each test.

    A command run in a test calls ``configure_logging``, which gives the root logger a
    handler on the test's captured stderr; pytest closes that stream when the test ends,
    and a thread of a later test that logs through the handler then prints
    "--- Logging error ---".
    """
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
