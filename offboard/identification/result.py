"""What :func:`~cvarl.offboard.identification.search.identify` returns: its table and choice.

:class:`IdentificationResult` holds the chosen model, every (l, n) pair tried
(:class:`TableRow`), why the lag search stopped, the flags found
(:mod:`~cvarl.offboard.identification.flags`) and, when the order was capped, the model to
deploy; it prints them as the table that ``cvarl identify`` shows.
"""

from __future__ import annotations

from dataclasses import dataclass

from cvarl.offboard.identification.flags import Flag
from cvarl.offboard.identification.model import CVAModel

__all__ = ["IdentificationResult", "TableRow"]


@dataclass(frozen=True)
class TableRow:
    """One (l, n) pair tried by :func:`identify`.

    Attributes:
        l: Lag.
        n: Order.
        logdet_R: log|R(n)| on the common samples, in the units of y.
        aic: The criterion's value (named by ``IdentificationResult.criterion``).
        note: Empty, except on the last row tried: why the lag search stopped there.
    """

    l: int
    n: int
    logdet_R: float
    aic: float
    note: str = ""


@dataclass(frozen=True)
class IdentificationResult:
    """The outcome of :func:`identify`.

    Attributes:
        model: The chosen model, refitted on every window usable for its lag.
        table: Every (l, n, log|R|, criterion) pair tried, on the common samples; the last
            row's ``note`` says why the lag search stopped.
        n_samples: Number of common samples the table was scored on.
        criterion: The information criterion used.
        lag_rule: The rule that stopped the lag search.
        l_supported: The largest lag (<= l_max) the data supports; the search never
            tries more.
        stop_reason: Why the lag search stopped (the last row's ``note``).
        scoring: How the table's log|R| was scored (``held_out``, ``in_sample`` or
            ``out_of_fold``).
        flags: Every finding about the data and the choice (see
            :mod:`~cvarl.offboard.identification.flags`), in the order found: the data's
            (``repeated_frames``, ``dependent_features``, ``one_episode``), the scoring's
            (``scoring_fallback``: ``scoring`` is then ``in_sample``), then the choice's
            (``exact_fit``, ``order_at_boundary``, ``lag_at_boundary``). Those with
            ``refuses`` set made :func:`identify` raise (the error carries this result);
            the others are warnings.
        tied: The (l, n) pairs not scored because n splits a block of equal canonical
            correlations (exact data: the block's variates are unique only together, so
            part of it would be whatever rotation the BLAS kernel gave).
        capped_model: ``model`` refitted at the smaller order n = ``n_deployed_max`` of
            :func:`identify` when the chosen n exceeds that cap (same l, k and data;
            its ``aic`` is ``model.aic``), else None. ``model`` stays the criterion's
            choice either way; :attr:`deployed` is the model to deploy.
    """

    model: CVAModel
    table: tuple[TableRow, ...]
    n_samples: int
    criterion: str
    lag_rule: str
    l_supported: int = 0
    stop_reason: str = ""
    scoring: str = "held_out"
    flags: tuple[Flag, ...] = ()
    tied: tuple[tuple[int, int], ...] = ()
    capped_model: CVAModel | None = None

    @property
    def deployed(self) -> CVAModel:
        """The model to deploy: ``capped_model`` when the order was capped, else ``model``."""
        return self.model if self.capped_model is None else self.capped_model

    @property
    def n_deployed(self) -> int:
        """The deployed order: ``model.n``, or the cap when it was lower."""
        return self.deployed.n

    @property
    def refusals(self) -> tuple[Flag, ...]:
        """The flags that make the model unusable (empty for a usable identification)."""
        return tuple(flag for flag in self.flags if flag.refuses)

    @property
    def at_boundary(self) -> bool:
        """Whether the criterion's minimum lies at the largest order or lag searched."""
        return any(flag.kind in ("order_at_boundary", "lag_at_boundary") for flag in self.flags)

    @property
    def chosen_row(self) -> TableRow:
        """The table row of the chosen (l, n) (the one marked ``*``)."""
        return next(r for r in self.table if (r.l, r.n) == (self.model.l, self.model.n))

    def describe_choice(self) -> str:
        """Return the ``chosen:`` line: the starred row's log|R| and the refitted model's.

        The two differ, and say why: the table scores every (l, n) on the same common
        samples (a full past of ``l_supported`` steps; held out unless
        ``scoring="in_sample"``), so lags compare; the model is then refitted on every
        row usable for its own lag, and its log|R| is the in-sample residual on those.
        """
        row, model = self.chosen_row, self.model
        how = "in sample" if self.scoring == "in_sample" else "held out"
        return (
            f"chosen: l = {model.l}, n = {model.n}: log|R| = {row.logdet_R:.4f} {how} on the "
            f"{self.n_samples} common samples (the starred row); the model refitted on all "
            f"{model.n_samples} rows usable at l = {model.l} has log|R| = "
            f"{model.logdet_R:.4f} in sample"
        )

    def describe_deployed(self) -> str | None:
        """Return the ``deployed:`` line when the order was capped, else None."""
        if self.capped_model is None:
            return None
        capped = self.capped_model
        return (
            f"deployed: l = {capped.l}, n = {capped.n} (n_deployed_max = {capped.n}, below "
            f"the chosen n = {self.model.n}): the model refitted on the same "
            f"{capped.n_samples} rows at n = {capped.n} has log|R| = {capped.logdet_R:.4f} "
            f"in sample"
        )

    def format_table(self, true_order: int | None = None) -> str:
        """Return the table as text, the chosen pair marked with ``*``, the stop and flags below.

        The chosen row also says when it lies at the largest order or lag searched.
        """
        head = f"{'l':>3} {'n':>3} {'log|R|':>10} {self.criterion.upper():>12}"
        lines = [head + ("  true n" if true_order is not None else "")]
        kinds = {flag.kind for flag in self.flags}
        for row in self.table:
            chosen = (row.l, row.n) == (self.model.l, self.model.n)
            mark = " *" if chosen else "  "
            line = f"{row.l:>3} {row.n:>3} {row.logdet_R:>10.4f} {row.aic:>12.2f}{mark}"
            if true_order is not None and row.n == true_order:
                line += "  <- true"
            if chosen:
                edges = [
                    text
                    for kind, text in (
                        ("order_at_boundary", "largest n searched"),
                        ("lag_at_boundary", "largest l searched"),
                        ("exact_fit", "exact fit"),
                    )
                    if kind in kinds
                ]
                if edges:
                    line += "  <- " + ", ".join(edges)
            lines.append(line)
        if self.table and self.stop_reason:
            lines.append(f"lag search stopped at l = {self.table[-1].l}: {self.stop_reason}")
        if self.tied:
            pairs = ", ".join(f"(l={l}, n={n})" for l, n in self.tied)
            lines.append(
                f"not scored: {pairs}: each splits a block of equal canonical correlations, "
                f"whose variates are unique only together"
            )
        lines.extend(str(flag) for flag in self.flags)
        return "\n".join(lines)
