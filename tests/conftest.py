"""Test-wide setup.

This folder is on sys.path, so suites share helpers such as ``bundle_factory``; every test
file has a unique basename (pytest's default import mode needs it).

``make test`` runs the tests on two pytest-xdist workers with ``--dist loadgroup``: a test
goes to whichever worker is free, except that the tests of one module that use a
module-scoped fixture are kept on one worker (:func:`pytest_collection_modifyitems`), so
the fixture is built once and not once per worker.
"""

import logging

import pytest
import zenoh
from zenoh_helpers import free_port, zconf

from cvarl.shared.bundle import generate_keypair

SHARED_SCOPES = {"module", "class", "package"}


def pytest_collection_modifyitems(config, items):
    """Under ``--dist loadgroup``, put a module's tests that share a fixture in one group.

    pytest-xdist builds a module-scoped fixture once per worker that runs any test using
    it; some are minutes of training (Table 2's quick run). A test that uses a fixture of
    module, class or package scope gets the ``xdist_group`` mark of its module, so all of
    them run on one worker; every other test is scheduled on its own.
    """
    if getattr(config.option, "dist", "no") != "loadgroup":
        return
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        defs = (d for defs in info.name2fixturedefs.values() for d in defs)
        if any(d.scope in SHARED_SCOPES for d in defs):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))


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
