"""The shipped Zenoh configs (deploy/zenoh/) on loopback, for the deploy and security tests.

:func:`shipped` loads a shipped file and replaces only what a test must (certificate paths,
credentials); :func:`running_router` runs the project's embedded router
(``cvarl.offboard.router.run_router``) in a thread. Zenoh drops what its ACL denies without
a word to either side, so a negative check waits :data:`QUIET_S` for nothing to arrive and
rides along a positive control that must arrive within :data:`ARRIVE_S`.
"""

import contextlib
import json
import socket
import threading
import time
from pathlib import Path

import pytest
import zenoh

from cvarl.offboard.router import run_router
from cvarl.onboard.config import SpoolConfig
from cvarl.onboard.models import ModelManager, ModelStore
from cvarl.onboard.spool import Spool
from cvarl.onboard.stream import Stream
from cvarl.shared.zenoh_config import ZenohConfig

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
#: How long a negative check waits for nothing to arrive.
QUIET_S = 1.0
#: The bound on any wait for something that should arrive.
ARRIVE_S = 10.0


def wait_for(predicate, timeout_s=ARRIVE_S, interval_s=0.02):
    """Poll ``predicate`` until it is true or ``timeout_s`` passed; return its last value."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()


def listening(endpoint):
    """Whether a TCP connection to ``endpoint`` (``proto/host:port``) is accepted."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    try:
        socket.create_connection((host, int(port)), timeout=0.5).close()
    except OSError:
        return False
    return True


def shipped(name, *, endpoints=None, auth=None, **tls):
    """Load a shipped config, replacing only what is given.

    Args:
        name: The file in deploy/zenoh.
        endpoints: Replace its listen (router) or connect (client) endpoints.
        auth: Replace keys of ``transport/auth/usrpwd`` (user, password, dictionary_file);
            ``None`` unsets.
        **tls: Replace keys of ``transport/link/tls`` (certificate paths); ``None`` unsets.
    """
    conf = zenoh.Config.from_file(str(DEPLOY / name))
    for table, values in (("link/tls", tls), ("auth/usrpwd", auth or {})):
        for key, value in values.items():
            conf.insert_json5(
                f"transport/{table}/{key}", json.dumps(None if value is None else str(value))
            )
    if endpoints is not None:
        side = "listen" if name.startswith("router") else "connect"
        conf.insert_json5(f"{side}/endpoints", json.dumps(list(endpoints)))
    return conf


def mtls_conf(name, ca_path, pair, endpoint):
    """A shipped ``*-tls.json5`` with the test's CA and certificate.

    Args:
        name: The file, e.g. ``router-tls.json5`` or ``robot-tls.json5``.
        ca_path: The CA certificate every side trusts.
        pair: (certificate, private key) paths, or ``None`` for no certificate.
        endpoint: The router's listen (router) or connect (client) endpoint.
    """
    side = "listen" if name.startswith("router") else "connect"
    cert, key = pair or (None, None)
    tls = {f"{side}_certificate": cert, f"{side}_private_key": key}
    return shipped(name, endpoints=[endpoint], root_ca_certificate=ca_path, **tls)


@contextlib.contextmanager
def running_router(conf):
    """Run the embedded router with ``conf`` in a thread until the block ends.

    Yields once its first listen endpoint accepts connections.
    """
    endpoint = json.loads(conf.get_json("listen/endpoints"))[0]
    assert "/etc/cvarl" not in conf.get_json("transport"), "a shipped path was not replaced"
    stop = threading.Event()
    errors = []

    def serve():
        try:
            run_router(conf, stop)
        except Exception as err:  # reported by the assertion below
            errors.append(err)

    thread = threading.Thread(target=serve, name="router", daemon=True)
    thread.start()
    assert wait_for(lambda: listening(endpoint) or errors), "the router did not start listening"
    try:
        yield endpoint
    finally:
        stop.set()
        thread.join(10)
    assert not errors and not thread.is_alive(), errors


def collect(session, key_expr, declared):
    """Subscribe to ``key_expr``; return the list of (key, payload) that arrives."""
    got = []
    sub = session.declare_subscriber(
        key_expr, lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
    )
    declared.append(sub)
    return got


def publisher(session, key, declared):
    """A publisher as the onboard stream declares one (BLOCK: no silent drop here)."""
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    declared.append(pub)
    return pub


def get(session, key, payload, timeout_s=2.0):
    """The payloads of the good replies to a get on ``key``."""
    replies = session.get(key, payload=payload, timeout=timeout_s)
    return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]


@pytest.fixture
def declared():
    """Entities a test declares, undeclared when it ends (sessions are shared)."""
    entities = []
    yield entities
    for entity in reversed(entities):
        entity.undeclare()


def robot_tls_file(folder, ca_path, cert, key):
    """Write the shipped robot-tls.json5 with the test's CA and certificate; return its path."""
    text = (DEPLOY / "robot-tls.json5").read_text()
    for name, path in (("ca.pem", ca_path), ("robot-cert.pem", cert), ("robot-key.pem", key)):
        assert f"/etc/cvarl/tls/{name}" in text
        text = text.replace(f"/etc/cvarl/tls/{name}", str(path))
    path = folder / "zenoh-robot.json5"
    path.write_text(text)
    return path


def robot_stream(folder, public_key, config_file, endpoint, *, segment_records=100):
    """Robot r1's stream through a robot Zenoh config file, its spool and models in folder."""
    store = ModelStore(folder / "models", robot="r1", public_key=public_key).open()
    spool = Spool(folder / "spool", segment_records=segment_records, max_bytes=1 << 20).open()
    return Stream(
        robot="r1",
        zenoh_cfg=ZenohConfig(config_file=str(config_file), connect=(endpoint,), retry_s=0.2),
        spool_cfg=SpoolConfig(),
        spool=spool,
        models=ModelManager(store),
    )
