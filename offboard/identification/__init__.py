"""Identification of local predictive models by canonical variate analysis (CVA).

Modules:
    windows: validation of (u, y, episode) data and the past/future windows over it.
    criteria: information criteria (AIC, AICc, BIC, Bauer's SVC) and lambda(n).
    rank: rank decisions with explicit tolerances (numerical range, exact fits).
    canonical: the canonical analysis of past against future (plain CCA or Larimore's CVA).
    model: the identified model, :class:`CVAModel`.
    flags: what makes an identification unusable (refused) or doubtful (flagged).
    result: what :func:`identify` returns, its table and its choice.
    lagfit: the canonical analysis of one lag and the windows it uses.
    orders: in-sample order scores log|R(n)| and the criterion on them.
    folds: held-out and out-of-fold order scores.
    support: the largest lag the data supports, and why the next one is not.
    build: the chosen order's state-space model of one lag.
    search: :func:`fit_cva` and the paper's §2.3 lag/order procedure :func:`identify`.
    scan: every lag's order scores on common samples, for comparing rules offline.
"""
