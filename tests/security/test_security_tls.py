"""Who may connect: the shipped TLS, mutual TLS and user/password configs on loopback.

tests/deploy/test_deploy_zenoh.py already shows, on the shipped mutual-TLS router, that a
client certificate of another CA, no certificate, or plain TCP gets no session. This file
adds what it leaves out: an expired client certificate; the other direction (a robot
refuses a router whose certificate is of another CA, names another host, or has
expired, so an impostor router cannot reach it); and user/password authentication
(deploy/zenoh/*-usrpwd.json5). Every refusal is a failed ``zenoh.open``: no session, so no
sample can cross; the valid client in each setting connects and a sample crosses.
"""

import json
import time

import pytest
import zenoh
from reliability import record
from shipped_zenoh import collect, mtls_conf, running_router, shipped, wait_for
from tls_certs import TestCA
from zenoh_helpers import free_port

from cvarl.shared.keys import Keys

pytestmark = [pytest.mark.zenoh, pytest.mark.reliability, pytest.mark.timeout(90)]

KEYS = Keys()
#: How long a negative check waits for nothing to arrive (a positive control follows).
QUIET_S = 0.5
PROMISE = "no valid credentials, no Zenoh session"
#: user -> password of the user/password router's dictionary file.
USERS = {"trainer": "trainer-pw-4d1f", "robot-r1": "r1-pw-9b2e", "robot-r2": "r2-pw-77c0"}


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tls")
    ca, rogue = TestCA(folder), TestCA(folder / "rogue", "rogue CA")
    certs = {"router": ca.issue("router", server=True)}
    for cn in ("trainer", "robot-r1"):
        certs[cn] = ca.issue(cn)
    certs["expired robot-r1"] = ca.issue("robot-r1", expired=True, file_stem="expired-r1")
    certs["router of another CA"] = rogue.issue("router", server=True)
    certs["router naming another host"] = ca.issue(
        "router", server=True, names=["router.example"], file_stem="misnamed-router"
    )
    certs["expired router"] = ca.issue("router", server=True, expired=True, file_stem="old")
    certs["rogue CA"] = rogue.ca_path
    return ca, certs


def router_conf(pki, name="router-tls.json5", cert="router", **auth):
    ca, certs = pki
    conf = mtls_conf(name, ca.ca_path, certs[cert], f"tls/127.0.0.1:{free_port()}")
    for key, value in auth.items():
        conf.insert_json5(f"transport/auth/usrpwd/{key}", json.dumps(str(value)))
    return conf


def mtls_client(pki, endpoint, cert):
    ca, certs = pki
    file = "trainer-tls.json5" if cert == "trainer" else "robot-tls.json5"
    return mtls_conf(file, ca.ca_path, certs[cert], endpoint)


def usrpwd_client(pki, endpoint, user, password):
    ca, _ = pki
    file = "trainer-usrpwd.json5" if user == "trainer" else "robot-usrpwd.json5"
    auth = {"user": user, "password": password}
    return shipped(file, endpoints=[endpoint], auth=auth, root_ca_certificate=ca.ca_path)


def refused(conf):
    """Whether ``zenoh.open`` fails with "Unable to connect" (any other error fails)."""
    try:
        zenoh.open(conf).close()
    except zenoh.ZError as err:
        assert "Unable to connect" in str(err), err
        return True
    return False


def crosses(trainer, robot, robot_id, declared):
    """Whether an obs the robot publishes reaches the trainer."""
    got = collect(trainer, KEYS.obs(robot_id), declared)
    pub = robot.declare_publisher(KEYS.obs(robot_id))
    declared.append(pub)
    return wait_for(lambda: pub.put(b"obs") or got, interval_s=0.05)


def test_mtls_refuses_an_expired_client_certificate(pki, declared):
    with running_router(router_conf(pki)) as endpoint:
        assert refused(mtls_client(pki, endpoint, "expired robot-r1"))
        with (
            zenoh.open(mtls_client(pki, endpoint, "trainer")) as trainer,
            zenoh.open(mtls_client(pki, endpoint, "robot-r1")) as robot,
        ):
            assert crosses(trainer, robot, "r1", declared)  # the valid certificate connects
    record(PROMISE, "mTLS: expired client certificate refused", "1/1", limit="= 1/1")


#: The impostor routers, and what a client would have to give up to accept one: the
#: positive control that shows the refusal comes from that check (none exists for expiry).
IMPOSTORS = {
    "router of another CA": ("root_ca_certificate", "rogue CA"),
    "router naming another host": ("verify_name_on_connect", False),
    "expired router": None,
}


@pytest.mark.parametrize("router_cert", list(IMPOSTORS))
def test_a_robot_refuses_an_impostor_router(pki, router_cert):
    with running_router(router_conf(pki, cert=router_cert)) as endpoint:
        assert refused(mtls_client(pki, endpoint, "robot-r1"))
        assert refused(mtls_client(pki, endpoint, "trainer"))
        if IMPOSTORS[router_cert] is not None:
            key, value = IMPOSTORS[router_cert]
            value = str(pki[1][value]) if key == "root_ca_certificate" else value
            control = mtls_client(pki, endpoint, "robot-r1")
            control.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
            assert not refused(control), f"with {key} = {value} the robot would connect"
    record(PROMISE, f"TLS: robot and trainer refuse the {router_cert}", "2/2", limit="= 2/2")


@pytest.fixture(scope="module")
def usrpwd_router(pki, tmp_path_factory):
    """The shipped router-usrpwd.json5 with a dictionary of :data:`USERS` (mode 0600)."""
    dictionary = tmp_path_factory.mktemp("users") / "zenoh-users.txt"
    dictionary.write_text("".join(f"{user}:{pw}\n" for user, pw in USERS.items()))
    dictionary.chmod(0o600)
    with running_router(router_conf(pki, "router-usrpwd.json5", dictionary_file=dictionary)) as ep:
        yield ep


@pytest.mark.parametrize(
    "user,password,case",
    [
        ("robot-r1", "r1-pw-9b2e-", "wrong password"),
        ("robot-r1", USERS["robot-r2"], "another user's password"),
        ("robot-r1", "", "empty password"),
        ("robot-r7", "r1-pw-9b2e", "unknown user"),
        (None, None, "no user/password"),
    ],
)
def test_usrpwd_refuses_wrong_credentials(pki, usrpwd_router, user, password, case):
    assert refused(usrpwd_client(pki, usrpwd_router, user, password)), case
    record(PROMISE, f"user/password: {case} refused", "1/1", limit="= 1/1")


def test_usrpwd_right_credentials_connect_and_the_acl_knows_the_user(pki, usrpwd_router, declared):
    with (
        zenoh.open(usrpwd_client(pki, usrpwd_router, "trainer", USERS["trainer"])) as trainer,
        zenoh.open(usrpwd_client(pki, usrpwd_router, "robot-r1", USERS["robot-r1"])) as r1,
    ):
        assert crosses(trainer, r1, "r1", declared)
        spoofed = collect(trainer, KEYS.obs("r2"), declared)
        pub = r1.declare_publisher(KEYS.obs("r2"))
        declared.append(pub)
        end = time.monotonic() + QUIET_S
        while time.monotonic() < end:
            pub.put(b"spoof")
            time.sleep(0.05)
        assert crosses(trainer, r1, "r1", declared)  # sent after the spoofs, arrived
        assert spoofed == []
    record(PROMISE, "user/password: right user and password connect", "2/2", limit="= 2/2")
    record(
        "a robot publishes only under its own key",
        "user/password ACL: r1's puts as r2 delivered",
        0,
        limit="= 0",
    )
