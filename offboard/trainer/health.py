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
    "ack_lag",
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


def ack_lag(store: Store, telemetry: Telemetry) -> tuple[int | None, float | None]:
    """Return how far the trainer's ack of the boot is behind the robot's report.

    The report's ``frames`` (steps since boot) makes seq ``frames - 1`` the robot's newest
    step then; the steps behind are those above the boot's contiguous ack. In seconds, on
    one clock of the robot's: the newest step's ``t_s`` less the acked sample's (both
    ObsAction frame times: the monotonic clock on a robot, the simulator's in the simulated
    fleet) when the trainer stored both; else the steps at the robot's measured loop rate
    (``loop_hz``, its monotonic clock), ``None`` when its loop is stopped. Telemetry's
    ``t_s`` is never set against a sample's: the two may be different clocks.

    Returns:
        (steps, seconds); (None, None) when nothing of the boot is acked.
    """
    db = store.db
    key = (telemetry.robot, telemetry.boot)
    row = db.execute("SELECT acked_seq FROM boots WHERE robot = ? AND boot = ?", key).fetchone()
    if row is None or row[0] < 0:
        return None, None
    acked, newest = int(row[0]), telemetry.frames - 1
    steps = max(newest - acked, 0)
    if steps == 0:
        return 0, 0.0
    times = dict(
        db.execute(
            "SELECT seq, t_s FROM samples WHERE robot = ? AND boot = ? AND seq IN (?, ?)",
            (*key, acked, newest),
        ).fetchall()
    )
    if acked in times and newest in times:
        return steps, max(float(times[newest]) - float(times[acked]), 0.0)
    return steps, steps / telemetry.loop_hz if telemetry.loop_hz > 0 else None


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
