"""Load: 100 robots at 30 Hz through one router into one trainer for 5 minutes, 20 for 2.

Runs ``bench/trainer_ingest.py`` (``cvarl router``, ``cvarl trainer``, the simulated robots
spread over two publisher processes, and one real ``cvarl onboard`` agent with an MCU
emulator among them) as a subprocess and reads the figures from its ``--json`` line.
``CVARL_LOAD_SECONDS`` sets both runs' length for trying it (the promise's text says it).

The 20-robot run is 2 minutes (:data:`SECONDS`): it is the same code at a fifth of the
rate, and what only a long run shows, RSS growth over minutes, the 100-robot run shows at
five times the records a second. Two minutes still give 72,000 records for its loss count
and ack lag percentiles, and a 30 s warm-up and last stretch for its RSS check.

Both are marked ``alone``: ``make reliability`` runs them after the other tests, one at a
time, since they measure the trainer's throughput and latency and need both cores.

Asserted and recorded per fleet size:

- loss: every record the simulated robots produced is stored (0), every robot's last seq
  acked, and each simulated robot produced its 30 records a second (none fell short);
- ack lag p50/p99, from publishing seq s to the robot holding an ack >= s; p99 must stay
  under :data:`ACK_P99_LIMIT_MS`;
- trainer CPU (median share of one core after the warm-up) and RSS: the largest RSS of the
  last warm-up-long stretch within :data:`RSS_GROWTH_MIB` or :data:`RSS_GROWTH_SHARE` of
  the RSS after the warm-up (the first quarter of the run, at most a minute);
- onboard loop jitter: the simulated robots' 30 Hz send-loop lateness p50/p99, and the real
  agent's control-loop step time and deadline misses (share under :data:`MISS_SHARE`).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from reliability import FULL, record

pytestmark = [pytest.mark.slow, pytest.mark.alone, pytest.mark.zenoh]

BENCH = Path(__file__).resolve().parents[2] / "bench" / "trainer_ingest.py"
#: Each fleet size's run in seconds, unless ``CVARL_LOAD_SECONDS`` sets both.
SECONDS = {
    robots: float(os.environ.get("CVARL_LOAD_SECONDS", default))
    for robots, default in ((20, "120"), (100, "300"))
}
#: Start-up (router, trainer, publishers, agent: 35 s at load 10), drain (at most 120 s)
#: and stop (up to 30 s per process), on a loaded machine.
OVERHEAD_S = 420.0
AGENTS = 1
PUBLISHERS = 2
#: The agents' ack timeout (``spool.resend_after_s``): with p99 under it, robots almost
#: never resend what the trainer already stored. Measured p99 on this 2-core machine, 100
#: robots: 167 ms at load 0.5, 1.0 s in 5 minutes at load 4, 1.1-2.0 s at load 6-9, 14 s
#: and more at load 13+ (the trainer's ingest thread needs about half a core at 3,000
#: records/s and got less); 20 robots: 0.16 s at load 1-4, 0.6-0.95 s at load 9.
ACK_P99_LIMIT_MS = 2000.0
RSS_GROWTH_MIB = 20.0
RSS_GROWTH_SHARE = 0.10
#: Control steps over one frame period, as a share of the agent's steps. Loose: here the
#: agent shares 2 cores with the trainer, the router, the publishers and other tests (on a
#: robot it has its own computer). Measured at 20 robots, 20 s: 2.5 % at load 4, 37 % of two
#: agents' steps at load 9.
MISS_SHARE = 0.2
#: The offered load: records produced over N x 30 Hz x the run (the publishers kept up).
OFFERED_SHARE = 0.98


def run_bench(robots: int, seconds: float, workdir: Path) -> dict:
    """Run the benchmark for one fleet size and return its figures."""
    command = [
        sys.executable,
        str(BENCH),
        "--robots",
        str(robots),
        "--seconds",
        str(seconds),
        "--publishers",
        str(PUBLISHERS),
        "--agents",
        str(AGENTS),
        "--workdir",
        str(workdir),
        "--json",
    ]
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    try:
        out, err = proc.communicate(timeout=seconds + OVERHEAD_S)
    finally:
        with contextlib.suppress(ProcessLookupError):  # whatever of its group is left
            os.killpg(proc.pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.communicate()
    lines = out.decode().strip().splitlines()
    assert lines and lines[-1].startswith("{"), (
        f"bench exited {proc.returncode} without its figures:\n{err.decode()[-3000:]}"
    )
    print(out.decode())
    return json.loads(lines[-1])["trainer_ingest"][0]


@pytest.mark.timeout(max(SECONDS.values()) + OVERHEAD_S + 60)
@pytest.mark.parametrize("robots", [20, 100])
def test_load(robots, tmp_path):
    seconds = SECONDS[robots]
    fig = run_bench(robots, seconds, tmp_path)
    minutes = f"{seconds / 60:g} min"
    promise = f"load: {robots} robots at 30 Hz into one trainer for {minutes}, none lost"
    load = " ".join(fig["loadavg"])

    def put(figure, value, unit="", limit="", ok=True):
        record(promise, figure, value, unit=unit, limit=limit, ok=ok, scale=FULL)

    offered = fig["produced"] / (fig["simulated"] * 30.0 * seconds)
    lost_ok = fig["loss"] == 0 and fig["unacked_robots"] == 0
    put("samples produced / stored", f"{fig['produced']} / {fig['stored']}", ok=lost_ok)
    put("loss", fig["loss"], "samples", "= 0", lost_ok)
    put("samples stored per s", round(fig["stored_per_s"]), "1/s")
    put("offered load kept", round(offered, 3), "", f">= {OFFERED_SHARE}", offered >= OFFERED_SHARE)
    p99_ok = fig["ack_lag_ms_p99"] <= ACK_P99_LIMIT_MS
    put("ack lag p50", round(fig["ack_lag_ms_p50"], 1), "ms")
    put("ack lag p99", round(fig["ack_lag_ms_p99"], 1), "ms", f"<= {ACK_P99_LIMIT_MS:g}", p99_ok)
    put("trainer CPU, median after warm-up", round(fig["trainer_cpu_median"], 2), "cores")
    warm, last = fig["trainer_rss_mib_after_warmup"], fig["trainer_rss_mib_last_max"]
    rss_limit = warm + max(RSS_GROWTH_MIB, RSS_GROWTH_SHARE * warm)
    rss_ok = last <= rss_limit
    put("trainer RSS after warm-up", round(warm, 1), "MiB")
    put(
        "trainer RSS, largest of the last stretch",
        round(last, 1),
        "MiB",
        f"<= {rss_limit:.0f}",
        ok=rss_ok,
    )
    put("sim send-loop lateness p50", round(fig["send_lateness_ms_p50"], 2), "ms")
    put("sim send-loop lateness p99", round(fig["send_lateness_ms_p99"], 2), "ms")
    steps, misses = fig.get("agent_steps", 0), fig.get("agent_missed_deadlines", 0)
    miss_ok = steps > 0 and misses <= MISS_SHARE * steps
    put(
        "real agents: deadline misses / steps",
        f"{misses} / {steps}",
        limit=f"<= {MISS_SHARE:.0%}",
        ok=miss_ok,
    )
    if steps:
        put("real agents: step time median", round(fig["agent_step_ms_median"], 2), "ms")
        put(
            "real agents: step time p99, worst report", round(fig["agent_step_ms_p99_max"], 1), "ms"
        )
    put("load average (1, 5, 15 min) at the end", load)
    assert lost_ok, f"lost {fig['loss']} samples, {fig['unacked_robots']} robots unacked: {fig}"
    assert offered >= OFFERED_SHARE, f"the publishers offered only {offered:.1%} of the load"
    lag = fig["ack_lag_ms_p99"]
    assert p99_ok, f"ack lag p99 {lag:.0f} ms > {ACK_P99_LIMIT_MS:g} ms (load {load})"
    assert rss_ok, f"trainer RSS grew from {warm:.1f} to {last:.1f} MiB after warm-up"
    assert miss_ok, f"real agents missed {misses} of {steps} deadlines (load {load})"
