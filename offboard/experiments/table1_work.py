"""The work of the Table 1 experiment: one collection in the sim, identified per object.

One :class:`Task` is one collection run (a seed, a sample count and the other robot's
behaviour); :func:`run_task` collects it with :func:`cvarl.sim.collect.collect` (the learner
takes random actions held for random durations) and identifies every object it saw with
:func:`cvarl.offboard.cva.identify`, under each identification option asked for. It runs in
a worker process, so it takes and returns plain picklable values.

Objects (the paper's Table 1 rows, Uchibe et al. 1998, §5.1): ``line``, ``goal`` and
``ball`` from the collection with a random-walk robot, ``random_walk`` (that robot's plate)
from the same collection, and ``move_to_ball`` (the plate of a robot moving to the ball)
from a second collection.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from cvarl.offboard.cva import CVAModel, IdentificationResult, identify
from cvarl.shared.errors import IdentificationError
from cvarl.sim.collect import Collected, collect

__all__ = [
    "BLOB_NOISE_PX",
    "KICK_DISTANCE_M",
    "OPTIONS",
    "ROWS",
    "Task",
    "ball_window",
    "identify_fitting",
    "predict_within_episodes",
    "prediction_errors",
    "run_task",
]

logger = logging.getLogger(__name__)

#: Table row -> (the other robot's behaviour during collection, the observed object).
ROWS: dict[str, tuple[str, str]] = {
    "line": ("random_walk", "line"),
    "goal": ("random_walk", "goal"),
    "ball": ("random_walk", "ball"),
    "random_walk": ("random_walk", "robot"),
    "move_to_ball": ("move_to_ball", "robot"),
}

#: Identification options: name -> (lag_rule, variant, scoring). ``default`` is cvarl's own
#: choice; the others are the paper's literal lag rule (also stop at log|R| < 0), plain CCA
#: and out-of-fold scoring of R (see :func:`cvarl.offboard.cva.fit_cva`).
OPTIONS: dict[str, tuple[str, str, str]] = {
    "default": ("aic", "larimore", "in_sample"),
    "paper_lag_rule": ("paper", "larimore", "in_sample"),
    "plain": ("aic", "plain", "in_sample"),
    "out_of_fold": ("aic", "larimore", "out_of_fold"),
}

#: The blob extractor's (``cvarl.onboard.blobs``) per-feature error in px on frames the
#: simulator renders from the views of a collection, against the exact projected features:
#: the standard deviation of the errors of frames where every feature of the object is
#: within 10 px of the truth (1,000-2,000 views per object kind, 4 collections; re-measured
#: by tests/offboard/test_table1.py, docs/results/README.md, "Table 1", has the figures).
#: Frames off by more than 10 px (a goal clipped by the image border, a line cut in two by
#: the goal mouth) are a mismatch of feature definitions, not noise, and are not modelled.
BLOB_NOISE_PX: dict[str, float] = {"ball": 0.8, "goal": 0.9, "line": 1.8, "robot": 0.9}

#: The learner touched the ball when its centre was this close to the ball's (the robot's
#: half-length 0.225 m + the ball's radius 0.1 m + a margin) and the ball's velocity jumped.
KICK_DISTANCE_M = 0.45
_KICK_DV_MPS = 0.05
_FIGURE_STEPS = 300


@dataclass(frozen=True)
class Task:
    """One collection and what to identify in it.

    Attributes:
        seed: The seed passed to :func:`~cvarl.sim.collect.collect`.
        seed_index: Which repeat (0 .. seeds-1) this collection belongs to.
        n_steps: Rows collected, N.
        other: The other robot's behaviour, ``random_walk`` or ``move_to_ball``.
        rows: Table rows to identify (keys of :data:`ROWS` collected with ``other``).
        options: Identification options to run (keys of :data:`OPTIONS`).
        l_max: Largest lag tried (lowered automatically when the data are too few).
        noise_px: (object kind, standard deviation in px) of the Gaussian noise added to
            that kind's visible features; kinds not named get none.
        figure: Also return the ball's prediction over a window (Figure 5).
    """

    seed: int
    seed_index: int
    n_steps: int
    other: str
    rows: tuple[str, ...]
    options: tuple[str, ...]
    l_max: int
    noise_px: tuple[tuple[str, float], ...]
    figure: bool = False


def identify_fitting(
    u: NDArray[np.float64],
    y: NDArray[np.float64],
    episode: NDArray[np.int64],
    *,
    l_max: int,
    lag_rule: str,
    variant: str,
    scoring: str = "in_sample",
) -> tuple[IdentificationResult | None, int]:
    """Identify with the largest lag limit <= ``l_max`` the data can support.

    Args:
        u: Inputs, shape (N, 2).
        y: Features, shape (N, q), NaN rows where not visible.
        episode: Episode ids, shape (N,).
        l_max: Largest lag limit tried first.
        lag_rule: Passed to :func:`~cvarl.offboard.cva.identify`.
        variant: Passed to :func:`~cvarl.offboard.cva.identify`.
        scoring: Passed to :func:`~cvarl.offboard.cva.identify`.

    Returns:
        The result and the lag limit used (the search lowers ``l_max`` to the largest lag
        the data supports), or ``(None, 0)`` when not even l = 1 has enough usable windows.
    """
    try:
        result = identify(
            u, y, l_max=l_max, episode=episode, lag_rule=lag_rule, variant=variant, scoring=scoring
        )
    except IdentificationError as err:
        logger.debug("no lag fits: %s", err)
        return None, 0
    return result, min(l_max, result.l_supported)


def predict_within_episodes(
    model: CVAModel, u: NDArray[np.float64], y: NDArray[np.float64], episode: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Return one-step predictions y_hat(t), NaN at each episode's first row.

    ``CVAModel.predict`` predicts y(t) from rows t-l .. t-1 alone, so at the first row of an
    episode it predicts from the previous episode's end, across the world's reset.
    """
    y_hat = model.predict(u, y, episode)
    first = np.r_[True, episode[1:] != episode[:-1]]
    y_hat[first] = np.nan
    return y_hat


def prediction_errors(
    model: CVAModel, u: NDArray[np.float64], y: NDArray[np.float64], episode: NDArray[np.int64]
) -> dict[str, float]:
    """Return unit-free one-step prediction errors of ``model`` on a record.

    Args:
        model: The identified model.
        u: Inputs, shape (N, m).
        y: Features, shape (N, q).
        episode: Episode ids, shape (N,).

    Returns:
        ``nmse``: summed squared error over the summed variance of the features (0 =
        perfect, 1 = no better than the features' means); ``rel_logdet``:
        (log|cov e| - log|cov y|) / q, the per-feature log generalized variance ratio (NaN
        where cov y is singular);
        ``rmse_px``: root mean squared error per feature, in pixels.
    """
    y_hat = predict_within_episodes(model, u, y, episode)
    ok = np.isfinite(y_hat).all(axis=1) & np.isfinite(y).all(axis=1)
    e, yy = y[ok] - y_hat[ok], y[ok]
    nmse = float(np.sum(e**2) / np.sum((yy - yy.mean(axis=0)) ** 2))
    sign_e, logdet_e = np.linalg.slogdet(np.atleast_2d(np.cov(e.T)))
    sign_y, logdet_y = np.linalg.slogdet(np.atleast_2d(np.cov(yy.T)))
    singular = sign_e <= 0 or sign_y <= 0 or logdet_y < -20.0 * model.q
    rel = float("nan") if singular else float((logdet_e - logdet_y) / model.q)
    return {"nmse": nmse, "rel_logdet": rel, "rmse_px": float(np.sqrt(np.mean(e**2)))}


def _row_result(
    data: Collected, y: NDArray[np.float64], task: Task, option: str
) -> tuple[dict[str, Any], CVAModel | None]:
    lag_rule, variant, scoring = OPTIONS[option]
    result, limit = identify_fitting(
        data.u,
        y,
        data.episode,
        l_max=task.l_max,
        lag_rule=lag_rule,
        variant=variant,
        scoring=scoring,
    )
    base = {
        "seed": task.seed,
        "seed_index": task.seed_index,
        "N": task.n_steps,
        "visible": float(np.isfinite(y).all(axis=1).mean()),
        "l_max": limit,
    }
    if result is None:
        return {**base, "l": None, "n": None}, None
    model = result.model
    return {
        **base,
        "l": model.l,
        "n": model.n,
        "logdet_R": model.logdet_R,
        "aic": model.aic[model.n],
        "n_samples": result.n_samples,
        "scoring": result.scoring,
        **prediction_errors(model, data.u, y, data.episode),
    }, model


def _noisy(
    data: Collected, name: str, noise_px: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    y = data.y[name]
    return y + rng.normal(0.0, noise_px, y.shape) if noise_px > 0 else y


def ball_window(
    data: Collected, model: CVAModel, y: NDArray[np.float64], steps: int = _FIGURE_STEPS
) -> dict[str, Any]:
    """Pick a window of the record where the learner kicks a visible ball (Figure 5).

    Kicks are the steps where the ball's speed vector jumps by more than 0.05 m/s while the
    learner is within :data:`KICK_DISTANCE_M` of it. The window starts at an episode start
    and is the one with the most kicks, then the most visible ball rows.

    Args:
        data: The collection.
        model: The ball's model.
        y: The ball features the model was fitted on, shape (N, 2).
        steps: Window length.

    Returns:
        ``t0`` (first row), ``y`` and ``y_hat`` (steps, 2) px, ``episode`` (steps,),
        ``kicks`` (row offsets in the window), ``N``.
    """
    ball, pose = data.truth["ball"], data.truth["pose"]
    dv = np.zeros(len(ball))
    dv[1:] = np.hypot(*(ball[1:, 2:4] - ball[:-1, 2:4]).T)
    near = np.hypot(*(ball[:, :2] - pose[:, :2]).T) < KICK_DISTANCE_M
    same = np.ones(len(ball), dtype=bool)
    same[1:] = data.episode[1:] == data.episode[:-1]
    kicks = (dv > _KICK_DV_MPS) & near & same
    visible = np.isfinite(y).all(axis=1)
    starts = np.flatnonzero(np.r_[True, data.episode[1:] != data.episode[:-1]])
    starts = starts[starts + steps <= len(ball)]
    if starts.size == 0:
        starts = np.array([0])
        steps = len(ball)
    score = [(kicks[s : s + steps].sum(), visible[s : s + steps].sum()) for s in starts]
    t0 = int(starts[max(range(len(score)), key=score.__getitem__)])
    window = slice(t0, t0 + steps)
    y_hat = predict_within_episodes(model, data.u, y, data.episode)
    return {
        "t0": t0,
        "y": y[window],
        "y_hat": y_hat[window],
        "episode": data.episode[window],
        "kicks": np.flatnonzero(kicks[window]),
        "N": len(ball),
    }


def run_task(task: Task) -> dict[str, Any]:
    """Collect one record and identify each asked row under each asked option.

    BLAS runs on one thread here: the tasks run in parallel processes, and threaded BLAS
    on top of them made an identification 40 times slower on a loaded 2-core machine.

    Args:
        task: What to collect and identify.

    Returns:
        ``task`` (the task's fields), ``rows`` (row -> option -> per-seed record: l, n,
        logdet_R, aic, n_samples, scoring, nmse, rel_logdet, rmse_px, visible, l_max) and,
        when ``task.figure``, ``figure`` (:func:`ball_window`). ``scoring`` is the option's,
        or ``in_sample`` where a singular held-out fold made ``identify`` fall back.
    """
    with threadpool_limits(limits=1):
        return _run(task)


def _run(task: Task) -> dict[str, Any]:
    data = collect(task.n_steps, seed=task.seed, other=task.other)
    rng = np.random.default_rng(task.seed)
    out: dict[str, Any] = {"task": task, "rows": {}}
    for row in task.rows:
        kind = ROWS[row][1]
        y = _noisy(data, kind, dict(task.noise_px).get(kind, 0.0), rng)
        out["rows"][row] = {}
        for option in task.options:
            record, model = _row_result(data, y, task, option)
            out["rows"][row][option] = record
            if task.figure and row == "ball" and option == "default" and model is not None:
                out["figure"] = ball_window(data, model, y)
    return out
