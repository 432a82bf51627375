"""``cvarl demo --quick`` end to end, and no process left behind on success, failure or SIGINT."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from child_signals import default_sigint
from zenoh_helpers import free_port

from cvarl.onboard.models import bundle_file
from cvarl.shared.cli import main

pytestmark = [pytest.mark.zenoh, pytest.mark.timeout(600)]


def processes_naming(text):
    """Pids of live processes whose command line contains ``text`` (zombies excluded)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            found.append(int(entry.name))
    return found


def start_demo(out, *extra):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    command = [
        sys.executable,
        "-m",
        "cvarl.shared.cli",
        "demo",
        "--quick",
        "--out",
        str(out),
        "--endpoint",
        endpoint,
        *extra,
    ]
    return subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, preexec_fn=default_sigint
    )


def wait_for(predicate, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.5)
    return False


def no_children_left(out):
    return wait_for(lambda: not processes_naming(str(out)), 20.0)


# About 3.5 minutes on 2 cores alone: make reliability runs it, make demo is it. Beside
# another pytest worker and other work on the machine (load 5-15) it took over 540 s; the
# timeouts only catch a hang.
@pytest.mark.slow
@pytest.mark.timeout(960)
def test_quick_demo_learns_pushes_and_beats_the_exploring_policy(tmp_path):
    out = tmp_path / "demo"
    demo = start_demo(out)
    output, _ = demo.communicate(timeout=900)
    text = output.decode(errors="replace")
    assert demo.returncode == 0, text[-4000:]
    assert no_children_left(out)
    summary = json.loads((out / "summary.json").read_text())
    entries = [summary["robots"][robot] for robot in ("r1", "r2")]
    for robot, entry in zip(("r1", "r2"), entries, strict=True):
        active = json.loads((out / "state" / robot / "models" / "active.json").read_text())
        assert active["active"] == entry["version"] >= 1  # the robot runs the pushed model
        # The learned policy is not worse than the exploring one on the same 100 starts
        # beyond two standard errors (8 points at 20%: one quick run passed 20% against the
        # exploring 22%; another 56% against 22%) ...
        assert entry["sim_success"] > entry["sim_exploring_success"] - 0.08, (robot, entry)
    # ... and the two learned policies beat the exploring ones on their 200 starts together.
    learned = sum(entry["sim_success"] for entry in entries)
    assert learned > sum(entry["sim_exploring_success"] for entry in entries), entries
    # On the fleet's own trials (real agents, the same 60 starts for both policies), the
    # learned pair makes more passes and goals together than the exploring pair (measured:
    # 60% passes and 13% goals against 17% and 3% on 30 trials of the full demo; quick
    # runs 32% + 5% and 53% + 5% against 5% + 2% and 15% + 2%). At 20 trials a quick run
    # whose passer learned little (39% in sim) fell below: 15% + 5% against 20% + 5%.
    fleet = summary["fleet"]
    learned_fleet = fleet["passed"]["learned"] + fleet["goal"]["learned"]
    assert learned_fleet > fleet["passed"]["exploring"] + fleet["goal"]["exploring"], fleet
    assert summary["trials"] == 60 and set(summary["fleet_intervals"]) == set(fleet)
    for name in (
        "report.md",
        "success.png",
        "learning_curve.png",
        "prediction_error.png",
        "camera_strip.png",
    ):
        assert (out / name).stat().st_size > 0
    assert "pushed (signed, verified and installed by each robot)" in text
    for robot, entry in zip(("r1", "r2"), entries, strict=True):  # it says where each is
        installed = bundle_file(out.resolve() / "state" / robot / "models", entry["version"])
        assert f" {installed}\n" in text and installed.is_file(), text[-2000:]


def test_a_failing_demo_leaves_no_process_behind(tmp_path):
    out = tmp_path / "demo"
    demo = start_demo(out)
    trainer_log = out / "logs" / "trainer.log"
    assert wait_for(lambda: trainer_log.exists() and b"up;" in trainer_log.read_bytes(), 120)
    # Both agents up: the demo is in its trials, which check the children after each trial
    # (killed before, the wait for the trainer's start noticed; killed here, the 60
    # evaluation trials ran out first, over 120 s on a loaded machine).
    assert wait_for(lambda: len(processes_naming(f"{out}/state/r")) == 2, 120)
    (trainer,) = [
        p
        for p in processes_naming(str(out))
        if b" trainer " in Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ")
    ]
    os.kill(trainer, signal.SIGKILL)  # the injected failure
    output, _ = demo.communicate(timeout=120)
    assert demo.returncode != 0 and b"trainer exited" in output
    assert no_children_left(out)


def read_start(demo):
    """Read the demo's output up to the fleet's start.

    Returns:
        The commands it printed to watch it (by their first two words), all of the output,
        and the exit status of its ``model list`` run at once as it was printed.
    """
    lines, listed = [], None
    for raw in demo.stdout:
        lines.append(raw.decode())
        if " model list -c " in lines[-1]:
            listed = main(lines[-1].split()[1:])
        if lines[-1].startswith("demo: starting the fleet"):
            commands = [x.strip().split() for x in lines if x.startswith("  ")]
            assert commands, f"no commands to watch it printed: {''.join(lines)}"
            return {" ".join(c[1:3]): c for c in commands}, "".join(lines), listed
    raise AssertionError(f"the fleet did not start: {''.join(lines)}")


def view_shows(command, seconds):
    """Run the ``cvarl view`` command the demo printed for ``seconds``; the snapshots it showed."""
    ports = ["--web-port", str(free_port()), "--grpc-port", str(free_port())]
    view = subprocess.run(
        [*command, *ports, "--memory-mib", "64", "--seconds", str(seconds)],
        capture_output=True,
        text=True,
        timeout=seconds + 60,
    )
    assert view.returncode == 0, view.stderr
    return int(re.search(r"showing \{'snapshot': (\d+)", view.stderr).group(1))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_demo_and_every_child(tmp_path, signum, capsys):
    out = tmp_path / "demo"
    demo = start_demo(out)
    commands, start, listed = read_start(demo)
    # The trainer and the demo connect once its router listens: no "cannot connect" first.
    assert "cannot connect" not in start, start
    assert b"cannot connect" not in (out / "logs" / "trainer.log").read_bytes()
    # Each command it printed works while it runs: model list reads the trainer's store the
    # moment it is printed (the trainer is up first), fleet status lists both robots once
    # their agents run, the view shows the robots' snapshots.
    assert listed == 0, capsys.readouterr().err
    capsys.readouterr()  # its table
    assert wait_for(lambda: len(processes_naming(f"{out}/state/r")) == 2, 120)  # both agents
    assert main([*commands["fleet status"][1:], "--json"]) in (0, 1), capsys.readouterr().err
    robots = {r["robot"] for r in json.loads(capsys.readouterr().out)["robots"]}
    assert robots == {"r1", "r2"}
    assert view_shows(commands["view --connect"], seconds=4) > 0
    demo.send_signal(signum)
    demo.communicate(timeout=120)
    assert demo.returncode == 128 + signum  # 130 after Ctrl-C, 143 after SIGTERM
    assert no_children_left(out)
