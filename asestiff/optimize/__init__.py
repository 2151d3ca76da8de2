"""The optimizer: :class:`LBFGS` (the driver, :mod:`.lbfgs`) over the objectives of
:mod:`.objectives`, with its state (:mod:`.memory`), record (:mod:`.result`) and the
factorised preconditioner's orderings and solves (:mod:`.factor`); why a custom L-BFGS
is said in :mod:`.lbfgs`."""

from .factor import PRECON_ORDERS, _FactorSolve, _has_pymetis, _import_pymetis, _nested_dissection
from .lbfgs import LBFGS
from .memory import LBFGSMemory
from .objectives import _ArrayObjective, _ASEObjective, _RigidArrayObjective
from .result import OptimizeResult

__all__ = ["LBFGS", "LBFGSMemory", "OptimizeResult", "PRECON_ORDERS"]
