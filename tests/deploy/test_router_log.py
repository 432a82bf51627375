"""What the router logs: sessions opening and closing, and access-control denials.

In this process, the embedded router (``run_router``) under the shipped mutual-TLS config
logs robot r1's session opening and closing with its certificate's common name. As a real
``cvarl router`` process (Zenoh's log is process-wide: it takes over standard output), the
same router logs r1's put on r2's key as a denial naming robot-r1, the action and the key,
and not r1's allowed put on its own key.
"""

import logging
import signal
import subprocess
import sys
import threading

import pytest
import zenoh
from shipped_zenoh import DEPLOY, mtls_conf, running_router, wait_for
from tls_certs import TestCA
from zenoh_helpers import free_port

from cvarl.offboard.zenoh_log import ZenohLogReader

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(120)]

#: A cvarl process's start: 4-5 s of CPU, far more on a loaded machine.
START_S = 60.0


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    ca = TestCA(tmp_path_factory.mktemp("tls"))
    return ca, ca.issue("router", server=True), ca.issue("robot-r1")


def test_the_router_logs_a_session_opening_and_closing_with_its_certificate_name(pki, caplog):
    ca, router_pair, r1_pair = pki
    conf = mtls_conf("router-tls.json5", ca.ca_path, router_pair, f"tls/127.0.0.1:{free_port()}")
    caplog.set_level(logging.INFO, logger="cvarl.offboard.router")
    with running_router(conf) as endpoint:
        with zenoh.open(mtls_conf("robot-tls.json5", ca.ca_path, r1_pair, endpoint)) as r1:
            zid = str(r1.zid())
            assert wait_for(lambda: f"session opened: {zid}" in caplog.text)
        assert wait_for(lambda: f"session closed: {zid}" in caplog.text)
    opened = next(r.getMessage() for r in caplog.records if f"opened: {zid}" in r.getMessage())
    assert "certificate CN robot-r1" in opened and "from tls/127.0.0.1:" in opened


def test_the_router_process_logs_an_access_control_denial(pki, tmp_path):
    ca, (cert, key), r1_pair = pki
    text = (DEPLOY / "router-tls.json5").read_text()
    for name, path in (("ca.pem", ca.ca_path), ("router-cert.pem", cert), ("router-key.pem", key)):
        text = text.replace(f"/etc/cvarl/tls/{name}", str(path))
    config = tmp_path / "router.json5"
    config.write_text(text)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    command = [sys.executable, "-m", "cvarl.shared.cli", "router", "-c", str(config)]
    proc = subprocess.Popen(
        [*command, "--listen", endpoint],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        # A session that opens and closes before the router declares its link listener
        # (just after Zenoh starts listening) goes unlogged: connect once it is up.
        assert wait_for(lambda: any(": up" in line for line in lines), START_S), lines
        with zenoh.open(mtls_conf("robot-tls.json5", ca.ca_path, r1_pair, endpoint)) as r1:
            r1.put("cvarl/robot/r1/obs", b"allowed")
            r1.put("cvarl/robot/r2/obs", b"denied")
            assert wait_for(lambda: any("access control denied" in line for line in lines))
        proc.send_signal(signal.SIGTERM)
        proc.wait(START_S)
        reader.join(START_S)
    finally:
        proc.kill()
        proc.wait()
    err = "".join(lines)
    denials = [line for line in lines if "access control denied" in line]
    assert len(denials) == 1, err
    assert "robot-r1" in denials[0] and "Put (ingress) on cvarl/robot/r2/obs" in denials[0]
    assert "certificate CN robot-r1" in err and "is authorized" not in err, err


def test_denials_are_throttled_and_other_zenoh_lines_keep_their_level(caplog):
    reader = ZenohLogReader(every_s=60.0)
    denial = (
        "\x1b[2m2026-01-01T00:00:00Z\x1b[0m TRACE rx-1 {t}: 918d on Interface(lo)+"
        "Username(robot-r2)+Transport(Tls)+918d is unauthorized to Query (ingress) on cvarl/x"
    ).format(t="zenoh::net::routing::interceptor::access_control")
    with caplog.at_level(logging.DEBUG):
        for _ in range(3):
            reader.feed(denial)
        reader.feed("2026-01-01T00:00:00Z  WARN net: link lost")
    warnings = [r for r in caplog.records if "access control denied" in r.getMessage()]
    assert (
        len(warnings) == 1
        and "robot-r2 (zid 918d) Query (ingress) on cvarl/x" in warnings[0].getMessage()
    )
    assert reader.denials[("robot-r2", "Query (ingress)", "cvarl/x")] == 3
    zenoh_line = next(r for r in caplog.records if r.name == "zenoh")
    assert zenoh_line.levelno == logging.WARNING and "link lost" in zenoh_line.getMessage()
