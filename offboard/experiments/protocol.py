"""Table 2's protocol: which seeds tune the settings and which seeds give the figures.

Every random stream of a Table 2 run is drawn from a range named here, and only here:
the exploration data CVA identifies from, the learner's own random stream, its training
starts, the teacher episodes its forest and its distilled copy are fitted to, and the
evaluation starts. The ``validation`` split's ranges are for choosing settings
(``cvarl experiment table2-tune``, every probe); the ``test`` split's are for the
figures a full run reports. Every range of one split is disjoint from every range of the
other, and the checkpoint a run keeps is chosen on :data:`CHECKPOINT_STARTS`, a
validation range too, so nothing a choice was made on is ever scored as a result.

Run ``k`` of a split (identification ``i``, training seed ``s``,
``k = i * MAX_SEEDS + s``) takes the ``k``-th block of each range: every row of a task
evaluated in run ``k`` is evaluated on the same starts.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

__all__ = [
    "BLOCK",
    "CHECKPOINT_STARTS",
    "MAX_SEEDS",
    "SPLITS",
    "TEST",
    "VALIDATION",
    "RunStreams",
    "Split",
]

#: The most episodes one run draws from any one range (training, teacher, evaluation).
BLOCK = 100_000
#: The most training seeds per identification.
MAX_SEEDS = 10


@dataclass(frozen=True)
class Split:
    """The seed ranges of one side of the protocol.

    Attributes:
        name: ``validation`` or ``test``.
        identification: Seeds of the exploration data each task's objects are identified
            from (one per identification and task).
        learner: Seeds of the learners' own random streams (tile offsets, forest splits,
            exploration, ties).
        training: Start seeds of training episodes (the learner's and the lessons).
        teacher: Start seeds of the teacher episodes the forest is fitted to and of the
            distilled copy's DAgger rounds.
        evaluation: Start seeds the greedy policies are scored on.
    """

    name: str
    identification: range
    learner: range
    training: range
    teacher: range
    evaluation: range

    def ranges(self) -> dict[str, range]:
        """Every named range of the split."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}


VALIDATION = Split(
    "validation",
    identification=range(0, 1_000),
    learner=range(10_000, 11_000),
    training=range(100_000_000, 200_000_000),
    teacher=range(20_000_000, 30_000_000),
    evaluation=range(10_000_000, 20_000_000),
)
TEST = Split(
    "test",
    identification=range(20_000, 21_000),
    learner=range(30_000, 31_000),
    training=range(200_000_000, 300_000_000),
    teacher=range(70_000_000, 80_000_000),
    evaluation=range(60_000_000, 70_000_000),
)
SPLITS = {split.name: split for split in (VALIDATION, TEST)}
#: Starts the learning-curve checkpoints are scored on; the best one is kept (validation).
CHECKPOINT_STARTS = range(50_000_000, 50_000_000 + BLOCK)
#: Identification seeds per identification: one per task.
_TASK_STRIDE = 10


@dataclass(frozen=True)
class RunStreams:
    """The seeds of run ``k`` of a split: what one learner of each row draws.

    Attributes:
        identification: Per task, the exploration data's seed.
        learner: The learner's random stream.
        training: Its training starts (in order).
        teacher: Its teacher episodes' starts (forest, then distillation).
        evaluation: Its evaluation starts.
    """

    identification: dict[str, int]
    learner: int
    training: range
    teacher: range
    evaluation: range

    @classmethod
    def of(
        cls, split: Split, *, identification: int, seed: int, tasks: tuple[str, ...]
    ) -> RunStreams:
        """Return the streams of identification ``identification`` and training seed ``seed``.

        Args:
            split: The protocol's split.
            identification: Index of the identification (0, 1, ...).
            seed: Index of the training seed (0 .. MAX_SEEDS - 1).
            tasks: Every task of the run, in a fixed order.

        Raises:
            ValueError: If the run's block falls outside one of the split's ranges (an
                offset or a count too large for the protocol).
        """
        if not 0 <= seed < MAX_SEEDS:
            raise ValueError(f"training seed #{seed}: expected 0 to {MAX_SEEDS - 1}")
        k = identification * MAX_SEEDS + seed
        ident = {
            task: _pick(split, "identification", identification * _TASK_STRIDE + t)
            for t, task in enumerate(tasks)
        }
        return cls(
            identification=ident,
            learner=_pick(split, "learner", k),
            training=_block(split, "training", k),
            teacher=_block(split, "teacher", k),
            evaluation=_block(split, "evaluation", k),
        )


def _pick(split: Split, name: str, index: int) -> int:
    seeds = split.ranges()[name]
    if not 0 <= index < len(seeds):
        raise ValueError(
            f"{split.name} {name} seed #{index}: outside its {len(seeds)} seeds; use a "
            "smaller --offset or fewer identifications and seeds"
        )
    return seeds[index]


def _block(split: Split, name: str, index: int) -> range:
    first = _pick(split, name, index * BLOCK)
    _pick(split, name, index * BLOCK + BLOCK - 1)
    return range(first, first + BLOCK)
