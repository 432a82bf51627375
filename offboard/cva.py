"""The public API of CVA identification: ``fit_cva``, ``identify`` and ``CVAModel``.

The implementation lives in :mod:`cvarl.offboard.identification`; this module is the
stable import path that tests, benchmarks and the trainer use. ``identify`` raises
:class:`DegenerateDataError` (an ``IdentificationError``) on data no model should be
deployed from, and flags a choice at the edge of its search (:class:`Flag`).
"""

from cvarl.offboard.identification.flags import DegenerateDataError, Flag
from cvarl.offboard.identification.model import CVAModel
from cvarl.offboard.identification.search import IdentificationResult, TableRow, fit_cva, identify

__all__ = [
    "CVAModel",
    "DegenerateDataError",
    "Flag",
    "IdentificationResult",
    "TableRow",
    "fit_cva",
    "identify",
]
