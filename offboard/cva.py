"""The public API of CVA identification: ``fit_cva``, ``identify`` and ``CVAModel``.

The implementation lives in :mod:`cvarl.offboard.identification`; this module is the
stable import path that tests, benchmarks and the trainer use.
"""

from cvarl.offboard.identification.model import CVAModel
from cvarl.offboard.identification.search import IdentificationResult, TableRow, fit_cva, identify

__all__ = ["CVAModel", "IdentificationResult", "TableRow", "fit_cva", "identify"]
