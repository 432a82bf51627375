"""What the store keeps for the operator's view: telemetry, refusals and refits.

The tables are the store's schema version 2 (:mod:`cvarl.offboard.trainer.store`):

- ``telemetry``: the last Telemetry payload of each robot, written by the ingest thread in
  one transaction per batch (:func:`record_telemetry`); a robot's telemetry comes about
  twice a second, so a batch holds at most a few;
- ``rejections``: refused payloads per robot and category (docs/WIRE.md §3), written by
  :meth:`~cvarl.offboard.trainer.store.Store.count_rejected`;
- ``refits``: one row per refit the daemon started (:func:`start_refit`), closed with its
  outcome (:func:`end_refit`): ``failed``, ``held`` (registered, kept unpushed by the
  gate), ``pushed`` (installed on the robot) or ``push_failed``; ``running`` until then.

``cvarl fleet status`` (:mod:`cvarl.offboard.trainer.fleet_status`) reads them from another
process while the trainer writes (WAL).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass

from cvarl.offboard.trainer.store import Store
from cvarl.shared.messages import Telemetry, decode

__all__ = [
    "REFIT_OUTCOMES",
    "RefitRow",
    "acked_sample_time",
    "end_refit",
    "last_refits",
    "last_telemetry",
    "note_refit",
    "record_telemetry",
    "rejections_by_category",
    "samples_at_last_refit",
    "start_refit",
]

#: How a refit ended (``running`` while it runs); the ``refits`` table checks the same set.
REFIT_OUTCOMES = ("running", "failed", "held", "pushed", "push_failed")


@dataclass(frozen=True, kw_only=True)
class RefitRow:
    """One refit of a robot.

    Attributes:
        robot: Robot id.
        version: The version it registers (``None`` when it failed before having one).
        samples: The robot's stored samples when it started.
        started_s: Wall time it started.
        finished_s: Wall time it ended, ``None`` while running.
        outcome: One of :data:`REFIT_OUTCOMES`.
        detail: The error, or what the gate or the robot said.
    """

    robot: str
    version: int | None
    samples: int
    started_s: float
    finished_s: float | None
    outcome: str
    detail: str


def record_telemetry(store: Store, payloads: Mapping[str, bytes]) -> None:
    """Keep each robot's last Telemetry payload (already decoded and checked), in one commit."""
    if not payloads:
        return
    now_s = store.clock()
    db = store.db
    db.execute("BEGIN IMMEDIATE")
    try:
        db.executemany(
            "INSERT OR REPLACE INTO telemetry VALUES (?, ?, ?)",
            [(robot, now_s, payload) for robot, payload in payloads.items()],
        )
        db.execute("COMMIT")
    except BaseException:
        db.execute("ROLLBACK")
        raise


def last_telemetry(store: Store) -> dict[str, tuple[float, Telemetry]]:
    """Return per robot its last Telemetry and the wall time it was received."""
    rows = store.db.execute("SELECT robot, received_s, message FROM telemetry")
    return {robot: (received_s, decode(message, Telemetry)) for robot, received_s, message in rows}


def rejections_by_category(store: Store) -> dict[str, Counter[str]]:
    """Return per robot (``?`` for payloads on no robot's key) its refusals by category."""
    found: dict[str, Counter[str]] = {}
    for robot, category, count in store.db.execute("SELECT * FROM rejections ORDER BY robot"):
        found.setdefault(robot, Counter())[category] = count
    return found


def acked_sample_time(store: Store, robot: str, boot: str) -> float | None:
    """Return the robot-clock time (``t_s``) of the boot's acked sample, ``None`` if none."""
    row = store.db.execute(
        "SELECT s.t_s FROM boots b JOIN samples s ON s.robot = b.robot AND s.boot = b.boot "
        "AND s.seq = b.acked_seq WHERE b.robot = ? AND b.boot = ?",
        (robot, boot),
    ).fetchone()
    return None if row is None else float(row[0])


def start_refit(store: Store, robot: str, version: int | None, samples: int) -> int:
    """Record a refit as running; return its id for :func:`end_refit`."""
    cur = store.db.execute(
        "INSERT INTO refits (robot, version, samples, started_s, outcome, detail) "
        "VALUES (?, ?, ?, ?, 'running', '')",
        (robot, version, samples, store.clock()),
    )
    return int(cur.lastrowid or 0)


def note_refit(store: Store, refit_id: int, detail: str) -> None:
    """Record how far a running refit is (its phase and time left), as its detail."""
    store.db.execute(
        "UPDATE refits SET detail = ? WHERE id = ? AND outcome = 'running'",
        (detail[:1000], refit_id),
    )


def end_refit(store: Store, refit_id: int, outcome: str, detail: str = "") -> None:
    """Close a refit with its outcome (:data:`REFIT_OUTCOMES`) and detail (1000 characters).

    Raises:
        ValueError: If ``outcome`` is not one of :data:`REFIT_OUTCOMES` or is ``running``.
    """
    if outcome not in REFIT_OUTCOMES[1:]:
        raise ValueError(f"end_refit: outcome {outcome!r}: expected one of {REFIT_OUTCOMES[1:]}")
    store.db.execute(
        "UPDATE refits SET finished_s = ?, outcome = ?, detail = ? WHERE id = ?",
        (store.clock(), outcome, detail[:1000], refit_id),
    )


def last_refits(store: Store) -> dict[str, RefitRow]:
    """Return each robot's most recent refit."""
    cur = store.db.execute(
        "SELECT robot, version, samples, started_s, finished_s, outcome, detail FROM refits "
        "WHERE id IN (SELECT MAX(id) FROM refits GROUP BY robot)"
    )
    names = [d[0] for d in cur.description]
    return {row[0]: RefitRow(**dict(zip(names, row, strict=True))) for row in cur}


def samples_at_last_refit(store: Store) -> dict[str, int]:
    """Return per robot its sample count when its last refit started.

    A robot refitted before the ``refits`` table existed (a store of schema version 1)
    counts from its newest model's ``training.samples``.
    """
    fitted = {row.robot: int(row.training.get("samples", 0)) for row in store.models()}
    fitted.update({robot: row.samples for robot, row in last_refits(store).items()})
    return fitted
