"""Identification of local predictive models by canonical variate analysis (CVA).

Modules:
    windows: validation of (u, y, episode) data and the past/future windows over it.
    criteria: information criteria (AIC, AICc, BIC) and the parameter count lambda(n).
    canonical: the canonical analysis of past against future (plain CCA or Larimore's CVA).
    model: the identified model, :class:`CVAModel`.
    search: :func:`fit_cva` and the paper's §2.3 lag/order procedure :func:`identify`.
"""
