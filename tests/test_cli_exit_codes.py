"""Every ``cvarl`` subcommand exits 2 on a usage error and 1 on a runtime failure.

One row per leaf command: a command line that is wrong in itself (argparse's refusal, or a
:class:`~cvarl.shared.errors.UsageError` the command raises after parsing), and one that is
well formed but fails (a missing file, an empty store, a router that nothing serves on
127.0.0.1). Each runs in this process through ``main(argv)``; none starts a router, a
robot or a child process. A test checks that the table names every leaf command, so a new
one cannot go without its row.
"""

import argparse
import socket

import cv2
import numpy as np
import pytest
from zenoh_helpers import free_port, write_minimal_trainer_toml

from cvarl.shared.cli import EXIT_FAILURE, EXIT_USAGE, build_parser, main

# Placeholders filled by the ``paths`` fixture: a missing file, a trainer config whose
# store is empty and whose router endpoint nothing listens on, a regular file (where a
# folder is wanted), a readable image, and a port something listens on.
MISSING, TRAINER, FILE, IMAGE, BUSY = "{missing}", "{trainer}", "{file}", "{image}", "{busy}"

USAGE: dict[str, tuple[str, ...]] = {
    "router": ("router", "--listen", "127.0.0.1:7447"),
    "trainer": ("trainer", "--config"),
    "model list": ("model", "list", "--robot"),
    "model push": ("model", "push", "abc", "--robot", "r1"),
    "model rollback": ("model", "rollback", "--robot", "r1", "--to", "v0"),
    "model pin": ("model", "pin", "--robot", "r1", "vx"),
    "model unpin": ("model", "unpin"),
    "model status": ("model", "status", "--robot"),
    "fleet status": ("fleet", "status", "--stale-after-s", "0"),
    "data export": ("data", "export", "--robot", "r1", "--format", "csv"),
    "keys init": ("keys", "init"),
    "referee": ("referee", "--robot", "r1=keeper", "goal"),  # refused after parsing
    "identify": ("identify", MISSING, "--l-max", "0"),
    "identify-demo": ("identify-demo", "--order", "0"),
    "demo": ("demo", "--endpoint", "udp/127.0.0.1:7447"),  # refused after parsing
    "view": ("view", "--connect", "127.0.0.1:7447"),
    "experiment table1": ("experiment", "table1", "--seeds", "0"),
    "experiment table2": ("experiment", "table2", "--seeds", "11"),
    "experiment table2-tune": ("experiment", "table2-tune", "--processes", "0"),
    "experiment fleet": ("experiment", "fleet", "--split", "nope"),
    "experiment action-rules": ("experiment", "action-rules", "--trials", "0"),
    "experiment student": ("experiment", "student", "--role", "keeper"),
    "onboard": ("onboard",),  # refused after parsing: --config is needed to run
    "onboard calibrate": ("onboard", "calibrate", IMAGE, "--sample", "ball"),  # after parsing
    "sim collect": ("sim", "collect", "--hold", "5", "3", "--out", MISSING),  # after parsing
    "sim render": ("sim", "render", "--steps", "-5", "--out", MISSING),
    "sim score": ("sim", "score", "--episodes", "0"),
    "sim view": ("sim", "view", "--every", "0", "--out", MISSING),
    "sim fleet": ("sim", "fleet", "--config", MISSING, "--trials", "-1"),
    "sim fleet-eval": ("sim", "fleet-eval", "--trials", "0"),
    "firmware emulate": ("firmware", "emulate", "--deadman-ms", "1"),
    "firmware ping": ("firmware", "ping", "--port", MISSING, "--count", "0"),
}

RUNTIME: dict[str, tuple[str, ...]] = {
    "router": ("router", "--config", MISSING),
    "trainer": ("trainer", "--config", MISSING),
    "model list": ("model", "list", "--config", MISSING),
    "model push": ("model", "push", "v1", "--robot", "r1", "--config", TRAINER),  # no router
    "model rollback": ("model", "rollback", "--robot", "r1", "--config", TRAINER),
    "model pin": ("model", "pin", "--robot", "r1", "--config", TRAINER),
    "model unpin": ("model", "unpin", "--robot", "r1", "--config", MISSING),
    "model status": ("model", "status", "--config", TRAINER),
    "fleet status": ("fleet", "status", "--config", TRAINER),
    "data export": ("data", "export", "--robot", "r9", "--config", TRAINER),  # no samples
    "keys init": ("keys", "init", FILE),
    "referee": ("referee", "--robot", "r1=pass", "--connect", "{router}", "goal"),
    "identify": ("identify", MISSING),
    "identify-demo": ("identify-demo", "--samples", "5"),  # too few to identify
    "demo": ("demo", "--endpoint", BUSY),
    "view": ("view", "--connect", "{router}"),
    "experiment table1": ("experiment", "table1", "--quick", "--out", f"{FILE}/run"),
    "experiment table2": ("experiment", "table2", "--quick", "--tuned", MISSING),
    "experiment table2-tune": ("experiment", "table2-tune", "--quick", "--out", f"{FILE}/run"),
    "experiment fleet": ("experiment", "fleet", "--quick", "--out", f"{FILE}/run"),
    "experiment action-rules": ("experiment", "action-rules", "--quick", "--out", f"{FILE}/run"),
    "experiment student": ("experiment", "student", "--quick", "--out", f"{FILE}/run"),
    "onboard": ("onboard", "--config", MISSING),
    "onboard calibrate": ("onboard", "calibrate", MISSING, "--sample", "ball:1,1"),
    "sim collect": ("sim", "collect", "-c", MISSING, "--steps", "1", "--out", f"{FILE}/x.npz"),
    "sim render": ("sim", "render", "-c", MISSING, "--out", f"{FILE}/x.png"),
    "sim score": ("sim", "score", "-c", MISSING),
    "sim view": ("sim", "view", "-c", MISSING, "--out", f"{FILE}/x.png"),
    "sim fleet": ("sim", "fleet", "--config", MISSING),
    "sim fleet-eval": ("sim", "fleet-eval", "-c", MISSING),
    "firmware emulate": ("firmware", "emulate", "--link", f"{MISSING}/ttyMCU"),
    "firmware ping": ("firmware", "ping", "--port", MISSING, "--timeout-ms", "100"),
}


#: What each runtime failure says (on stderr; firmware ping reports on stdout), so a row
#: fails for the cause it names and not another one.
CAUSE: dict[str, str] = {
    "router": f"router config {MISSING}: No such file",
    "trainer": f"trainer config {MISSING}: no such file",
    "model list": f"trainer config {MISSING}: no such file",
    "model push": "zenoh: cannot connect to {router}",
    "model rollback": "zenoh: cannot connect to {router}",
    "model pin": "zenoh: cannot connect to {router}",
    "model unpin": f"trainer config {MISSING}: no such file",
    "model status": "zenoh: cannot connect to {router}",
    "fleet status": "zenoh: cannot connect to {router}",
    "data export": "data export: robot r9 has no stored samples",
    "keys init": f"keys init {FILE}: cannot make the folder (File exists: {FILE})",
    "referee": "zenoh: cannot connect to {router}",
    "identify": f"No such file or directory: '{MISSING}'",
    "identify-demo": "not even l = 1 fits the data (5 rows",
    "demo": f"demo --endpoint {BUSY}: Address already in use",
    "view": "zenoh: cannot connect to {router}",
    "experiment table1": f"--out {FILE}/run: cannot make the run folder (Not a directory",
    "experiment table2": f"{MISSING}: no tuned settings",
    "experiment table2-tune": f"--out {FILE}/run: cannot make the run folder (Not a directory",
    "experiment fleet": f"--out {FILE}/run: cannot make the run folder (Not a directory",
    "experiment action-rules": f"--out {FILE}/run: cannot make the run folder (Not a directory",
    "experiment student": f"--out {FILE}/run: cannot make the run folder (Not a directory",
    "onboard": f"{MISSING}: cannot read the config",
    "onboard calibrate": f"{MISSING}: not an image OpenCV can read",
    "sim collect": f"{MISSING}: cannot read the config",
    "sim render": f"{MISSING}: cannot read the config",
    "sim score": f"{MISSING}: cannot read the config",
    "sim view": f"{MISSING}: cannot read the config",
    "sim fleet": f"{MISSING}: cannot read the config",
    "sim fleet-eval": f"{MISSING}: cannot read the config",
    "firmware emulate": f"link path {MISSING}/ttyMCU: its folder {MISSING} does not exist",
    "firmware ping": f"no MCU on {MISSING}: cannot open",
}


def _leaf_commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()):
    """Yield every command that runs a handler, as its words."""
    subparsers = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if parser.get_default("handler") is not None:
        yield " ".join(prefix)
    for action in subparsers:
        for name, sub in action.choices.items():
            yield from _leaf_commands(sub, (*prefix, name))


def test_the_tables_name_every_command():
    leaves = set(_leaf_commands(build_parser()))
    assert set(USAGE) == leaves, sorted(leaves ^ set(USAGE))
    assert set(RUNTIME) == leaves, sorted(leaves ^ set(RUNTIME))
    assert set(CAUSE) == leaves, sorted(leaves ^ set(CAUSE))


@pytest.fixture
def paths(tmp_path):
    """The placeholders' values; the busy port is held open for the test."""
    router = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    trainer = write_minimal_trainer_toml(tmp_path, router, tasks={"r1": "pass"})
    regular = tmp_path / "a-file"
    regular.write_text("not a folder\n")
    image = tmp_path / "field.png"
    cv2.imwrite(str(image), np.zeros((48, 64, 3), np.uint8))
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        yield {
            MISSING: str(tmp_path / "missing"),
            TRAINER: str(trainer),
            FILE: str(regular),
            IMAGE: str(image),
            BUSY: f"tcp/127.0.0.1:{busy.getsockname()[1]}",
            "{router}": router,
        }


def _fill(text: str, paths: dict[str, str]) -> str:
    """Replace the placeholders in ``text`` by their values."""
    for placeholder, value in paths.items():
        text = text.replace(placeholder, value)
    return text


def _run(argv: tuple[str, ...], paths: dict[str, str], capsys) -> tuple[int, str, str]:
    """Run ``cvarl`` in this process; return (exit status, stderr, stdout)."""
    try:
        status = main([_fill(word, paths) for word in argv])
    except SystemExit as exit_info:  # argparse's refusals
        status = exit_info.code
    captured = capsys.readouterr()
    return status, captured.err, captured.out


@pytest.mark.parametrize("command", sorted(USAGE))
def test_a_usage_error_exits_2(command, paths, capsys):
    status, err, _ = _run(USAGE[command], paths, capsys)
    assert status == EXIT_USAGE, err
    assert "Traceback" not in err


@pytest.mark.parametrize("command", sorted(RUNTIME))
def test_a_runtime_failure_exits_1_in_one_line(command, paths, capsys):
    status, err, out = _run(RUNTIME[command], paths, capsys)
    assert status == EXIT_FAILURE, err
    assert _fill(CAUSE[command], paths) in err + out, err + out
    assert "Traceback" not in err and "usage:" not in err, err
    assert err.count(" ERROR ") <= 1, err  # one line, not the same failure twice
    assert ".rs:" not in err, err  # Zenoh's Rust source locations are left out
