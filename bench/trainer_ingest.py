"""Trainer ingest under load: N simulated robots at 30 Hz into one trainer, over loopback.

Starts ``cvarl router`` and ``cvarl trainer`` as subprocesses (the real daemon, no robot to
learn for), and N robots publishing one ObsAction each per 1/30 s on their own keys
(``bench/_sim_robots.py``), spread over ``--publishers`` processes so that no one Python
process publishing for everyone is what is measured. ``--agents K`` makes K of the N real
``cvarl onboard`` agents (each with ``cvarl firmware emulate`` on a pty and a folder of
rendered frames as its camera). After ``--seconds`` the robots stop; the trainer gets until
every simulated robot's last seq is acked (``drain_s``). Reported per N:

- samples/s stored (rows of the simulated robots in the trainer's SQLite over the run);
- loss: samples the simulated robots produced but the trainer did not store (must be 0);
- ack lag p50/p99: from publishing seq s to receiving an ack >= s;
- duplicates on the wire: resent records over records produced;
- send-loop lateness p50/p99: how late each 30 Hz tick of the simulated robots started;
- the busiest publisher process's CPU (share of one core) over the run: near 1 it, not the
  trainer, would be what the figures measure;
- trainer CPU (share of one core) and RSS, sampled once a second: median CPU after the
  warm-up (the first quarter of the run, at most 60 s), RSS after the warm-up, the largest
  RSS of the last warm-up-long stretch, and both series;
- with ``--agents``: the real agents' control-loop step time (median of their reports'
  medians, largest p99), deadline misses and steps, from their Telemetry.

Example:
    python bench/trainer_ingest.py --robots 2 20 100 --seconds 60 --publishers 2 --json
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh
from _sim_robots import DRAIN_TIMEOUT_S, HZ, KEYS, FleetResult, open_session, publish_fleet

from cvarl.offboard.trainer.keyfiles import init_keys
from cvarl.shared.messages import Telemetry, decode

PROFILED = Path(__file__).with_name("_profiled.py")
WARMUP_MAX_S = 60.0


def free_port() -> int:
    """Return a free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def proc_sample(pid: int, clock_ticks: float) -> tuple[float, float]:
    """Return (CPU seconds, RSS MiB) of a process from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu_s = (int(fields[11]) + int(fields[12])) / clock_ticks
    rss_pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    return cpu_s, rss_pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def render_frames(folder: Path, count: int) -> None:
    """Render ``count`` camera frames of the simulated field into ``folder``."""
    import cv2

    from cvarl.sim.world import World

    world = World(n_robots=2)
    for i in range(count):
        world.reset(robots=[(0.3 * i, 0.0, 0.0), (3.0, 1.0, 3.0)], ball=(2.0, 0.1 * i, 0.0, 0.0))
        cv2.imwrite(str(folder / f"{i:03d}.png"), world.render(0))


def write_frames(folder: Path, count: int = 8) -> Path:
    """Make the agents' camera folder once, rendered in a child process.

    A child, because pymunk (7.4 here) has segfaulted in ``World.reset`` freeing the old
    space inside this process while Zenoh's threads ran; the child's exit status is not
    trusted, only the frames it wrote.
    """
    if not folder.exists():
        folder.mkdir(parents=True)
        child = multiprocessing.get_context("spawn").Process(
            target=render_frames, args=(folder, count)
        )
        child.start()
        child.join(120)
    if len(list(folder.glob("*.png"))) < count:
        raise RuntimeError(f"{folder}: the frame renderer wrote fewer than {count} frames")
    return folder


def start_agent(
    name: str, endpoint: str, folder: Path, cli: list[str], log: object
) -> list[subprocess.Popen]:
    """Start an MCU emulator on a pty and a real ``cvarl onboard`` agent on it.

    Returns:
        The emulator and agent processes.
    """
    home = folder / name
    home.mkdir(parents=True, exist_ok=True)
    tty = home / "ttyMCU"
    emulator = subprocess.Popen(
        [*cli, "firmware", "emulate", "--link", str(tty)], stdout=log, stderr=log
    )
    deadline = time.monotonic() + 120  # its start-up alone took > 30 s at load 10
    while not tty.exists():
        if time.monotonic() > deadline or emulator.poll() is not None:
            emulator.kill()
            raise RuntimeError(f"{name}: the MCU emulator made no pty at {tty}")
        time.sleep(0.1)
    config = home / "robot.toml"
    config.write_text(
        f'robot = "{name}"\n[camera]\nsource = "{write_frames(folder / "frames")}"\n'
        f'[link]\nport = "{tty}"\n[zenoh]\nconnect = ["{endpoint}"]\n'
        f'[models]\ndir = "{home / "models"}"\n'
        f'trainer_public_key = "{folder / "keys" / "trainer.pub"}"\n'
        f'[spool]\ndir = "{home / "spool"}"\n[agent]\nseed = 1\n',
        encoding="utf-8",
    )
    agent = subprocess.Popen([*cli, "onboard", "--config", str(config)], stdout=log, stderr=log)
    return [emulator, agent]


def stop(processes: list[subprocess.Popen], timeout_s: float = 30.0) -> None:
    """SIGTERM the processes, newest first; SIGKILL any that outlive the timeout."""
    for proc in reversed(processes):
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def wait_router(endpoint: str, router: subprocess.Popen, timeout_s: float = 120.0) -> None:
    """Wait until the router's port takes connections; raise if the router exits."""
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while True:
        if router.poll() is not None:
            raise RuntimeError(f"the router exited with {router.returncode} (see the log)")
        try:
            socket.create_connection((host, int(port)), timeout=1.0).close()
            return
        except OSError as err:
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"the router took no connection within {timeout_s:.0f} s"
                ) from err
            time.sleep(0.2)


def wait_trainer(session: zenoh.Session, timeout_s: float = 180.0) -> None:
    """Wait until the trainer's liveliness token is up."""
    alive = session.liveliness()
    deadline = time.monotonic() + timeout_s
    while not list(alive.get(KEYS.trainer_alive(), timeout=1.0)):
        if time.monotonic() > deadline:
            raise RuntimeError(f"the trainer was not up within {timeout_s:.0f} s")
        time.sleep(0.2)


def start_publishers(
    endpoint: str, names: list[str], seconds: float, count: int
) -> list[tuple[multiprocessing.Process, object]]:
    """Start ``count`` publisher processes, the robots dealt out between them; wait ready."""
    ctx = multiprocessing.get_context("spawn")
    started = []
    for i in range(count):
        parent, child = ctx.Pipe()
        proc = ctx.Process(
            target=publish_fleet,
            args=(endpoint, names[i::count], seconds, child),
            name=f"publisher{i}",
            daemon=True,
        )
        proc.start()
        started.append((proc, parent))
    for proc, conn in started:
        if not conn.poll(120) or conn.recv() != "ready":
            raise RuntimeError(f"{proc.name} did not get ready")
    return started


def note(text: str) -> None:
    """A progress line on stderr."""
    print(f"[trainer_ingest] {text}", file=sys.stderr, flush=True)


def wait_agents(reports: dict[str, list], timeout_s: float) -> None:
    """Wait until every real agent has sent a Telemetry report."""
    deadline = time.monotonic() + timeout_s
    while not all(reports.values()):
        if time.monotonic() > deadline:
            silent = sorted(robot for robot, got in reports.items() if not got)
            raise RuntimeError(f"agents {silent} sent no telemetry within {timeout_s:.0f} s")
        time.sleep(0.2)


def percentile(values: np.ndarray, q: float) -> float:
    """The q-th percentile, NaN for no values."""
    return float(np.percentile(values, q)) if len(values) else math.nan


def keep_telemetry(
    reports: dict[str, list[tuple[float, Telemetry]]],
) -> Callable[[zenoh.Sample], None]:
    """A subscriber callback appending (arrival time, Telemetry) to each listed robot's list."""

    def on_telemetry(sample: zenoh.Sample) -> None:
        robot = KEYS.robot_of(str(sample.key_expr))
        if robot in reports:
            reports[robot].append((time.monotonic(), decode(sample.payload.to_bytes(), Telemetry)))

    return on_telemetry


def summarise_agents(
    reports: dict[str, list[tuple[float, Telemetry]]], start_s: float, end_s: float
) -> dict[str, float]:
    """The real agents' control-loop figures from their Telemetry during the run.

    Steps and deadline misses are counted between each agent's first and last report
    received from ``start_s`` to ``end_s`` (the agent's counters run from its boot).
    """
    within = {
        robot: [t for at, t in got if start_s <= at <= end_s] for robot, got in reports.items()
    }
    spans = [(got[0], got[-1]) for got in within.values() if got]
    every = [t for got in within.values() for t in got]
    if not every:
        return {}
    return {
        "agents": len(spans),
        "agent_reports": len(every),
        "agent_steps": sum(last.frames - first.frames for first, last in spans),
        "agent_missed_deadlines": sum(
            last.missed_deadlines - first.missed_deadlines for first, last in spans
        ),
        "agent_step_ms_median": float(np.median([t.loop_ms_median for t in every])),
        "agent_step_ms_p99_max": float(max(t.loop_ms_p99 for t in every)),
        "agent_loop_hz_median": float(np.median([t.loop_hz for t in every])),
    }


def summarise_trainer(samples: list[tuple[float, float, float]], seconds: float) -> dict:
    """CPU and RSS figures from (time, CPU seconds, RSS MiB) samples, one a second."""
    t = np.asarray([s[0] for s in samples]) - samples[0][0]
    cpu = np.diff([s[1] for s in samples]) / np.diff(t)
    rss = np.asarray([s[2] for s in samples])
    warm_s = min(WARMUP_MAX_S, seconds / 4)
    warm = int(np.searchsorted(t, warm_s))
    tail = rss[t >= t[-1] - warm_s]
    return {
        "warmup_s": warm_s,
        "trainer_cpu_median": float(np.median(cpu[warm:])) if len(cpu) > warm else math.nan,
        "trainer_rss_mib_after_warmup": float(rss[min(warm, len(rss) - 1)]),
        "trainer_rss_mib_last_max": float(tail.max()),
        "trainer_rss_mib_last": float(rss[-1]),
        "trainer_cpu_series": [round(float(c), 3) for c in cpu],
        "trainer_rss_mib_series": [round(float(r), 1) for r in rss],
    }


def run_one(
    n_robots: int,
    seconds: float,
    folder: Path,
    *,
    publishers: int = 1,
    agents: int = 0,
    profile: Path | None = None,
) -> dict:
    """Measure one fleet size; return its figures."""
    cli = [sys.executable, "-m", "cvarl.shared.cli", "--log-level", "warning"]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    db = folder / f"trainer{n_robots}.db"
    for old in folder.glob(f"{db.name}*"):  # a fresh store: stored rows are this run's
        old.unlink()
    keys = folder / "keys"
    if not (keys / "trainer.key").exists():
        init_keys(keys)
    config = folder / f"trainer{n_robots}.toml"
    config.write_text(
        f'[store]\npath = "{db}"\n[keys]\nprivate_key = "{keys / "trainer.key"}"\n'
        f'[bundles]\ndir = "{folder / "bundles"}"\n[zenoh]\nconnect = ["{endpoint}"]\n',
        encoding="utf-8",
    )
    trainer_cli = (
        cli if profile is None else [sys.executable, str(PROFILED), str(profile), *cli[3:]]
    )
    simulated = [f"b{i:03d}" for i in range(n_robots - agents)]
    real = [f"a{i:03d}" for i in range(agents)]
    reports: dict[str, list[tuple[float, Telemetry]]] = {name: [] for name in real}
    began = time.monotonic()
    ticks = os.sysconf("SC_CLK_TCK")
    samples: list[tuple[float, float, float]] = []
    results: list[FleetResult] = []
    log = open(folder / f"bench{n_robots}.log", "wb")  # noqa: SIM115 - closed below
    processes = [subprocess.Popen([*cli, "router", "--listen", endpoint], stdout=log, stderr=log)]
    fleet: list[tuple[multiprocessing.Process, object]] = []
    try:
        processes.append(
            subprocess.Popen(
                [*trainer_cli, "trainer", "--config", str(config)], stdout=log, stderr=log
            )
        )
        trainer = processes[-1]
        wait_router(endpoint, processes[0])
        with open_session(endpoint) as session:
            wait_trainer(session)
            telemetry = session.declare_subscriber(KEYS.all_telemetry(), keep_telemetry(reports))
            note(f"trainer up after {time.monotonic() - began:.1f} s")
            for name in real:
                processes += start_agent(name, endpoint, folder, cli, log)
            fleet = start_publishers(endpoint, simulated, seconds, publishers)
            note(f"{publishers} publisher processes ready")
            wait_agents(reports, timeout_s=60.0)
            time.sleep(1.0)
            start = time.monotonic() + 0.5
            for _, conn in fleet:
                conn.send(start)
            time.sleep(max(start - time.monotonic(), 0.0))
            next_sample = start
            publisher_cpu_s = [proc_sample(proc.pid, ticks)[0] for proc, _ in fleet]
            while time.monotonic() < start + seconds:
                samples.append((time.monotonic(), *proc_sample(trainer.pid, ticks)))
                next_sample += 1.0
                time.sleep(max(next_sample - time.monotonic(), 0.0))
            produced_s = time.monotonic() - start
            publisher_cpu = [
                (proc_sample(proc.pid, ticks)[0] - before) / produced_s
                for (proc, _), before in zip(fleet, publisher_cpu_s, strict=True)
            ]
            note(f"published for {produced_s:.1f} s")
            for proc, conn in fleet:
                if not conn.poll(DRAIN_TIMEOUT_S + 60):
                    raise RuntimeError(f"{proc.name} sent no result")
                results.append(conn.recv())
            telemetry.undeclare()
            drain_s = time.monotonic() - start - produced_s
            note(f"acked after {drain_s:.1f} s")
    finally:
        for proc, _ in fleet:
            proc.join(10)
            if proc.is_alive():
                proc.kill()
        stop(processes)
        log.close()
        note("stopped")
    with sqlite3.connect(db) as conn:
        rows = dict(conn.execute("SELECT robot, COUNT(*) FROM samples GROUP BY robot"))
    stored = sum(rows.get(name, 0) for name in simulated)
    produced = sum(r.produced for r in results)
    lags = np.concatenate([r.lags_ms for r in results])
    lateness = np.concatenate([r.lateness_ms for r in results])
    figures = {
        "robots": n_robots,
        "simulated": len(simulated),
        "publishers": publishers,
        "seconds": seconds,
        "produced": produced,
        "stored": stored,
        "loss": produced - stored,
        "unacked_robots": sum(r.unacked for r in results),
        "drain_s": drain_s,
        "stored_per_s": stored / produced_s,
        "ack_lag_ms_p50": percentile(lags, 50),
        "ack_lag_ms_p99": percentile(lags, 99),
        "duplicates_on_wire": sum(r.resent for r in results) / max(produced, 1),
        "send_lateness_ms_p50": percentile(lateness, 50),
        "send_lateness_ms_p99": percentile(lateness, 99),
        "agent_rows_stored": sum(rows.get(name, 0) for name in real),
        **summarise_agents(reports, start, start + seconds),
        **summarise_trainer(samples, seconds),
        "publisher_cpu_max": max(publisher_cpu),
        "loadavg": Path("/proc/loadavg").read_text().split()[:3],
    }
    return figures


def main() -> int:
    """Run the benchmark and print its table (and a JSON line with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[2, 20, 100])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--publishers", type=int, default=2, help="processes the simulated robots are spread over"
    )
    parser.add_argument("--agents", type=int, default=0, help="real onboard agents among them")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--workdir", type=Path, help="keep the databases and logs here")
    parser.add_argument("--profile", type=Path, help="cProfile the trainer's threads into here")
    parser.add_argument("--quick", action="store_true", help="2 robots for 10 s, 1 publisher")
    args = parser.parse_args()
    if args.quick:
        args.robots, args.seconds, args.publishers = [2], 10.0, 1
    if args.publishers < 1 or args.agents < 0 or args.seconds <= 0:
        parser.error("expected --publishers >= 1, --agents >= 0 and --seconds > 0")
    if any(n - args.agents < args.publishers for n in args.robots):
        parser.error("expected every --robots to leave at least one simulated robot per publisher")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.workdir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for n in args.robots:
            rows.append(
                run_one(
                    n,
                    args.seconds,
                    folder,
                    publishers=args.publishers,
                    agents=args.agents,
                    profile=args.profile,
                )
            )
    print(
        f"trainer ingest, {args.seconds:.0f} s at {HZ:.0f} Hz per robot, loopback, "
        f"{args.publishers} publisher processes"
    )
    print(
        f"{'robots':>6} {'stored/s':>9} {'loss':>5} {'ack p50/p99 ms':>15} "
        f"{'late p50/p99 ms':>16} {'dup/wire':>8} {'cpu':>5} {'rss MiB warm/last':>17}"
    )
    for r in rows:
        print(
            f"{r['robots']:>6} {r['stored_per_s']:>9.0f} {r['loss']:>5} "
            f"{r['ack_lag_ms_p50']:>7.1f}/{r['ack_lag_ms_p99']:<7.1f} "
            f"{r['send_lateness_ms_p50']:>7.1f}/{r['send_lateness_ms_p99']:<8.1f} "
            f"{r['duplicates_on_wire']:>8.3f} {r['trainer_cpu_median']:>5.2f} "
            f"{r['publisher_cpu_max']:>7.2f} "
            f"{r['trainer_rss_mib_after_warmup']:>8.0f}/{r['trainer_rss_mib_last_max']:.0f}"
        )
        if "agents" in r:
            print(
                f"       {r['agents']} real agents: step {r['agent_step_ms_median']:.1f} ms "
                f"median, p99 max {r['agent_step_ms_p99_max']:.1f} ms, "
                f"{r['agent_missed_deadlines']} of {r['agent_steps']} steps over one period"
            )
    if args.json:
        print(json.dumps({"trainer_ingest": rows}))
    return 0 if all(r["loss"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
