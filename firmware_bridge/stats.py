"""The snapshot of the motor link's counters that ``MotorLink.stats()`` returns."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["LinkStats", "drops_text"]


def drops_text(rejected: dict[str, int]) -> str:
    """Spans dropped by reason as text, e.g. ``"crc 2, short 1"``; ``"none"`` for none.

    Args:
        rejected: Count per reason (protocol.FRAME_ERROR_REASONS).
    """
    return ", ".join(f"{reason} {n}" for reason, n in rejected.items() if n) or "none"


@dataclass(frozen=True)
class LinkStats:
    """A snapshot of the link's counters.

    Attributes:
        connected: A session with the MCU is open.
        frames_sent: Frames written (HELLO, DRIVE, HEARTBEAT, STOP).
        drives_sent: DRIVE frames written.
        heartbeats_sent: HEARTBEAT frames written.
        acked: ACKs matched to a frame sent.
        frames_received: Valid frames decoded from the MCU.
        crc_errors: Spans dropped for a bad CRC.
        resyncs: Spans dropped for any reason (the decoder resynchronised).
        rx_rejected: Spans dropped, by reason.
        reconnects: Sessions opened after the first one.
        ack_timeouts: Sessions ended because an ACK did not come.
        drives_superseded: Commands replaced by a newer one before they were sent.
        drives_dropped: Commands given while disconnected and stale when it came back.
        unexpected: Valid frames of a host-to-MCU type received (an echoing line or a
            second host), ignored.
        failed_connects: Connect attempts that ended before a session opened.
        mcu_rx_errors: TELEMETRY frames whose RX_ERRORS flag says the MCU dropped spans
            from the host since its last one.
        rtt_ms_last: Last send-to-ACK time in ms (None before any).
        rtt_ms_median: Median over the last 1000 ACKs.
        rtt_ms_p99: 99th percentile over the last 1000 ACKs.
        telemetry_age_ms: Time since the last TELEMETRY in ms (None before any).
    """

    connected: bool
    frames_sent: int
    drives_sent: int
    heartbeats_sent: int
    acked: int
    frames_received: int
    crc_errors: int
    resyncs: int
    rx_rejected: dict[str, int]
    reconnects: int
    ack_timeouts: int
    drives_superseded: int
    drives_dropped: int
    unexpected: int
    failed_connects: int
    mcu_rx_errors: int
    rtt_ms_last: float | None
    rtt_ms_median: float | None
    rtt_ms_p99: float | None
    telemetry_age_ms: float | None

    def drops_text(self) -> str:
        """The spans dropped by reason, e.g. ``"crc 2, short 1"``, or ``"none"``."""
        return drops_text(self.rx_rejected)
