"""Fixtures: a signing key pair, a Zenoh router on a free loopback port, client configs."""

import json
import socket
import sys
from pathlib import Path

import pytest
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "shared"))

from cvarl.shared.bundle import generate_keypair


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zconf(mode, *, listen=(), connect=()):
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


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
