"""The ``cvarl firmware`` commands: an MCU emulator on a pty, and a ping of a real port.

Examples:
    cvarl firmware emulate --link /tmp/ttyMCU --deadman-ms 250
    cvarl firmware ping --port /dev/serial/by-id/usb-cvarl-mcu --count 20

``ping`` opens a session, which stops the motors (HELLO stops them), counts HEARTBEAT round
trips, prints the frames it dropped by reason and closes with STOP. When no session opens it
says why (nothing received, an MCU of another protocol version, only bad frames, the port
held by another process) and exits 1. The port is opened exclusively, so it fails clearly
while the onboard agent holds the port.

Numeric options are range-checked by argparse (``cvarl.shared.cli_args``, stdlib only): a
value out of range exits 2 naming the option, the range and the value.
"""

from __future__ import annotations

import argparse
import logging
import time

from cvarl.firmware_bridge.emulator import Emulator, EmulatorConfig
from cvarl.firmware_bridge.errors import LinkConfigError
from cvarl.firmware_bridge.link import LinkConfig, MotorLink
from cvarl.firmware_bridge.protocol import FAULT_FLAG_NAMES, STATE_NAMES
from cvarl.firmware_bridge.stats import drops_text
from cvarl.shared.cli_args import float_above, int_in

__all__ = ["register"]

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``firmware emulate`` and ``firmware ping`` to the ``cvarl`` parser.

    Args:
        subparsers: The top-level parser's subparsers.
    """
    group = subparsers.add_parser(
        "firmware",
        help="motor MCU link: emulator and ping",
        description="The serial link to the motor MCU: run an emulator on a pty, or ping a port.",
    )
    commands = group.add_subparsers(dest="firmware_command", metavar="COMMAND", required=True)

    emulate = commands.add_parser(
        "emulate",
        help="run the MCU emulator on a new pty",
        description="Emulate the motor MCU on a new pty until Ctrl-C; print applied commands.",
    )
    emulate.add_argument(
        "--link",
        metavar="PATH",
        help="make a symlink to the pty at PATH (refused if PATH is anything but a symlink "
        "to a pty; removed on exit)",
    )
    emulate.add_argument(
        "--deadman-ms",
        type=int_in(10, 60_000),
        default=EmulatorConfig.deadman_ms,
        help=f"stop the motors after this long without a valid frame "
        f"(default {EmulatorConfig.deadman_ms})",
    )
    emulate.add_argument(
        "--telemetry-interval-ms",
        type=int_in(5, 60_000),
        default=EmulatorConfig.telemetry_interval_ms,
        help=f"time between unsolicited TELEMETRY frames "
        f"(default {EmulatorConfig.telemetry_interval_ms})",
    )
    emulate.add_argument(
        "--battery-mv",
        type=int_in(0, 0xFFFF),
        default=EmulatorConfig.battery_mv,
        help=f"battery voltage reported (default {EmulatorConfig.battery_mv})",
    )
    emulate.add_argument(
        "--low-battery-mv",
        type=int_in(0, 0xFFFF),
        default=EmulatorConfig.low_battery_mv,
        help="LOW_BATTERY below this",
    )
    emulate.add_argument(
        "--protocol-version",
        type=int_in(0, 0xFF),
        default=EmulatorConfig.protocol_version,
        help="emulate an MCU of another protocol version (default: 1, this host's)",
    )
    emulate.add_argument(
        "--duration-s",
        type=float_above(0),
        default=None,
        help="stop after this long (default: never)",
    )
    emulate.set_defaults(handler=run_emulate)

    ping = commands.add_parser(
        "ping",
        help="check the MCU on a serial port",
        description="Open a session with the MCU on PORT and time HEARTBEAT -> ACK round trips.",
    )
    ping.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyACM0")
    ping.add_argument(
        "--baud",
        type=int_in(50, 4_000_000),
        default=LinkConfig.baud,
        help=f"serial speed in bit/s, as the MCU firmware's (default {LinkConfig.baud})",
    )
    ping.add_argument("--count", type=int_in(1, 100_000), default=10, help="round trips to time")
    ping.add_argument(
        "--interval-ms", type=int_in(1, 60_000), default=20, help="time between heartbeats"
    )
    ping.add_argument(
        "--timeout-ms",
        type=int_in(1, 60_000),
        default=2000,
        help="give up after this long; also the wait for the MCU's HELLO_REPLY",
    )
    ping.set_defaults(handler=run_ping)


def run_emulate(args: argparse.Namespace) -> int:
    """Run the emulator until Ctrl-C or ``--duration-s``; print each change of command.

    Returns 2 when the options contradict each other, and 1 without touching anything
    if ``--link`` names something other than a symlink to a pty (a file, a folder, a
    symlink elsewhere) or a folder that is missing: the emulator replaces only its own
    kind of link, and on exit removes only the link it made.
    """
    try:
        config = EmulatorConfig(
            deadman_ms=args.deadman_ms,
            telemetry_interval_ms=args.telemetry_interval_ms,
            battery_mv=args.battery_mv,
            low_battery_mv=args.low_battery_mv,
            protocol_version=args.protocol_version,
        )
    except LinkConfigError as err:
        logger.error("firmware emulate: %s", err)
        return 2
    mcu = Emulator(config, link_path=args.link)
    try:
        mcu.start()
    except (LinkConfigError, OSError) as err:  # a path refused, or the pty will not open
        logger.error("firmware emulate: %s", err)
        return 1
    try:
        where = f" (symlink {args.link})" if args.link else ""
        print(f"emulating the motor MCU on {mcu.device_path}{where}; Ctrl-C stops", flush=True)
        end_s = None if args.duration_s is None else time.monotonic() + args.duration_s
        shown: tuple[int, int, int] | None = None
        while end_s is None or time.monotonic() < end_s:
            wait_s = 1.0 if end_s is None else max(0.0, min(1.0, end_s - time.monotonic()))
            command = mcu.wait_for(lambda c, key=shown: (c.v, c.phi, c.state) != key, wait_s)
            if command is not None:
                shown = (command.v, command.phi, command.state)
                print(
                    f"applied v={command.v:+d} phi={command.phi:+d} "
                    f"({command.state_name}, DRIVE seq {command.seq})",
                    flush=True,
                )
    finally:
        mcu.stop()  # removes the symlink only if it is still the one made above
        stats = mcu.stats()
        print(
            f"received {stats.frames_received} frames, dropped {drops_text(stats.rejected)}, "
            f"unexpected {stats.unexpected}; deadman trips {stats.deadman_trips}, "
            f"TTL expiries {stats.ttl_expiries}",
            flush=True,
        )
    return 0


def run_ping(args: argparse.Namespace) -> int:
    """Connect, time ``--count`` heartbeat round trips, print them; 0 if all came back."""
    try:
        config = LinkConfig(
            port=args.port,
            baud=args.baud,
            heartbeat_interval_ms=args.interval_ms,
            hello_timeout_ms=args.timeout_ms,
        )
    except LinkConfigError as err:
        logger.error("firmware ping: %s", err)
        return 2
    end_s = time.monotonic() + args.timeout_ms / 1000
    with MotorLink(config) as link:
        # The first attempt ends by the HELLO timeout at the latest; allow the thread a margin.
        if not link.wait_connected(args.timeout_ms / 1000 + 2.0, or_failure=True):
            stats = link.stats()
            print(f"no MCU on {args.port}: {link.fault}")
            print(f"frames dropped by reason: {stats.drops_text()}")
            return 1
        info = link.mcu_info()
        if info is not None:
            print(
                f"MCU on {args.port}: firmware {info.fw_major}.{info.fw_minor}, "
                f"deadman {info.deadman_ms} ms"
            )
        while link.stats().acked < args.count and time.monotonic() < end_s:
            time.sleep(args.interval_ms / 1000)
        stats = link.stats()
        telemetry = link.telemetry()
    if stats.rtt_ms_median is not None:
        print(
            f"{stats.acked} heartbeats acked (wanted {args.count}), "
            f"round trip median {stats.rtt_ms_median:.3f} ms, "
            f"p99 {stats.rtt_ms_p99:.3f} ms"
        )
    print(
        f"frames dropped by reason: {stats.drops_text()}; unexpected {stats.unexpected}, "
        f"reconnects {stats.reconnects}, ACK timeouts {stats.ack_timeouts}"
    )
    if telemetry is not None:
        faults = [name for bit, name in FAULT_FLAG_NAMES.items() if telemetry.fault_flags & bit]
        print(
            f"telemetry: v={telemetry.v:+d} phi={telemetry.phi:+d} "
            f"({STATE_NAMES[telemetry.state]}), battery {telemetry.battery_mv} mV, "
            f"faults {', '.join(faults) or 'none'}, uptime {telemetry.uptime_ms / 1000:.1f} s"
        )
    return 0 if stats.acked >= args.count else 1
