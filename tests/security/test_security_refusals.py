"""A robot whose TLS session will not open says why in its log, from a handshake of its own.

Zenoh says only "Unable to connect" for each of these, and the robot's start checks pass
(its own files are in order): the router is down; the router's certificate is of another
CA, expired, or names another address; the router does not trust the robot's CA. The real
robot stream (``onboard/stream.py``) runs against a real router on 127.0.0.1 under the
shipped mutual-TLS files, and its log must name the cause, once, within a few retries; a
robot with the fleet's files connects (the positive control).
"""

import contextlib
import logging
import re

import pytest
from shipped_zenoh import mtls_conf, robot_stream, robot_tls_file, running_router, wait_for
from tls_certs import TestCA
from zenoh_helpers import free_port

from cvarl.onboard.identity import check_certificate
from cvarl.shared.zenoh_config import open_config

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tls")
    ca, rogue = TestCA(folder), TestCA(folder / "rogue", "rogue CA")
    both = folder / "both-ca.pem"  # a robot that trusts a second CA, and has its certificate
    both.write_bytes(ca.ca_path.read_bytes() + rogue.ca_path.read_bytes())
    good, foreign = ca.issue("robot-r1"), rogue.issue("robot-r1", file_stem="foreign-r1")
    routers = {
        "fleet": ca.issue("router", server=True),
        "of another CA": rogue.issue("router", server=True),
        "expired": ca.issue("router", server=True, expired=True, file_stem="old-router"),
        "naming another host": ca.issue(
            "router", server=True, names=["router.example"], file_stem="misnamed-router"
        ),
    }
    return ca, routers, {"fleet": (ca.ca_path, *good), "foreign": (both, *foreign)}


#: case -> (the router's certificate or None for no router, the robot's files, what it logs)
CASES = {
    "router down": (None, "fleet", r"nothing accepts TCP at 127\.0\.0\.1:\d+: the router is not"),
    "router of another CA": (
        "of another CA",
        "fleet",
        r"this robot refuses the router's certificate at 127\.0\.0\.1:\d+ \(unable to get "
        r"local issuer certificate\): the router's certificate must be of the CA in \S+ca.pem",
    ),
    "expired router": ("expired", "fleet", r"refuses the router's certificate .*has expired"),
    "router naming another host": (
        "naming another host",
        "fleet",
        r"refuses the router's certificate .*mismatch, certificate is not valid for '127.0.0.1'",
    ),
    "robot of a CA the router does not trust": (
        "fleet",
        "foreign",
        r"the router at 127\.0\.0\.1:\d+ refused this robot's certificate in the TLS handshake "
        r"\(TLSV1_ALERT_UNKNOWN_CA\): it trusts another CA",
    ),
}


def failure_lines(caplog):
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == "cvarl.shared.zenoh_config" and "cannot connect" in r.getMessage()
    ]


@pytest.mark.parametrize("case", list(CASES))
def test_a_refused_robot_logs_the_cause_once(pki, keys, tmp_path, caplog, case):
    ca, routers, robots = pki
    router_cert, robot, said = CASES[case]
    zenoh_file = robot_tls_file(tmp_path, *robots[robot])
    endpoint = f"tls/127.0.0.1:{free_port()}"
    stream = robot_stream(tmp_path, keys[1], zenoh_file, endpoint)
    assert check_certificate(open_config(stream._zcfg), "r1")  # its start checks pass
    caplog.set_level(logging.WARNING, logger="cvarl.shared.zenoh_config")
    with contextlib.ExitStack() as stack:
        if router_cert is not None:
            conf = mtls_conf("router-tls.json5", ca.ca_path, routers[router_cert], endpoint)
            stack.enter_context(running_router(conf))
        stack.callback(stream.close)
        stream.start()
        assert wait_for(lambda: failure_lines(caplog)), "no connection failure was logged"
        assert not stream.wait_connected(2.0)  # ten retries at retry_s 0.2
    (line,) = failure_lines(caplog)  # one line for one cause, however many retries
    assert re.search(r"zenoh: cannot connect to tls/127\.0\.0\.1:\d+ \(Unable to connect", line)
    assert re.search(said, line), line


def test_a_robot_with_the_fleets_files_connects(pki, keys, tmp_path, caplog):
    ca, routers, robots = pki
    endpoint = f"tls/127.0.0.1:{free_port()}"
    conf = mtls_conf("router-tls.json5", ca.ca_path, routers["fleet"], endpoint)
    with running_router(conf):
        stream = robot_stream(
            tmp_path, keys[1], robot_tls_file(tmp_path, *robots["fleet"]), endpoint
        )
        try:
            assert stream.start().wait_connected(10.0)
        finally:
            stream.close()
    assert not failure_lines(caplog)
