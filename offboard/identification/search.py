"""Fitting a CVA model and choosing its lag l and order n (Uchibe et al. 1998, §2.2-2.3).

:func:`fit_cva` identifies a model for one lag l: canonical analysis of the past against
the future (Larimore's CVA by default), then for every order n <= min(l(m+q), kq) a
least-squares fit of y(t) on [mu_1..n(t); u(t)] scored by an information criterion.
Everything comes from the moments of the stacked windows
(:mod:`~cvarl.offboard.identification.moments`): one pass over the CVA windows of a lag
gives the canonical analysis, one pass over the regression rows gives the order search
(the nested regressions on prefixes of the variates share one Cholesky factor, so all n
cost about as much as one) and the model's least squares. :func:`identify` analyses each
lag once and builds the chosen model from that analysis.

:func:`identify` runs the paper's §2.3 lag procedure: grow l from 1 and stop when the
criterion no longer decreases. All lags are scored on one common set of samples (those
with a full past of ``l_max`` steps), because criterion values over different samples do
not compare. The paper also stops as soon as log|R| < 0 (``lag_rule="paper"``); that
threshold depends on the units of y (pixels or metres move it), so the default rule
(``lag_rule="aic"``) keeps only the criterion test, which is unit-free: on common samples,
scaling y by a diagonal D shifts every log|R| by the same 2 log|D|.

Two decisions that every caller needs are :func:`identify`'s own, so the CLI, Table 1 and
the trainer make them alike: a held-out fold that is singular though all rows fit runs
the search again in sample (flag ``scoring_fallback``), and ``n_deployed_max`` refits the
chosen lag at a smaller deployed order (``result.deployed``).

The parts live in their own modules: :mod:`~cvarl.offboard.identification.lagfit` (the
canonical analysis of one lag), :mod:`~cvarl.offboard.identification.orders` (in-sample
order scores and the criterion), :mod:`~cvarl.offboard.identification.folds` (held-out and
out-of-fold scores), :mod:`~cvarl.offboard.identification.support` (the largest lag the
data supports) and :mod:`~cvarl.offboard.identification.build` (the chosen model's fit).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvarl.offboard.identification.build import build_model, fit_lag
from cvarl.offboard.identification.criteria import CRITERIA
from cvarl.offboard.identification.flags import (
    DEFAULT_REFUSALS,
    DegenerateDataError,
    Flag,
    check_refuse,
    choice_flags,
    record_flags,
    scoring_fallback,
)
from cvarl.offboard.identification.folds import fold_edges, scored_logdets, scoring_rows
from cvarl.offboard.identification.lagfit import LagFit, analyse_lag, regression_rows
from cvarl.offboard.identification.model import CVAModel
from cvarl.offboard.identification.moments import Channels, lagged_moments
from cvarl.offboard.identification.orders import criterion_values
from cvarl.offboard.identification.result import IdentificationResult, TableRow
from cvarl.offboard.identification.support import supported_lag
from cvarl.offboard.identification.threads import BlasThreads, blas_threads_for, limited_blas
from cvarl.offboard.identification.windows import Record, check_record
from cvarl.shared.errors import IdentificationError, SingularDataError

__all__ = [
    "DEFAULT_SCORING",
    "LAG_RULES",
    "SCORINGS",
    "VARIANTS",
    "IdentificationResult",
    "TableRow",
    "fit_cva",
    "identify",
]

logger = logging.getLogger(__name__)

VARIANTS = ("larimore", "plain")
LAG_RULES = ("aic", "paper")
SCORINGS = ("held_out", "in_sample", "out_of_fold")
#: The scoring of :func:`fit_cva` and :func:`identify` unless told otherwise.
DEFAULT_SCORING = "held_out"


def _check_options(criterion: str, variant: str, scoring: str) -> None:
    if criterion not in CRITERIA:
        raise IdentificationError(f"criterion: expected one of {CRITERIA}, got {criterion!r}")
    if variant not in VARIANTS:
        raise IdentificationError(f"variant: expected one of {VARIANTS}, got {variant!r}")
    if scoring not in SCORINGS:
        raise IdentificationError(
            f"scoring: expected one of {SCORINGS}, got {scoring!r}; use 'held_out' (default) "
            f"for held-out residuals scored without AIC's penalty, 'in_sample' for the "
            f"paper's least-squares R or 'out_of_fold' for held-out residuals plus the penalty"
        )


def fit_cva(
    u: NDArray[np.floating],
    y: NDArray[np.floating],
    l: int = 2,
    k: int | None = None,
    n: int | None = None,
    criterion: str = "aic",
    episode: NDArray[np.integer] | None = None,
    *,
    variant: str = "larimore",
    scoring: str = DEFAULT_SCORING,
    blas_threads: BlasThreads = "auto",
) -> CVAModel:
    """Identify a local predictive model of one object by canonical variate analysis.

    Args:
        u: Inputs, shape (N, m): motor commands, e.g. v, phi in {-1, 0, 1}.
        y: Outputs, shape (N, q): image features in px; an all-NaN row marks "not visible".
        l: Past horizon in samples (l >= 1).
        k: Future horizon in samples; defaults to l.
        n: State dimension; None chooses it by ``criterion`` over
            1 <= n <= min(l(m+q), kq).
        criterion: ``aic`` (the paper's, default), ``aicc`` or ``bic``.
        episode: Optional episode ids, shape (N,); no window spans two episodes.
        variant: ``larimore`` (default) removes the future inputs' effect from past and
            future before the canonical analysis, as Larimore's CVA does; robots hold
            actions over several frames, so past and future inputs correlate and plain
            CCA takes that correlation for state and overestimates n. ``plain`` is the
            paper's literal CCA of past and future.
        scoring: How the residual covariance R(n) that the criterion scores is taken.
            ``held_out`` (default) cuts the rows into 5 contiguous time blocks and, for
            each, fits both the canonical analysis and the regression on the other
            blocks (dropping windows that touch the held-out block) and takes the
            one-step residuals of y on the held-out block; R(n) is the covariance of the
            pooled held-out residuals, and the criterion drops AIC's 2 lambda(n) (the
            held-out residuals already pay for the fitted parameters): AIC(n) =
            N log|R_held_out(n)|. ``out_of_fold`` is the same R(n) with the full
            criterion (the penalty counted twice: it under-selects). ``in_sample`` is
            the paper's least-squares residual covariance on the fitting rows; it
            favours extra variates, each chosen to correlate with the y(t) it is then
            scored on, so AIC picks n one or two too high on low-order systems. On the
            270 validation systems of bench/identify_recovery.py (orders 1-8, q 2-8,
            N 500-10 000, SNR 2-100) exact recovery was 0.79 held out, 0.75 out of
            fold, 0.68 in sample (docs/results/identification_benchmark.md). Held-out
            scoring costs about 1.5-2x the in-sample time (the window moments are summed
            by block in the one pass, and each fold's are the pooled moments less its
            block's; the folds are analysed as one stacked computation). Only the choice
            of n changes: the model returned is fitted on all data.
        blas_threads: ``"auto"`` (default) runs BLAS on the thread count that is fastest
            for the problem's size (one thread up to far beyond N = 1e5, see
            :mod:`~cvarl.offboard.identification.threads`), None leaves BLAS as
            configured, an int sets that many threads. The model agrees to rounding.

    Returns:
        The identified :class:`CVAModel`; ``model.aic`` holds the criterion for every n,
        scored on all rows with a full past (held out unless ``scoring="in_sample"``),
        except an n that splits a block of equal canonical correlations (exact data;
        see :func:`identify`). Its ``logdet_R`` is -inf when y is predicted exactly.
        ``fit_cva`` refuses nothing for being degenerate: :func:`identify` does.

    Raises:
        IdentificationError: On malformed data, too few usable windows, constant inputs
            or outputs, or an unknown option.

    References:
        Larimore (1990), "Canonical variate analysis in identification, filtering, and
        adaptive control"; Van Overschee & De Moor (1996), §3.3; Uchibe et al. (1998).
    """
    _check_options(criterion, variant, scoring)
    record = check_record(u, y, episode)
    k = l if k is None else k
    limit = blas_threads_for(blas_threads, record.u.shape[0], (l + k) * (record.m + record.q))
    with limited_blas(limit):
        channels = Channels.of(record)
        edges = None if scoring == "in_sample" else fold_edges(record)
        fit = analyse_lag(record, channels, l, k, variant, edges)
        return fit_lag(record, channels, fit, n, criterion, variant, scoring)


def identify(
    u: NDArray[np.floating],
    y: NDArray[np.floating],
    l_max: int = 8,
    criterion: str = "aic",
    episode: NDArray[np.integer] | None = None,
    *,
    lag_rule: str = "aic",
    variant: str = "larimore",
    k: int | None = None,
    scoring: str = DEFAULT_SCORING,
    blas_threads: BlasThreads = "auto",
    refuse: tuple[str, ...] = DEFAULT_REFUSALS,
    n_deployed_max: int | None = None,
) -> IdentificationResult:
    """Choose the lag l and order n of a CVA model by the paper's §2.3 procedure.

    For l = 1, 2, ...: identify, take n*(l) = argmin criterion(n); stop when the
    criterion at n*(l) is not lower than at l-1 (choose l-1), at ``l_max``, or at the
    largest lag the data supports, whichever comes first. With ``lag_rule="paper"`` also
    stop as soon as log|R(n*)| < 0 (choose that l).

    The largest supported lag l_top counts every episode's windows: lag l needs enough
    windows of l + k consecutive visible rows for the canonical analysis and more rows
    with a full past of l steps than the order regressions have regressors (out of fold:
    in every fold's fitting data). When l_top < l_max the search runs over 1 .. l_top
    (scored on the rows with a full past of l_top steps), logs a warning, and says so in
    the last table row's ``note`` and in ``stop_reason``.

    Args:
        u: Inputs, shape (N, m).
        y: Outputs, shape (N, q); all-NaN rows mark "not visible".
        l_max: Largest lag tried (the data may support fewer).
        criterion: ``aic``, ``aicc`` or ``bic``.
        episode: Optional episode ids, shape (N,).
        lag_rule: ``aic`` (default, unit-free) or ``paper`` (adds the log|R| < 0 stop).
        variant: ``larimore`` (default) or ``plain``; see :func:`fit_cva`.
        k: Future horizon for every l; defaults to k = l.
        scoring: ``held_out`` (default), ``in_sample`` (the paper's least-squares R)
            or ``out_of_fold``; see :func:`fit_cva`. The same scoring chooses n at every
            lag and compares the lags, on the common samples; the chosen model is
            refitted on all data either way. When held-out or out-of-fold scoring is
            singular (``SingularDataError``: a fold's fitting rows leave an input or
            feature without variance, as an object seen there only under one held
            action does) the whole search is run again in sample, and the result carries
            a ``scoring_fallback`` flag and ``scoring="in_sample"``; add
            ``scoring_fallback`` to ``refuse`` to refuse such data instead.
        blas_threads: ``"auto"`` (default), None or a thread count; see :func:`fit_cva`.
        refuse: The flag kinds that refuse the data (default ``exact_fit``,
            ``repeated_frames``, ``dependent_features``); any of
            :data:`~cvarl.offboard.identification.flags.KINDS`, e.g. add
            ``one_episode`` to refuse a single episode, or pass ``()`` to only flag.
        n_deployed_max: The largest order to deploy, or None (default) for no cap. When
            the chosen n exceeds it, the result's ``capped_model`` is the chosen lag's
            model refitted at n = ``n_deployed_max`` (its leading canonical states) and
            ``result.deployed`` returns it; ``result.model`` stays the criterion's choice.

    The result's ``flags`` say what was found about the data and the choice
    (:mod:`~cvarl.offboard.identification.flags`), and each is logged as a warning: a
    minimum at the largest order or lag searched (``order_at_boundary``,
    ``lag_at_boundary``), a single episode (``one_episode``, with ``episode`` given), a
    fall back to in-sample scoring (``scoring_fallback``), and the refusals below.

    Returns:
        The chosen model, the table of every (l, n) tried, why the search stopped, and
        the flags.

    Raises:
        DegenerateDataError: (an IdentificationError) When a finding of a kind in
            ``refuse`` is made; by default when the chosen model predicts y exactly
            (log|R| = -inf: noiseless or constructed data), the frames repeat (a looped
            camera folder) or a feature is a linear combination of the others. Its
            ``flags`` give the reasons and its ``result`` the identification as far as
            it went (None when the search could not run on the data).
        IdentificationError: On malformed data, an unknown option, or when not even
            l = 1 fits (the message names how many rows that needs).
        SingularDataError: (an IdentificationError) When the data is singular in sample
            too (an input or feature without variance over all rows).
    """
    _check_options(criterion, variant, scoring)
    if lag_rule not in LAG_RULES:
        raise IdentificationError(f"lag_rule: expected one of {LAG_RULES}, got {lag_rule!r}")
    if l_max < 1:
        raise IdentificationError(f"l_max: expected >= 1, got {l_max}")
    if n_deployed_max is not None and (
        not isinstance(n_deployed_max, int | np.integer) or n_deployed_max < 1
    ):
        raise IdentificationError(
            f"n_deployed_max: expected None or an int >= 1, got {n_deployed_max!r}"
        )
    refuse = check_refuse(refuse)
    record = check_record(u, y, episode)
    found = tuple(
        dataclasses.replace(flag, refuses=flag.kind in refuse)
        for flag in record_flags(record, episodes_given=episode is not None)
    )
    refusing = tuple(flag for flag in found if flag.refuses)
    search = _Search(record, l_max, k, criterion, lag_rule, variant, blas_threads, n_deployed_max)
    try:
        result = search.falling_back(scoring)
    except IdentificationError as err:
        if not refusing:
            raise
        raise DegenerateDataError(
            _refusal_message(refusing) + f" (the search failed too: {err})", flags=refusing
        ) from err
    chosen = tuple(dataclasses.replace(f, refuses=f.kind in refuse) for f in result.flags)
    result = dataclasses.replace(result, flags=found + chosen)
    logger.info(
        "identify: chose l=%d, n=%d; lag search stopped at l=%d: %s",
        result.model.l,
        result.model.n,
        result.table[-1].l,
        result.stop_reason,
    )
    for flag in result.flags:
        logger.warning("identify: %s", flag)
    if result.refusals:
        raise DegenerateDataError(
            _refusal_message(result.refusals), flags=result.refusals, result=result
        )
    return result


def _refusal_message(refusing: tuple[Flag, ...]) -> str:
    reasons = "; ".join(f"{flag.kind}: {flag.message}" for flag in refusing)
    return f"identify refused the data, no model should be deployed from it: {reasons}"


@dataclass(frozen=True)
class _Search:
    """The lag search of :func:`identify` on one record, with every option but the scoring."""

    record: Record
    l_max: int
    k: int | None
    criterion: str
    lag_rule: str
    variant: str
    blas_threads: BlasThreads
    n_deployed_max: int | None

    def falling_back(self, scoring: str) -> IdentificationResult:
        """Run the search scored by ``scoring``, in sample if a fold of it is singular.

        Raises:
            SingularDataError: When the in-sample search is singular too (the error of
                the held-out one is its cause).
            IdentificationError: When the data supports no lag under ``scoring``.
        """
        try:
            return self.run(scoring)
        except SingularDataError as err:
            if scoring == "in_sample":
                raise
            flag = scoring_fallback(scoring, err)
            try:
                result = self.run("in_sample")
            except IdentificationError as in_sample:
                raise in_sample from err
        return dataclasses.replace(result, flags=(flag, *result.flags))

    def run(self, scoring: str) -> IdentificationResult:
        """Find the largest lag the data supports under ``scoring`` and search up to it."""
        record, l_max = self.record, self.l_max
        n_rows = record.u.shape[0]
        l_top, shortfall = supported_lag(record, l_max, self.k, scoring)
        if l_top == 0:
            raise IdentificationError(
                f"identify: not even l = 1 fits the data ({n_rows} rows, "
                f"{int(record.visible.sum())} visible, {np.unique(record.episode).size} "
                f"episode(s), scoring={scoring!r}): {shortfall}; record more data"
            )
        if l_top < l_max:
            logger.warning(
                "identify: l_max=%d lowered to l=%d, the largest lag the data supports "
                "(%d rows): %s",
                l_max,
                l_top,
                n_rows,
                shortfall,
            )
        k_top = l_top if self.k is None else self.k
        threads = blas_threads_for(
            self.blas_threads, n_rows, (l_top + k_top) * (record.m + record.q)
        )
        with limited_blas(threads):
            return self._search(l_top, shortfall, scoring)

    def _search(self, l_top: int, shortfall: str, scoring: str) -> IdentificationResult:
        """Run the lag search over l = 1 .. l_top on the rows with a full past of l_top.

        When the chosen n exceeds ``n_deployed_max``, the chosen lag's model is also fitted
        at n = ``n_deployed_max`` (the result's ``capped_model``).
        """
        record, l_max, k, criterion = self.record, self.l_max, self.k, self.criterion
        lag_rule, variant, n_deployed_max = self.lag_rule, self.variant, self.n_deployed_max
        channels = Channels.of(record)
        rows = scoring_rows(record, channels, l_top, scoring)
        common = rows.moments
        edges = None if scoring == "in_sample" else fold_edges(record)
        table: list[TableRow] = []
        fits: dict[int, LagFit] = {}
        best: tuple[float, int, int] | None = None
        stop = ""
        exhausted = False
        tied: list[tuple[int, int]] = []
        for l in range(1, l_top + 1):
            try:
                fit = analyse_lag(record, channels, l, l if k is None else k, variant, edges)
                logdets, n_scored = scored_logdets(record, channels, fit, rows, variant, scoring)
            except SingularDataError as err:
                if l == 1:
                    raise
                l_top, shortfall = l - 1, f"at l={l}, {err}"
                logger.warning("identify: the lag search stops at l=%d: %s", l_top, shortfall)
                exhausted = True
                break
            fits[l] = fit
            values = criterion_values(
                fits[l], logdets, criterion, n_scored, record.m, record.q, scoring
            )
            table.extend(TableRow(l, n, float(logdets[n - 1]), values[n]) for n in values)
            tied.extend((l, n) for n in range(1, len(logdets) + 1) if n not in values)
            n_star = min(values, key=values.__getitem__)
            if best is not None and values[n_star] >= best[0]:
                stop = f"{criterion.upper()} did not fall from l={l - 1}, so l={l - 1} is chosen"
                break
            best = (values[n_star], l, n_star)
            if lag_rule == "paper" and logdets[n_star - 1] < 0:
                stop = f"log|R| < 0 at l={l} (lag_rule='paper')"
                break
        else:
            exhausted = True
        if exhausted:
            stop = (
                f"reached l_max={l_max}"
                if l_top == l_max
                else f"l_max={l_max} asked, but the data supports l <= {l_top}: {shortfall}"
            )
        table[-1] = TableRow(table[-1].l, table[-1].n, table[-1].logdet_R, table[-1].aic, stop)
        assert best is not None  # the loop runs at least once: l_top >= 1
        _, l_star, n_star = best
        model = fit_lag(record, channels, fits[l_star], n_star, criterion, variant, scoring)
        capped = None
        if n_deployed_max is not None and model.n > n_deployed_max:
            moments = lagged_moments(channels, regression_rows(record, l_star), -l_star, 0)
            capped = build_model(
                fits[l_star], moments, channels, n_deployed_max, criterion, variant, dict(model.aic)
            )
            logger.info(
                "identify: n=%d capped to n_deployed_max=%d at l=%d",
                model.n,
                n_deployed_max,
                l_star,
            )
        longest = max(fits.values(), key=lambda f: f.n_bound)
        flags = choice_flags(
            model,
            next(r.logdet_R for r in table if (r.l, r.n) == (model.l, model.n)),
            (longest.l, longest.k, longest.n_bound),
            criterion=criterion,
            l_max=l_max,
            l_top=l_top,
            shortfall=shortfall,
            exhausted=exhausted,
        )
        return IdentificationResult(
            model=model,
            table=tuple(table),
            n_samples=common.n_rows,
            criterion=criterion,
            lag_rule=lag_rule,
            l_supported=l_top,
            stop_reason=stop,
            scoring=scoring,
            flags=flags,
            tied=tuple(tied),
            capped_model=capped,
        )
