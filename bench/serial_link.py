"""Figures of the motor link: DRIVE -> ACK round trip over a pty, and parser throughput.

The round trip is measured by ``MotorLink`` itself (send to ACK, on its I/O thread) against
the MCU emulator on a pty, and, as a peer, by a bare pyserial loop that writes a DRIVE and
blocks until its ACK. A pty does not throttle to a baud rate, so the frames' time on the
wire at 115200 baud 8N1 is printed too. The parser figure is ``FrameDecoder.feed`` over a
stream of DRIVE, ACK and TELEMETRY frames in 4 KiB chunks, per second of the decoding
thread's CPU time (and, less stable on a shared machine, of wall time). Goal: at least
100,000 frames/s.

Example:
    .venv/bin/python bench/serial_link.py --samples 1000 --json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import serial

from cvarl.firmware_bridge.emulator import Emulator
from cvarl.firmware_bridge.link import LinkConfig, MotorLink
from cvarl.firmware_bridge.protocol import (
    Ack,
    Drive,
    FrameDecoder,
    Hello,
    HelloReply,
    Telemetry,
    encode_frame,
)

BAUD = 115200
BITS_PER_BYTE = 10  # 8N1


def percentile(values: list[float], fraction: float) -> float:
    """Return the value at ``fraction`` of the sorted values (nearest rank)."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(fraction * len(ordered)))]


def link_rtt_ms(samples: int, interval_s: float) -> tuple[float, float, int]:
    """MotorLink's own DRIVE -> ACK median and p99 in ms over its last 1000 ACKs, and acks."""
    with Emulator() as mcu, MotorLink(LinkConfig(port=mcu.port_path)) as link:
        if not link.wait_connected(5.0):
            raise SystemExit(f"bench: the link did not connect: {link.fault}")
        for step in range(samples):
            link.drive(1, (step % 3) - 1)
            time.sleep(interval_s)
        stats = link.stats()
        if stats.rtt_ms_median is None or stats.rtt_ms_p99 is None or stats.reconnects:
            raise SystemExit(f"bench: the link lost its session: {stats}")
        return stats.rtt_ms_median, stats.rtt_ms_p99, stats.acked


def raw_rtt_ms(samples: int) -> list[float]:
    """DRIVE -> ACK times in ms of a bare blocking pyserial loop (the peer)."""
    with Emulator() as mcu:
        port = serial.Serial(mcu.port_path, BAUD, timeout=1.0)
        decoder = FrameDecoder()
        port.write(encode_frame(Hello(1), 1))
        while not any(isinstance(f.message, HelloReply) for f in decoder.feed(port.read(1))):
            pass
        rtts = []
        for seq in range(2, samples + 2):
            start = time.perf_counter()
            port.write(encode_frame(Drive(1, 0, 100), seq))
            acked = False
            while not acked:
                data = port.read(max(1, port.in_waiting))
                for frame in decoder.feed(data):
                    acked = acked or (
                        isinstance(frame.message, Ack) and frame.message.acked_seq == seq
                    )
            rtts.append((time.perf_counter() - start) * 1000)
        port.close()
        return rtts


def parser_frames_per_s(frames: int, repeats: int) -> tuple[float, float]:
    """Median decoded frames per CPU second and per wall second of FrameDecoder.

    The CPU-second figure counts only the decoding thread's own CPU time, so it does not
    drop when other processes share the cores; the wall figure does.
    """
    telemetry = Telemetry(
        v=1, phi=0, state=0, fault_flags=0, battery_mv=12000, uptime_ms=1, applied_seq=1
    )
    kinds = (Drive(1, -1, 100), Ack(7, 0), telemetry)
    stream = b"".join(encode_frame(kinds[i % 3], i % 0xFFFF + 1) for i in range(frames))
    cpu_rates, wall_rates = [], []
    for _ in range(repeats):
        decoder = FrameDecoder()
        wall_start, cpu_start = time.perf_counter(), time.thread_time()
        for offset in range(0, len(stream), 4096):
            decoder.feed(stream[offset : offset + 4096])
        cpu_rates.append(decoder.frames / (time.thread_time() - cpu_start))
        wall_rates.append(decoder.frames / (time.perf_counter() - wall_start))
        if decoder.frames != frames:
            raise SystemExit(f"bench: decoded {decoder.frames} of {frames} frames")
    return statistics.median(cpu_rates), statistics.median(wall_rates)


def main() -> None:
    """Measure and print the figures; with --json the last line is one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--samples", type=int, default=1000, help="round trips to time (the link keeps 1000)"
    )
    parser.add_argument("--interval-ms", type=float, default=5.0, help="time between DRIVEs")
    parser.add_argument("--parser-frames", type=int, default=60000)
    parser.add_argument("--json", action="store_true", help="end with one JSON line")
    parser.add_argument("--quick", action="store_true", help="100 round trips, 6,000 frames")
    args = parser.parse_args()
    if args.quick:
        args.samples, args.parser_frames = 100, 6000

    link_median, link_p99, acked = link_rtt_ms(args.samples, args.interval_ms / 1000)
    raw = raw_rtt_ms(args.samples)
    cpu_rate, wall_rate = parser_frames_per_s(args.parser_frames, repeats=5)
    drive_bytes = len(encode_frame(Drive(1, -1, 100), 7))
    ack_bytes = len(encode_frame(Ack(7, 0), 3))
    wire_ms = (drive_bytes + ack_bytes) * BITS_PER_BYTE / BAUD * 1000
    figures = {
        "rtt_ms_median": round(link_median, 4),
        "rtt_ms_p99": round(link_p99, 4),
        "parser_frames_per_s": round(cpu_rate),
        "parser_frames_per_wall_s": round(wall_rate),
        "raw_rtt_ms_median": round(statistics.median(raw), 4),
        "raw_rtt_ms_p99": round(percentile(raw, 0.99), 4),
        "drive_frame_bytes": drive_bytes,
        "drive_wire_ms_115200": round(drive_bytes * BITS_PER_BYTE / BAUD * 1000, 3),
        "drive_ack_wire_ms_115200": round(wire_ms, 3),
        "samples": acked,
    }
    ratio = figures["rtt_ms_median"] / figures["raw_rtt_ms_median"]
    rows = [
        ("DRIVE->ACK over pty, MotorLink, median ms", f"{figures['rtt_ms_median']:.3f}"),
        ("DRIVE->ACK over pty, MotorLink, p99 ms", f"{figures['rtt_ms_p99']:.3f}"),
        ("DRIVE->ACK over pty, bare pyserial, median ms", f"{figures['raw_rtt_ms_median']:.3f}"),
        ("DRIVE->ACK over pty, bare pyserial, p99 ms", f"{figures['raw_rtt_ms_p99']:.3f}"),
        ("MotorLink / bare pyserial, median", f"{ratio:.2f}"),
        ("DRIVE frame on the wire, bytes", f"{drive_bytes}"),
        ("DRIVE on the wire at 115200 8N1, ms", f"{figures['drive_wire_ms_115200']:.3f}"),
        ("DRIVE + ACK on the wire at 115200 8N1, ms", f"{figures['drive_ack_wire_ms_115200']:.3f}"),
        ("parser frames per CPU s (goal >= 100000)", f"{figures['parser_frames_per_s']}"),
        ("parser frames per wall s (shared machine)", f"{figures['parser_frames_per_wall_s']}"),
    ]
    print(f"{'figure':<46}{'value':>12}")
    for name, value in rows:
        print(f"{name:<46}{value:>12}")
    if args.json:
        print(json.dumps(figures))


if __name__ == "__main__":
    main()
