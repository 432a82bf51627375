"""Test-wide setup.

This folder is on sys.path, so suites share helpers such as ``bundle_factory``; every test
file has a unique basename (pytest's default import mode needs it).

``make test`` runs the tests on two pytest-xdist workers with ``--dist loadgroup``: a test
goes to whichever worker is free, except that the tests of one module that use a
module-scoped fixture are kept on one worker (:func:`pytest_collection_modifyitems`), so
the fixture is built once and not once per worker.

``make reliability`` runs its tests in two passes: every test not marked ``alone`` on two
workers, the longest started first (:data:`LONGEST_FIRST`), then the ``alone`` ones (the
load tests, which measure throughput and latency with the whole machine) one at a time.
"""

import logging

import pytest
import zenoh
from zenoh_helpers import free_port, zconf

from cvarl.shared.bundle import generate_keypair

SHARED_SCOPES = {"module", "class", "package"}

#: The slow tests that take a minute or more on this 2-core machine, longest first (seconds
#: measured with two workers, run alone, and other work on the machine: the transfer pair
#: 440, the quick demo 540, the 1,000-start pairs 130 each, the chipmunk stresses 90 and
#: 60, each TOML loader's fuzzing 45-80, the network faults 25-65). ``make reliability``
#: starts them first, so that no worker is left with a long one after the other is done.
LONGEST_FIRST = (
    "tests/sim/test_batch_transfer.py::",
    "tests/offboard/test_demo.py::test_quick_demo_learns_pushes_and_beats_the_exploring_policy",
    "tests/sim/test_batch_fleet.py::",
    "tests/sim/test_chipmunk_stress.py::",
    "tests/fuzz/test_fuzz_config.py::",
    "tests/sim/test_batch_equivalence.py::",
    "tests/faults/test_faults_network.py::",
)


def pytest_configure(config):
    """Register the ``alone`` mark (kept here, beside the two passes that use it)."""
    config.addinivalue_line(
        "markers",
        "alone: measures throughput or latency with the whole machine; make reliability runs "
        "it after the others, one test at a time",
    )


def _longest_first(item):
    """Sort key: a slow test's place in :data:`LONGEST_FIRST`, every other test after."""
    if item.get_closest_marker("slow") is None:
        return len(LONGEST_FIRST)
    for rank, prefix in enumerate(LONGEST_FIRST):
        if item.nodeid.startswith(prefix):
            return rank
    return len(LONGEST_FIRST)


def pytest_collection_modifyitems(config, items):
    """Under ``--dist loadgroup``, put a module's tests that share a fixture in one group.

    pytest-xdist builds a module-scoped fixture once per worker that runs any test using
    it; some are minutes of training (Table 2's quick run). A test that uses a fixture of
    module, class or package scope gets the ``xdist_group`` mark of its module, so all of
    them run on one worker; every other test is scheduled on its own.

    The slow tests of :data:`LONGEST_FIRST` are moved to the front, in its order (a stable
    sort: the rest keep theirs); ``make reliability`` passes ``--no-loadscope-reorder`` so
    that xdist hands them out in that order.
    """
    if getattr(config.option, "dist", "no") != "loadgroup":
        return
    items.sort(key=_longest_first)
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
