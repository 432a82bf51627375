"""``cvarl demo``: router, trainer and the simulated fleet, from exploring to learned play.

Phases, each with a progress bar:

1. **start**: ``cvarl router`` and, once it listens, ``cvarl trainer`` as child processes,
   the fleet (its two agents are ``cvarl onboard`` child processes) in this one, lockstep;
2. **explore and record**: the agents have no model, so they explore (random actions held
   for random durations); the first trials are the evaluation starts (the exploring
   policy's score), then more trials until the trainer holds ``samples`` of each robot;
3. **identify and learn**: the fleet pauses while the trainer identifies each robot's
   objects from that robot's own data (CVA, AIC), learns its policy in the simulator and
   registers a signed version (its gate is ``never``: nothing reaches a robot while the
   exploring policy is scored); a Table-1-style table per robot is printed;
4. **push**: each robot's version is pushed as ``cvarl model push`` does; the robot
   verifies and installs it, is asked what it runs, and the versions are printed;
5. **evaluate**: the same evaluation starts with the learned policies;
6. **report**: a summary table (exploring, learned, the paper's figures) and
   ``<out>/report.md`` with its plots.

Every child process is stopped on success, failure or Ctrl-C.

Example:
    cvarl demo --quick --out runs/demo
"""

from __future__ import annotations

import argparse
import logging
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import zenoh
from tqdm import tqdm

from cvarl.offboard.demo.configs import (
    FULL,
    QUICK,
    ROBOTS,
    DemoPaths,
    DemoSettings,
    watch_text,
    write_configs,
)
from cvarl.offboard.demo.report import (
    IDENTIFICATION_COLUMNS,
    FrameStrip,
    Summary,
    format_summary,
    identification_row,
    write_report,
)
from cvarl.offboard.router import DEFAULT_ENDPOINT
from cvarl.offboard.trainer.commands import format_table
from cvarl.offboard.trainer.registry import Registry
from cvarl.offboard.trainer.remote import FleetClient
from cvarl.offboard.trainer.store import Store
from cvarl.onboard.models import bundle_file
from cvarl.shared.bundle import decode_bundle
from cvarl.shared.cli_args import SEED, int_in, zenoh_endpoint
from cvarl.shared.errors import CvarlError, UsageError
from cvarl.shared.keys import Keys
from cvarl.shared.zenoh_config import ZenohConfig, open_session
from cvarl.sim.fleet import Fleet, FleetConfig, FleetRobot, TrialResult
from cvarl.sim.fleet_eval import play_trials
from cvarl.sim.fleet_game import PolicyPartner

__all__ = ["add_arguments", "run"]

logger = logging.getLogger(__name__)

#: Trial seeds: evaluation starts, and exploration starts after them.
EVAL_SEED_BASE = 1_000
EXPLORE_SEED_BASE = 100_000
#: How long the trainer may take for both models before the demo gives up: a hang guard,
#: several times what the two refits (DAgger rounds, then evaluation) take on 2 quiet cores.
_TRAINING_TIMEOUT_S = 1800.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the demo's options."""
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"a smaller run: {QUICK.samples} samples per robot (not {FULL.samples}), "
        f"{QUICK.dagger_rounds} DAgger rounds of {QUICK.dagger_trials} trials per robot (not "
        f"{FULL.dagger_rounds} of {FULL.dagger_trials})",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="run folder")
    parser.add_argument(
        "--endpoint", type=zenoh_endpoint, default=DEFAULT_ENDPOINT, help="the router's endpoint"
    )
    parser.add_argument(
        "--trials", type=int_in(1, 1000), help="evaluation trials per policy (1..1000)"
    )
    parser.add_argument("--seed", type=SEED, default=0, help="the run's seed (0..2**32-1)")


class _Children:
    """The demo's child processes, stopped (SIGTERM, then SIGKILL) on exit."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.procs: list[tuple[str, subprocess.Popen[bytes], Any]] = []

    def start(self, name: str, command: list[str]) -> subprocess.Popen[bytes]:
        log = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115 - closed in stop()
        proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
        self.procs.append((name, proc, log))
        return proc

    def check(self) -> None:
        for name, proc, _ in self.procs:
            if proc.poll() is not None:
                raise CvarlError(
                    f"demo: {name} exited with {proc.returncode}; see {self.logs / name}.log"
                )

    def stop(self) -> None:
        for _, proc, _ in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for _, proc, log in reversed(self.procs):
            try:
                proc.wait(timeout=20.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)
            log.close()
        self.procs.clear()


def _host_port(endpoint: str) -> tuple[str, int]:
    """Return the host and port of a ``tcp/HOST:PORT`` endpoint.

    Raises:
        UsageError: If the endpoint is not of that form.
    """
    host, _, port = endpoint.partition("/")[2].rpartition(":")
    if not endpoint.startswith("tcp/") or not port.isdigit():
        raise UsageError(f"demo --endpoint {endpoint!r}: expected tcp/HOST:PORT")
    return host, int(port)


def _check_free(endpoint: str) -> None:
    """Refuse an endpoint whose port is taken (another router would serve the demo).

    The probe binds with ``SO_REUSEADDR``, as Zenoh's listener does, so only a socket
    listening there refuses it: the connections of a demo just ended linger in TIME_WAIT
    on the port for a minute, and refuse a plain bind ("Address already in use") though
    the next router can listen there at once.

    Raises:
        UsageError: If the endpoint is not ``tcp/HOST:PORT``.
        CvarlError: If something listens on the port.
    """
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(_host_port(endpoint))
        except OSError as err:
            raise CvarlError(
                f"demo --endpoint {endpoint}: {err.strerror}; stop what listens there (an "
                "earlier demo or router) or pass another --endpoint"
            ) from err


def _listening(endpoint: str) -> bool:
    """Whether a router accepts TCP connections at ``endpoint``.

    The probe is a bare TCP connection, which Zenoh drops without a log line.
    """
    try:
        socket.create_connection(_host_port(endpoint), timeout=1.0).close()
    except OSError:
        return False
    return True


def _stored(db: Path) -> dict[str, int]:
    if not db.exists():
        return dict.fromkeys(ROBOTS, 0)
    with Store(db) as store:
        return {robot: store.sample_count(robot) for robot in ROBOTS}


def _wait(what: str, done: Callable[[], bool], check: Callable[[], None], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        check()
        if time.monotonic() > deadline:
            raise CvarlError(f"demo: {what} did not happen within {timeout_s:.0f} s")
        time.sleep(0.5)


def _trials(fleet: Fleet, seeds: range, desc: str, check: Callable[[], None]) -> list[TrialResult]:
    """Run the trials of ``seeds``, calling ``check`` after each (a dead child stops them)."""
    with tqdm(total=len(seeds), desc=desc, unit="trial", leave=True) as bar:

        def done(_: TrialResult) -> None:
            bar.update()
            check()

        return fleet.run_trials(seeds, on_trial=done)


def run(args: argparse.Namespace) -> int:
    """Run the demo (see the module docstring); return the exit status."""
    settings: DemoSettings = QUICK if args.quick else FULL
    if args.trials is not None:  # 1..1000, checked by argparse
        settings = DemoSettings(**{**settings.__dict__, "eval_trials": args.trials})
    settings = DemoSettings(**{**settings.__dict__, "seed": args.seed})
    _check_free(args.endpoint)
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="cvarl-fleet-") as run_dir, ExitStack() as stack:
        paths = DemoPaths(args.out.resolve(), Path(run_dir))
        write_configs(paths, args.endpoint, settings)
        children = _Children(paths.logs)
        stack.callback(children.stop)
        cli = [sys.executable, "-m", "cvarl.shared.cli", "--log-level", "info"]
        print(f"demo: run folder {paths.out}; logs in {paths.logs}", flush=True)
        children.start("router", [*cli, "router", "--listen", args.endpoint])
        # The trainer and the demo's Zenoh client connect once the router listens: a first attempt
        # before it would log "cannot connect ... the router is not running" at every start.
        _wait("the router's start", lambda: _listening(args.endpoint), children.check, 60.0)
        children.start("trainer", [*cli, "trainer", "--config", str(paths.trainer_toml)])
        zcfg = ZenohConfig(connect=(args.endpoint,), retry_s=0.5)
        session = stack.enter_context(open_session(zcfg, timeout_s=60.0))
        client = FleetClient(session, Keys(), timeout_s=5.0)
        _wait("the trainer's start", lambda: _trainer_up(session), children.check, 120.0)
        # Printed once what they read is there: the router, the trainer and its store.
        print(watch_text(paths, args.endpoint, _launcher()), flush=True)
        fleet_config = FleetConfig(
            robots=tuple(
                FleetRobot(id=robot, role=role, config=str(paths.robot_toml(robot)))
                for robot, role in ROBOTS.items()
            ),
            run_dir=str(paths.run_dir),
            lockstep=True,
            trial_steps=settings.trial_steps,
            zenoh=zcfg,
            log_dir=str(paths.logs),
        )
        fleet = Fleet(fleet_config)
        strip = FrameStrip(fleet)
        print("demo: starting the fleet (two onboard agents, two MCU emulators)")
        stack.enter_context(fleet)
        eval_seeds = range(
            EVAL_SEED_BASE + settings.seed * 1000,
            EVAL_SEED_BASE + settings.seed * 1000 + settings.eval_trials,
        )
        exploring = _trials(fleet, eval_seeds, "explore: evaluation starts", children.check)
        _explore(fleet, paths.db, settings, children.check)
        print("demo: identify and learn (the trainer, from each robot's own data)")
        _wait_models(paths.db, children.check)
        _print_identification(paths.db)
        versions = _push(client, paths)
        fleet.on_step = strip.capture
        learned = _trials(fleet, eval_seeds, "evaluate: learned policies", children.check)
        fleet.on_step = None
        game = _game_trials(paths, versions, eval_seeds, settings.trial_steps)
        summary = Summary.build(
            exploring=exploring,
            learned=learned,
            game=game,
            db=paths.db,
            versions=versions,
            settings=settings,
            elapsed_s=time.monotonic() - started,
        )
        print(format_summary(summary))
        report = write_report(paths.out, summary, strip)
        print(f"demo: report {report}")
    return 0


def _launcher() -> str:
    """The cvarl command of this environment (its ``bin/cvarl``), else ``cvarl``."""
    script = Path(sys.executable).with_name("cvarl")
    return str(script) if script.is_file() else "cvarl"


def _trainer_up(session: zenoh.Session) -> bool:
    replies = session.liveliness().get(Keys().trainer_alive(), timeout=1.0)
    return any(r.ok is not None for r in replies)


def _explore(fleet: Fleet, db: Path, settings: DemoSettings, check: Callable[[], None]) -> None:
    """Run exploration trials until the trainer holds ``samples`` of each robot."""
    seed = EXPLORE_SEED_BASE + settings.seed * 100_000
    with tqdm(total=settings.samples, desc="explore: record", unit="sample") as bar:
        while True:
            check()
            counts = _stored(db)
            bar.n = min(min(counts.values()), settings.samples)
            bar.refresh()
            if bar.n >= settings.samples:
                return
            fleet.run_trials(range(seed, seed + 1))
            seed += 1


def _wait_models(db: Path, check: Callable[[], None]) -> None:
    """Wait until the trainer has registered a model of each robot; show the time."""
    with tqdm(desc="learn: both robots' models", unit="s", bar_format="{desc}: {elapsed}") as bar:

        def both() -> bool:
            bar.refresh()
            with Store(db) as store:
                return all(store.models(robot) for robot in ROBOTS)

        _wait("both robots' models", both, check, _TRAINING_TIMEOUT_S)


def _push(client: FleetClient, paths: DemoPaths) -> dict[str, int]:
    """Push each robot its newest version, as ``cvarl model push latest --all`` does."""
    with Store(paths.db) as store:
        registry = Registry(paths.bundles, store, None)
        for robot in ROBOTS:
            client.push(store, registry, robot, store.models(robot)[-1].version)
    return _print_push(client, paths)


def _game_trials(
    paths: DemoPaths, versions: dict[str, int], seeds: range, trial_steps: int
) -> list[TrialResult]:
    """Play the pushed bundles on the evaluation starts in the trainer's simulator.

    The in-process fleet game (:func:`~cvarl.sim.fleet_eval.play_trials`): the fleet's
    starts and referee, each bundle on its camera model's features, no agents.
    """
    with Store(paths.db) as store:
        registry = Registry(paths.bundles, store, None)
        players = {
            ROBOTS[robot]: PolicyPartner(decode_bundle(registry.bundle_bytes(version)))
            for robot, version in versions.items()
        }
    return play_trials(players["passer"], players["shooter"], seeds, trial_steps=trial_steps)


def _print_identification(db: Path) -> None:
    with Store(db) as store:
        for robot in ROBOTS:
            (model, *_) = store.models(robot)
            rows = [identification_row(name, o) for name, o in model.objects.items()]
            print(f"\n{robot} ({model.task}), identified from {model.training['samples']} samples")
            print(format_table(IDENTIFICATION_COLUMNS, rows))


def _print_push(client: FleetClient, paths: DemoPaths) -> dict[str, int]:
    """Print each robot's active version and the file it installed; return the versions."""
    versions = {}
    rows = []
    with Store(paths.db) as store:
        for robot in ROBOTS:
            reply = client.status(robot)
            versions[robot] = int(reply.active_version or 0)
            model = store.model(versions[robot])
            success = "" if model is None else f"{100 * (model.success or 0):.1f}%"
            installed = bundle_file(paths.models(robot), versions[robot]) if model else ""
            sha256 = model.sha256[:12] if model else ""
            rows.append((robot, reply.active_version, sha256, success, installed))
    print("\npushed (signed, verified and installed by each robot):")
    print(format_table(("robot", "version", "sha256", "sim success", "installed"), rows))
    return versions
