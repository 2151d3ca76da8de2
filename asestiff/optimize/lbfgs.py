"""L-BFGS relaxation built for stiff/soft mixtures at tiny energies.

One algorithm, written once as a compiled state machine
(:func:`asestiff.kernels.lbfgs.lbfgs_advance`: direction, preconditioner, line
search, memory update, tests) with its memory (:class:`LBFGSMemory`), and two
drivers that make its evaluations: :meth:`LBFGS.run` on an asestiff objective
evaluates the term lists compiled and returns to Python only at status points
(Verlet rebuild, stop test, preconditioner, observers); :meth:`LBFGS.irun` (and
``run`` on anything else) evaluates any ASE Optimizable from Python. The
driver :class:`LBFGS` is ASE-compatible (``run``, ``irun``, ``attach``,
logging, trajectory, ``close``) and keeps the record of a run.

Why not ASE's or SciPy's L-BFGS? Rope-model energies are ~1e-14 in total
while contacts are 1e5 times stiffer than ropes; ASE's LBFGS assumes
atomistic units (Hessian guess α = 70, maxstep in Å) and SciPy's L-BFGS-B
stops on relative energy changes that are pure round-off here.
"""

import numbers
import os
import sys
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from ase import Atoms

from ..calculators.base import StiffCalculator, contact_blocks, integer_at_least
from ..kernels import blocks as _blocks
from ..kernels import lbfgs as _kl
from ..kernels import relax as _relax
from ..rigid import RigidBodyFilter
from . import factor as _factor
from .factor import PRECON_ORDERS, _nested_dissection
from .memory import LBFGSMemory
from .objectives import _ArrayObjective, _ASEObjective, _RigidArrayObjective
from .result import OptimizeResult

__all__ = ["LBFGS"]


class LBFGS:
    """L-BFGS with a Wolfe line search that stays exact below round-off.

    Parameters
    ----------
    atoms : ase.Atoms or ASE filter
        With an asestiff calculator on plain ``Atoms``, or on the atoms of a
        :class:`asestiff.RigidBodyFilter`, the optimizer runs the compiled
        loop on the calculator's term lists, with every preconditioner;
        anything else (ASE's Optimizable interface, or ``get_positions`` /
        ``get_forces`` / ``get_potential_energy`` / ``set_positions``) is
        driven from Python (:meth:`irun`: the same compiled algorithm, every
        evaluation made by the objective; no preconditioner without a Hessian).
    logfile : str, file or None
        ``'-'`` for stdout. Default None (silent): protocols run thousands of
        relaxations.
    trajectory : str or ase.io.Trajectory, optional
        Written every iteration (the atoms carry energy, forces, stress).
    memory : int
        L-BFGS memory m.
    maxstep : float, optional
        Largest displacement of any particle in one step (length units).
        Default: 0.1 × the mean interparticle spacing (V/N)^(1/dim) on the
        fast path, 0.2 otherwise.
    precon : {None, 'hessian'}
        ``'hessian'``: the initial inverse Hessian of every two-loop recursion
        is (H⁺ + s I)⁻¹, a sparse LU factorisation of the analytic Hessian
        with negative geometric terms dropped (H⁺ is positive semidefinite)
        and a shift s = ``precon_shift`` × the smallest positive trace of a
        particle's diagonal block. It is refactorised when the set of active
        contacts/taut ropes has changed and at least ``precon_refresh``
        iterations have passed. Only on the fast path. Measured
        (benchmarks/minimizers.py): it cuts iterations near a jammed minimum
        (154 → 20 on a 2D N = 100 packing) but loses to plain L-BFGS from
        random starts and in rope-stretched states, whose floppy modes it
        amplifies by 1/s, so the default is None (plain L-BFGS, H0 = γ I with
        γ = s·y / y·y). ``'exact'``: the same with the *exact* Hessian
        (compressed bonds' negative geometric stiffness and the bends' full
        second derivative kept), the shift raised ×10 until H + s I is
        positive definite (inertia from the LU pivots); it is what fiber
        networks need (κ/μ = 1e-4: plain L-BFGS did not reach fmax = 1e-10
        in 2·10⁵ iterations at L = 15, this takes ~500; ``benchmarks/fiber.py``),
        and it also works through a :class:`asestiff.RigidBodyFilter`
        (Hessian Jᵀ H J in the filter's coordinates). ``'block'``: the
        inverse of the positive semidefinite Hessian's diagonal blocks (one
        per particle, and per body translation and rotation through a
        :class:`asestiff.RigidBodyFilter`), their eigenvalues raised to at
        least ``precon_floor`` × the block's largest, refreshed every
        ``precon_max_age`` iterations (default 50). It costs one compiled pass
        over the terms per refresh and a block product per iteration, and runs
        on the compiled loop: no factorisation. On 3D L = 15 composites it
        takes the slide after the warm-up in 1.3–1.6 evaluations per iteration
        (:class:`asestiff.QuasistaticPath`'s ``precon='block'``;
        ``benchmarks/composite_step.py``).
    precon_max_age : int, optional
        Refactorise the preconditioner at least every this many iterations
        (default: only when the active set changes; for ``'block'``: 50).
    precon_dtype : {'float32', 'float64'}
        Precision of the preconditioner's factorisation and solves (default
        single; asestiff ≤ 0.7: double). A preconditioner needs no more than
        a few digits (the L-BFGS pairs, the line search and the stopping test
        work in double precision), and single precision factorises 1.4–2× and
        solves 1.3–1.4× faster on L = 15 Hessians (SuperLU; relative residual
        7e-4 on a composite of 5430 dofs; ``benchmarks/composite_step.py``).
    precon_order : {'auto', 'mmd', 'metis'}
        Fill-reducing ordering of the factorisation: SuperLU's minimum degree
        on AᵀA + A (``'mmd'``, asestiff ≤ 0.7), or METIS nested dissection of
        the graph of particles (and bodies), computed once per run and reused
        by every refactorisation (``'metis'``; needs the ``pymetis`` package,
        installed with asestiff); ``'auto'``: METIS if pymetis imports, else
        minimum degree. The same preconditioner to round-off. Measured on 3D
        L = 15 Hessians: 9.5 M entries in L + U instead of 13 M, a
        factorisation 2.1× and a solve 4.4× faster on a network of 9288 dofs
        (no inclusions); 1.57 M instead of 1.84 M, 1.5× and 1.2× on a
        composite of 5430 (``benchmarks/composite_step.py``).
    precon_floor : float
        ``precon='block'``: the smallest eigenvalue of a block, relative to its
        largest, in (0, 1] (default 0.1: a node held by one bond has a rank-one
        block). Measured on the step of ``benchmarks/composite_step.py``:
        0.03, 0.1 and 0.3 take 2509, 2675 and 4148 iterations to fmax 1e-10.
    precon_reach : float
        Contacts the preconditioner anticipates (default 0: none, asestiff ≤ 0.9).
        With ``reach`` > 0 the repulsive pairs (node–inclusion, inclusion–inclusion,
        particle–particle) whose relative gap ℓ/σ − 1 is below ``reach`` count as
        touching in every preconditioner (their stiffness at contact, k n nᵀ;
        :meth:`asestiff.calculators.base.StiffCalculator.hessian`), and
        ``precon='block'`` takes one block per cluster of particles (and bodies)
        joined by such contacts instead of one per particle: the principal
        diagonal blocks and contact couplings on the cluster, shifted by
        ``precon_floor`` × the median block's largest eigenvalue, factorised
        (SuperLU, ``precon_dtype``) with the single blocks (:meth:`clustered_blocks`). This is what a
        detached inclusion needs: it is held only by stiff contacts (μ_R/r² = 25)
        with nodes that the soft network holds, so a block of its own makes it
        move at the contacts' stiffness, and every step that closes a contact is
        cut short by the line search. Measured (``benchmarks/detached_relax.py``,
        3D L = 10, φ0 = 0.4, four steps to ε = −0.1): reach 3e-4 takes 3.1× fewer
        iterations, 7.4× fewer evaluations and 2.5× less time; at L = 15 the step
        to −0.075 converges in < 10⁴ iterations where reach 0 exceeds 10⁵.
    c1, c2 : float
        Wolfe constants (sufficient decrease, strong curvature).

    Notes
    -----
    Stopping test: ``max_n |F_n| ≤ fmax`` (the per-particle force norm, as in
    ASE); there is no stopping on energy changes.

    Line search (Nocedal & Wright, Alg. 3.5/3.6) with trial α = 1 (capped so
    that no particle moves more than ``maxstep``). A step α is a descent step
    if φ(α) ≤ φ(0) + c1 α φ'(0) (Armijo), or, when the energy change is below
    round-off, |φ(α) − φ(0)| ≤ 1e-10 |φ(0)|, if the gradient-only condition
    φ'(α) ≤ (2 c1 − 1) φ'(0) holds (the approximate Wolfe test of Hager &
    Zhang, exact for a quadratic). In that regime the bracket is refined by
    secants on φ', not on energies. This is what lets a jammed packing reach
    fmax = 1e-10 where energy-based searches stall near 1e-8.
    """

    def __init__(self, atoms, logfile=None, trajectory=None, memory=20, maxstep=None,
                 precon=None, precon_shift=1e-3, precon_refresh=10, precon_max_age=None,
                 precon_dtype="float32", precon_order="auto", precon_floor=0.1, precon_reach=0.0,
                 c1=1e-4, c2=0.9, max_linesearch=40):
        if precon not in ("hessian", "exact", "block", None):
            raise ValueError(f"precon must be 'hessian', 'exact', 'block' or None, got {precon!r}")
        if not 0 < c1 < 0.5 or not c1 < c2 < 1:
            raise ValueError(f"need 0 < c1 < 0.5 and c1 < c2 < 1, got c1={c1}, c2={c2}")
        self.atoms = atoms
        calc = getattr(atoms, "calc", None)
        if isinstance(calc, StiffCalculator) and isinstance(atoms, Atoms) and not atoms.constraints:
            self._obj = _ArrayObjective(atoms)
        elif (isinstance(atoms, RigidBodyFilter)
              and isinstance(getattr(atoms.atoms, "calc", None), StiffCalculator)):
            self._obj = _RigidArrayObjective(atoms)
        else:
            self._obj = _ASEObjective(atoms)  # ASE's Optimizable interface
        if maxstep is None:
            scale = self._obj.length_scale()
            maxstep = 0.1 * scale if scale else 0.2
        if not maxstep > 0:
            raise ValueError(f"maxstep must be > 0, got {maxstep}")
        self.maxstep = float(maxstep)
        self.memory = LBFGSMemory(memory)
        if precon is not None and not self._obj.has_hessian:
            raise ValueError(f"precon={precon!r} needs an asestiff calculator on plain Atoms "
                             f"(no constraints) or on a RigidBodyFilter's atoms; "
                             f"{type(atoms).__name__} offers no Hessian")
        self.precon = precon
        self.precon_shift = float(precon_shift)
        self.precon_refresh = int(precon_refresh)
        self.precon_max_age = np.inf if precon_max_age is None else int(precon_max_age)
        self.block_age = 50 if precon_max_age is None else integer_at_least(
            precon_max_age, "precon_max_age", 1)
        if not (np.isfinite(precon_floor) and 0 < precon_floor <= 1):
            raise ValueError(f"precon_floor must be in (0, 1], got {precon_floor!r}")
        self.precon_floor = float(precon_floor)
        if isinstance(precon_reach, bool) or not (
                isinstance(precon_reach, numbers.Real) and np.isfinite(precon_reach)
                and precon_reach >= 0):
            raise ValueError(f"precon_reach must be a finite number >= 0, got {precon_reach!r}")
        self.precon_reach = float(precon_reach)
        if self.precon_reach and precon is None:
            raise ValueError("precon_reach: anticipated contacts are a preconditioner's; "
                             "pass precon='block', 'exact' or 'hessian' with it")
        if precon_dtype not in ("float64", "float32"):
            raise ValueError(f"precon_dtype must be 'float64' or 'float32', got {precon_dtype!r}")
        self.precon_dtype = np.dtype(precon_dtype)
        if precon_order not in PRECON_ORDERS:
            raise ValueError(f"precon_order must be one of {PRECON_ORDERS}, got {precon_order!r}")
        if precon_order == "metis":
            _factor._import_pymetis()
        elif precon_order == "auto":
            precon_order = "metis" if _factor._has_pymetis() else "mmd"
        self.precon_order = precon_order
        self._dof_order = None
        self.c1, self.c2 = float(c1), float(c2)
        self.max_linesearch = int(max_linesearch)
        self.observers = []
        self._nfact = 0
        self.nsteps = 0
        self.result = None
        self._owned = []  # files this optimizer opened: close() closes them, as ASE's does
        self._logfile = self._open_log(logfile)
        self._trajectory = None
        if trajectory is not None:
            self._trajectory = self._open_trajectory(trajectory)
            if isinstance(trajectory, (str, os.PathLike)):
                self._owned.append(self._trajectory)
            self.attach(self._trajectory.write, 1, self._trajectory_atoms())

    # -- ASE-style driver -----------------------------------------------------------

    def close(self):
        """Close the log and trajectory files this optimizer opened (not those passed open)."""
        while self._owned:
            self._owned.pop().close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _open_log(self, logfile):
        if logfile is None:
            return None
        if logfile == "-":
            return sys.stdout
        if hasattr(logfile, "write"):
            return logfile
        f = open(logfile, "a")
        self._owned.append(f)
        return f

    def _trajectory_atoms(self):
        atoms = self.atoms
        return getattr(atoms, "atoms", atoms)  # a filter writes its Atoms

    def _open_trajectory(self, trajectory):
        if isinstance(trajectory, (str, os.PathLike)):
            from ase.io import Trajectory

            return Trajectory(trajectory, "w")
        return trajectory

    def attach(self, function, interval=1, *args, **kwargs):
        """Call ``function(*args, **kwargs)`` every ``interval`` iterations."""
        self.observers.append((function, int(interval), args, kwargs))

    def _call_observers(self, x, last):
        """Call the due observers at x; returns where the objective was evaluated last."""
        due = [obs for obs in self.observers if self.nsteps % obs[1] == 0]
        if not due:
            return last
        last = self._sync(x, last)  # observers see the current atoms and their results
        for function, _, args, kwargs in due:
            function(*args, **kwargs)
        return last

    def _log(self, energy, fmax):
        if self._logfile is None:
            return
        t = time.strftime("%H:%M:%S")
        self._logfile.write(f"LBFGS: {self.nsteps:6d} {t} {energy:22.14e} {fmax:12.4e}\n")
        self._logfile.flush()

    def run(self, fmax=0.05, steps=100_000, energy_target=None, stop=None, stop_every=10):
        """Relax until ``max |F| ≤ fmax`` or ``steps`` iterations; True if converged.

        ``energy_target``: also stop (and count as converged) as soon as the
        energy is ≤ this value. Every accepted step lowers the energy, so the
        minimum this run would reach lies below the target too: protocols that
        only need to know *whether* a relaxed energy exceeds a threshold use it
        to skip the slow tail of relaxations into floppy, zero-energy states.
        ``stop``: a callable ``stop(energy, gradient, x) -> str or None``
        (flat arrays; gradient = −forces, x the positions of the optimised
        degrees of freedom) called after every ``stop_every``-th accepted step
        (default 10, on the compiled and the Python path alike: a test that
        costs an energy evaluation should not run every iteration); a
        non-empty string ends the run as converged with that message. This is
        how a protocol ends a relaxation once its outcome is decided.
        ``result.message`` says which test stopped the run.

        The record of the run is in :attr:`result` (an :class:`OptimizeResult`);
        a run that does not converge says why in ``result.message``.
        """
        _check_stop_every(stop, stop_every)
        if self._compiled_path_ok():
            return self._run_compiled(fmax, steps, energy_target, stop, check_every=stop_every)
        converged = False
        for converged in self.irun(fmax=fmax, steps=steps, energy_target=energy_target,
                                   stop=stop, stop_every=stop_every):
            pass
        return converged

    def _compiled_path_ok(self):
        """The compiled loop serves every run on an asestiff objective, with any
        preconditioner (:class:`_PreconSchedule`); observers, log and trajectory are
        served at its status returns."""
        obj = self._obj
        return (isinstance(obj, (_ArrayObjective, _RigidArrayObjective))
                and not getattr(self, "_python_loop", False)
                and obj.calc.verlet.default_skin > 0)

    def _run_compiled(self, fmax, steps, energy_target, stop, check_every=10):
        """:meth:`run` through :func:`asestiff.kernels.relax.lbfgs_iterations`.

        The algorithm of :meth:`irun` with its evaluations compiled too, with every
        preconditioner: the
        block-Jacobi inverse applied as a CSR matrix, the factorised Hessian by
        compiled triangular solves with SuperLU's factors
        (:func:`asestiff.optimize.factor.lu_arrays`), made anew by the schedule
        of :class:`_PreconSchedule`. Python only rebuilds the Verlet lists and
        the preconditioner when the kernel asks and calls ``stop`` every
        ``check_every`` iterations (:meth:`run`'s ``stop_every``).
        """
        target = _check_run_arguments(fmax, steps, energy_target)
        start = time.perf_counter()
        obj = self._obj
        calc, dim, cell, n = obj.calc, obj.dim, obj.cell, obj.n
        x, xa, rigid, head, lipschitz = obj.compiled_start()
        if not np.all(np.isfinite(x)):
            raise ValueError("positions contain NaN or inf")
        xa_nc = xa.reshape(n, dim)
        verlet = calc.verlet
        terms = verlet.ensure(xa_nc, cell)
        g = np.empty_like(x)
        e = _relax.objective(x, dim, rigid, *terms, xa, g)
        nfev = 1
        memory = self.memory.start(x.size)
        counters = np.zeros(3, np.int64)
        self._nfact = 0
        def signature():  # of the loop's current point, on its lists (no rebuild under it)
            with verlet.pinned():
                return calc.evaluate(xa_nc, cell, forces=False)["signature"]

        schedule = _PreconSchedule(self, obj, signature)
        h0 = schedule.start(x)
        out = np.array([e, _relax.row_norm_max(g, dim, head)])
        # Adaptive skin (_next_skin): every trial point stays within half a skin of
        # the list's reference, so steps are capped by it, and a rebuild costs
        # ~15 evaluations. While lists expire fast the skin grows, once they last
        # it shrinks back to the calculator's (shorter lists, cheaper evaluations).
        skin0 = verlet.skin_for(cell, dim)  # the calculator's, or less in a thin cell
        wide = max(skin0, 2.0 * self.maxstep * lipschitz)
        # Never so wide that the calculator cannot build its lists (a wrap must show as
        # a move; an inclusion must not meet its own image): 0.9 of its limit.
        skin_max = max(skin0, min(_SKIN_CAP * wide, 0.9 * calc.skin_limit(cell, dim)))
        last_build = 0
        message = ""
        status = None
        # Observers and the log see every iteration: the kernel then returns after each
        # one (CHECK), and stop() keeps its own stride.
        observing = bool(self.observers) or self._logfile is not None
        every = 1 if observing else (check_every if stop is not None else 0)
        settings = _kl.settings(fmax, target, self.maxstep, int(steps), every, self.c1, self.c2,
                                self.max_linesearch)
        base = self.nsteps
        seen = -1
        if observing:
            self._observe_compiled(x, xa, e, float(out[1]), 0, base)
            seen = 0
        if out[1] <= fmax or e <= target:
            status = _relax.CONVERGED if out[1] <= fmax else _relax.TARGET
        while status is None:
            if counters[0] >= int(steps):
                status = _relax.MAX_ITER
                break
            status = _relax.lbfgs_iterations(
                x, g, e, xa, (rigid, *terms), memory,
                _kl.geometry(dim, head, lipschitz, verlet.x_ref, 0.5 * verlet.skin),
                settings, h0, _kl.refresh(schedule.due, schedule.on_failure), out, counters)
            e = float(out[0])
            if observing and counters[0] > seen and status != _relax.REBUILD:
                seen = int(counters[0])
                self._observe_compiled(x, xa, e, float(out[1]), seen, base)
            if status in (_relax.REFRESH, _relax.CHECK, _relax.REBUILD):
                failed = status == _relax.REFRESH and counters[2] > 0
                h0 = schedule.update(x, int(counters[0]), h0, failed)
                if status == _relax.REFRESH:
                    status = None
            if status == _relax.REBUILD:
                skin = _next_skin(verlet.skin, counters[0] - last_build, skin0, wide, skin_max)
                terms = verlet.rebuild(xa_nc, cell, skin=skin)
                last_build = counters[0]
                # No re-evaluation: the old lists were still exact at x (every
                # point evaluated lies within half a skin of their reference).
                status = None
            elif status == _relax.CHECK:
                due = stop is not None and counters[0] % check_every == 0
                message = (stop(e, g, x) or "") if due else ""
                status = "stop" if message else None
        nit = int(counters[0])
        nfev += int(counters[1])
        fm = float(out[1])
        converged = status in (_relax.CONVERGED, _relax.TARGET, "stop")
        if status == _relax.CONVERGED:
            message = "converged"
        elif status == _relax.TARGET:
            message = f"energy {e:.3e} <= target {target:.3e}"
        elif status == _relax.MAX_ITER:
            message = f"not converged after {nit} iterations (fmax = {fm:.3e} > {fmax:.3e})"
        elif status == _relax.LS_FAILED:
            message = "line search failed three times in a row"
        elif status == _relax.NONFINITE:
            message = "energy became non-finite"
        self.nsteps = base + nit
        final = calc.evaluate(xa_nc, cell, forces=True)
        nfev += 1
        obj.compiled_finish(x, xa, final)
        self.result = OptimizeResult(converged=bool(converged), nit=nit, nfev=nfev, fmax=fm,
                                     energy=float(e), message=message,
                                     n_factorizations=self._nfact,
                                     seconds=time.perf_counter() - start)
        return bool(converged)

    def _observe_compiled(self, x, xa, energy, fmax, nit, base):
        """Log and call the due observers at the compiled loop's current point (iteration
        ``nit`` of this run), the atoms and calculator results synchronised first."""
        self.nsteps = base + nit
        self._log(energy, fmax)
        if any(self.nsteps % obs[1] == 0 for obs in self.observers):
            obj = self._obj
            # Pinned lists: neither this evaluation nor an observer that asks the atoms
            # for results may rebuild them under the loop (see VerletList.pinned).
            with obj.calc.verlet.pinned():
                out = obj.calc.evaluate(xa.reshape(obj.n, obj.dim), obj.cell, forces=True)
                obj.compiled_finish(x, xa, out)
                for function, interval, args, kwargs in self.observers:
                    if self.nsteps % interval == 0:
                        function(*args, **kwargs)

    def irun(self, fmax=0.05, steps=100_000, energy_target=None, stop=None, stop_every=10):
        """Generator form of :meth:`run`; yields the convergence flag each iteration.

        The one algorithm (:func:`asestiff.kernels.lbfgs.lbfgs_advance`) driven from
        Python: it returns for every evaluation, which is the objective's own (any ASE
        Optimizable; an asestiff calculator keeps its own Verlet lists), and after every
        iteration, for the tests, the log, the observers and the preconditioner's
        schedule (:class:`_PreconSchedule`). :meth:`run` on an asestiff objective runs
        the same iterations compiled.
        """
        target = _check_run_arguments(fmax, steps, energy_target)
        _check_stop_every(stop, stop_every)
        start = time.perf_counter()
        obj = self._obj
        x = np.ascontiguousarray(obj.x0(), dtype=float)
        if not np.all(np.isfinite(x)):
            raise ValueError("positions contain NaN or inf")
        e, g = obj.evaluate(x)
        dim, head = obj.rows()
        wi, wr, xs, gs = _kl.new_workspace(x, np.ascontiguousarray(g, dtype=float), e)
        state = (wi, wr, xs, gs, xs, np.empty(x.size), np.empty(self.memory.memory, np.int64))
        memory = self.memory.start(x.size)
        geometry = _kl.geometry(dim, head)  # the objective keeps its own lists: no cap
        # fmax < 0, no target, no limit, CHECK every step: the tests are made here, with
        # the objective's own norm.
        settings = _kl.settings(-1.0, -np.inf, self.maxstep, check_every=1, c1=self.c1,
                                c2=self.c2, max_ls=self.max_linesearch)
        counters = np.zeros(3, np.int64)
        out = np.array([e, 0.0])
        self._nfact = 0
        schedule = _PreconSchedule(self, obj, obj.signature)
        h0 = schedule.start(x)
        last = x  # where the objective was evaluated last: its results are of that point
        fm = obj.fmax(g)
        converged = fm <= fmax or e <= target
        message = ""
        self._log(e, fm)
        last = self._call_observers(x, last)
        yield converged
        while not converged and counters[0] < steps:
            status = _kl.lbfgs_advance(state, memory, geometry, settings, h0,
                                       _kl.refresh(schedule.due, schedule.on_failure), out,
                                       counters)
            if status == _kl.EVALUATE:
                last = xs[wi[_kl.TRIAL]].copy()
                f, gt = obj.evaluate(last)
                wr[_kl.F_TRIAL] = f
                gs[wi[_kl.TRIAL]] = gt
                continue
            x, g, e = xs[wi[_kl.CUR]].copy(), gs[wi[_kl.CUR]].copy(), float(wr[_kl.E])
            if status in (_kl.REFRESH, _kl.CHECK):
                failed = status == _kl.REFRESH and counters[2] > 0
                h0 = schedule.update(x, int(counters[0]), h0, failed)
            if status == _kl.REFRESH:
                continue
            if status == _kl.LS_FAILED:
                message = "line search failed three times in a row"
                break
            if status == _kl.NONFINITE:
                message = "energy became non-finite"
                break
            self.nsteps += 1  # CHECK: one accepted step
            fm = obj.fmax(g)
            converged = fm <= fmax or e <= target
            if not converged and stop is not None and counters[0] % stop_every == 0:
                message = stop(e, g, x) or ""
                converged = bool(message)
            self._log(e, fm)
            last = self._call_observers(x, last)
            yield converged
        nit = int(counters[0])
        if converged and not message:
            message = "converged" if fm <= fmax else f"energy {e:.3e} <= target {target:.3e}"
        elif not message:
            message = f"not converged after {nit} iterations (fmax = {fm:.3e} > {fmax:.3e})"
        nfev = 1 + int(counters[1]) + (not np.array_equal(last, x))
        self._sync(x, last)
        self.result = OptimizeResult(converged=bool(converged), nit=nit, nfev=nfev,
                                     fmax=fm, energy=float(e), message=message,
                                     n_factorizations=self._nfact,
                                     seconds=time.perf_counter() - start)
        if not converged:
            yield False

    def _sync(self, x, last):
        """The atoms at x, with the results of x (evaluated anew unless ``last`` is x)."""
        if not np.array_equal(last, x):
            self._obj.evaluate(x)
        self._obj.sync(x)
        return x

    # -- preconditioner ------------------------------------------------------------

    def factorise(self, x):
        """``(lu, order)``: SciPy's LU of (H̃ + s I)[order][:, order] at x (``order`` None:
        no dof order, SuperLU's own ordering), or None if nothing is active.

        H̃ is the exact Hessian (``precon='exact'``, s the smallest shift in ×10 steps from
        ``precon_shift`` × the smallest positive block trace that makes it positive
        definite) or its positive semidefinite approximation (``'hessian'``). Both
        loops' preconditioner (the compiled one solves with the factors itself).
        """
        obj = self._obj
        exact = self.precon == "exact"
        h = obj.hessian(x, psd=not exact, reach=self.precon_reach)
        # The trace of each particle's block is rotation invariant and at
        # least the stiffness of its weakest active term: a safe scale.
        trace = obj.block_traces(h.diagonal())
        positive = trace[trace > 0]
        if positive.size == 0:
            return None
        shift = self.precon_shift * positive.min()
        eye = sp.identity(h.shape[0], format="csr")
        order = None
        if self.precon_order == "metis":
            if self._dof_order is None or self._dof_order.size != h.shape[0]:
                self._dof_order = _nested_dissection(h, obj.dof_groups(h.shape[0]))
            order = self._dof_order
            h = h.tocsr()[order][:, order]
        for _ in range(12):
            lu = spla.splu((h + shift * eye).tocsc().astype(self.precon_dtype),
                           permc_spec="MMD_AT_PLUS_A" if order is None else "NATURAL",
                           diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
            self._nfact += 1
            # Symmetric permutation, no pivoting: U's diagonal has the
            # inertia of H̃ + sI (Sylvester). The exact Hessian of a
            # compressed network is indefinite away from its minimum.
            if not exact or np.all(lu.U.diagonal() > 0):
                break
            shift *= 10.0
        self.precon_shift_used = shift
        return lu, order

    def block_inverse(self, x):
        """CSR arrays ``(indptr, indices, data)`` of the block-Jacobi preconditioner at x.

        The inverse of each diagonal block of the positive semidefinite Hessian
        (one per particle, body translation or body rotation), its eigenvalues
        raised to at least ``precon_floor`` × the block's largest (or, for a block
        without stiffness, × the median of those): a node held by one bond has a
        rank-one block, whose soft directions the floor keeps finite.
        """
        parts, evals, typical = self._diagonal_parts(x)
        ndof = x.size
        indptr = np.zeros(ndof + 1, np.int64)
        rows, cols, vals = [], [], []
        for (dofs, b), (w, v) in zip(parts, evals):
            inv = _blocks.floored_inverse_blocks(w, v, self.precon_floor, typical,
                                                 np.empty_like(b))
            width = dofs.shape[1]
            rows.append(np.repeat(dofs, width, axis=1).ravel())
            cols.append(np.tile(dofs, (1, width)).ravel())
            vals.append(inv.ravel())
        rows, cols, vals = (np.concatenate(a) for a in (rows, cols, vals))
        order = np.lexsort((cols, rows))
        indices = np.ascontiguousarray(cols[order])
        data = np.ascontiguousarray(vals[order])
        indptr[1:] = np.cumsum(np.bincount(rows, minlength=ndof))
        return indptr, indices, data


    def _diagonal_parts(self, x):
        """The objective's diagonal blocks ``[(dofs, blocks)]``, their eigen-decompositions
        and the median of the blocks' largest eigenvalues (1 if none is positive)."""
        parts = [(dofs, b) for dofs, b in self._obj.diagonal_blocks(x, psd=True) if len(dofs)]
        evals = [_blocks.block_eigh(np.ascontiguousarray(b)) for _, b in parts]
        tops = np.concatenate([np.abs(w).max(axis=1) for w, _ in evals])
        typical = float(np.median(tops[tops > 0])) if np.any(tops > 0) else 1.0
        return parts, evals, typical

    def clustered_blocks(self, x):
        """SciPy's LU of the block preconditioner's matrix with contact clusters at x, or
        None if no cluster has two members (the plain :meth:`block_inverse` then).

        The dof groups (particles, body translations and rotations; ``dof_groups``)
        joined by a contact within ``precon_reach`` form clusters. A cluster's block is
        its groups' diagonal blocks of the positive semidefinite Hessian, the contacts'
        stiffness k n nᵀ (also of those not yet touching) on their two groups and −k n nᵀ
        between them, plus s I, s = ``precon_floor`` × the median block's largest
        eigenvalue (raised ×10 until the factorisation has positive pivots); other terms
        that couple two groups of a cluster (bonds, bends between its nodes) are left
        out, as block-Jacobi leaves them out everywhere. The other groups keep their
        floored diagonal blocks (:meth:`block_inverse`'s). Every part is positive
        semidefinite, so the matrix is positive definite; it costs the diagonal blocks,
        the contact list and one sparse factorisation, no Hessian.
        """
        obj = self._obj
        ndof = x.size
        group = obj.dof_groups(ndof)
        c = obj.contact_rows(x, self.precon_reach)
        a, b = c["a"].astype(np.int64), c["b"].astype(np.int64)
        if not len(a):
            return None
        n_groups = int(group.max()) + 1
        label = _blocks.contact_clusters(n_groups, a, b)
        members = np.bincount(label, minlength=n_groups)
        clustered = members[label] > 1                         # per group
        cluster = np.where(clustered, label, -1)[group]        # per dof, −1: single
        if np.all(cluster < 0):
            return None
        parts, evals, typical = self._diagonal_parts(x)
        rows, cols, vals = [], [], []

        def add(blocks, dofs_a, dofs_b):
            width = dofs_a.shape[1]
            rows.append(np.repeat(dofs_a, width, axis=1).ravel())
            cols.append(np.tile(dofs_b, (1, width)).ravel())
            vals.append(blocks.ravel())

        for (dofs, blk), (w, v) in zip(parts, evals):
            single = cluster[dofs[:, 0]] < 0
            if np.any(single):
                add(_blocks.floored_blocks(np.ascontiguousarray(w[single]),
                                           np.ascontiguousarray(v[single]), self.precon_floor,
                                           typical, np.empty_like(blk[single])),
                    dofs[single], dofs[single])
            if not np.all(single):
                add(blk[~single], dofs[~single], dofs[~single])
        # Each contact's k n nᵀ: its diagonal part where the Hessian has none yet (no
        # touch), and its coupling of the two groups in every case. A contact's dofs
        # are its groups' first dim dofs (a node's, a body's translation).
        dim = c["d"].shape[1]
        knn = contact_blocks(c["k"], c["d"])
        _, first = np.unique(group, return_index=True)  # first dof of each group
        dofs_a = first[a][:, None] + np.arange(dim)
        dofs_b = first[b][:, None] + np.arange(dim)
        near = c["gap"] >= 0
        add(knn[near], dofs_a[near], dofs_a[near])
        add(knn[near], dofs_b[near], dofs_b[near])
        add(-knn, dofs_a, dofs_b)
        add(-knn, dofs_b, dofs_a)
        base = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(ndof, ndof)).tocsc()
        in_cluster = (cluster >= 0).astype(float)
        shift = self.precon_floor * typical
        for _ in range(12):
            lu = spla.splu((base + sp.diags(shift * in_cluster)).tocsc().astype(self.precon_dtype),
                           permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options=dict(SymmetricMode=True))
            self._nfact += 1
            if np.all(lu.U.diagonal() > 0):
                return lu
            shift *= 10.0
        raise RuntimeError("precon_reach: the clustered block preconditioner has no positive "
                           "definite shift below 1e12 × its floor")


class _PreconSchedule:
    """When the compiled loop's preconditioner is made anew, and the new one.

    Both drivers' rules (:meth:`LBFGS.run` compiled, :meth:`LBFGS.irun`): the block-Jacobi
    inverse every ``precon_max_age`` iterations (default 50); the factorised Hessian
    (``'exact'``, ``'hessian'``) every ``precon_max_age`` iterations, after a failed
    line search (at the current point), and, for an objective whose set of active
    terms can change (plain atoms: contacts, taut ropes), when it has changed and the
    factor is at least ``precon_refresh`` iterations old, looked at every
    ``precon_refresh`` iterations. :attr:`due` is the iteration count at which the
    kernel returns REFRESH (0: never); :attr:`on_failure` whether it returns after a
    failed line search. ``signature()``: the active set at the driver's current point.
    """

    def __init__(self, opt, obj, signature):
        self.opt, self.obj, self._signature = opt, obj, signature
        self.kind = {"block": "block", "exact": "factor", "hessian": "factor"}.get(opt.precon)
        self.on_failure = self.kind == "factor"
        self.watch = self.kind == "factor" and isinstance(obj, _ArrayObjective)
        self.max_age = (opt.block_age if self.kind == "block"
                        else 0 if not np.isfinite(opt.precon_max_age) else int(opt.precon_max_age))
        self.made = self.looked = 0
        self.signature = None
        self.due = 0

    def _make(self, x, now):
        self.made = self.looked = now
        if self.kind == "block":
            lu = self.opt.clustered_blocks(x) if self.opt.precon_reach > 0 else None
            if lu is not None:
                return _relax.lu_preconditioner(_factor.lu_arrays(lu))
            return _relax.csr_preconditioner(*self.opt.block_inverse(x))
        if self.watch:
            self.signature = self._signature()
        factor = self.opt.factorise(x)
        if factor is None:  # nothing active: plain L-BFGS until something is
            return _relax.no_preconditioner()
        lu, order = factor
        return _relax.lu_preconditioner(_factor.lu_arrays(lu, order))

    def _next_due(self):
        due = [self.made + self.max_age] if self.max_age else []
        if self.watch:
            due.append(self.looked + self.opt.precon_refresh)
        self.due = min(due) if due else 0

    def start(self, x):
        """The preconditioner at the start point (``h0`` of the kernel)."""
        if self.kind is None:
            return _relax.no_preconditioner()
        h0 = self._make(x, 0)
        self._next_due()
        return h0

    def update(self, x, now, h0, failed):
        """``h0`` at iteration ``now`` of the run (a status return): made anew if due."""
        if self.kind is None or not (failed or (self.due and now >= self.due)):
            return h0
        age = now - self.made
        stale = failed or (self.max_age and age >= self.max_age)
        if not stale and self.watch:
            self.looked = now
            stale = self._signature() != self.signature and age >= self.opt.precon_refresh
        if stale:
            h0 = self._make(x, now)
        self._next_due()
        return h0


#: Adaptive skin of the compiled loop (:func:`_next_skin`): lists that lasted fewer
#: iterations than _SKIN_GROW_BELOW are rebuilt with a skin _SKIN_FACTOR wider
#: (at most _SKIN_CAP × 2 maxstep), lists that lasted more than _SKIN_SHRINK_ABOVE
#: with one _SKIN_FACTOR narrower (never below the calculator's skin). Measured
#: (CPU time, 5 seeds, N = 900-1000, benchmarks/minimizers.py cases): 2D jammed
#: 25-40% less time per iteration (a list lasted 10 iterations, now 40), 3D
#: jammed 10-15%, unjammed and rope-stretched states unchanged or faster.
_SKIN_GROW_BELOW, _SKIN_SHRINK_ABOVE, _SKIN_FACTOR, _SKIN_CAP = 20, 60, 1.5, 4.0


def _next_skin(skin, lasted, skin0, wide, skin_max):
    """Skin of the next Verlet build after a list that lasted ``lasted`` iterations.

    ``skin`` of the last build, ``skin0`` the calculator's, ``wide`` = 2 maxstep
    (so that maxstep, not the skin, limits steps): below 5 iterations at least
    ``wide`` (large moves, e.g. from a random start), then geometric growth and
    shrinkage between ``skin0`` and ``skin_max`` (constants above).
    """
    if lasted < _SKIN_GROW_BELOW:
        grown = _SKIN_FACTOR * skin
        if lasted < 5:
            grown = max(grown, wide)
        return min(grown, skin_max)
    if lasted > _SKIN_SHRINK_ABOVE:
        return max(skin / _SKIN_FACTOR, skin0)
    return skin


def _check_stop_every(stop, stop_every):
    if stop is not None and not (isinstance(stop_every, numbers.Integral) and stop_every >= 1):
        raise ValueError(f"stop_every must be a positive integer, got {stop_every!r}")


def _check_run_arguments(fmax, steps, energy_target):
    """Validate :meth:`LBFGS.run` arguments; returns the energy target (−inf if None)."""
    if not fmax > 0 and fmax != 0:
        raise ValueError(f"fmax must be >= 0, got {fmax}")
    integer_at_least(steps, "steps", 0)  # 2.5 or inf is no iteration count
    target = -np.inf if energy_target is None else float(energy_target)
    if np.isnan(target):
        raise ValueError("energy_target must be a number or None")
    return target
