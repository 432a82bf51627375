"""Fixtures: a signing key pair, a Zenoh router on a free loopback port, client configs."""

import pytest
import zenoh
from zenoh_helpers import free_port, zconf

from cvarl.shared.bundle import generate_keypair


@pytest.fixture(scope="session")
def keys():
    return generate_keypair()


@pytest.fixture
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zconf("router", listen=[endpoint])) as session:
        yield endpoint, session


@pytest.fixture
def client(router):
    with zenoh.open(zconf("client", connect=[router[0]])) as session:
        yield session
