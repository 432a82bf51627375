"""The systemd units in deploy/systemd: `systemd-analyze verify` and their cvarl arguments.

The units run ``/opt/cvarl/.venv/bin/cvarl``, which does not exist here, and
``systemd-analyze verify`` fails a unit whose ExecStart binary is missing. So each unit is
verified as a copy whose binary path is this virtual environment's real ``cvarl``,
everything else unchanged. ``verify`` exits 0 on an unknown key or a bad value (it only
warns), so any output at all fails the test.

``make test`` installs systemd's tools (apt-get, as root) when ``systemd-analyze`` is
absent; without them this file skips and says so.
"""

import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cvarl.shared.cli import build_parser, main

UNITS = Path(__file__).resolve().parents[2] / "deploy" / "systemd"
INSTALLED_CVARL = "/opt/cvarl/.venv/bin/cvarl"
VENV_CVARL = Path(sys.executable).parent / "cvarl"
#: unit -> (the instance verified for a template, the subcommand, the config it names)
EXPECTED = {
    "cvarl-onboard@.service": ("r1", "onboard", "/etc/cvarl/robots/r1.toml"),
    "cvarl-trainer.service": (None, "trainer", "/etc/cvarl/trainer.toml"),
    "cvarl-router.service": (None, "router", "/etc/cvarl/zenoh-router.json5"),
}
HARDENING = (
    "User=cvarl",
    "NoNewPrivileges=true",
    "ProtectSystem=strict",
    "ProtectHome=true",
    "PrivateTmp=true",
    "CapabilityBoundingSet=",
)


def unit_lines(path):
    return [line.strip() for line in path.read_text().splitlines()]


def exec_start(path, instance):
    lines = [line for line in unit_lines(path) if line.startswith("ExecStart=")]
    assert len(lines) == 1, f"{path.name}: expected one ExecStart=, got {lines}"
    argv = shlex.split(lines[0].removeprefix("ExecStart="))
    return [arg.replace("%i", instance or "") for arg in argv]


def test_every_unit_is_covered():
    assert sorted(p.name for p in UNITS.glob("*.service")) == sorted(EXPECTED)
    assert not (UNITS / "cvarl-onboard.service").exists()  # replaced by the template


@pytest.fixture(scope="module")
def systemd_analyze():
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip(
            "systemd-analyze not found: 'make test' installs it as root (apt-get install "
            "systemd); otherwise install the systemd package"
        )
    return tool


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_unit_passes_systemd_analyze_verify(name, systemd_analyze, tmp_path):
    assert VENV_CVARL.is_file(), f"{VENV_CVARL}: the cvarl entry point is not installed"
    text = (UNITS / name).read_text()
    assert f"ExecStart={INSTALLED_CVARL} " in text
    copy = tmp_path / name
    copy.write_text(text.replace(INSTALLED_CVARL, str(VENV_CVARL)))
    instance = EXPECTED[name][0]
    targets = [copy]
    if instance:  # the template itself, and one instance of it
        targets.append(tmp_path / name.replace("@.", f"@{instance}."))
        targets[-1].write_text(copy.read_text())
    for target in targets:
        run = subprocess.run(
            [systemd_analyze, "verify", str(target)],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        said = (run.stdout + run.stderr).strip()
        assert run.returncode == 0 and not said, f"{target.name}: {said}"


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_unit_is_hardened_and_restarts(name):
    lines = unit_lines(UNITS / name)
    missing = [want for want in HARDENING if want not in lines]
    assert not missing, f"{name}: missing {missing}"
    restart = [line for line in lines if line.startswith("Restart=")]
    assert restart in (["Restart=always"], ["Restart=on-failure"]), f"{name}: {restart}"
    assert any(line.startswith("RestartSec=") for line in lines)
    assert "WantedBy=multi-user.target" in lines


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_exec_start_arguments_parse(name, capsys):
    instance, command, config = EXPECTED[name]
    argv = exec_start(UNITS / name, instance)
    assert argv[0] == INSTALLED_CVARL
    args = build_parser().parse_args(argv[1:])  # exits 2 on an unknown option
    assert (args.command, args.config, args.log_format) == (command, config, "json")
    with pytest.raises(SystemExit) as done:
        main([*argv[1:], "--help"])
    assert done.value.code == 0
    assert f"usage: cvarl {command}" in capsys.readouterr().out
