"""A session that cannot connect is one line naming the endpoint and the likely causes.

An endpoint not of the form ``PROTOCOL/ADDRESS`` is refused before Zenoh sees it, saying
the form (Zenoh's own refusal is a JSON5 parser's error, which the commands used to report
as a router that is not running).
"""

import re
import subprocess
import sys

import pytest
from zenoh_helpers import free_port, write_minimal_trainer_toml

from cvarl.shared.cli import main
from cvarl.shared.errors import ConfigError
from cvarl.shared.zenoh_config import ZenohConfig, connect_error

RUST_ERROR = (
    "Unable to connect to any of [tcp/127.0.0.1:7447]! at /home/runner/.cargo/registry/src/"
    "zenoh-1.0.0/src/net/runtime/orchestrator.rs:447."
)


def test_the_line_names_the_endpoint_and_causes_without_the_rust_location():
    line = connect_error(ZenohConfig(connect=("tcp/127.0.0.1:7447",)), Exception(RUST_ERROR))
    assert line.startswith("zenoh: cannot connect to tcp/127.0.0.1:7447 (Unable to connect")
    assert ".rs:" not in line and "orchestrator" not in line
    assert "router is not running" in line and "TLS router listens there" in line
    tls = connect_error(
        ZenohConfig(connect=("tls/10.0.0.2:7447",), config_file="/etc/cvarl/z.json5"),
        Exception(RUST_ERROR),
    )
    assert "certificate does not name that address" in tls and "/etc/cvarl/z.json5" in tls
    assert "TLS router listens" not in tls


@pytest.mark.timeout(60)
def test_a_model_command_with_no_router_prints_one_line_and_no_traceback(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    config = write_minimal_trainer_toml(tmp_path, endpoint)
    done = subprocess.run(
        [sys.executable, "-m", "cvarl.shared.cli", "model", "status", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=50,
    )
    assert done.returncode == 1  # a runtime failure, not a usage error
    errors = [line for line in done.stderr.splitlines() if "zenoh" in line]
    assert len(errors) == 1, done.stderr  # one line, with the endpoint and the causes
    assert f"cannot connect to {endpoint}" in errors[0] and "likely:" in errors[0]
    assert "Traceback" not in done.stderr and ".rs:" not in done.stderr


@pytest.mark.parametrize(
    ("endpoint", "said"),
    [
        ("127.0.0.1:7447", "no protocol; expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"),
        ("tpc/127.0.0.1:7447", "expected PROTOCOL/ADDRESS with PROTOCOL one of tcp, tls,"),
        ("tcp/", "expected PROTOCOL/ADDRESS"),
        ("", "expected PROTOCOL/ADDRESS"),
    ],
)
def test_a_config_endpoint_without_a_known_protocol_is_refused_saying_the_form(endpoint, said):
    for key in ("connect", "listen"):
        with pytest.raises(ConfigError, match=re.escape(f"zenoh.{key} {endpoint!r}: ")) as err:
            ZenohConfig(**{key: (endpoint,)})
        assert said in str(err.value)
    assert ZenohConfig(connect=("tls/10.0.0.2:7447",), listen=("tcp/127.0.0.1:0",))


@pytest.mark.parametrize(
    "argv",
    [
        ("router", "--listen"),
        ("view", "--connect"),
        ("referee", "--robot", "r1=pass", "goal", "--connect"),
        ("demo", "--endpoint"),
    ],
    ids=lambda argv: argv[0],
)
def test_every_endpoint_option_refuses_one_without_its_protocol(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "127.0.0.1:7447"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    said = "'127.0.0.1:7447': no protocol; expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447"
    assert said in err
    assert "Json5" not in err and "router is not running" not in err


@pytest.mark.parametrize(
    ("argv", "mode", "side"),
    [
        (("router", "--config"), "router", "listen"),
        (("view", "--zenoh-config"), "client", "connect"),
    ],
    ids=["router", "view"],
)
def test_an_endpoint_without_its_protocol_in_a_zenoh_file_is_refused_saying_the_form(
    tmp_path, capsys, argv, mode, side
):
    # A Zenoh JSON5 file is Zenoh's to parse: its refusal names the form, and the command
    # reports it as the file's contents, not as a router that is not running.
    path = tmp_path / "zenoh.json5"
    path.write_text(f'{{ mode: "{mode}", {side}: {{ endpoints: ["127.0.0.1:7447"] }} }}\n')
    assert main([*argv, str(path)]) == 1  # the file's contents: a runtime failure
    err = capsys.readouterr().err
    assert f"{path}: JSON error" in err and "Endpoints must be of the form <protocol>/" in err
    assert "router is not running" not in err and ".rs:" not in err
