"""Real cvarl processes on loopback for fault tests: router, trainer, onboard agents.

:class:`Harness` starts ``cvarl router``, ``cvarl trainer --config`` and ``cvarl onboard
--config`` as child processes, each in a process group of its own (a SIGKILLed trainer
must not leave its worker processes behind), logging to files in the test's folder; each
robot gets an MCU emulator on a pty in this process and a folder of camera frames (the
agent's folder camera, paced at ``camera.fps``). :meth:`Harness.close` stops everything it
started, whatever happened: tests use it from a fixture's finalizer.

The figures of a fault come from the parts themselves: the trainer's SQLite store
(:func:`stored_seqs`, :func:`lost_counts`), each agent's own count of what it produced
(its log's ``stopped after N frames``, or what its spool holds after a power loss) and its
telemetry (deadline misses), watched by a Zenoh session of this process.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import zenoh

from cvarl.firmware_bridge.emulator import Emulator
from cvarl.offboard.trainer.ingest import Ingest, IngestConfig
from cvarl.offboard.trainer.keyfiles import PUBLIC_NAME
from cvarl.onboard.config import SpoolConfig
from cvarl.onboard.models import ModelManager, ModelStore
from cvarl.onboard.spool import Spool
from cvarl.onboard.stream import Stream
from cvarl.shared.bundle import generate_keypair
from cvarl.shared.keys import Keys
from cvarl.shared.messages import Telemetry, decode, encode
from cvarl.shared.zenoh_config import ZenohConfig

# The trainer's config writer is shared with the trainer's own tests (tests/offboard).
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "offboard"))
from message_factory import telemetry as make_telemetry
from trainer_helpers import obs, write_trainer_toml
from zenoh_helpers import free_port, zconf

#: ``cvarl``, with every thread's stack written to the log on SIGUSR1 (a process that does
#: not stop in time gets one before it is killed: the log says where it hung).
CLI = (
    sys.executable,
    "-c",
    "import faulthandler, signal, sys; "
    "faulthandler.register(signal.SIGUSR1, all_threads=True); "
    "from cvarl.shared.cli import main; sys.exit(main())",
    "--log-level",
    "info",
)
KEYS = Keys()
_STOPPED = re.compile(rb"onboard: stopped after (\d+) frames")
_DROPPED = re.compile(rb"dropped segment \S+ with (\d+) records")


def wait_for(predicate: Callable[[], Any], timeout_s: float, *, every_s: float = 0.05) -> bool:
    """Poll ``predicate`` until it is true or ``timeout_s`` passes; return whether it was."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(every_s)


def port_open(port: int) -> bool:
    """Whether something accepts TCP connections on 127.0.0.1:``port``."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


class Proc:
    """One ``cvarl`` child process in a process group of its own, logging to a file.

    Args:
        name: A name for messages.
        args: The ``cvarl`` arguments.
        log_path: Its stdout and stderr.
    """

    def __init__(self, name: str, args: list[str], log_path: Path) -> None:
        self.name = name
        self.log_path = log_path
        self.started_s = time.monotonic()
        with open(log_path, "ab") as log:
            self.popen = subprocess.Popen(
                [*CLI, *args], stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )

    def __repr__(self) -> str:
        return f"Proc({self.name}, pid {self.popen.pid})"

    @property
    def alive(self) -> bool:
        """True while the process runs."""
        return self.popen.poll() is None

    def log(self) -> bytes:
        """Everything it logged so far."""
        return self.log_path.read_bytes()

    def _signal_group(self, signum: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, signum)

    def kill(self) -> None:
        """SIGKILL its whole process group (a power cut) and reap it."""
        self._signal_group(signal.SIGKILL)
        self.popen.wait(timeout=10.0)

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGTERM it, SIGKILL its group after ``timeout_s``; return its exit status."""
        if self.alive:
            self.popen.send_signal(signal.SIGTERM)
        try:
            code = self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.popen.send_signal(signal.SIGUSR1)  # its stacks, into its log
            time.sleep(1.0)
            self._signal_group(signal.SIGKILL)
            return self.popen.wait(timeout=10.0)
        self._signal_group(signal.SIGKILL)  # anything of its group left behind
        return code


class Harness:
    """Starts processes and parts for one test; :meth:`close` stops them all.

    Args:
        folder: The test's folder (logs, configs, stores, spools).
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.procs: list[Proc] = []
        self._closers: list[Callable[[], None]] = []
        self._names: dict[str, int] = {}

    def start(self, name: str, *args: str) -> Proc:
        """Start ``cvarl <args>``; its log is ``<folder>/<name>-<n>.log``."""
        n = self._names.get(name, 0) + 1
        self._names[name] = n
        proc = Proc(name, list(args), self.folder / f"{name}-{n}.log")
        self.procs.append(proc)
        return proc

    def on_close(self, closer: Callable[[], None]) -> None:
        """Call ``closer`` at :meth:`close` (last added, first called)."""
        self._closers.append(closer)

    def close(self) -> None:
        """Stop every process (SIGTERM, then SIGKILL of its group) and close every part."""
        for proc in self.procs:
            if proc.alive:
                proc.popen.send_signal(signal.SIGTERM)
        for proc in self.procs:
            proc.stop(timeout_s=15.0)
        errors = []
        for closer in reversed(self._closers):
            try:
                closer()
            except Exception as err:
                errors.append(err)
        if errors:
            raise errors[0]

    def router(self) -> Router:
        """A ``cvarl router`` on a free loopback port (not started)."""
        return Router(self, free_port())

    def trainer(self, endpoint: str) -> Trainer:
        """A ``cvarl trainer`` connected to ``endpoint`` (not started)."""
        return Trainer(self, endpoint)

    def robot(self, robot: str, endpoint: str, trainer: Trainer, **spool: Any) -> Robot:
        """An onboard agent with its MCU emulator and frames (not started).

        Args:
            robot: Robot id.
            endpoint: The Zenoh endpoint it connects to.
            trainer: The trainer whose public key it trusts.
            **spool: ``[spool]`` keys of its config.
        """
        return Robot(self, robot, endpoint, trainer.public_key, spool)

    def stream_robot(self, robot: str, endpoint: str, **spool: Any) -> StreamRobot:
        """An in-process robot stream that produces records fast (started)."""
        robot_ = StreamRobot(self.folder / robot, robot, endpoint, **spool)
        self.on_close(robot_.close)
        return robot_

    def inprocess_router(self) -> InProcessRouter:
        """A router session of this process (started)."""
        router = InProcessRouter()
        router.start()
        self.on_close(router.stop)
        return router

    def ingest(self, endpoint: str) -> InProcessTrainer:
        """The trainer's ingest in this process, on a client session of ``endpoint``."""
        trainer = InProcessTrainer(self.folder / "ingest.db", endpoint)
        self.on_close(trainer.close)
        return trainer

    def watch(self, endpoint: str) -> TelemetryWatch:
        """A Zenoh client session of ``endpoint`` keeping every robot's last telemetry."""
        watch = TelemetryWatch(endpoint)
        self.on_close(watch.close)
        return watch


class Router:
    """``cvarl router`` on one port, which it keeps across restarts."""

    def __init__(self, harness: Harness, port: int) -> None:
        self.harness = harness
        self.port = port
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.proc: Proc | None = None

    def start(self, timeout_s: float = 60.0) -> float:
        """Start it and wait until its port accepts; return that moment (monotonic)."""
        self.proc = self.harness.start("router", "router", "--listen", self.endpoint)
        if not wait_for(lambda: port_open(self.port) or not self.proc.alive, timeout_s):
            raise AssertionError(f"router: port {self.port} not open after {timeout_s} s")
        if not self.proc.alive:
            raise AssertionError(f"router exited: {self.proc.log()[-2000:]!r}")
        return time.monotonic()

    def stop(self) -> None:
        """SIGTERM it and wait; its port closes."""
        assert self.proc is not None
        assert self.proc.stop() == 0, self.proc.log()[-2000:]


class InProcessRouter:
    """A router session of this process on one port, which it keeps across restarts."""

    def __init__(self) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self._session: zenoh.Session | None = None

    def start(self) -> float:
        """Open it; return that moment (monotonic)."""
        self._session = zenoh.open(zconf("router", listen=[self.endpoint]))
        return time.monotonic()

    def stop(self) -> None:
        """Close it (every client loses its link)."""
        if self._session is not None:
            self._session.close()
            self._session = None


class Trainer:
    """``cvarl trainer`` with a config, keys and a store in the harness's folder."""

    def __init__(self, harness: Harness, endpoint: str) -> None:
        self.harness = harness
        self.folder = harness.folder / "trainer"
        self.folder.mkdir(exist_ok=True)
        self.config = write_trainer_toml(self.folder, endpoint)
        self.db = self.folder / "trainer.db"
        self.public_key = self.folder / "keys" / PUBLIC_NAME
        self.proc: Proc | None = None

    def start(self) -> float:
        """Start it; return the moment it was started (monotonic)."""
        self.proc = self.harness.start("trainer", "trainer", "--config", str(self.config))
        return self.proc.started_s

    def wait_up(self, timeout_s: float = 60.0) -> None:
        """Wait until its ingest has subscribed."""
        assert self.proc is not None
        up = wait_for(lambda: b"subscribed to" in self.proc.log() or not self.proc.alive, timeout_s)
        assert up and self.proc.alive, f"trainer not up: {self.proc.log()[-2000:]!r}"

    def kill(self) -> None:
        """SIGKILL it (and its workers)."""
        assert self.proc is not None
        self.proc.kill()

    def stop(self) -> None:
        """SIGTERM it; it must exit 0."""
        assert self.proc is not None
        assert self.proc.stop() == 0, self.proc.log()[-2000:]

    def count(self, robot: str | None = None) -> int:
        """Samples in its store, of one robot or all (0 before the store exists)."""
        return sample_count(self.db, robot)


class Robot:
    """``cvarl onboard`` with its MCU emulator, frames, config, spool and models folder."""

    def __init__(
        self,
        harness: Harness,
        robot: str,
        endpoint: str,
        public_key: Path,
        spool: Mapping[str, Any],
    ) -> None:
        self.harness = harness
        self.id = robot
        self.folder = harness.folder / robot
        self.folder.mkdir()
        self.spool_dir = self.folder / "spool"
        self.mcu = Emulator(link_path=str(self.folder / "tty"))
        self.mcu.start()
        harness.on_close(self.mcu.stop)
        frames = self.folder / "frames"
        write_frames(frames)
        spool_keys = dict(spool)  # the shipped resend settings unless a test says otherwise
        self.config = self.folder / "robot.toml"
        self.config.write_text(
            "\n".join(
                [
                    f'robot = "{robot}"',
                    "[camera]",
                    f'source = "{frames}"',
                    "width_px = 320",
                    "height_px = 240",
                    "fps = 30.0",
                    "[link]",
                    f'port = "{self.mcu.port_path}"',
                    "[zenoh]",
                    f'connect = ["{endpoint}"]',
                    "retry_s = 0.2",
                    "[models]",
                    f'dir = "{self.folder / "models"}"',
                    f'trainer_public_key = "{public_key}"',
                    "[spool]",
                    f'dir = "{self.spool_dir}"',
                    *(f"{key} = {value!r}" for key, value in spool_keys.items()),
                    "[agent]",
                    "telemetry_hz = 10.0",
                    "seed = 1",
                ]
            )
            + "\n",
            encoding="utf-8",
        )
        self.proc: Proc | None = None
        self.procs: list[Proc] = []
        #: Frames each run stopped by SIGTERM produced, in order.
        self.runs: list[int] = []

    def start(self) -> Proc:
        """Start a run of the agent (a new boot)."""
        self.proc = self.harness.start(self.id, "onboard", "--config", str(self.config))
        self.procs.append(self.proc)
        return self.proc

    def dropped_records(self) -> int:
        """Records its spool says it dropped when full, over every run (its logs)."""
        return sum(int(n) for p in self.procs for n in _DROPPED.findall(p.log()))

    def stop(self) -> int:
        """SIGTERM the agent; return the frames it says it produced."""
        assert self.proc is not None
        code = self.proc.stop()
        match = _STOPPED.search(self.proc.log())
        assert code == 0 and match, f"{self.id}: exit {code}: {self.proc.log()[-2000:]!r}"
        self.runs.append(int(match[1]))
        return self.runs[-1]

    def kill(self) -> None:
        """SIGKILL the agent: the robot's power is cut."""
        assert self.proc is not None
        self.proc.kill()

    def spooled(self) -> dict[str, int]:
        """Per boot, the highest seq its spool holds (read with the agent stopped)."""
        with Spool(self.spool_dir) as spool:
            return spool.last_seqs()


def write_frames(folder: Path, n: int = 8) -> None:
    """Write ``n`` 320 x 240 frames of a green field with a red ball that moves."""
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        frame = np.zeros((240, 320, 3), np.uint8)
        frame[:] = (40, 140, 40)
        cv2.circle(frame, (60 + 25 * i, 120), 12, (0, 0, 230), -1)
        cv2.imwrite(str(folder / f"{i:03d}.png"), frame)


class TelemetryWatch:
    """Every robot's telemetry, as heard by a client session of this process.

    Args:
        endpoint: The router's endpoint.
    """

    def __init__(self, endpoint: str) -> None:
        self._lock = threading.Lock()
        #: The last Telemetry per (robot, boot).
        self.last: dict[tuple[str, str], Telemetry] = {}
        self._session = zenoh.open(zconf("client", connect=[endpoint]))
        self._sub = self._session.declare_subscriber(KEYS.all_telemetry(), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        message = decode(sample.payload.to_bytes(), Telemetry)
        with self._lock:
            self.last[(message.robot, message.boot)] = message

    def of(self, robot: str) -> list[Telemetry]:
        """The last telemetry of each boot of ``robot`` heard so far."""
        with self._lock:
            return [t for (r, _), t in self.last.items() if r == robot]

    def frames(self, robot: str, boot: str) -> int | None:
        """The frames the last telemetry of a boot reported, None if none was heard."""
        with self._lock:
            telemetry = self.last.get((robot, boot))
        return None if telemetry is None else telemetry.frames

    def close(self) -> None:
        """Undeclare and close the session."""
        self._sub.undeclare()
        self._session.close()


def _read(db: Path, sql: str, args: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if not db.exists():
        return []
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=10.0)
    try:
        return conn.execute(sql, args).fetchall()
    except sqlite3.OperationalError as err:
        if "no such table" in str(err):
            return []  # the trainer is creating its schema
        raise
    finally:
        conn.close()


def sample_count(db: Path, robot: str | None = None) -> int:
    """Samples in a trainer's store (of one robot, or of all)."""
    if robot is None:
        rows = _read(db, "SELECT COUNT(*) FROM samples")
    else:
        rows = _read(db, "SELECT COUNT(*) FROM samples WHERE robot = ?", (robot,))
    return rows[0][0] if rows else 0


def stored_seqs(db: Path, robot: str) -> dict[str, list[int]]:
    """Per boot of ``robot``, the seqs its store holds, in order."""
    seqs: dict[str, list[int]] = {}
    for boot, seq in _read(
        db, "SELECT boot, seq FROM samples WHERE robot = ? ORDER BY boot, seq", (robot,)
    ):
        seqs.setdefault(boot, []).append(seq)
    return seqs


def boots(db: Path, robot: str) -> list[str]:
    """The boots of ``robot`` the store has seen, in the order it first saw them."""
    sql = "SELECT boot FROM boots WHERE robot = ? ORDER BY first_seen_s"
    return [boot for (boot,) in _read(db, sql, (robot,))]


def duplicates(db: Path) -> int:
    """Records the trainer received again after storing them (resends), over all robots."""
    rows = _read(db, "SELECT SUM(duplicates) FROM robots")
    return (rows[0][0] or 0) if rows else 0


def lost_counts(db: Path, robot: str) -> dict[str, int]:
    """Per boot, the seqs the trainer counted lost (dropped by the robot's full spool)."""
    return dict(_read(db, "SELECT boot, lost FROM boots WHERE robot = ?", (robot,)))


def caught_up(db: Path, robot: str, produced: int | None = None, slack: int = 60) -> bool:
    """Whether the robot's newest boot is stored without a gap, to within ``slack`` of live.

    A robot that has resent everything its outage held is caught up: the store's ack is its
    newest seq stored (no gap above it), and only the live stream's last moments are not
    yet there.

    Args:
        db: The trainer's store.
        robot: Robot id.
        produced: Seqs the robot says its newest boot produced (its telemetry's
            ``frames``); ``None``: the newest seq stored stands for it.
        slack: Seqs the ack may lag behind.
    """
    newest = boots(db, robot)
    if not newest:
        return False
    rows = _read(
        db,
        "SELECT acked_seq, (SELECT MAX(seq) FROM samples WHERE robot = ? AND boot = ?) "
        "FROM boots WHERE robot = ? AND boot = ?",
        (robot, newest[-1], robot, newest[-1]),
    )
    acked, last = rows[0]
    if last is None or acked != last:
        return False  # nothing stored yet, or a gap the robot has not resent yet
    return produced is None or acked >= produced - 1 - slack


def wait_first_stored(count: Callable[[], int], before: int, timeout_s: float) -> float | None:
    """Wait until ``count()`` exceeds ``before``; return that moment, None on timeout."""
    if wait_for(lambda: count() > before, timeout_s, every_s=0.02):
        return time.monotonic()
    return None


def wait_settled(count: Callable[[], int], quiet_s: float, timeout_s: float) -> int:
    """Wait until ``count()`` has not changed for ``quiet_s``; return it."""
    deadline = time.monotonic() + timeout_s
    last, since = count(), time.monotonic()
    while time.monotonic() < deadline:
        time.sleep(0.1)
        now = count()
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return now
    raise AssertionError(f"store still growing after {timeout_s} s ({last} samples)")


@dataclass(frozen=True)
class Account:
    """What one boot produced against what the trainer stored of it.

    Attributes:
        boot: The boot id.
        produced: Seqs the robot produced (0 .. produced - 1).
        stored: Distinct seqs stored (the store's key makes each row unique).
        lost: Seqs the trainer counted lost (the robot's spool dropped them).
        missing: Seqs below ``produced`` neither stored nor counted lost.
        extra: Seqs stored at or above ``produced`` (never produced).
    """

    boot: str
    produced: int
    stored: int
    lost: int
    missing: int
    extra: int

    @property
    def exact(self) -> bool:
        """Every produced seq stored once or counted lost, and nothing else stored."""
        return self.missing == 0 and self.extra == 0 and self.stored + self.lost == self.produced


def account(db: Path, robot: str, produced: Mapping[str, int]) -> list[Account]:
    """Account for every boot of ``produced`` (boot -> seqs produced) in the store."""
    seqs = stored_seqs(db, robot)
    lost = lost_counts(db, robot)
    rows = []
    for boot, n in produced.items():
        held = set(seqs.get(boot, ()))
        below = {s for s in held if s < n}
        missing = n - len(below) - lost.get(boot, 0)
        rows.append(Account(boot, n, len(held), lost.get(boot, 0), missing, len(held - below)))
    return rows


class StreamRobot:
    """A robot without camera or MCU: this process's :class:`Stream`, fed by a thread.

    It produces ``ObsAction`` records of boot ``b1`` at a set rate and, every 0.1 s, the
    telemetry fields of the spool that the agent reports (``spool_first_seq`` among them).

    Args:
        folder: Its spool and models folder.
        robot: Robot id.
        endpoint: The Zenoh endpoint it connects to.
        **spool: :class:`SpoolConfig` fields (``segment_records``, ``max_bytes`` too).
    """

    boot = "b1"

    def __init__(self, folder: Path, robot: str, endpoint: str, **spool: Any) -> None:
        self.robot = robot
        cfg = SpoolConfig(
            dir=str(folder / "spool"), **{"resend_after_s": 0.5, "resend_max_hz": 3000, **spool}
        )
        models = ModelStore(folder / "models", robot=robot, public_key=generate_keypair()[1])
        self.spool = Spool(
            cfg.dir, segment_records=cfg.segment_records, max_bytes=cfg.max_bytes
        ).open()
        self.stream = Stream(
            robot=robot,
            zenoh_cfg=ZenohConfig(connect=(endpoint,), retry_s=0.2),
            spool_cfg=cfg,
            spool=self.spool,
            models=ModelManager(models.open()),
        ).start()
        self.seq = 0
        self._rate_hz = 0.0
        self._start = (0.0, 0)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def produce(self, count: int) -> None:
        """Submit ``count`` records now."""
        for _ in range(count):
            self.stream.submit_obs(self.boot, self.seq, encode(obs(self.seq, robot=self.robot)))
            self.seq += 1

    def _telemetry(self) -> None:
        stats = self.stream.spool_stats
        telemetry = make_telemetry(
            robot=self.robot,
            boot=self.boot,
            t_s=time.monotonic(),
            frames=self.seq,
            link_ok=True,
            stop_reason=None,
            spool_records=stats.records,
            spool_dropped_segments=stats.dropped_segments,
            rejected_messages=0,
            spool_first_seq=self.stream.spool_first_seq,
        )
        self.stream.submit_telemetry(encode(telemetry))

    def run(self, rate_hz: float) -> None:
        """Produce at ``rate_hz`` (in batches every 10 ms) until :meth:`pause`.

        A thread of its own produces, and goes on sending telemetry after the pause, as
        the agent does while it runs.
        """
        self._rate_hz = rate_hz
        self._start = (time.monotonic(), self.seq)
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, daemon=True)
            self._thread.start()

    def _run(self) -> None:
        next_telemetry_s = time.monotonic()
        while not self._stop.wait(0.01):
            now = time.monotonic()
            if self._rate_hz:
                start_s, start_seq = self._start
                self.produce(start_seq + int((now - start_s) * self._rate_hz) - self.seq)
            if now >= next_telemetry_s:
                self._telemetry()
                next_telemetry_s = now + 0.1

    def pause(self) -> None:
        """Stop producing (the stream keeps sending, resending and reporting)."""
        self._rate_hz = 0.0
        time.sleep(0.05)  # the thread's last batch

    def drained(self) -> bool:
        """Whether every record produced is acked (the spool holds none)."""
        return self.stream.spool_stats.records == 0

    def close(self) -> None:
        """Stop the thread, close the stream and the spool."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.stream.close()
        self.spool.close()


class InProcessTrainer:
    """The trainer's :class:`Ingest` in this process (no CLI start-up: quick tests).

    Args:
        db: Its store.
        endpoint: The router's endpoint.
    """

    def __init__(self, db: Path, endpoint: str) -> None:
        self.db = db
        self._session = zenoh.open(zconf("client", connect=[endpoint]))
        self.ingest = Ingest(
            self._session, db, keys=KEYS, config=IngestConfig(ack_repeat_s=0.2)
        ).start()

    def count(self, robot: str | None = None) -> int:
        """Samples in its store, of one robot or all."""
        return sample_count(self.db, robot)

    def close(self) -> None:
        """Stop the ingest and close the session."""
        self.ingest.stop()
        self._session.close()
