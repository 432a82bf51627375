"""What makes an identification unusable or doubtful, found and said in words.

:func:`~cvarl.offboard.identification.search.identify` attaches a :class:`Flag` to its
result for each finding below and logs it. A finding whose kind is in ``identify``'s
``refuse`` (:data:`DEFAULT_REFUSALS` unless told otherwise) refuses the data: ``identify``
raises :class:`DegenerateDataError`. Any other is a warning and the model is returned.

Refused by default:

- ``exact_fit``: the chosen model predicts some combination of the features exactly
  (log|R| = -inf): noiseless, synthetic or repeated data, not a camera.
- ``repeated_frames``: the visible rows hold few distinct feature vectors, each seen many
  times (a looped camera folder, a frozen stream).
- ``dependent_features``: a feature is an exact linear combination of the others
  (constant features are refused earlier, by name).

Warnings by default:

- ``one_episode``: episode ids were given and every visible row is in one episode (one
  start, one stretch of play). A stream without referee events is one episode, so
  refusing it is the deployer's choice (``refuse=(*DEFAULT_REFUSALS, "one_episode")``).
- ``order_at_boundary``: n* is the largest order the search could reach
  (min(l(m+q), kq) of the longest lag searched).
- ``lag_at_boundary``: l* is the largest lag searched (l_max, or the largest the data
  supports) and the criterion was still falling there.
- ``scoring_fallback``: the held-out (or out-of-fold) scoring asked for is singular on a
  fold although all rows fit, so the lags and orders were chosen in sample (see
  :func:`scoring_fallback`). Refusing it (``refuse=(*DEFAULT_REFUSALS,
  "scoring_fallback")``) is for callers that must not get an in-sample choice.

The default refusals are what no one should deploy: an exact fit has no noise for AIC to
weigh orders against (log|R| = -inf at every order from the minimal one up, so the order is
the smallest exact one, not a statistical choice), and a loop of a few frames is not the
object's dynamics at all. A minimum at the boundary says a wider search (larger
``l_max``, or k) might choose a higher order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cvarl.offboard.identification.model import CVAModel
from cvarl.offboard.identification.rank import EXACT_TOL, RANK_TOL
from cvarl.offboard.identification.windows import Record
from cvarl.shared.errors import IdentificationError

__all__ = [
    "DEFAULT_REFUSALS",
    "KINDS",
    "DegenerateDataError",
    "Flag",
    "check_refuse",
    "choice_flags",
    "record_flags",
    "scoring_fallback",
]

#: Every kind of :class:`Flag`.
KINDS = (
    "exact_fit",
    "repeated_frames",
    "dependent_features",
    "one_episode",
    "order_at_boundary",
    "lag_at_boundary",
    "scoring_fallback",
)
#: The kinds that refuse the data unless ``identify`` is told otherwise.
DEFAULT_REFUSALS = ("exact_fit", "repeated_frames", "dependent_features")
#: Frames repeat when the visible rows are at least this many times the distinct ones.
_REPEATS = 10
#: Fewer visible rows than this are not judged for repetition (identify refuses them anyway).
_MIN_ROWS_JUDGED = 30


@dataclass(frozen=True)
class Flag:
    """One finding about an identification.

    Attributes:
        kind: One of :data:`KINDS`.
        message: What was found, with the numbers, and what to do about it.
        refuses: Whether it refused the data (its kind was in ``identify``'s ``refuse``).
    """

    kind: str
    message: str
    refuses: bool = False

    def __str__(self) -> str:
        """``refused (kind): message`` or ``warning (kind): message``."""
        return f"{'refused' if self.refuses else 'warning'} ({self.kind}): {self.message}"


class DegenerateDataError(IdentificationError):
    """Identification refused data that no model should be deployed from.

    Attributes:
        flags: The refusing findings (each with its kind and reason).
        result: The identification as far as it went (its table, model and every flag),
            or None when the search itself could not run on the data.
    """

    def __init__(self, message: str, *, flags: tuple[Flag, ...], result: object = None) -> None:
        super().__init__(message)
        self.flags = flags
        self.result = result


def _period(record: Record, ids: np.ndarray, distinct: int) -> int | None:
    """Return the loop's period in rows: the smallest P with y(t + P) = y(t) on 90% of rows.

    Rows t and t + P count where both are visible and in one episode; ``ids`` numbers the
    distinct visible rows (-1 where not visible). Periods up to 2 * distinct + 2 are tried
    (a loop may include frames where the object is not visible).
    """
    n_rows = ids.size
    for period in range(1, min(2 * distinct + 2, n_rows // 3) + 1):
        both = (
            record.visible[period:]
            & record.visible[:-period]
            & (record.episode[period:] == record.episode[:-period])
        )
        if both.sum() and (ids[period:] == ids[:-period])[both].mean() >= 0.9:
            return period
    return None


def _repeated_frames(record: Record) -> Flag | None:
    y = record.y[record.visible]
    if y.shape[0] < _MIN_ROWS_JUDGED:
        return None
    _, inverse = np.unique(y, axis=0, return_inverse=True)
    distinct = int(inverse.max()) + 1
    if distinct * _REPEATS > y.shape[0]:
        return None
    ids = np.full(record.y.shape[0], -1)
    ids[record.visible] = inverse.reshape(-1)
    period = _period(record, ids, distinct)
    loop = f"; the sequence repeats every {period} rows" if period is not None else ""
    return Flag(
        "repeated_frames",
        f"only {distinct} distinct feature rows among {y.shape[0]} visible samples (each "
        f"seen {y.shape[0] / distinct:.0f} times on average{loop}): the frames repeat, as "
        f"from a looped camera folder or a frozen stream, so y says nothing about the "
        f"actions; record from a live camera with the robot moving (expected at least one "
        f"distinct row per {_REPEATS} samples)",
    )


def _dependent_features(record: Record) -> Flag | None:
    y = record.y[record.visible]
    if y.shape[0] < 2 or y.shape[1] < 2:
        return None
    y = y - y.mean(axis=0)
    std = np.sqrt(np.mean(y * y, axis=0))
    if np.any(std == 0.0):
        return None  # a constant feature: the canonical analysis refuses it by name
    corr = (y.T @ y / y.shape[0]) / np.outer(std, std)
    w, V = np.linalg.eigh(corr)
    if w[0] > RANK_TOL * w[-1]:
        return None
    weights = np.abs(V[:, 0])
    involved = np.flatnonzero(weights >= 0.1 * weights.max()).tolist()
    return Flag(
        "dependent_features",
        f"features {involved} of y are linearly dependent over the visible rows (smallest "
        f"eigenvalue {max(float(w[0]), 0.0):.1e} of their correlation matrix, tolerance "
        f"{RANK_TOL:g}): one is a linear combination of the others, so it is predicted "
        f"exactly; drop the duplicate feature",
    )


def _one_episode(record: Record) -> Flag | None:
    episodes = np.unique(record.episode[record.visible])
    if episodes.size != 1:
        return None
    return Flag(
        "one_episode",
        f"every visible sample is in one episode (id {int(episodes[0])}, "
        f"{int(record.visible.sum())} samples): one start, one stretch of play, nothing "
        f"to tell the object's dynamics from that one run's; record several episodes (the "
        f"referee's goal, pass, out and reset events cut them)",
    )


def scoring_fallback(scoring: str, err: IdentificationError) -> Flag:
    """Return the finding that ``scoring`` was singular on a fold, so n was chosen in sample.

    Held-out and out-of-fold scoring fit every fold on the record with one time block held
    out. An input or feature that varies only inside that block (an object seen in the
    other blocks only in short runs under one held action) has no variance in the fold's
    fitting rows, though it has over all rows, so the in-sample scoring still runs.

    Args:
        scoring: The scoring asked for (``held_out`` or ``out_of_fold``).
        err: Why it could not run (the fold and the singular columns).
    """
    return Flag(
        "scoring_fallback",
        f"{scoring} scoring could not run ({err}); all rows fit, so the lags and orders "
        f"were chosen in sample (the paper's least-squares R, which may pick n one or two "
        f"higher); held-out scoring needs every input and feature to vary in each fold's "
        f"fitting rows (the record without one fifth of it), which an object seen there "
        f"only under one held action does not",
    )


def check_refuse(refuse: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Return ``refuse`` as a tuple after checking every kind is known.

    Raises:
        IdentificationError: Naming an unknown kind and the known ones.
    """
    unknown = [kind for kind in refuse if kind not in KINDS]
    if unknown or isinstance(refuse, str):
        raise IdentificationError(
            f"refuse: expected a sequence of flag kinds out of {KINDS}, got {refuse!r}"
        )
    return tuple(refuse)


def record_flags(record: Record, episodes_given: bool) -> tuple[Flag, ...]:
    """Return the findings about the data alone: repeated frames, dependent features, one episode.

    Args:
        record: The validated record.
        episodes_given: Whether the caller gave episode ids (without them the record is
            taken as one continuous run, and not flagged for it).
    """
    found = [_repeated_frames(record), _dependent_features(record)]
    if episodes_given:
        found.append(_one_episode(record))
    return tuple(flag for flag in found if flag is not None)


def choice_flags(
    model: CVAModel,
    chosen_logdet: float,
    longest: tuple[int, int, int],
    *,
    criterion: str,
    l_max: int,
    l_top: int,
    shortfall: str,
    exhausted: bool,
) -> tuple[Flag, ...]:
    """Return the findings about the chosen (l, n): exact fit, minimum at the boundary.

    The order is at the boundary when n* is the largest order the search could reach,
    the paper's bound min(l(m+q), kq) of the longest lag searched. Where exactly
    dependent data lowers a lag's orders to its rank (below the bound), that rank is the
    data's own limit, not the search's, and is not flagged.

    Args:
        model: The chosen model (refitted on all rows of its lag).
        chosen_logdet: The starred table row's log|R| (on the common samples).
        longest: (l, k, min(l(m+q), kq)) of the longest lag searched.
        criterion: The criterion's name, for the messages.
        l_max: The largest lag asked for.
        l_top: The largest lag the data supports (<= l_max).
        shortfall: Why l_top + 1 is not supported (empty when l_top = l_max).
        exhausted: Whether the lag search ran to l_top without the criterion stopping it.
    """
    flags = []
    l_long, k_long, n_bound = longest
    if np.isneginf(chosen_logdet) or np.isneginf(model.logdet_R):
        flags.append(
            Flag(
                "exact_fit",
                f"y is predicted exactly at l = {model.l}, n = {model.n} (log|R| = -inf: a "
                f"residual variance at most {EXACT_TOL:g} of the features' variance): the "
                f"data has no noise, as a simulation without noise, constructed or repeated "
                f"data has, and no camera; {criterion.upper()} cannot weigh orders against "
                f"an exact fit (this is the smallest exact one); record from a camera",
            )
        )
    if model.n == n_bound:
        bound = (
            f"min(l(m+q), kq) = min({l_long * (model.m + model.q)}, {k_long * model.q}) "
            f"at l = {l_long}"
        )
        flags.append(
            Flag(
                "order_at_boundary",
                f"n = {model.n} (at l = {model.l}) is the largest order searched ({bound}): "
                f"{criterion.upper()}'s minimum lies at the edge of the search, so the order "
                f"may be higher than the search could see; try a larger lag (--l-max) or "
                f"future horizon k",
            )
        )
    if exhausted and model.l == l_top:
        why = (
            f"l_max = {l_max}; try a larger --l-max"
            if l_top == l_max
            else f"the largest the data supports ({shortfall}); record more data"
        )
        flags.append(
            Flag(
                "lag_at_boundary",
                f"l = {model.l} is the largest lag searched ({why}), and "
                f"{criterion.upper()} was still falling there: a longer lag may fit better",
            )
        )
    return tuple(flags)
