"""The optimizer: L-BFGS relaxation built for stiff/soft mixtures at tiny energies.

Two layers, as in ASE: :class:`LBFGSMemory` is the pure algorithm state
(two-loop recursion over the last m pairs s, y), :class:`LBFGS` is the
ASE-compatible driver (``run``, ``irun``, ``attach``, logging, trajectory)
with a line search and the bookkeeping of a result record.

Why not ASE's or SciPy's L-BFGS? Rope-model energies are ~1e-14 in total
while contacts are 1e5 times stiffer than ropes; ASE's LBFGS assumes
atomistic units (Hessian guess α = 70, maxstep in Å) and SciPy's L-BFGS-B
stops on relative energy changes that are pure round-off here.
"""

from .factor import PRECON_ORDERS, _FactorSolve, _has_pymetis, _import_pymetis, _nested_dissection
from .lbfgs import LBFGS
from .memory import LBFGSMemory
from .objectives import _ArrayObjective, _ASEObjective, _RigidArrayObjective
from .result import OptimizeResult

__all__ = ["LBFGS", "LBFGSMemory", "OptimizeResult", "PRECON_ORDERS"]
