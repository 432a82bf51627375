"""The agent refuses to start with TLS files the router would refuse, and says why.

The router's ACL knows a robot by its certificate's name (``robot-<id>``); with another
robot's certificate every put would be dropped in silence, so ``cvarl onboard`` checks the
name (CN or DNS subject alternative name) before it opens anything. An expired certificate,
one of another CA, a key of another certificate or a missing CA file gets only "Unable to
connect" from Zenoh, so the agent names the file and the cause at start; a real mTLS router
refusing each of them is the positive control.
"""

import datetime
import re

import pytest
import zenoh
from shipped_zenoh import mtls_conf, robot_tls_file, running_router
from tls_certs import TestCA
from zenoh_helpers import free_port

from cvarl.onboard.identity import check_certificate
from cvarl.shared.cli import main
from cvarl.shared.errors import ConfigError


@pytest.fixture(scope="module")
def ca(tmp_path_factory):
    return TestCA(tmp_path_factory.mktemp("tls"))


def test_onboard_refuses_another_robots_certificate(ca, tmp_path, capsys):
    cert, key = ca.issue("robot-r1")
    config = tmp_path / "r2.toml"
    zenoh_file = robot_tls_file(tmp_path, ca.ca_path, cert, key)
    config.write_text(f'robot = "r2"\n[zenoh]\nconfig_file = "{zenoh_file}"\n')
    assert main(["onboard", "--config", str(config)]) == 1
    message = capsys.readouterr().err
    assert f"TLS certificate {cert} names CN robot-r1, SAN robot-r1, expected robot-r2" in message


@pytest.mark.parametrize(
    ("common_name", "names"), [("robot-r2", None), ("r2 on bench 3", ["robot-r2"])]
)
def test_a_certificate_naming_the_robot_in_its_cn_or_san_is_accepted(
    ca, tmp_path, common_name, names
):
    cert, key = ca.issue(common_name, names=names, file_stem=f"ok-{len(names or ())}")
    conf = zenoh.Config.from_file(str(robot_tls_file(tmp_path, ca.ca_path, cert, key)))
    check_certificate(conf, "r2")
    with pytest.raises(
        ConfigError,
        match=r"names CN robot-r2, SAN robot-r2, expected robot-r3|"
        r"names CN r2 on bench 3, SAN robot-r2, expected robot-r3",
    ):
        check_certificate(conf, "r3")


def test_no_client_certificate_is_not_checked():
    check_certificate(zenoh.Config(), "r1")


def robot_toml(folder, zenoh_file, robot="r1"):
    path = folder / f"{robot}.toml"
    path.write_text(f'robot = "{robot}"\n[zenoh]\nconfig_file = "{zenoh_file}"\n')
    return path


@pytest.fixture(scope="module")
def pki(ca, tmp_path_factory):
    """The fleet's CA with r1's files, and what goes wrong with them: (case -> CA, cert, key)."""
    rogue = TestCA(tmp_path_factory.mktemp("rogue"), "rogue CA")
    good = ca.issue("robot-r1")
    expired = ca.issue("robot-r1", expired=True, file_stem="expired-r1")
    foreign = rogue.issue("robot-r1", file_stem="foreign-r1")
    other = ca.issue("robot-r1", file_stem="other-r1")
    missing = ca.folder / "absent-ca.pem"
    return ca, {
        "good": (ca.ca_path, *good),
        "expired": (ca.ca_path, *expired),
        "of another CA": (ca.ca_path, *foreign),
        "another certificate's key": (ca.ca_path, good[0], other[1]),
        "no CA file": (missing, *good),
    }


#: What the robot says at start, per case (the file named, why, what to do).
REFUSALS = {
    "expired": r"TLS certificate \S+expired-r1-cert.pem expired on \S+ \S+ UTC \(valid .* UTC\): "
    r"the router would refuse it; issue this robot a new certificate",
    "of another CA": r"TLS certificate \S+foreign-r1-cert.pem is issued by 'rogue CA', not by "
    r"the CA in \S+ca.pem \('cvarl test CA'\): the router, which trusts the fleet's CA, would "
    r"refuse it",
    "another certificate's key": r"TLS private key \S+other-r1-key.pem does not belong to "
    r"certificate \S+/robot-r1-cert.pem \(their public keys differ\)",
    "no CA file": r"TLS CA certificate \S+absent-ca.pem: \[Errno 2\] No such file or directory",
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_onboard_refuses_tls_files_the_router_would_refuse_naming_the_file(
    pki, tmp_path, capsys, case
):
    zenoh_file = robot_tls_file(tmp_path, *pki[1][case])
    assert main(["onboard", "--config", str(robot_toml(tmp_path, zenoh_file))]) == 1
    (line,) = [line for line in capsys.readouterr().err.splitlines() if " ERROR " in line]
    assert re.search(r"cvarl.shared.cli: onboard: " + REFUSALS[case], line), line


@pytest.mark.zenoh
@pytest.mark.timeout(60)
def test_what_the_robot_refuses_at_start_a_real_router_refuses(pki, tmp_path):
    """The positive control: the router (mTLS, the shipped file) refuses each refused case."""
    ca, cases = pki
    router_pair = ca.issue("router", server=True)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with running_router(mtls_conf("router-tls.json5", ca.ca_path, router_pair, endpoint)):
        for case, (ca_path, cert, key) in cases.items():
            conf = mtls_conf("robot-tls.json5", ca_path, (cert, key), endpoint)
            if case == "good":
                zenoh.open(conf).close()
                checked = check_certificate(conf, "r1")
                assert checked.startswith(f"TLS certificate {cert}: names robot-r1, issued by "), (
                    checked
                )
                continue
            with pytest.raises(ConfigError, match=REFUSALS[case].split(":")[0]):
                check_certificate(conf, "r1")
            with pytest.raises(zenoh.ZError):
                zenoh.open(conf).close()


def test_a_certificate_not_yet_valid_names_the_robots_clock(pki):
    ca_path, cert, key = pki[1]["good"]
    conf = mtls_conf("robot-tls.json5", ca_path, (cert, key), "tls/127.0.0.1:7447")
    with pytest.raises(ConfigError, match=r"is not valid before .* and the robot's clock reads "
                       r"2001-01-01 00:00 UTC: set the clock \(timedatectl\)"):  # fmt: skip
        check_certificate(conf, "r1", now=datetime.datetime(2001, 1, 1, tzinfo=datetime.UTC))
