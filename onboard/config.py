"""The onboard agent's configuration: one TOML file per robot (deploy/robots/*.toml).

Tables: ``[camera]``, ``[blobs]`` (with ``[blobs.ball]`` etc.), ``[link]`` (the firmware
bridge's :class:`~cvarl.firmware_bridge.link.LinkConfig`), ``[zenoh]``, ``[models]``,
``[spool]``, ``[agent]`` and ``[snapshot]`` (the operator's view), plus the top-level
``robot`` id. Every key has a default but ``robot``; unknown keys are rejected by their
dotted name.

Example:
    cvarl onboard --config deploy/robots/r1.toml
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cvarl.firmware_bridge.link import LinkConfig
from cvarl.onboard.blobs import BlobsConfig
from cvarl.onboard.snapshot import SnapshotConfig
from cvarl.shared.errors import ConfigError
from cvarl.shared.keys import check_chunk
from cvarl.shared.zenoh_config import ZenohConfig

__all__ = [
    "AgentConfig",
    "CameraConfig",
    "ModelsConfig",
    "OnboardConfig",
    "SnapshotConfig",
    "SpoolConfig",
    "ZenohConfig",
]


@dataclass(frozen=True, kw_only=True)
class CameraConfig:
    """Where frames come from.

    Attributes:
        source: A device index (``"0"``), a video file, a folder of images (sorted by
            name, looped), or ``"sim"``: frames of this robot's camera from the simulated
            fleet, served on ``sim_socket`` (closed loop: the MCU emulator that this
            robot's link drives moves its body).
        width_px: Frame width; frames of another size are resized.
        height_px: Frame height.
        fps: Frame rate asked of the device, and the control rate.
        stall_timeout_ms: No frame for this long sends STOP and marks the camera stalled.
        sim_socket: With ``source = "sim"``: the fleet's Unix socket for this robot.
    """

    source: str = "0"
    width_px: int = 640
    height_px: int = 480
    fps: float = 30.0
    stall_timeout_ms: float = 500.0
    sim_socket: str = ""

    def __post_init__(self) -> None:
        if self.source == "sim" and not self.sim_socket:
            raise ConfigError(
                "camera.sim_socket: needed with source 'sim' (the fleet's socket for this "
                "robot, as 'cvarl sim fleet' prints it)"
            )
        if self.width_px <= 0 or self.height_px <= 0:
            raise ConfigError(
                f"camera.width_px/height_px: expected > 0, got {self.width_px}x{self.height_px}"
            )
        if self.fps <= 0:
            raise ConfigError(f"camera.fps: expected > 0, got {self.fps}")
        if self.stall_timeout_ms <= 0:
            raise ConfigError(f"camera.stall_timeout_ms: expected > 0, got {self.stall_timeout_ms}")


@dataclass(frozen=True, kw_only=True)
class ModelsConfig:
    """Model install and rollback.

    Attributes:
        dir: Folder of installed bundles and the active-version record.
        trainer_public_key: PEM file of the trainer's Ed25519 public key.
        keep: Installed versions kept for rollback.
    """

    dir: str = "/var/lib/cvarl/models"
    trainer_public_key: str = "/etc/cvarl/trainer.pub"
    keep: int = 5

    def __post_init__(self) -> None:
        if self.keep < 2:
            raise ConfigError(f"models.keep: expected >= 2 (rollback needs one), got {self.keep}")


@dataclass(frozen=True, kw_only=True)
class SpoolConfig:
    """The durable spool of ObsAction records and how unacked records are sent again.

    Attributes:
        dir: Spool folder.
        segment_records: Records per segment file.
        max_bytes: Bound on disk use; the oldest segment is dropped past it.
        resend_after_s: The ack timeout: when the trainer's ack has not advanced for this
            long while records are held, one pass resends the held records from the last
            ack on (each marked ``resend``), and the next pass waits as long again.
        resend_max_hz: The most records resent per second, on top of the live stream.
        ack_warn_after_s: Warn, once per outage, when no ack has come for this long while
            records were published (and log when acks resume).
    """

    dir: str = "/var/lib/cvarl/spool"
    segment_records: int = 500
    max_bytes: int = 256 << 20
    resend_after_s: float = 2.0
    resend_max_hz: float = 300.0
    ack_warn_after_s: float = 10.0

    def __post_init__(self) -> None:
        if self.ack_warn_after_s <= 0:
            raise ConfigError(f"spool.ack_warn_after_s: expected > 0, got {self.ack_warn_after_s}")
        if self.segment_records < 1 or self.max_bytes < 1:
            raise ConfigError("spool.segment_records, spool.max_bytes: expected >= 1")
        if self.resend_after_s <= 0:
            raise ConfigError(f"spool.resend_after_s: expected > 0, got {self.resend_after_s}")
        if self.resend_max_hz <= 0:
            raise ConfigError(f"spool.resend_max_hz: expected > 0, got {self.resend_max_hz}")


@dataclass(frozen=True, kw_only=True)
class AgentConfig:
    """The control loop.

    Attributes:
        no_model: What to do without an active model: ``explore`` (random actions held
            for random durations, the paper's data collection) or ``stop``.
        explore_hold_min_s: Shortest hold of an exploring action.
        explore_hold_max_s: Longest hold.
        telemetry_hz: Telemetry rate.
        status_interval_s: Seconds between two status lines in the log (loop rate, camera,
            link, spool backlog, ack lag, model version).
        seed: Seed of the explorer and the tie-breaking; none draws one.
        max_frames: Stop after this many frames (0: run until stopped).
    """

    no_model: str = "explore"
    explore_hold_min_s: float = 0.2
    explore_hold_max_s: float = 1.5
    telemetry_hz: float = 2.0
    status_interval_s: float = 30.0
    seed: int | None = None
    max_frames: int = 0

    def __post_init__(self) -> None:
        if self.no_model not in ("explore", "stop"):
            raise ConfigError(
                f"agent.no_model: expected 'explore' or 'stop', got {self.no_model!r}"
            )
        if not 0 < self.explore_hold_min_s <= self.explore_hold_max_s:
            raise ConfigError(
                "agent.explore_hold_min_s/max_s: expected 0 < min <= max, got "
                f"{self.explore_hold_min_s}, {self.explore_hold_max_s}"
            )
        if self.telemetry_hz <= 0:
            raise ConfigError(f"agent.telemetry_hz: expected > 0, got {self.telemetry_hz}")
        if self.status_interval_s <= 0:
            raise ConfigError(
                f"agent.status_interval_s: expected > 0, got {self.status_interval_s}"
            )
        if self.max_frames < 0:
            raise ConfigError(f"agent.max_frames: expected >= 0, got {self.max_frames}")


@dataclass(frozen=True, kw_only=True)
class OnboardConfig:
    """Everything ``cvarl onboard`` needs.

    Attributes:
        robot: This robot's id (one Zenoh key chunk).
    """

    robot: str
    camera: CameraConfig = field(default_factory=CameraConfig)
    blobs: BlobsConfig = field(default_factory=BlobsConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    models: ModelsConfig = field(default_factory=ModelsConfig)
    spool: SpoolConfig = field(default_factory=SpoolConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    snapshot: SnapshotConfig = field(default_factory=SnapshotConfig)

    def __post_init__(self) -> None:
        try:
            check_chunk(self.robot, "robot")
        except ValueError as err:
            raise ConfigError(str(err)) from err
