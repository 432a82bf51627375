"""Test-wide setup.

This folder is on sys.path, so suites share helpers such as ``bundle_factory``; every test
file has a unique basename (pytest's default import mode needs it).
"""

import logging

import pytest
import zenoh
from zenoh_helpers import free_port, zconf

from cvarl.shared.bundle import generate_keypair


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


@pytest.fixture(scope="session")
def keys():
    """A signing key pair (private, public)."""
    return generate_keypair()


@pytest.fixture
def router():
    """A Zenoh router session on a free loopback port: (endpoint, session)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zconf("router", listen=[endpoint])) as session:
        yield endpoint, session


@pytest.fixture
def client(router):
    """A Zenoh client session of ``router``."""
    with zenoh.open(zconf("client", connect=[router[0]])) as session:
        yield session
