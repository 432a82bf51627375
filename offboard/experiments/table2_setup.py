"""Table 2's set-up: per task, the identified models and every state representation.

Representations (see :mod:`~cvarl.offboard.experiments.table2_rows` for the rows that
learn with them and how):

| rep            | state                                                    |
|----------------|----------------------------------------------------------|
| `cva_paper`    | CVA mu(t), the paper's (l, n), 3 bins per state           |
| `cva`          | CVA mu(t+1), current frame in, AIC's n, l up to the cap   |
| `current`      | current observation, normalised                          |
| `current_3bin` | current observation, 3 bins (the paper's baseline)       |
| `window`       | last l raw observations, normalised                      |
| `oracle`       | true ball, target, velocities, in the robot's frame      |

The ``cva`` row's state holds the current frame, as the current observation's row does
(:meth:`~cvarl.shared.policy.ObjectState.mu_next`: mu(t+1) with u(t) at its mean), where
the paper's mu(t) ends at the frame before. Each task is identified under every lag cap
of :data:`LAG_CAPS` (AIC chooses l up to the cap and n); a row's ``l_max`` setting picks
one: every frame in which an object was not visible puts it in "warming up" for l
frames, and the ball leaves the image often (it passes under the camera at every kick),
so a longer lag costs as well as predicts. The forest (or tile coder) sees the leading
canonical states only (ball 4, goal 2, robot 3): the paper notes the first few carry the
prediction, and every extra dimension thins the tiles. What earlier probes measured of
these choices is in docs/results/README.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.cva import fit_cva, identify
from cvarl.offboard.identification.export import estimator_from_model
from cvarl.offboard.learning.encoders import (
    CvaEncoder,
    Encoder,
    OracleEncoder,
    RawEncoder,
    TabularFeatures,
    TileFeatures,
)
from cvarl.offboard.learning.episodes import FeatureMap
from cvarl.offboard.learning.qlearning import LearnerConfig
from cvarl.offboard.learning.tasks import TASK_OBJECTS
from cvarl.shared.bundle import Estimator
from cvarl.sim.collect import collect
from cvarl.sim.config import SimConfig

if TYPE_CHECKING:
    from cvarl.offboard.segmentation import ForestInput, TeacherLabels

__all__ = [
    "LAG_CAPS",
    "PAPER_ORDERS",
    "REPRESENTATIONS",
    "STATE_MAPS",
    "TaskModels",
    "build_representation",
    "identify_task",
]

#: The paper's Table 1 (l, n) per object; the robot is the receiver (a moving robot).
PAPER_ORDERS = {"ball": (2, 4), "goal": (1, 2), "line": (1, 3), "robot": (3, 6)}
#: Leading canonical states per object in the tile-coded CVA row.
_LEADING = {"ball": 4, "goal": 2, "line": 2, "robot": 3}
#: Largest lag of the ``cva`` row unless its tuned settings say otherwise (see the module
#: docstring); every task is identified under each cap of LAG_CAPS, the rows choose one.
CVA_L_MAX = 2
LAG_CAPS = (2, 4)
REPRESENTATIONS = ("cva_paper", "cva", "current", "current_3bin", "window", "oracle")


@dataclass(frozen=True)
class TaskModels:
    """Everything identified for one task, picklable for the worker processes.

    Attributes:
        task: ``shoot`` or ``pass``.
        objects: The state objects, in layout order.
        aic: Per lag cap of :data:`LAG_CAPS`, per object, the estimator with AIC's (l, n)
            for lags up to the cap.
        paper: Per object, the estimator with the paper's (l, n).
        orders: Per object, {"aic_l<cap>": (l, n) per cap, "paper": (l, n)}.
        mean: Per object, the features' mean over the data (px).
        std: Per object, the features' standard deviation (px).
        n_samples: Rows collected.
    """

    task: str
    objects: tuple[str, ...]
    aic: dict[int, dict[str, Estimator]]
    paper: dict[str, Estimator]
    orders: dict[str, dict[str, tuple[int, int]]]
    mean: dict[str, NDArray[np.float64]]
    std: dict[str, NDArray[np.float64]]
    n_samples: int


def identify_task(task: str, *, n_samples: int, seed: int, receiver: str = "patrol") -> TaskModels:
    """Collect exploration data for a task's objects and identify each by CVA.

    Args:
        task: ``shoot`` or ``pass``.
        n_samples: Rows to collect (random actions held for random durations).
        seed: Seeds the collection.
        receiver: For passing, the receiver's behaviour while collecting (the task's:
            ``patrol`` for Pass-v0, ``crossing`` for PassMoving-v0).

    Returns:
        The task's models and feature statistics.
    """
    objects = TASK_OBJECTS[task]
    data = collect(n_samples, seed=seed, other=receiver if task == "pass" else None)
    aic: dict[int, dict[str, Estimator]] = {cap: {} for cap in LAG_CAPS}
    paper, orders, mean, std = {}, {}, {}, {}
    for name in objects:
        y = data.y[name]
        orders[name] = {}
        for cap in LAG_CAPS:
            # The paper's in-sample AIC, as in the paper's Table 1.
            chosen = identify(data.u, y, l_max=cap, episode=data.episode, scoring="in_sample")
            aic[cap][name] = estimator_from_model(chosen.model, object_name=name)
            orders[name][f"aic_l{cap}"] = (chosen.model.l, chosen.model.n)
        l_p, n_p = PAPER_ORDERS[name]
        faithful = fit_cva(data.u, y, l=l_p, n=n_p, episode=data.episode)
        paper[name] = estimator_from_model(faithful, object_name=name)
        orders[name]["paper"] = (l_p, n_p)
        visible = np.isfinite(y).all(axis=1)
        mean[name] = y[visible].mean(axis=0)
        std[name] = np.maximum(y[visible].std(axis=0), 1e-6)
    return TaskModels(task, objects, aic, paper, orders, mean, std, n_samples)


#: How the rows other than the faithful ones turn z into features.
STATE_MAPS = ("forest", "tiles")


def build_representation(
    rep: str,
    models: TaskModels,
    *,
    width_px: int,
    seed: int,
    learner: dict[str, Any],
    record: Callable[[Encoder, ForestInput, int], TeacherLabels] | None = None,
) -> tuple[Encoder, FeatureMap, LearnerConfig]:
    """Return the encoder, feature map and learner settings of one Table 2 row.

    Args:
        rep: One of :data:`REPRESENTATIONS`.
        models: The task's identified models.
        width_px: The camera image width.
        seed: Seeds the tile offsets and the forest's splits.
        learner: Overrides of :class:`LearnerConfig` fields for the rows other than the
            faithful ones (``alpha``, ``trace_lambda``, ``epsilon``, ``gamma``,
            ``action_gap``, ``imitation_margin``), plus ``state_map`` (one of
            :data:`STATE_MAPS`), for tiles ``tile_width`` (one width or several),
            ``n_tilings`` and ``per_object_tilings`` (each object's own tilings besides
            the joint ones), for the forest ``forest_trees``, ``forest_min_leaf``,
            ``forest_episodes`` (teacher episodes it is fitted to),
            ``forest_directions`` (random directions the ball's z also enters along) and
            ``forest_lost_memory`` (while the ball is unseen, the frames since it was
            seen and the last action enter too), and ``l_max`` (the lag cap of the CVA
            models the ``cva`` row encodes with, one of :data:`LAG_CAPS`; the ``window``
            row's length).
        record: With the forest: runs ``forest_episodes`` teacher-driven episodes on the
            encoder and returns every step's forest input and teacher action.

    Raises:
        ValueError: If ``rep`` or ``state_map`` is unknown, or the forest has no
            ``record``.
    """
    objects = models.objects
    fields = dict(learner)  # what is left are LearnerConfig fields
    state_map = fields.pop("state_map", "tiles")
    l_max = fields.pop("l_max", CVA_L_MAX)
    if l_max not in models.aic:
        raise ValueError(f"l_max {l_max}: expected one of the identified lag caps {LAG_CAPS}")
    width = fields.pop("tile_width", 2.0)
    n_tilings = fields.pop("n_tilings", 12)
    per_object = fields.pop("per_object_tilings", False)
    forest = {
        key: fields.pop(f"forest_{key}", None)
        for key in ("trees", "min_leaf", "episodes", "directions", "lost_memory")
    }
    if state_map not in STATE_MAPS:
        raise ValueError(f"state_map {state_map!r}: expected one of {STATE_MAPS}")
    encoder: Encoder
    if rep == "cva_paper":
        encoder = CvaEncoder([models.paper[o] for o in objects], width_px=width_px)
    elif rep == "cva":
        encoder = CvaEncoder(
            [models.aic[l_max][o] for o in objects],
            width_px=width_px,
            leading=[_LEADING[o] for o in objects],
            current_frame=True,
        )
    elif rep in ("current", "current_3bin"):
        encoder = RawEncoder(objects, models.mean, models.std, width_px=width_px, window=1)
    elif rep == "window":
        window = max(models.aic[l_max][o].l for o in objects)
        encoder = RawEncoder(objects, models.mean, models.std, width_px=width_px, window=window)
    elif rep == "oracle":
        encoder = OracleEncoder(models.task, control_hz=SimConfig().physics.control_hz)
    else:
        raise ValueError(f"representation {rep!r}: expected one of {REPRESENTATIONS}")
    if rep in ("cva_paper", "current_3bin"):
        features: FeatureMap = TabularFeatures()
        config = LearnerConfig(
            n_features=features.size,
            gamma=fields.get("gamma", 0.99),
            alpha=0.5,
            epsilon=fields.get("epsilon", 0.1),
        )
        return encoder, features, config
    if state_map == "forest":
        # sklearn takes seconds to import: only forest rows load it, not every cvarl command.
        from cvarl.offboard.segmentation import ForestFeatures, ForestInput

        if record is None:
            raise ValueError("state_map 'forest': a record callback is needed to fit the forest")
        ball = objects.index("ball")
        inputs = ForestInput(
            encoder.dims,
            oblique=ball,
            directions=forest["directions"] or 0,
            seed=seed,
            lost_memory=ball if forest["lost_memory"] else None,
        )
        features = ForestFeatures.fit(
            inputs,
            record(encoder, inputs, forest["episodes"]),
            n_trees=forest["trees"],
            min_samples_leaf=forest["min_leaf"],
            seed=seed,
        )
    else:
        groups = [tuple(range(len(encoder.dims)))]
        if per_object:
            groups += [(i,) for i in range(len(encoder.dims))]
        features = TileFeatures(
            encoder.dims, n_tilings=n_tilings, width=width, seed=seed, groups=groups
        )
    config = LearnerConfig(n_features=features.size, n_active=features.n_active, **fields)
    return encoder, features, config
