"""Turn a tabular learner on the robot's state pipeline into a model bundle.

The robot runs :class:`~cvarl.shared.policy.Policy`: the greedy action of a Q-table row
indexed by the :class:`~cvarl.shared.policy.StatePipeline` state of its estimators. A
learner trained on :class:`~cvarl.offboard.learning.encoders.CvaEncoder` without ``leading`` (its
key is that same state index) with :class:`~cvarl.offboard.learning.encoders.TabularFeatures` has
one weight row per state, so its Q-table is those rows in state order, and the bundle
acts as the learner's greedy policy does. Tile-coded learners have no such table and are
not exported.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.learning.encoders import TabularFeatures
from cvarl.offboard.learning.qlearning import SparseQ
from cvarl.shared.bundle import Estimator, ModelBundle, layout_state_count, make_bundle

__all__ = ["bundle_from_learner", "q_table_from_learner"]


def q_table_from_learner(
    agent: SparseQ, features: TabularFeatures, n_states: int
) -> NDArray[np.float64]:
    """Return Q(s, .) for every state index s in 0..n_states-1, shape (n_states, n_actions).

    Raises:
        ValueError: If two states share a row of the learner's hashed table (the table is
            too small for the layout), so the learner could not tell them apart.
    """
    rows = np.array([features.index(s) for s in range(n_states)], dtype=np.intp)
    if np.unique(rows).size != n_states:
        raise ValueError(
            f"q_table_from_learner: {n_states} states share rows of a table of "
            f"{features.size}; train with TabularFeatures(size >= {n_states})"
        )
    return agent.W[rows].copy()


def bundle_from_learner(
    *,
    robot: str,
    task: str,
    version: int,
    estimators: Sequence[Estimator],
    agent: SparseQ,
    features: TabularFeatures,
    metrics: Mapping[str, float | int | str] | None = None,
) -> ModelBundle:
    """Build the unsigned bundle of a tabular learner (sign it with ``sign_bundle``).

    Args:
        robot: The robot the model is for.
        task: The task it was learned on (``shoot`` or ``pass``).
        version: The model version.
        estimators: The learner's CVA estimators, in its state-layout order.
        agent: The trained learner.
        features: Its tabular feature map.
        metrics: Figures to carry (success rate, episodes, ...).
    """
    q_table = q_table_from_learner(agent, features, layout_state_count(estimators))
    return make_bundle(
        version=version,
        robot=robot,
        task=task,
        objects=estimators,
        q_table=q_table,
        metrics=metrics,
    )
