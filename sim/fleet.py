"""The simulated fleet: one pymunk world, each robot driven by its own onboard agent process.

``cvarl sim fleet --config deploy/sim/fleet.toml`` (the shipped example explains every key;
or :class:`Fleet` in code, as ``cvarl demo`` does) runs, in this process:

1. one :class:`~cvarl.sim.world.World` with a passer and a shooter (the paper's two-robot
   task, :mod:`cvarl.sim.referee`);
2. per robot, an MCU emulator on a pty (``firmware_bridge``), whose applied command moves
   that robot's body, and a frame channel: a Unix socket serving that robot's rendered
   camera frames (the protocol is in :mod:`cvarl.shared.frame_socket`);
3. per robot, ``cvarl onboard --config <robot.toml>`` as a child process: its camera is
   ``source = "sim"`` on that socket and its link the emulator's pty, so the real agent
   runs closed loop: frames in, blobs, policy, DRIVE out over serial, body moves;
4. the referee, publishing each robot's events and rewards on ``<p>/referee/<id>``
   (:class:`~cvarl.shared.messages.RefereeEvent`).

Two clocks: ``lockstep = false`` steps the world at the control rate in real time (what a
robot would see); ``lockstep = true`` steps it as soon as every agent has acted on its last
frame (its DRIVE reached the emulator) and asked for the next, faster than real time on
an idle machine, for collecting data and evaluating.

Trials (:meth:`Fleet.run_trials`): each starts from the fleet game's seeded start draw
(:mod:`cvarl.sim.fleet_game`: the passer near the ball, facing it give or take its heading
error, the shooter 1.8-2.8 m away where a receiver would stand, the ball rolling slowly),
the same draw the trainer's episodes of that seed start from; it runs until a goal, the
ball out or ``trial_steps``, and the frame that shows the end is served before the world
is reset, so the agent's last row of a trial carries its event.
"""

from __future__ import annotations

import logging
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray

from cvarl.firmware_bridge.emulator import Emulator
from cvarl.shared.actions import ACTION_TABLE
from cvarl.shared.config import load_toml
from cvarl.shared.errors import ConfigError
from cvarl.shared.frame_socket import FRAME_HEADER, FRAME_REQUEST
from cvarl.shared.keys import Keys, check_chunk
from cvarl.shared.messages import RefereeEvent, encode
from cvarl.shared.zenoh_config import ZenohConfig, open_now
from cvarl.sim.config import SimConfig
from cvarl.sim.fleet_game import FleetStarts
from cvarl.sim.referee import Call, Referee
from cvarl.sim.world import World

__all__ = [
    "ROLES",
    "Fleet",
    "FleetConfig",
    "FleetRobot",
    "TrialResult",
    "load_fleet_config",
]

logger = logging.getLogger(__name__)

ROLES = ("passer", "shooter")
_ACTION_OF = {uv: i for i, uv in enumerate(ACTION_TABLE)}
_STOP = _ACTION_OF[(0, 0)]


@dataclass(frozen=True, kw_only=True)
class FleetRobot:
    """One robot of the fleet.

    Attributes:
        id: Robot id (its agent's ``robot``).
        role: ``passer`` or ``shooter``.
        config: Its onboard TOML; the fleet starts ``cvarl onboard --config`` on it. Empty:
            the agent is started by someone else (it must use this fleet's socket and pty).
    """

    id: str
    role: str
    config: str = ""

    def __post_init__(self) -> None:
        try:
            check_chunk(self.id, "robots.id")
        except ValueError as err:
            raise ConfigError(str(err)) from err
        if self.role not in ROLES:
            raise ConfigError(f"robots.role of {self.id}: expected one of {ROLES}")


@dataclass(frozen=True, kw_only=True)
class FleetConfig:
    """The fleet's settings (``fleet.toml``: top-level keys and ``[[robots]]`` tables).

    Attributes:
        robots: The passer and the shooter.
        run_dir: Folder of the sockets (``<id>.sock``) and pty links (``<id>.tty``).
        lockstep: Step as fast as the agents act (true) or at the control rate (false).
        trial_steps: Steps before a trial times out.
        drive_wait_ms: Lockstep: longest wait for a robot's DRIVE after its ask.
        agent_start_s: Longest wait for every agent to ask for its first frame.
        zenoh: The referee's session.
        log_dir: Where the agents' logs go; empty: the fleet's stderr.
    """

    robots: tuple[FleetRobot, ...]
    run_dir: str = "/run/cvarl/fleet"
    lockstep: bool = False
    trial_steps: int = 450
    drive_wait_ms: float = 500.0
    agent_start_s: float = 60.0
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    log_dir: str = ""

    def __post_init__(self) -> None:
        robots = tuple(
            r if isinstance(r, FleetRobot) else FleetRobot(**dict(r)) for r in self.robots
        )
        if sorted(r.role for r in robots) != sorted(ROLES):
            raise ConfigError(
                f"robots: expected one passer and one shooter, got {[r.role for r in robots]}"
            )
        if self.trial_steps < 1:
            raise ConfigError(f"trial_steps: expected >= 1, got {self.trial_steps}")
        object.__setattr__(self, "robots", robots)

    def robot(self, role: str) -> FleetRobot:
        """Return the robot with a role."""
        return next(r for r in self.robots if r.role == role)


def load_fleet_config(path: str | Path) -> FleetConfig:
    """Load ``fleet.toml``.

    Raises:
        ConfigError: If the file or a key is invalid.
    """
    try:
        return load_toml(path, FleetConfig)
    except TypeError as err:
        raise ConfigError(f"{path}: robots: {err}") from err


@dataclass(frozen=True)
class TrialResult:
    """What happened in one trial.

    Attributes:
        seed: The start's seed.
        passed: The passer passed to the shooter.
        goal: The ball went into the goal.
        steps: Steps run.
        events: Every call, as (step, robot id, event).
    """

    seed: int
    passed: bool
    goal: bool
    steps: int
    events: tuple[tuple[int, str, str], ...]

    @property
    def pass_and_shoot(self) -> bool:
        """The joint task: a pass, then a goal."""
        return self.passed and self.goal


class FrameChannel:
    """One robot's frame socket: answers each ask with a frame newer than the last sent.

    Args:
        path: The Unix socket path (replaced if a stale socket is there).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        if path.is_socket():
            path.unlink()
        self._server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._server.bind(str(path))
        self._server.listen(1)
        self._server.settimeout(0.2)
        self._cond = threading.Condition()
        self._frame: bytes = b""
        self._frame_id = 0
        self._sent_id = 0
        self._waiting = False
        self._stop = False
        self.asks = 0
        self._thread = threading.Thread(target=self._serve, name=f"fleet-{path.stem}", daemon=True)
        self._thread.start()

    def publish(self, frame: NDArray[np.uint8], t_s: float) -> None:
        """Make ``frame`` (BGR, HxWx3) the frame the next ask gets."""
        h, w, c = frame.shape
        data = FRAME_HEADER.pack(t_s, h, w, c) + np.ascontiguousarray(frame).tobytes()
        with self._cond:
            self._frame = data
            self._frame_id += 1
            self._cond.notify_all()

    def wait_ask(self, timeout_s: float) -> bool:
        """Wait until the agent has taken the newest frame and asked for the next."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._waiting and self._sent_id == self._frame_id, timeout_s
            )

    def close(self) -> None:
        """Stop serving and remove the socket."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)
        self._server.close()
        self.path.unlink(missing_ok=True)

    def _serve(self) -> None:
        while not self._stop:
            try:
                conn, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with conn:
                conn.settimeout(0.2)
                self._serve_one(conn)

    def _serve_one(self, conn: socket.socket) -> None:
        while not self._stop:
            try:
                ask = conn.recv(1)
            except TimeoutError:
                continue
            except OSError:
                return
            if ask != FRAME_REQUEST:
                return  # closed, or not speaking the protocol
            with self._cond:
                self.asks += 1
                self._waiting = True
                self._cond.notify_all()
                self._cond.wait_for(lambda: self._frame_id > self._sent_id or self._stop)
                if self._stop:
                    return
                data, self._sent_id, self._waiting = self._frame, self._frame_id, False
            try:
                conn.sendall(data)
            except OSError:
                return


class Fleet:
    """The simulated fleet (see the module docstring).

    Args:
        config: The fleet's settings.
        sim_config: The simulator's settings (the trainer's simulator must use the same).
        cli: The command that starts ``cvarl`` (default: this interpreter's).
    """

    def __init__(
        self,
        config: FleetConfig,
        *,
        sim_config: SimConfig | None = None,
        cli: Sequence[str] | None = None,
    ) -> None:
        self.config = config
        self.sim_config = sim_config or SimConfig()
        self.keys = Keys(prefix=config.zenoh.prefix)
        self._cli = list(cli) if cli is not None else [sys.executable, "-m", "cvarl.shared.cli"]
        roles = {r.role: i for i, r in enumerate(config.robots)}
        self.passer, self.shooter = roles["passer"], roles["shooter"]
        self.world = World(self.sim_config, n_robots=len(config.robots))
        self._starts = FleetStarts(self.sim_config)
        self.referee = Referee(self.passer, self.shooter, trial_steps=config.trial_steps)
        self._dt_s = 1.0 / self.sim_config.physics.control_hz
        self.t_s = 0.0
        self.steps = 0
        self.emulators: list[Emulator] = []
        self.channels: list[FrameChannel] = []
        self.agents: list[subprocess.Popen[bytes]] = []
        self._logs: list[Any] = []
        self._session: zenoh.Session | None = None
        self._publishers: list[Any] = []
        self._last_seq: list[int] = []
        self._next_tick_s = 0.0
        #: Called with (world, step) after each step, e.g. to keep frames for a report.
        self.on_step: Callable[[World, int], None] | None = None

    def __repr__(self) -> str:
        return f"Fleet({[r.id for r in self.config.robots]})"

    def draw_start(self, seed: int) -> dict[str, Any]:
        """Return the world's reset arguments for the trial start of ``seed``.

        The start is the fleet game's (:class:`~cvarl.sim.fleet_game.FleetStarts`): a
        training episode of that seed starts the same.
        """
        start = self._starts.draw(seed)
        return {"robots": start.poses(self.passer), "ball": start.ball, "seed": start.seed}

    def run_path(self, robot: FleetRobot, suffix: str) -> Path:
        """Return a robot's socket (``sock``) or pty link (``tty``) path."""
        return Path(self.config.run_dir) / f"{robot.id}.{suffix}"

    def start(self) -> Fleet:
        """Start the emulators, the frame channels, the referee's session and the agents.

        Whatever stops the start half way (an agent that does not start, Ctrl-C or SIGTERM
        while the agents come up) stops what it had started, agents included, before it
        propagates: the caller's ``with`` never got the fleet to stop.

        Raises:
            ConfigError: If the Zenoh session cannot open or an agent does not start.
        """
        try:
            return self._start()
        except BaseException:
            self.stop()
            raise

    def _start(self) -> Fleet:
        Path(self.config.run_dir).mkdir(parents=True, exist_ok=True)
        self._session = open_now(self.config.zenoh)
        self.world.reset(**self.draw_start(0))
        for robot in self.config.robots:
            emulator = Emulator(link_path=str(self.run_path(robot, "tty")))
            emulator.start()
            self.emulators.append(emulator)
            self._last_seq.append(emulator.command().seq)
            self.channels.append(FrameChannel(self.run_path(robot, "sock")))
            self._publishers.append(self._session.declare_publisher(self.keys.referee(robot.id)))
        self._publish_frames()
        for robot in self.config.robots:
            if robot.config:
                self._spawn(robot)
        deadline = time.monotonic() + self.config.agent_start_s
        for robot, channel, proc in zip(
            self.config.robots, self.channels, self._procs(), strict=True
        ):
            while not channel.wait_ask(0.2):
                if proc is not None and proc.poll() is not None:
                    raise ConfigError(self._exited(robot, proc))
                if time.monotonic() > deadline:
                    raise ConfigError(f"{self}: agent {robot.id} did not ask for a frame")
        logger.info(
            "%s: %d agents up (%s)",
            self,
            len(self.channels),
            "lockstep" if self.config.lockstep else "real time",
        )
        return self

    def _procs(self) -> list[subprocess.Popen[bytes] | None]:
        by_id = dict(zip([r.id for r in self.config.robots if r.config], self.agents, strict=True))
        return [by_id.get(r.id) for r in self.config.robots]

    def _spawn(self, robot: FleetRobot) -> None:
        out: Any = None
        if self.config.log_dir:
            Path(self.config.log_dir).mkdir(parents=True, exist_ok=True)
            out = open(Path(self.config.log_dir) / f"{robot.id}.log", "ab")  # noqa: SIM115
            self._logs.append(out)
        command = [*self._cli, "--log-level", "info", "onboard", "--config", robot.config]
        self.agents.append(
            subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT if out else None)
        )
        logger.info("%s: started agent %s (pid %d)", self, robot.id, self.agents[-1].pid)

    def stop(self) -> None:
        """Stop the agents (SIGTERM, then SIGKILL after 10 s), emulators and channels."""
        for proc in self.agents:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for channel in self.channels:  # an agent waiting for a frame gets EOF at once
            channel.close()
        self.channels.clear()
        for proc in self.agents:
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)
        self.agents.clear()
        for emulator in self.emulators:
            emulator.stop()
        self.emulators.clear()
        for publisher in self._publishers:
            publisher.undeclare()
        self._publishers.clear()
        if self._session is not None:
            self._session.close()
            self._session = None
        for log in self._logs:
            log.close()
        self._logs.clear()

    def __enter__(self) -> Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- stepping -------------------------------------------------------------------------

    def _publish_frames(self) -> None:
        for rid, channel in enumerate(self.channels):
            channel.publish(self.world.render(rid), self.t_s)

    def _commands(self) -> dict[int, int]:
        """Each robot's applied command, after waiting (lockstep) for its new DRIVE."""
        commands = {}
        wait_s = self.config.drive_wait_ms / 1000.0 if self.config.lockstep else 0.0
        for rid, emulator in enumerate(self.emulators):
            last = self._last_seq[rid]
            command = emulator.wait_for(lambda c, last=last: c.seq != last, wait_s)
            command = command or emulator.command()
            self._last_seq[rid] = command.seq
            commands[rid] = _ACTION_OF.get((command.v, command.phi), _STOP)
        return commands

    def _wait_asks(self) -> None:
        if not self.config.lockstep:
            next_s = self._next_tick_s
            delay = next_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            self._next_tick_s = max(next_s + self._dt_s, time.monotonic() - self._dt_s)
            return
        for robot, channel in zip(self.config.robots, self.channels, strict=True):
            waited = 0.0
            while not channel.wait_ask(1.0):
                waited += 1.0
                self._check_agents()
                if waited >= self.config.agent_start_s:
                    raise RuntimeError(f"{self}: agent {robot.id} stopped asking for frames")

    def _check_agents(self) -> None:
        for robot, proc in zip(self.config.robots, self._procs(), strict=True):
            if proc is not None and proc.poll() is not None:
                raise RuntimeError(self._exited(robot, proc))

    def _exited(self, robot: FleetRobot, proc: subprocess.Popen[bytes]) -> str:
        """Say that an agent exited, with why: its log's last line, or where its error went."""
        said = f"{self}: agent {robot.id} exited with {proc.returncode}"
        if not self.config.log_dir:
            return f"{said} (its own error is printed above, on this command's stderr)"
        path = Path(self.config.log_dir) / f"{robot.id}.log"
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
        last = next((line for line in reversed(lines) if line.strip()), "(the log is empty)")
        return f"{said}; its log {path} ends: {last}"

    def _announce(self, calls: Iterable[Call]) -> None:
        for call in calls:
            robot = self.config.robots[call.robot]
            event = RefereeEvent(
                robot=robot.id,
                event=call.event,
                reward=call.reward,
                reset=call.ends_trial,
                t_s=self.t_s,
            )
            self._publishers[call.robot].put(encode(event))

    def run_trials(
        self, seeds: Iterable[int], *, on_trial: Callable[[TrialResult], None] | None = None
    ) -> list[TrialResult]:
        """Run one trial per seed; return what happened in each.

        Args:
            seeds: Start seeds (:func:`draw_start` with ``default_rng(seed)``).
            on_trial: Called after each trial (progress).

        Raises:
            RuntimeError: If an agent exits or stops asking for frames.
        """
        self._next_tick_s = time.monotonic()
        results = []
        for seed in seeds:
            self._wait_asks()
            self.world.reset(**self.draw_start(seed))
            self.referee.reset()
            self._commands()  # the DRIVEs of the frame before the reset are spent
            self._publish_frames()
            events: list[tuple[int, str, str]] = []
            steps = 0
            while True:
                self._wait_asks()
                commands = self._commands()
                ball_before = self.world.ball_state()
                step_events = self.world.step(commands)
                self.t_s += self._dt_s
                self.steps += 1
                steps += 1
                calls = self.referee.judge(self.world, step_events, ball_before, commands)
                self._announce(calls)
                events += [(steps, self.config.robots[c.robot].id, c.event) for c in calls]
                if self.on_step is not None:
                    self.on_step(self.world, self.steps)
                self._publish_frames()  # the frame that shows the outcome
                if any(c.ends_trial for c in calls):
                    break
            result = TrialResult(
                seed=seed,
                passed=self.referee.passed,
                goal=any(e[2] == "goal" for e in events),
                steps=steps,
                events=tuple(events),
            )
            results.append(result)
            if on_trial is not None:
                on_trial(result)
        return results
