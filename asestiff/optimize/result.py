"""The record of a relaxation (:class:`OptimizeResult`)."""

from dataclasses import dataclass

__all__ = ["OptimizeResult"]


@dataclass
class OptimizeResult:
    """Outcome of a relaxation.

    Attributes
    ----------
    converged : bool
        True when fmax ≤ the requested tolerance.
    nit : int
        Accepted iterations (line searches).
    nfev : int
        Energy/force evaluations, the line search included.
    fmax : float
        Final largest per-particle force norm.
    energy : float
        Final energy.
    message : str
        Why the run stopped.
    n_factorizations : int
        Preconditioner (sparse Hessian) factorizations.
    seconds : float
        Wall time of the run.
    precon_nit, precon_nfev : int
        Of ``nit`` and ``nfev``, those of the exact-Hessian preconditioned stage
        (:meth:`asestiff.QuasistaticPath.relax`); 0 without one.
    block_nit, block_nfev : int
        Of ``nit`` and ``nfev``, those of the compiled block-Jacobi stage; 0
        without one.
    """

    converged: bool
    nit: int
    nfev: int
    fmax: float
    energy: float
    message: str
    n_factorizations: int = 0
    seconds: float = 0.0
    precon_nit: int = 0
    precon_nfev: int = 0
    block_nit: int = 0
    block_nfev: int = 0
