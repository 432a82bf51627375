"""README.md's "Deploying on real robots": its commands hold up without the robots.

What can run here does: every ``cvarl`` command line in the section's shell blocks parses
with the real parser, every ``deploy/`` file it installs exists, the trainer TOML it
writes loads, and its certificate block, run as written (only the router's address
10.0.0.2 becomes 127.0.0.1), makes certificates with which the shipped TLS configs
connect and the router's ACL recognises the robot and the trainer.
"""

import json
import re
import shlex
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from zenoh_helpers import free_port

from cvarl.offboard.trainer.config import load_trainer_config
from cvarl.shared.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
TITLE = "## Deploying on real robots"
SHELL_OPERATORS = {"|", ">", ">>", "<", "&&", "||", ";", "2>&1"}


def section():
    text = (ROOT / "README.md").read_text()
    assert TITLE in text, f"README.md has no section {TITLE!r}"
    rest = text.split(TITLE, 1)[1]
    return rest.split("\n## ", 1)[0]


def shell_blocks():
    return re.findall(r"```sh\n(.*?)```", section(), re.DOTALL)


def command_lines():
    """Each block's commands: continuation lines joined, heredoc bodies left out."""
    lines = []
    for block in shell_blocks():
        block = block.replace("\\\n", " ")
        heredoc = None
        for line in block.splitlines():
            if heredoc is not None:
                heredoc = None if line.strip() == heredoc else heredoc
                continue
            found = re.search(r"<<\s*'?(\w+)'?", line)
            if found:
                heredoc = found.group(1)
            lines.append(line)
    return lines


def cvarl_invocations():
    calls = []
    for line in command_lines():
        words = shlex.split(line, comments=True)
        for i, word in enumerate(words):
            if word.endswith("/bin/cvarl"):
                args = []
                for arg in words[i + 1 :]:
                    if arg in SHELL_OPERATORS:
                        break
                    args.append(arg)
                calls.append(args)
    return calls


def test_the_section_names_the_commands_the_design_promises():
    commands = {" ".join(args[:2]) for args in cvarl_invocations()}
    for wanted in (
        "onboard calibrate",
        "keys init",
        "model push",
        "model rollback",
        "model status",
        "firmware ping",
    ):
        assert wanted in commands, f"the section shows no 'cvarl {wanted}'"


@pytest.mark.parametrize("args", cvarl_invocations(), ids=" ".join)
def test_cvarl_command_parses(args):
    parsed = build_parser().parse_args(args)  # SystemExit(2) on anything unknown
    assert callable(parsed.handler)


def test_deploy_files_it_installs_exist():
    named = set(re.findall(r"deploy/[\w./@-]+", "\n".join(command_lines())))
    assert named, "the section installs nothing from deploy/"
    missing = sorted(p for p in named if not (ROOT / p).exists())
    assert not missing, f"the README installs files that do not exist: {missing}"


def test_the_trainer_toml_it_writes_loads(tmp_path):
    blocks = [b for b in shell_blocks() if "/etc/cvarl/trainer.toml" in b and "<<" in b]
    assert len(blocks) == 1
    body = re.search(r"<<'TOML'\n(.*?)\nTOML\n", blocks[0], re.DOTALL).group(1)
    path = tmp_path / "trainer.toml"
    path.write_text(body)
    config = load_trainer_config(path)
    assert config.zenoh.config_file == "/etc/cvarl/zenoh-trainer.json5"
    assert config.store.path.startswith("/var/lib/cvarl/trainer/")  # the unit's state
    assert set(config.tasks) == {"r1", "r2"}


@pytest.mark.zenoh
@pytest.mark.timeout(120)
def test_its_certificates_work_with_the_shipped_tls_configs(tmp_path):
    if shutil.which("openssl") is None:
        pytest.skip("openssl not found; the section installs it (apt-get install openssl)")
    blocks = [b for b in shell_blocks() if "openssl req -x509" in b]
    assert len(blocks) == 1
    script = blocks[0].replace("10.0.0.2", "127.0.0.1")
    run = subprocess.run(
        ["bash", "-e", "-c", script],
        cwd=tmp_path,
        env={"HOME": str(tmp_path), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    ca = tmp_path / "cvarl-ca"
    assert "robot-r2-cert.pem: OK" in run.stdout

    endpoint = f"tls/127.0.0.1:{free_port()}"

    def conf(file, name):
        side = "listen" if name == "router" else "connect"
        conf = zenoh.Config.from_file(str(ROOT / "deploy" / "zenoh" / file))
        tls = {
            "root_ca_certificate": ca / "ca.pem",
            f"{side}_certificate": ca / f"{name}-cert.pem",
            f"{side}_private_key": ca / f"{name}-key.pem",
        }
        for key, value in tls.items():
            conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(value)))
        conf.insert_json5(f"{side}/endpoints", json.dumps([endpoint]))
        return conf

    got = []
    with (
        zenoh.open(conf("router-tls.json5", "router")),
        zenoh.open(conf("trainer-tls.json5", "trainer")) as trainer,
        zenoh.open(conf("robot-tls.json5", "robot-r1")) as robot,
    ):
        sub = trainer.declare_subscriber("cvarl/robot/**", lambda s: got.append(str(s.key_expr)))
        pub = robot.declare_publisher(
            "cvarl/robot/r1/obs", congestion_control=zenoh.CongestionControl.BLOCK
        )
        end = time.monotonic() + 10
        while not got and time.monotonic() < end:
            pub.put(b"obs")
            time.sleep(0.05)
        pub.undeclare()
        sub.undeclare()
    assert got and set(got) == {"cvarl/robot/r1/obs"}
