"""Trainer ingest under load: N simulated robots at 30 Hz into one trainer, over loopback.

Starts ``cvarl router`` and ``cvarl trainer`` as subprocesses (the real daemon, no robot to
learn for), and in this process N robots publishing one ObsAction each per 1/30 s on their
own keys through one Zenoh session, as the onboard stream does (BLOCK congestion control),
each listening to its acks and resending from its last ack after a 2 s ack timeout, marked
as resends. After ``--seconds`` the robots stop; the trainer gets until every robot's last
seq is acked. Reported per N:

- samples/s stored (rows in the trainer's SQLite over the run);
- loss: samples produced but not stored (must be 0);
- ack lag p50/p99: from publishing seq s to receiving an ack >= s;
- duplicates on the wire: resent records over records produced;
- trainer CPU (share of one core) and RSS, sampled once a second: median and last.

Example:
    python bench/trainer_ingest.py --robots 2 20 100 --seconds 60 --json
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from cvarl.offboard.trainer.keyfiles import init_keys
from cvarl.shared.keys import Keys
from cvarl.shared.messages import Ack, ObjectFeatures, ObsAction, decode, encode, mark_resend

KEYS = Keys()
HZ = 30.0
ACK_TIMEOUT_S = 2.0


def free_port() -> int:
    """Return a free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def client_config(endpoint: str) -> zenoh.Config:
    """A client session of the router, scouting off."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class Robot:
    """One simulated robot's stream: publish, track acks, resend after the ack timeout."""

    def __init__(self, session: zenoh.Session, name: str) -> None:
        self.name = name
        self.boot = f"bench{name}"
        self.pub = session.declare_publisher(
            KEYS.obs(name), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.sub = session.declare_subscriber(KEYS.ack(name), self._on_ack)
        self.sent_s: list[float] = []
        self.payloads: list[bytes] = []
        self.acked = -1
        self.lags_s: list[float] = []
        self.resent = 0
        self._last_progress_s = time.monotonic()
        self._lock = threading.Lock()

    def _on_ack(self, sample: zenoh.Sample) -> None:
        ack = decode(sample.payload.to_bytes(), Ack)
        now = time.monotonic()
        with self._lock:
            if ack.boot != self.boot or ack.seq <= self.acked:
                return
            for seq in range(self.acked + 1, ack.seq + 1):
                self.lags_s.append(now - self.sent_s[seq])
            self.acked = ack.seq
            self._last_progress_s = now

    def publish(self) -> None:
        """Publish the next record."""
        seq = len(self.payloads)
        message = ObsAction(
            robot=self.name,
            boot=self.boot,
            seq=seq,
            t_s=seq / HZ,
            action=seq // 10 % 7,
            u=(1.0, 0.0),
            mode="explore",
            objects={
                "ball": ObjectFeatures(kind="ball", y=(320.0 + seq % 50, 240.0)),
                "goal": ObjectFeatures(kind="goal", y=None),
            },
        )
        payload = encode(message)
        with self._lock:
            self.payloads.append(payload)
            self.sent_s.append(time.monotonic())
        self.pub.put(payload)

    def maybe_resend(self, now_s: float) -> None:
        """Resend every unacked record, marked, when the ack has stalled for the timeout."""
        with self._lock:
            stalled = now_s - self._last_progress_s >= ACK_TIMEOUT_S
            pending = list(range(self.acked + 1, len(self.payloads)))
            if not stalled or not pending:
                return
            self._last_progress_s = now_s
        for seq in pending:
            self.pub.put(mark_resend(self.payloads[seq]))
            self.resent += 1


def open_session(endpoint: str, timeout_s: float = 60.0) -> zenoh.Session:
    """Open a client session, retrying while the router starts."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(client_config(endpoint))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def proc_sample(pid: int, clock_ticks: float) -> tuple[float, float]:
    """Return (CPU seconds, RSS MiB) of a process from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu_s = (int(fields[11]) + int(fields[12])) / clock_ticks
    rss_pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    return cpu_s, rss_pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def run_one(n_robots: int, seconds: float, folder: Path, cli: list[str]) -> dict[str, float]:
    """Measure one fleet size; return its figures."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    db = folder / f"trainer{n_robots}.db"
    keys = folder / "keys"
    if not (keys / "trainer.key").exists():
        init_keys(keys)
    config = folder / f"trainer{n_robots}.toml"
    config.write_text(
        f'[store]\npath = "{db}"\n[keys]\nprivate_key = "{keys / "trainer.key"}"\n'
        f'[bundles]\ndir = "{folder / "bundles"}"\n[zenoh]\nconnect = ["{endpoint}"]\n',
        encoding="utf-8",
    )
    log = open(folder / f"bench{n_robots}.log", "wb")  # noqa: SIM115 - closed below
    router = subprocess.Popen([*cli, "router", "--listen", endpoint], stdout=log, stderr=log)
    trainer = subprocess.Popen([*cli, "trainer", "--config", str(config)], stdout=log, stderr=log)
    ticks = os.sysconf("SC_CLK_TCK")
    samples: list[tuple[float, float, float]] = []
    try:
        with open_session(endpoint) as session:
            alive = session.liveliness()
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                if list(alive.get(KEYS.trainer_alive(), timeout=1.0)):
                    break
                time.sleep(0.2)
            robots = [Robot(session, f"b{i:03d}") for i in range(n_robots)]
            time.sleep(1.0)
            start = time.monotonic()
            next_tick = start
            next_sample = start
            while time.monotonic() - start < seconds:
                for robot in robots:
                    robot.publish()
                now = time.monotonic()
                for robot in robots:
                    robot.maybe_resend(now)
                if now >= next_sample:
                    samples.append((now, *proc_sample(trainer.pid, ticks)))
                    next_sample += 1.0
                next_tick += 1.0 / HZ
                time.sleep(max(next_tick - time.monotonic(), 0.0))
            produced_s = time.monotonic() - start
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                now = time.monotonic()
                if all(r.acked == len(r.payloads) - 1 for r in robots):
                    break
                for robot in robots:
                    robot.maybe_resend(now)
                time.sleep(0.1)
            produced = sum(len(r.payloads) for r in robots)
            resent = sum(r.resent for r in robots)
            lags = np.concatenate([np.asarray(r.lags_s) for r in robots]) * 1000
    finally:
        trainer.terminate()
        trainer.wait(60)
        router.terminate()
        router.wait(30)
        log.close()
    with sqlite3.connect(db) as conn:
        stored = conn.execute("SELECT COUNT(*) FROM samples").fetchone()[0]
    cpu = np.diff([s[1] for s in samples]) / np.diff([s[0] for s in samples])
    warm = max(len(samples) // 4, 1)
    rss = [s[2] for s in samples]
    return {
        "robots": n_robots,
        "produced": produced,
        "stored": stored,
        "loss": produced - stored,
        "stored_per_s": stored / produced_s,
        "ack_lag_ms_p50": float(np.percentile(lags, 50)) if len(lags) else float("nan"),
        "ack_lag_ms_p99": float(np.percentile(lags, 99)) if len(lags) else float("nan"),
        "duplicates_on_wire": resent / max(produced, 1),
        "trainer_cpu_median": float(np.median(cpu[warm:])) if len(cpu) > warm else float("nan"),
        "trainer_rss_mib_after_warmup": float(rss[warm]),
        "trainer_rss_mib_last": float(rss[-1]),
    }


def main() -> int:
    """Run the benchmark and print its table (and a JSON line with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[2, 20, 100])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--workdir", type=Path, help="keep the databases and logs here")
    args = parser.parse_args()
    cli = [sys.executable, "-m", "cvarl.shared.cli", "--log-level", "warning"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.workdir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for n in args.robots:
            rows.append(run_one(n, args.seconds, folder, cli))
            print(f"{n} robots done", file=sys.stderr)
    header = (
        f"{'robots':>6} {'stored/s':>9} {'loss':>5} {'ack p50 ms':>10} {'ack p99 ms':>10} "
        f"{'dup/wire':>8} {'cpu':>5} {'rss MiB warm/last':>17}"
    )
    print(f"trainer ingest, {args.seconds:.0f} s at {HZ:.0f} Hz per robot, loopback")
    print(header)
    for r in rows:
        print(
            f"{r['robots']:>6} {r['stored_per_s']:>9.0f} {r['loss']:>5} "
            f"{r['ack_lag_ms_p50']:>10.1f} {r['ack_lag_ms_p99']:>10.1f} "
            f"{r['duplicates_on_wire']:>8.3f} {r['trainer_cpu_median']:>5.2f} "
            f"{r['trainer_rss_mib_after_warmup']:>8.0f}/{r['trainer_rss_mib_last']:.0f}"
        )
    if args.json:
        print(json.dumps({"trainer_ingest": rows}))
    return 0 if all(r["loss"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
