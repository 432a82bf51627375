"""Export an identified model to the estimator of a model bundle, and back.

The robot runs :class:`cvarl.shared.policy.ObjectState` on the estimator: the same past
vector order and the same state map as :meth:`CVAModel.state`, so a model fitted offboard
gives the robot the same mu(t) step by step.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.identification.model import CVAModel
from cvarl.shared.bundle import Estimator

__all__ = ["PAPER_EDGES", "estimator_from_model"]

#: The paper's quantizer: mu_i < -1, -1 <= mu_i < 1, mu_i >= 1 (E{mu mu^T} = I_n).
PAPER_EDGES = (-1.0, 1.0)


def estimator_from_model(
    model: CVAModel,
    *,
    object_name: str,
    kind: str | None = None,
    edges: NDArray[np.float64] | tuple[float, ...] = PAPER_EDGES,
) -> Estimator:
    """Return the bundle estimator of an identified model.

    Args:
        model: The identified model of one object.
        object_name: The object's name in the feature maps, e.g. ``ball``.
        kind: Its feature kind; defaults to ``object_name``.
        edges: Quantizer bin edges, one row shared by every state element (shape (E,))
            or one row per element (shape (n, E)); the paper's (-1, 1) by default.

    Returns:
        The estimator (validated by :class:`~cvarl.shared.bundle.Estimator`).
    """
    edge_array = np.asarray(edges, dtype=np.float64)
    if edge_array.ndim == 1:
        edge_array = np.tile(edge_array, (model.n, 1))
    return Estimator(
        object=object_name,
        kind=kind or object_name,
        m=model.m,
        q=model.q,
        l=model.l,
        n=model.n,
        U_n=model.U_n,
        p_mean=model.p_mean,
        edges=edge_array,
    )
