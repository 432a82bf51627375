"""Table 2's rows: a representation, a recipe, and the settings the protocol chose for it.

A row is what one learner is given: its state representation
(:data:`~cvarl.offboard.experiments.table2_setup.REPRESENTATIONS`) and a recipe:

- ``paper``: the paper's tabular Q on 3-bin states, exploring alone (untuned).
- ``guided``: leaf Q(lambda) over a forest fitted to the teacher's actions (or tiles),
  taking a share of its training decisions from the teacher, learning from lessons it
  drives and from its labels by a large-margin loss.
- ``alone``: Q-learning on tile-coded states with actions held until the state changes and
  Learning from Easy Missions starts: nothing from the teacher at all, the paper's setting.
  In the batched world (the default for this recipe and ``paper``) its returns span
  ``n_step`` decisions; in the pymunk world it is Watkins's Q(lambda). Its ``fitted`` rows
  back the same episodes' transitions up by fitted Q iteration instead.

A tuned row's settings start from its recipe's :func:`start_settings` and take the
values :mod:`~cvarl.offboard.experiments.table2_tune` chose on validation seeds (kept in
``table2_tuned.json`` beside this module). An ablation row takes a tuned row's chosen
settings and changes one thing (:attr:`Row.change`), so it measures that thing alone.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "KNOBS",
    "ROWS",
    "TUNED_FILE",
    "Row",
    "applies",
    "effective",
    "job_fields",
    "load_tuned",
    "row_settings",
    "start_settings",
]

#: The chosen settings of every tuned row, written by ``cvarl experiment table2-tune``.
TUNED_FILE = Path(__file__).with_name("table2_tuned.json")


@dataclass(frozen=True)
class Row:
    """One row of Table 2.

    Attributes:
        name: The row's name in the table.
        rep: Its state representation.
        recipe: ``paper``, ``guided`` or ``alone`` (see the module docstring).
        tuned_as: The tuned row whose chosen settings it uses (itself for a tuned row),
            ``None`` for an untuned one.
        change: What the row changes in those settings (an ablation).
        doc: What the row measures, for the table's notes.
    """

    name: str
    rep: str
    recipe: str
    tuned_as: str | None
    change: dict[str, Any] = field(default_factory=dict)
    doc: str = ""


def _rows(*rows: Row) -> dict[str, Row]:
    return {row.name: row for row in rows}


ROWS = _rows(
    Row("cva_paper", "cva_paper", "paper", None, doc="the paper's learner on CVA states"),
    Row("current_3bin", "current_3bin", "paper", None, doc="the paper's learner, current obs."),
    Row(
        "cva_paper/fitted",
        "cva_paper",
        "paper",
        None,
        {"backup": "fitted"},
        "the paper's states, value iteration on the empirical model",
    ),
    Row(
        "current_3bin/fitted",
        "current_3bin",
        "paper",
        None,
        {"backup": "fitted"},
        "3-bin current obs., value iteration on the empirical model",
    ),
    Row("cva", "cva", "guided", "cva", doc="CVA states, the best learner"),
    Row("current", "current", "guided", "current", doc="current observation, the best learner"),
    Row("window", "window", "guided", "window", doc="the last l raw observations"),
    Row("oracle", "oracle", "guided", "oracle", doc="true state"),
    Row("cva/bc", "cva", "guided", "cva", {"td": False}, "teacher's labels only, no TD"),
    Row("current/bc", "current", "guided", "current", {"td": False}, "teacher's labels only"),
    Row(
        "cva/no-guide",
        "cva",
        "guided",
        "cva",
        {"guide_rate": 0.0, "demo_rate": 0.0},
        "no guided decisions, no lessons (the forest stays)",
    ),
    Row("cva/tiles", "cva", "guided", "cva", {"state_map": "tiles"}, "tile coding, no forest"),
    Row(
        "cva/no-lost-memory",
        "cva",
        "guided",
        "cva",
        {"lost_memory": 0},
        "no lost memory in the forest's input",
    ),
    Row("cva/alone", "cva", "alone", "cva/alone", doc="reward alone, CVA states"),
    Row("current/alone", "current", "alone", "current/alone", doc="reward alone, current obs."),
    Row(
        "cva/fitted",
        "cva",
        "alone",
        "cva/alone",
        {"backup": "fitted"},
        "reward alone, fitted Q iteration on every transition",
    ),
    Row(
        "current/fitted",
        "current",
        "alone",
        "current/alone",
        {"backup": "fitted"},
        "reward alone, fitted Q iteration, current obs.",
    ),
)

#: The settings each recipe's rows tune and the values each may take; the search starts from
#: the recipe's :func:`start_settings` for the task.
KNOBS: dict[str, dict[str, tuple[Any, ...]]] = {
    "guided": {
        "hold_cap_steps": (3, 15),
        "imitation_margin": (0.1, 1.0),
        "lost_memory": (0, 1),
        "forest_directions": (0, 16),
        "l_max": (2, 4),
        "state_map": ("forest", "tiles"),
    },
    "alone": {
        "hold_cap_steps": (3, 15),
        "l_max": (2, 4),
        "n_step": (1, 16),
        "average_rate": (0.0, 0.01),
        "tile_width": (1.0, 2.0),
        "per_object_tilings": (False, True),
    },
}
#: Knobs that only change the rows of these representations.
_KNOB_REPS = {"l_max": ("cva", "window")}

#: Settings every learner row shares (none of them tuned).
_COMMON: dict[str, Any] = {
    "gamma": 0.99,
    "alpha": 0.3,
    "epsilon": 0.1,
    "trace_lambda": 0.8,
    "forest_trees": 30,
    "forest_min_leaf": 5,
    "n_tilings": 12,
    "tile_width": 2.0,
    "td": True,
    "l_max": 2,
}
#: The guided recipe's search start per task: the settings earlier probes on CVA states
#: chose (docs/results/README.md); the search is the same for every row from there.
_GUIDED_START = {
    "shoot": {
        "hold_cap_steps": 3,
        "demo_rate": 0.2,
        "action_gap": 0.5,
        "imitation_margin": 1.0,
        "lost_memory": 1,
    },
    "pass": {
        "hold_cap_steps": 15,
        "demo_rate": 0.0,
        "action_gap": 0.0,
        "imitation_margin": 0.1,
        "lost_memory": 0,
    },
}
_HOLD_CAP = {task: start["hold_cap_steps"] for task, start in _GUIDED_START.items()}


def applies(knob: str, rep: str) -> bool:
    """Whether a knob changes anything for a representation."""
    return rep in _KNOB_REPS.get(knob, (rep,))


def start_settings(recipe: str, task: str) -> dict[str, Any]:
    """Return a recipe's settings for ``task`` before any tuning.

    Raises:
        ValueError: If the recipe or the task is unknown.
    """
    if task not in _GUIDED_START:
        raise ValueError(f"task {task!r}: expected one of {tuple(_GUIDED_START)}")
    if recipe == "paper":
        return {
            "hold_cap_steps": _HOLD_CAP[task],
            "guide_rate": 0.0,
            "demo_rate": 0.0,
            "average_rate": 0.0,
            "n_step": 1,  # eq. 8: one-step Q-learning
            **{k: _COMMON[k] for k in ("gamma", "epsilon")},
        }
    if recipe == "guided":
        return {
            **_COMMON,
            **_GUIDED_START[task],
            "guide_rate": 0.3,
            "average_rate": 0.01,
            "state_map": "forest",
            "forest_directions": 16,
        }
    if recipe == "alone":
        return {
            **_COMMON,
            "hold_cap_steps": _HOLD_CAP[task],
            "guide_rate": 0.0,
            "demo_rate": 0.0,
            "average_rate": 0.01,
            "action_gap": 0.0,
            "imitation_margin": 0.0,
            "lost_memory": 0,
            "state_map": "tiles",
            "forest_directions": 0,
            # The batched world's return length (its learner has no traces) and backup.
            "n_step": 4,
            "backup": "online",
            "per_object_tilings": False,
        }
    raise ValueError(f"recipe {recipe!r}: expected paper, guided or alone")


#: Settings only one state map reads.
_MAP_ONLY = {
    "forest": ("forest_trees", "forest_min_leaf", "forest_directions", "lost_memory"),
    "tiles": ("tile_width", "n_tilings", "per_object_tilings"),
}


def effective(settings: Mapping[str, Any]) -> dict[str, Any]:
    """Return the settings without those the row's state map never reads."""
    unread = {
        key for name, keys in _MAP_ONLY.items() if name != settings.get("state_map") for key in keys
    }
    return {key: value for key, value in settings.items() if key not in unread}


def load_tuned(path: Path = TUNED_FILE) -> dict[str, dict[str, dict[str, Any]]]:
    """Return ``{task: {row: chosen settings}}`` from a tuning run's ``tuned.json``.

    Raises:
        FileNotFoundError: If the file is missing (run ``cvarl experiment table2-tune``).
    """
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no tuned settings; run `cvarl experiment table2-tune` and copy its "
            "tuned.json there"
        )
    return json.loads(path.read_text(encoding="utf-8"))["chosen"]


def row_settings(
    row: Row, task: str, tuned: Mapping[str, Mapping[str, Mapping[str, Any]]]
) -> dict[str, Any]:
    """Return the settings a row learns with on ``task``: its recipe's, tuned, then changed.

    Args:
        row: The row.
        task: ``shoot`` or ``pass``.
        tuned: ``{task: {row: chosen}}`` (see :func:`load_tuned`).

    Raises:
        KeyError: If the row is tuned but ``tuned`` holds nothing for it on ``task``.
    """
    settings = start_settings(row.recipe, task)
    if row.tuned_as is not None:
        try:
            chosen = tuned[task][row.tuned_as]
        except KeyError:
            raise KeyError(
                f"row {row.name!r}: no tuned settings of {row.tuned_as!r} for {task}; run "
                f"`cvarl experiment table2-tune --rows {row.tuned_as}`"
            ) from None
        settings.update(chosen)
    settings.update(row.change)
    return settings


def job_fields(settings: Mapping[str, Any], forest_episodes: int) -> dict[str, Any]:
    """Split a row's settings into :class:`~.table2_work.Job` fields and its ``rep_settings``."""
    rep = dict(settings)
    fields_ = {
        key: rep.pop(key)
        for key in (
            "hold_cap_steps",
            "guide_rate",
            "demo_rate",
            "average_rate",
            "n_step",
            "backup",
        )
        if key in rep
    }
    if "lost_memory" in rep:
        rep["forest_lost_memory"] = bool(rep.pop("lost_memory"))
    if "forest_trees" in rep:
        rep["forest_episodes"] = forest_episodes
    return {**fields_, "rep_settings": rep}
