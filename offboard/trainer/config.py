"""The trainer daemon's configuration: one TOML file (deploy/trainer.toml).

Tables: ``[store]``, ``[snapshots]`` (the robots' camera snapshots), ``[keys]``,
``[bundles]``, ``[zenoh]`` (a :class:`~cvarl.shared.zenoh_config.ZenohConfig`, client of
the router by default),
``[ingest]``, ``[episodes]``, ``[refit]``, ``[training]`` (with
``[training.state_dims_max]``), ``[executor]`` and ``[tasks]`` (robot id -> ``shoot`` or
``pass``: the robots the trainer learns for; others are stored only). Every key has a
default; unknown keys are rejected by their dotted name.

Example:
    cvarl trainer --config /etc/cvarl/trainer.toml
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from cvarl.offboard.trainer.executor import ExecutorConfig
from cvarl.offboard.trainer.ingest import IngestConfig
from cvarl.offboard.trainer.learning import TrainSettings
from cvarl.offboard.trainer.snapshots import SnapshotsConfig
from cvarl.offboard.trainer.store import EpisodeRules
from cvarl.shared.config import load_toml
from cvarl.shared.errors import ConfigError
from cvarl.shared.keys import check_chunk
from cvarl.shared.zenoh_config import ZenohConfig

__all__ = [
    "DEFAULT_CONFIG_PATH",
    "GATES",
    "BundlesConfig",
    "EpisodesConfig",
    "KeysConfig",
    "RefitConfig",
    "StoreConfig",
    "TrainerConfig",
    "load_trainer_config",
]

DEFAULT_CONFIG_PATH = "/etc/cvarl/trainer.toml"
#: Push gates: ``no_worse`` pushes a new version when its evaluation is at least the active
#: one's (less ``gate_margin``); ``always`` pushes every version; ``never`` only registers.
GATES = ("no_worse", "always", "never")
_TASKS = ("shoot", "pass")


@dataclass(frozen=True, kw_only=True)
class StoreConfig:
    """Attributes: path: The SQLite file."""

    path: str = "/var/lib/cvarl/trainer/trainer.db"


@dataclass(frozen=True, kw_only=True)
class KeysConfig:
    """Attributes: private_key: The Ed25519 signing key (``cvarl keys init DIR``)."""

    private_key: str = "/etc/cvarl/keys/trainer.key"


@dataclass(frozen=True, kw_only=True)
class BundlesConfig:
    """Attributes: dir: Folder of the signed bundles, named by sha256."""

    dir: str = "/var/lib/cvarl/trainer/bundles"


@dataclass(frozen=True, kw_only=True)
class EpisodesConfig:
    """Where a robot's stream is cut into episodes.

    Attributes:
        terminal_events: Events that end an episode at their sample.
        max_gap_s: A longer pause between two samples starts a new episode.
    """

    terminal_events: tuple[str, ...] = ("goal", "pass", "out", "timeout")
    max_gap_s: float = 1.0

    def __post_init__(self) -> None:
        if self.max_gap_s <= 0:
            raise ConfigError(f"episodes.max_gap_s: expected > 0, got {self.max_gap_s}")

    def rules(self) -> EpisodeRules:
        """Return the store's episode rules."""
        return EpisodeRules(
            terminal_events=frozenset(self.terminal_events), max_gap_s=self.max_gap_s
        )


@dataclass(frozen=True, kw_only=True)
class RefitConfig:
    """When a robot's models are refitted and what happens to the result.

    Attributes:
        min_samples: Samples a robot needs before its first fit.
        min_new_samples: New samples since its last fit that trigger the next one.
        check_interval_s: How often the daemon looks for robots to refit.
        modes: Sample modes used (exploring and greedy steps; never failsafe or stop).
        gate: When a new version is pushed (:data:`GATES`).
        gate_margin: Slack of the ``no_worse`` gate, in success rate.
        reply_timeout_s: How long a push, rollback or status waits for the robot.
    """

    min_samples: int = 6000
    min_new_samples: int = 6000
    check_interval_s: float = 5.0
    modes: tuple[str, ...] = ("explore", "greedy")
    gate: str = "no_worse"
    gate_margin: float = 0.0
    reply_timeout_s: float = 10.0

    def __post_init__(self) -> None:
        for key in ("min_samples", "min_new_samples"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"refit.{key}: expected an int >= 1, got {value!r}")
        if self.gate not in GATES:
            raise ConfigError(f"refit.gate: expected one of {GATES}, got {self.gate!r}")
        if self.check_interval_s <= 0 or self.reply_timeout_s <= 0:
            raise ConfigError("refit.check_interval_s, refit.reply_timeout_s: expected > 0")

    def samples_needed(self, tried_at: int | None) -> int:
        """Return the sample count at which a robot's next refit starts.

        Args:
            tried_at: Its sample count when its last refit started, ``None`` if never.
        """
        return self.min_samples if tried_at is None else tried_at + self.min_new_samples


@dataclass(frozen=True, kw_only=True)
class TrainerConfig:
    """Everything ``cvarl trainer`` and the ``cvarl model`` commands need.

    Attributes:
        tasks: Robot id -> task (``shoot`` or ``pass``) of the robots it learns for.
        status_interval_s: Seconds between two status lines in the log (robots seen,
            samples stored since the last line, refits running and queued, refusals).
    """

    store: StoreConfig = field(default_factory=StoreConfig)
    snapshots: SnapshotsConfig = field(default_factory=SnapshotsConfig)
    keys: KeysConfig = field(default_factory=KeysConfig)
    bundles: BundlesConfig = field(default_factory=BundlesConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    ingest: IngestConfig = field(default_factory=IngestConfig)
    episodes: EpisodesConfig = field(default_factory=EpisodesConfig)
    refit: RefitConfig = field(default_factory=RefitConfig)
    training: TrainSettings = field(default_factory=TrainSettings)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    tasks: Mapping[str, str] = field(default_factory=dict)
    status_interval_s: float = 30.0

    def __post_init__(self) -> None:
        if self.status_interval_s <= 0:
            raise ConfigError(f"status_interval_s: expected > 0, got {self.status_interval_s}")
        if not isinstance(self.tasks, Mapping):
            raise ConfigError(f"tasks: expected a table robot = task, got {self.tasks!r}")
        for robot, task in self.tasks.items():
            try:
                check_chunk(robot, "tasks: robot id")
            except ValueError as err:
                raise ConfigError(str(err)) from err
            if task not in _TASKS:
                raise ConfigError(f"tasks.{robot}: expected one of {_TASKS}, got {task!r}")
        object.__setattr__(self, "tasks", dict(self.tasks))


def load_trainer_config(path: str | Path) -> TrainerConfig:
    """Load the trainer's TOML config.

    Raises:
        ConfigError: If the file is missing, not TOML, or holds an unknown or invalid key.
    """
    if not Path(path).exists():
        raise ConfigError(
            f"trainer config {path}: no such file; name the trainer's with --config ('cvarl "
            "demo' prints its own at its start), or write one from deploy/trainer.toml"
        )
    try:
        return load_toml(path, TrainerConfig)
    except ConfigError:
        raise
    except ValueError as err:
        raise ConfigError(f"{path}: {err}") from err
