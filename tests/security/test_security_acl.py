"""The shipped router ACL and session modes: a robot speaks only for itself and commands nobody.

tests/deploy/test_deploy_zenoh.py already shows, through the shipped mutual-TLS router,
that r1 cannot publish r2's obs, telemetry or acks or hold r2's liveliness token, cannot
query any model queryable, and that a certificate without rules does nothing. This file
adds: r1 cannot put under the trainer's keys (acks, its own included, and anything else
under ``cvarl/trainer``) or the referee's, cannot hold the trainer's liveliness token,
cannot put on another robot's model key nor serve it (a fake model queryable); and the
session modes: every shipped robot config is a client that listens on no socket, cvarl
refuses ``mode = "peer"``, and what a peer would open (measured, below).

ACL denials are silent: each negative check waits a bounded time for nothing to arrive,
between two positive controls on the same sessions (one before, so the subscriptions are
in place; one sent right after, so the wait was meaningful).
"""

import json
import os
import re
import time
from pathlib import Path

import pytest
import zenoh
from reliability import record
from shipped_zenoh import (
    DEPLOY,
    collect,
    get,
    mtls_conf,
    publisher,
    running_router,
    shipped,
    wait_for,
)
from tls_certs import TestCA
from zenoh_helpers import free_port, zconf

from cvarl.onboard.commands import load_config
from cvarl.shared.errors import ConfigError
from cvarl.shared.keys import Keys
from cvarl.shared.zenoh_config import ZenohConfig

pytestmark = [pytest.mark.zenoh, pytest.mark.reliability, pytest.mark.timeout(90)]

KEYS = Keys()
QUIET_S = 0.5
PROMISE = "a robot publishes only under its own key and cannot push models"
ROBOT_TOMLS = sorted((DEPLOY.parent / "robots").glob("*.toml"))


def client_conf(pki, endpoint, who):
    ca, certs = pki
    file = "trainer-tls.json5" if who == "trainer" else "robot-tls.json5"
    return mtls_conf(file, ca.ca_path, certs[who], endpoint)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """The shipped mTLS router and the trainer's, r1's and r2's sessions through it."""
    folder = tmp_path_factory.mktemp("tls")
    ca = TestCA(folder)
    certs = {"router": ca.issue("router", server=True)}
    certs.update({who: ca.issue(cn) for who, cn in (("trainer", "trainer"),
                  ("r1", "robot-r1"), ("r2", "robot-r2"))})  # fmt: skip
    pki = (ca, certs)
    conf = mtls_conf(
        "router-tls.json5", ca.ca_path, certs["router"], f"tls/127.0.0.1:{free_port()}"
    )
    with (
        running_router(conf) as endpoint,
        zenoh.open(client_conf(pki, endpoint, "trainer")) as trainer,
        zenoh.open(client_conf(pki, endpoint, "r1")) as r1,
        zenoh.open(client_conf(pki, endpoint, "r2")) as r2,
    ):
        yield {"trainer": trainer, "r1": r1, "r2": r2, "pki": pki, "endpoint": endpoint}


def denied_between_controls(got, send_denied, control, payload):
    """A control, then the denied sends for QUIET_S, then a control sent right after.

    Args:
        got: The (key, payload) list a subscriber fills, for both controls and denied sends.
        send_denied: Sends what the ACL must drop, once per call.
        control: A publisher the ACL allows; its samples carry ``payload``.
        payload: The control's payload (denied sends carry another).

    Returns:
        The denied samples that arrived, and how many times ``send_denied`` ran.
    """

    def controlled():
        control.put(payload)
        return any(p == payload for _, p in got)

    assert wait_for(controlled, interval_s=0.05), "the control before did not arrive"
    got.clear()
    end = time.monotonic() + QUIET_S
    sends = 0
    while time.monotonic() < end:
        send_denied()
        sends += 1
        time.sleep(0.05)
    assert wait_for(controlled, interval_s=0.05), "the control sent right after did not arrive"
    return [s for s in got if s[1] != payload], sends


def test_a_robot_cannot_put_under_the_trainers_or_referees_keys(fleet, declared):
    everything = collect(fleet["trainer"], "cvarl/**", declared)
    acks_r2 = collect(fleet["r2"], KEYS.ack("r2"), declared)
    forged = [KEYS.ack("r1"), KEYS.ack("r2"), KEYS.trainer_alive(), "cvarl/trainer/model/r2"]
    forged += [KEYS.referee("r1"), KEYS.referee("r2")]
    pubs = [publisher(fleet["r1"], key, declared) for key in forged]
    own = publisher(fleet["r1"], KEYS.obs("r1"), declared)

    def send_forged():
        for pub in pubs:
            pub.put(b"forged by r1")

    trainer_ack = publisher(fleet["trainer"], KEYS.ack("r2"), declared)
    assert wait_for(lambda: trainer_ack.put(b"ack") or acks_r2), "r2's ack subscription"
    denied, sends = denied_between_controls(everything, send_forged, own, b"r1 own")
    denied += [s for s in acks_r2 if s[1] != b"ack"]
    denied = [s for s in denied if s[1] != b"ack"]  # the trainer's own, seen by its cvarl/**
    arrived = len(denied)
    record(PROMISE, "r1's puts under trainer/ack, trainer/* and referee/* delivered",
           f"{arrived} of {sends * len(forged)}", limit="= 0", ok=arrived == 0)  # fmt: skip
    assert denied == []


def test_a_robot_cannot_hold_the_trainers_liveliness_token(fleet, declared):
    def trainer_alive_seen_by_r2():
        replies = fleet["r2"].liveliness().get(KEYS.trainer_alive(), timeout=1.0)
        return [str(r.ok.key_expr) for r in replies if r.ok is not None]

    token = fleet["r1"].liveliness().declare_token(KEYS.trainer_alive())
    time.sleep(QUIET_S)
    seen = trainer_alive_seen_by_r2()
    token.undeclare()
    declared.append(fleet["trainer"].liveliness().declare_token(KEYS.trainer_alive()))
    assert wait_for(trainer_alive_seen_by_r2), "the trainer's own token did not reach r2"
    record(PROMISE, "r1's token on cvarl/trainer/alive seen by r2", len(seen), limit="= 0",
           ok=not seen)  # fmt: skip
    assert seen == []


def test_a_robot_cannot_put_on_or_serve_another_robots_model_key(fleet, declared):
    on_model = collect(fleet["trainer"], KEYS.model("r2"), declared)
    spoof = publisher(fleet["r1"], KEYS.model("r2"), declared)
    genuine = publisher(fleet["r2"], KEYS.model("r2"), declared)  # r2's own key: allowed
    denied, sends = denied_between_controls(on_model, lambda: spoof.put(b"r1"), genuine, b"r2")
    arrived = len(denied)
    record(PROMISE, "r1's puts on r2's model (push) key delivered", f"{arrived} of {sends}",
           limit="= 0", ok=arrived == 0)  # fmt: skip
    assert denied == []

    # A fake model queryable of r2 declared by r1: the trainer's push must reach r2 only.
    def serve(session, answer):
        declared.append(
            session.declare_queryable(KEYS.model("r2"), lambda q: q.reply(KEYS.model("r2"), answer))
        )

    serve(fleet["r1"], b"fake r2 (r1)")
    serve(fleet["r2"], b"r2")
    assert wait_for(lambda: get(fleet["trainer"], KEYS.model("r2"), b"push") == [b"r2"])
    time.sleep(QUIET_S)
    replies = get(fleet["trainer"], KEYS.model("r2"), b"push")
    record(PROMISE, "trainer's push to r2 answered by r1's fake queryable",
           replies.count(b"fake r2 (r1)"), limit="= 0", ok=replies == [b"r2"])  # fmt: skip
    assert replies == [b"r2"]


def listening_sockets():
    """The (protocol, local address) of this process's listening TCP sockets."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            match = re.fullmatch(r"socket:\[(\d+)\]", os.readlink(f"/proc/self/fd/{fd}"))
        except OSError:  # closed meanwhile
            continue
        if match:
            inodes.add(match.group(1))
    found = set()
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/self/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                found.add((table, fields[1]))
    return found


def shipped_robot_confs(fleet):
    """Every shipped robot JSON5, as the robot would open it here: name -> zenoh.Config."""
    ca, _ = fleet["pki"]
    confs = {"robot-tls.json5": client_conf(fleet["pki"], fleet["endpoint"], "r1")}
    confs["robot.json5"] = shipped("robot.json5", endpoints=[fleet["endpoint"]])
    usr = shipped(
        "robot-usrpwd.json5", endpoints=[fleet["endpoint"]], root_ca_certificate=ca.ca_path
    )
    confs["robot-usrpwd.json5"] = usr
    names = {p.name for p in DEPLOY.glob("robot*.json5")}
    assert names == set(confs), f"a shipped robot config is not checked here: {names}"
    return confs


def test_every_shipped_robot_config_is_a_client_that_listens_on_nothing(fleet):
    for path in ROBOT_TOMLS:
        assert load_config(str(path)).zenoh.mode == "client", path.name
    listeners = {}
    for name, conf in shipped_robot_confs(fleet).items():
        assert json.loads(conf.get_json("mode")) == "client", name
        before = listening_sockets()
        try:
            session = zenoh.open(conf)
        except zenoh.ZError:  # no router of its kind here: it opens nothing either
            session = None
        listeners[name] = listening_sockets() - before
        if session is not None:
            session.close()
    record("robots run in client mode", "shipped robot configs in client mode",
           f"{len(listeners) + len(ROBOT_TOMLS)}/{len(listeners) + len(ROBOT_TOMLS)}",
           limit="all")  # fmt: skip
    opened = sum(len(v) for v in listeners.values())
    record("robots run in client mode", "sockets a robot session listens on", opened,
           limit="= 0", ok=opened == 0)  # fmt: skip
    assert listeners == {name: set() for name in listeners}


def test_cvarl_refuses_a_peer_mode_robot(tmp_path):
    with pytest.raises(ConfigError, match=r"zenoh\.mode: expected 'client', got 'peer'"):
        ZenohConfig(mode="peer")
    text = (DEPLOY.parent / "robots" / "r1.toml").read_text()
    assert 'mode = "client"' in text
    robot = tmp_path / "r1.toml"
    robot.write_text(text.replace('mode = "client"', 'mode = "peer"', 1))
    with pytest.raises(ConfigError, match="around the router's TLS and access control"):
        load_config(str(robot))
    record("robots run in client mode", "a robot config with mode peer refused at load", "yes",
           limit="refused")  # fmt: skip


def test_what_a_zenoh_peer_would_open(fleet, declared):
    """Why cvarl refuses peers, measured on Zenoh itself (no cvarl code in the way).

    A peer session from the plain robot.json5 listens on every interface (Zenoh's default
    ``tcp/[::]:0``), and a client that connects to that port directly reaches its model
    queryable with no router, TLS or ACL in between. With robot-tls.json5 (TLS only),
    Zenoh refuses to open a peer at all: its default TCP listener is not an allowed
    protocol.
    """
    tls_peer = client_conf(fleet["pki"], fleet["endpoint"], "r1")
    tls_peer.insert_json5("mode", '"peer"')
    with pytest.raises(zenoh.ZError, match="Unsupported protocol: tcp"):
        zenoh.open(tls_peer).close()

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    plain = shipped("robot.json5", endpoints=[endpoint])
    plain.insert_json5("mode", '"peer"')
    with zenoh.open(zconf("router", listen=[endpoint])):
        before = listening_sockets()
        with zenoh.open(plain) as peer:
            opened = listening_sockets() - before
            declared.append(
                peer.declare_queryable(KEYS.model("r1"), lambda q: q.reply(KEYS.model("r1"), b"r1"))
            )
            assert len(opened) == 1, opened
            ((_table, address),) = opened
            port = int(address.rsplit(":", 1)[1], 16)
            wildcard = set(address.rsplit(":", 1)[0]) == {"0"}
            with zenoh.open(zconf("client", connect=[f"tcp/127.0.0.1:{port}"])) as attacker:
                reached = get(attacker, KEYS.model("r1"), b"push")
            declared.pop().undeclare()
    record("robots run in client mode", "a Zenoh peer (refused by cvarl) listens on all interfaces",
           "yes" if wildcard else "no", limit="why peers are refused")  # fmt: skip
    record("robots run in client mode", "a Zenoh peer's model queryable reached around the router",
           "yes" if reached else "no", limit="why peers are refused")  # fmt: skip
    assert wildcard and reached == [b"r1"]
