"""Quasistatic uniaxial compression of rope-model samples: ε_c and ε_j.

Protocol (paper, "Rope model"): strain steps dε along the uniaxial axis with
zero lateral strain (generalized Lees-Edwards cell, :mod:`asestiff.cell`);
after each step the energy H = H_rope + H_repulsion is minimised with
:class:`asestiff.LBFGS`. Per step we record

    ε, H/V, H_rope/H, H_rep/H, max ℓ/ℓ_0 over ropes, taut ropes, contacts,
    and whether the relaxation converged.

Critical strains (:mod:`asestiff.cell`): ε_c is the first strain whose relaxed H/V
exceeds ``energy_threshold`` (1e-11); ε_j the first strain whose relaxed H/V
exceeds the threshold *and* whose H_rep/H exceeds ``repulsion_share`` (0.5).

Work the result does not need is skipped:

* A relaxation stops as soon as H/V ≤ ``floppy_fraction`` × threshold: every
  L-BFGS step lowers H, so the relaxed state is then certainly below the
  threshold (floppy) and the slow approach to H = 0 adds nothing. Default
  0.5: near ε_c most of a relaxation is the slow approach to H = 0; the
  residual left (H/V ≤ 5e-12) is relaxed by the next step anyway. The
  residual is a lag behind the quasistatic path, so the fraction is a
  protocol parameter, not only a classification test: ``benchmarks/
  rope_sweep.py`` compares 0.5 with 1 (the threshold itself: as accurate on
  its samples, 20 % faster in 3D, 10 % slower in 2D) and 1e-2 (reference).
* The run stops ``steps_after_jamming`` steps after ε_j.
* ``decide=True`` (default) also ends a relaxation once its classification
  is decided: H − C·R > threshold·V (stressed even if the energy still fell
  by C times the estimate R of what is left) and, until ε_j is found,
  |H_rep/H − s| > C·R/H with s = ``repulsion_share`` (the jamming
  criterion). R = |F|²/(2 k_min) is the energy a force F
  leaves on the softest rope, k_min = μ / max(λ_c ℓ_0) (:mod:`asestiff.cell`: a force
  f left on a taut rope leaves ~f² L/(2μ) of energy); C =
  ``decide_safety``. This is an estimate, not a bound (geometric soft modes
  can be softer than a rope): ``benchmarks/rope_sweep.py`` measures what it
  does to ε_c and ε_j against tight relaxations (``decide=False``).
  It is used only once ε_c has been found. Near ε_c the estimate fails:
  3D N = 1000, φ0 = 0.2, ε = −0.22 was declared stressed at H/V = 1.5e-11
  with C = 1 while its relaxed H/V is 8.5e-13 (the soft modes of a network at
  the brink of rigidity are far softer than one rope), which moved ε_c by
  0.03. So until ε_c is found every state that the floppy stop does not end
  is relaxed to ``fmax``, as in the paper.

Certain transitions (beyond the paper). A state's classification is
*certain* when relaxing further cannot change it: the relaxation converged
(fmax), or H/V is at or below the threshold (every L-BFGS step lowers H, so a
floppy-looking state stays floppy). A state ended above the threshold by
``max_iter`` or by the decided-state estimate is not: it might still fall
below the threshold (ε_c one step early) or change its H_rep/H (ε_j off by a
step). With ``certain=True`` every state that can decide a transition (each
state until ε_c is found, the first jammed state, the state before it, every
refinement trial) is relaxed on, without the estimate, until it is certain or
``settle_iter`` iterations are spent; each row says per transition whether it
is certain (``eps_c_certain``, ``eps_j_certain``) and why not
(``eps_c_reason``, ``eps_j_reason``). Only those states pay: the others keep
``max_iter`` and the estimate. The state before the jamming step is the
dearest of them (23–61 % of a 3D N = 1000 sample, ``benchmarks/
RESULTS_rope_sweep.md``), though the bisection's lower bracket is usually a
trial past it: ``bracket=True`` (the default since 0.6; 1.54× on such
samples) settles it only when it is that lower end, ε_j being certain when
both states that bracket it are.

Refinement (beyond the paper): when a transition is first seen at step k, the
state of step k−1 is restored and the first point past the criterion on the
grid of ``refine`` sub-steps of dε/refine up to ε_k is found by bisection: each
trial strains from the most compressed state known to be before the transition
(so every relaxation starts from a state on the quasistatic path, and strains
by at most half the coarse step): ⌈log2 K⌉ relaxations per transition instead
of up to K for a scan of the K sub-steps. ε_k itself is taken to pass (it did
on the coarse path). The sub-steps run on a copy with its own calculator, and the coarse run
continues from its own state at step k, so the coarse values are those of an
unrefined run. Both are reported.

Defaults, from ``benchmarks/rope_sweep.py`` (asestiff 0.3; 3D N = 1000 at
φ0 = 0.2, 0.4 and 2D N = 900 at φ0 = 0.4, 0.7, seed 0, against a reference
with dε = 0.005, every state fully relaxed, on the same samples; s/sample on
the 2-core Xeon with two samples running at once)::

                                          s/sample     max|Δε_c|     max|Δε_j|
    configuration                          3D     2D     3D     2D     3D     2D
    reference (dε 0.005, full relax)       682    239    0      0      0      0
    dε 0.01, coarsen 4, C = 1 (default)     28     16    0.005  0      0      0
    dε 0.01, coarsen 8                      24     15    0.005  0      0      0.01
    dε 0.01, coarsen 4, floppy_fraction 1   22     18    0.005  0      0      0
    dε 0.01, coarsen 4, C = 10              38     22    0.005  0      0      0.01
    dε 0.02, coarsen 2, refine 4            33     34    0      0      0.005  0

The default keeps the paper's resolution |dε| = 0.01 (0.005 is the rounding
to the reference's finer grid) at 1/24 (3D) and 1/15 (2D) of the reference's
cost. Two samples per case only.
"""

import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..cell import reference_cell_of
from ..structures import rope_packing
from ..calculators.base import finite_float, integer_at_least
from ..calculators.rope import (ENERGY_THRESHOLD, REPULSION_SHARE, RopeTerm, jammed,
                                rope_tensions, stressed)
from ..trajectory import TrajectoryWriter, trajectory_format
from .. import figures
from .quasistatic import QuasistaticPath
from .tasks import TaskSpec, register

__all__ = ["UniaxialCompression", "run_sample", "rope_tensions", "sample_digest",
           "ROPE_COMPRESSION"]


def _check_trajectory(trajectory):
    """``trajectory`` as given, or ``ValueError`` naming it (before any work is done)."""
    if trajectory is None:
        return None
    trajectory_format(trajectory)
    path = Path(trajectory)
    if not path.parent.is_dir():
        raise ValueError(f"trajectory: directory {str(path.parent)!r} does not exist")
    return trajectory


def _check_logfile(logfile):
    """``logfile`` as ASE's optimizers take it (None, '-', a path or a file), or ``ValueError``."""
    if logfile is None or callable(getattr(logfile, "write", None)):
        return logfile
    if isinstance(logfile, (str, os.PathLike)):
        if str(logfile) != "-" and not Path(logfile).parent.is_dir():
            raise ValueError(f"logfile: directory {str(Path(logfile).parent)!r} does not exist")
        return logfile
    raise ValueError(f"logfile must be None, '-' (stdout), a path or a file object, "
                     f"got {type(logfile).__name__}")


def _open_logfile(logfile):
    """(file, close) for :func:`_check_logfile`'s ``logfile``; close is None unless opened here."""
    if logfile is None or callable(getattr(logfile, "write", None)):
        return logfile, None
    if str(logfile) == "-":
        return sys.stdout, None
    fd = open(logfile, "a")  # appended to, as ASE's optimizers do
    return fd, fd.close


class UniaxialCompression:
    """Quasistatic uniaxial compression to beyond jamming.

    Parameters
    ----------
    atoms : ase.Atoms
        A rope-model sample with its :class:`~asestiff.RopeCalculator`
        (e.g. from :func:`asestiff.rope_packing`), at ε = 0. Modified in place.
    d_eps : float
        Strain step (< 0).
    eps_max : float
        Most compressed strain tried (in (−1, 0)).
    energy_threshold : float
        H/V above which a state is stressed (paper: 1e-11).
    repulsion_share : float
        H_rep/H above which a stressed state is jammed.
    fmax : float
        Force tolerance of each relaxation (:mod:`asestiff.cell`: ≤ 1e-9 for ε_c/ε_j).
    max_iter : int
        L-BFGS iterations per relaxation before it is declared unconverged.
    refine : int
        Sub-steps per coarse step in the refinement of ε_c and ε_j (0: off).
    steps_after_jamming : int
        Coarse steps run after ε_j before stopping.
    floppy_fraction : float
        A relaxation stops once H/V ≤ this × ``energy_threshold`` (in (0, 1];
        default 0.5; module docstring).
    decide, decide_safety : bool, float
        End relaxations whose classification is decided (module docstring).
    coarsen : int
        Between ε_c and ε_j (rope-stretched states, the expensive ones) take
        steps of ``coarsen × d_eps``; the step that first shows jamming is
        then refined with ``coarsen × max(refine, 1)`` sub-steps, so ε_j keeps
        the resolution |d_eps| (or |d_eps|/refine). ``eps_j_coarse`` is on the
        coarsened grid.
    certain : bool
        Relax every state that decides ε_c or ε_j until its classification
        is certain (module docstring, "Certain transitions"). Default True,
        as in the CLI (asestiff ≤ 0.7.0: False, 0.3's protocol; ``certain=False``
        gives it back). :func:`run_sample`, the task of
        :class:`~asestiff.PhaseDiagram`, keeps False as *its* default: a
        sweep's task key is its protocol dict, and the rows of a protocol that
        does not name ``certain`` (``PhaseDiagram(..., protocol={})``) were
        computed with False.
    settle_iter : int
        Iterations, in all, such a state may take (≥ ``max_iter``); past
        them the transition is reported as not certain. Default 5·10⁶
        (asestiff 0.6; 0.4-0.5: 2·10⁶, which left ε_c states at λ_c ≥ 1.2
        that converge after 1.6-1.8·10⁶ iterations capped:
        ``benchmarks/RESULTS.md``).
    bracket : bool
        With ``certain=True``: make the coarse state before the jamming step
        certain only if it is the lower end of the final bracket of the
        refinement (every trial jammed), after the bisection, instead of
        before it (default True since asestiff 0.6; False is 0.4-0.5's
        order; module docstring, "Certain transitions"). ε_j is then certain when the two states that
        bracket it are: the last one found not jammed and the first found
        jammed, each made certain; the bisection already takes the
        transition to be crossed once within the coarse step. The trials
        then start from that state as the coarse run left it (stopped by the
        decided-state estimate) rather than relaxed on, so a trial may end
        in another nearby minimum.
    refine_search : {'bisect', 'scan'}
        How a refinement finds the first sub-step past a transition: bisection
        (default, ⌈log2 K⌉ relaxations) or a scan of the K sub-steps from the
        start (asestiff ≤ 0.2; up to K relaxations).
    memory : int
        L-BFGS memory. Default 5: in these piecewise-quadratic landscapes old
        curvature pairs go stale as contacts open and ropes turn taut, so 5 pairs
        take as many iterations as 20 (3D N = 1000, φ0 = 0.3, ε to −0.15:
        107k vs 102k) at half the cost per iteration (the two-loop recursion
        over 20 pairs costs as much as the energy).
    trajectory : str, optional
        Written once per coarse step by
        :class:`asestiff.trajectory.TrajectoryWriter` (``*.traj``,
        ``*.xyz``, ``*.extxyz``): energy, forces, stress and the energy parts
        in every frame, the per-atom ``radii`` and ``tension`` (summed rope
        tension per particle; extxyz arrays, in ``.traj`` in
        ``info['arrays']``), and symbols that make ``ase gui`` draw the
        particles at their true sizes.
    logfile : file, str or path, optional
        One line per step: a file object (e.g. ``sys.stdout``), ``'-'`` for
        stdout, or a path (appended to, as by ASE's optimizers).

    Attributes (after :meth:`run`)
    ------------------------------
    steps : dict of (K,) arrays
        ``eps``, ``energy_density`` (H/V), ``rope_fraction``,
        ``repulsion_fraction``, ``max_stretch``, ``n_taut``, ``n_contacts``,
        ``converged``, ``nit``, ``fmax``, ``seconds``.
    eps_c, eps_j : float or None
        Best estimates (refined when ``refine`` > 0); None if not reached.
    eps_c_coarse, eps_j_coarse : float or None
        The values on the coarse grid of steps.
    eps_c_certain, eps_j_certain : bool or None
        Whether the transition is certain (None if not reached), and
        ``eps_c_reason``, ``eps_j_reason``: why not ('' if it is).
    atoms_eps_j : ase.Atoms or None
        The relaxed state at ``eps_j``, a copy without calculator: the
        refinement's first jammed sub-step when it moved ε_j below the coarse
        step, else the coarse jamming step (after any settling); None if not
        reached. (``atoms`` itself ends ``steps_after_jamming`` steps past it.)
    converged : bool
        Every relaxation met its stopping test.
    """

    def __init__(self, atoms, d_eps=-0.01, eps_max=-0.95, energy_threshold=ENERGY_THRESHOLD,
                 repulsion_share=REPULSION_SHARE, fmax=1e-9, max_iter=200_000, refine=0,
                 steps_after_jamming=2, floppy_fraction=0.5, decide=True, decide_safety=1.0,
                 memory=5, coarsen=4, refine_search="bisect", certain=True,
                 settle_iter=5_000_000, bracket=True, trajectory=None, logfile=None):
        if getattr(atoms, "calc", None) is None or not hasattr(atoms.calc, "ropes"):
            raise ValueError("atoms: need a RopeCalculator attached (see asestiff.rope_packing)")
        d_eps = finite_float(d_eps, "d_eps")
        eps_max = finite_float(eps_max, "eps_max")
        if not d_eps < 0:
            raise ValueError(f"d_eps must be < 0 (compression), got {d_eps}")
        if not d_eps > -1:
            raise ValueError(f"d_eps must be > -1 (eps = -1 collapses the cell), got {d_eps}")
        if not -1 < eps_max < 0 or eps_max > d_eps:
            raise ValueError(f"eps_max must lie in (-1, d_eps], got {eps_max}")
        for name, value in (("energy_threshold", energy_threshold), ("fmax", fmax)):
            if not finite_float(value, name) > 0:
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        # above 1 a stressed state could pass as floppy
        if not 0 < finite_float(floppy_fraction, "floppy_fraction") <= 1:
            raise ValueError(f"floppy_fraction must lie in (0, 1], got {floppy_fraction}")
        if not 0 < finite_float(repulsion_share, "repulsion_share") < 1:
            raise ValueError(f"repulsion_share must lie in (0, 1), got {repulsion_share}")
        refine = integer_at_least(refine, "refine", 0)
        steps_after_jamming = integer_at_least(steps_after_jamming, "steps_after_jamming", 0)
        max_iter = integer_at_least(max_iter, "max_iter", 1)
        memory = integer_at_least(memory, "memory", 1)
        coarsen = integer_at_least(coarsen, "coarsen", 1)
        settle_iter = integer_at_least(settle_iter, "settle_iter", 1)
        if settle_iter < max_iter:
            raise ValueError(f"settle_iter must be >= max_iter ({max_iter}), got {settle_iter}")
        if not isinstance(certain, (bool, np.bool_)):
            raise ValueError(f"certain must be True or False, got {certain!r}")
        if not isinstance(bracket, (bool, np.bool_)):
            raise ValueError(f"bracket must be True or False, got {bracket!r}")
        if not finite_float(decide_safety, "decide_safety") >= 1:
            raise ValueError(f"decide_safety must be >= 1, got {decide_safety}")
        if not (isinstance(decide, (bool, np.bool_))
                or (isinstance(decide, (int, np.integer)) and decide in (0, 1))):
            raise ValueError(f"decide must be True or False, got {decide!r}")
        self.atoms = atoms
        self.dim = atoms.calc.check_atoms(atoms)
        self.d_eps = float(d_eps)
        self.eps_max = float(eps_max)
        self.energy_threshold = float(energy_threshold)
        self.repulsion_share = float(repulsion_share)
        self.fmax = float(fmax)
        self.max_iter = int(max_iter)
        self.refine = int(refine)
        self.steps_after_jamming = int(steps_after_jamming)
        self.floppy_fraction = float(floppy_fraction)
        self.decide = bool(decide)
        self.memory = int(memory)
        if refine_search not in ("bisect", "scan"):
            raise ValueError(f"refine_search must be 'bisect' or 'scan', got {refine_search!r}")
        self.refine_search = refine_search
        self.coarsen = int(coarsen)
        self.decide_safety = float(decide_safety)
        self.certain = bool(certain)
        self.settle_iter = int(settle_iter)
        self.bracket = bool(bracket)
        calc = atoms.calc
        slack = RopeTerm.slack_lengths(calc)
        longest = float(np.max(slack)) if len(slack) else 1.0
        self._k_min = calc.mu / longest
        self.trajectory = _check_trajectory(trajectory)
        self.logfile = _check_logfile(logfile)
        self.reference_cell = reference_cell_of(atoms)
        self.path = QuasistaticPath(atoms, self.reference_cell, memory=self.memory)
        self.path.require_unstrained("UniaxialCompression")
        self.steps = None
        self.eps_c = self.eps_j = self.eps_c_coarse = self.eps_j_coarse = None
        self.eps_c_certain = self.eps_j_certain = None
        self.eps_c_reason = self.eps_j_reason = ""
        self.atoms_eps_j = None
        self._refined_atoms = None
        self.converged = None
        self._seeking_eps_c = True
        self.seconds = None

    def __repr__(self):
        return (f"UniaxialCompression(N={len(self.atoms)}, dim={self.dim}, d_eps={self.d_eps}, "
                f"eps_max={self.eps_max}, energy_threshold={self.energy_threshold}, "
                f"fmax={self.fmax}, refine={self.refine}, coarsen={self.coarsen}, "
                f"decide={self.decide}, decide_safety={self.decide_safety}, "
                f"floppy_fraction={self.floppy_fraction}, refine_search={self.refine_search!r}, "
                f"certain={self.certain}, settle_iter={self.settle_iter}, "
                f"bracket={self.bracket})")

    # -- one state -------------------------------------------------------------------

    def _relax(self, eps, settle=False):
        """Strain to ε (from the current state), relax, and measure (:meth:`_measure`)."""
        self.path.strain(eps)
        return self._measure(eps, self._relax_here(decide=True), settle)

    def _relax_here(self, decide=True, steps=None):
        """Relax the current state (the decided-state stop only with ``decide``)."""
        path = self.path
        volume = path.volume
        target = self.floppy_fraction * self.energy_threshold * volume
        decide = decide and self.decide and self._k_min > 0 and not self._seeking_eps_c
        stop = self._decision(volume) if decide else None
        return path.relax(self.fmax, self.max_iter if steps is None else steps,
                          energy_target=target, stop=stop)

    def _measure(self, eps, res, settle, nit=0, seconds=0.0):
        """The record of the relaxed current state; with ``settle``, first make it certain.

        A record is *certain* when its classification cannot change by
        relaxing further: it converged (fmax), or its H/V is at or below the
        threshold (L-BFGS only lowers H, so it stays floppy). A state stopped
        by the decided-state estimate or by ``max_iter`` above the threshold
        is not; ``settle`` relaxes it on, without the estimate, until it is
        or ``settle_iter`` iterations are spent in all.
        """
        path = self.path
        volume = path.volume
        nit += res.nit
        seconds += res.seconds
        kind = self._stop_kind(res)
        out = path.evaluate()
        energy = out["energy"]
        certain = kind in ("converged", "floppy") or energy <= self.energy_threshold * volume
        # A failed line search is not retried: more iterations would not help.
        if settle and not certain and kind != "failed" and nit < self.settle_iter:
            res = self._relax_here(decide=False, steps=self.settle_iter - nit)
            return self._measure(eps, res, False, nit, seconds)
        stretch, _, _ = rope_tensions(path.atoms)
        share = (lambda part: part / energy if energy > 0 else 0.0)
        return dict(eps=eps, energy_density=energy / volume,
                    rope_fraction=share(out["energy_rope"]),
                    repulsion_fraction=share(out["energy_repulsion"]),
                    max_stretch=float(stretch.max()) if stretch.size else 1.0,
                    n_taut=out["n_taut"], n_contacts=out["n_contacts"],
                    converged=res.converged, nit=nit, fmax=res.fmax, seconds=seconds,
                    certain=bool(certain), stop=kind)

    @staticmethod
    def _stop_kind(res):
        """How a relaxation ended: 'converged', 'floppy' (energy target), 'decided',
        'capped' (``max_iter``) or 'failed' (line search, non-finite energy)."""
        if not res.converged:
            return "capped" if res.message.startswith("not converged after") else "failed"
        if res.message == "converged":
            return "converged"
        if res.message.startswith("decided"):
            return "decided"
        return "floppy"

    def _settle(self, rec):
        """``rec`` of the current state, made certain if it is not (:meth:`_measure`)."""
        if (rec["certain"] or not self.certain or rec["stop"] == "failed"
                or rec["nit"] >= self.settle_iter):
            return rec
        res = self._relax_here(decide=False, steps=self.settle_iter - rec["nit"])
        return self._measure(rec["eps"], res, True, rec["nit"], rec["seconds"])

    def _reason(self, rec, what):
        """Why a transition decided at ``rec`` is not certain ('' if it is)."""
        if rec["certain"]:
            return ""
        ratio = rec["energy_density"] / self.energy_threshold
        how = {"capped": f"capped at {rec['nit']} iterations (fmax {rec['fmax']:.2g})",
               "failed": f"ended by a failed line search after {rec['nit']} iterations "
                         f"(fmax {rec['fmax']:.2g})"}.get(rec["stop"],
                                                          "stopped by the decided-state estimate")
        return (f"{what}: the state at eps = {rec['eps']:.4g} {how}, "
                f"H/V = {rec['energy_density']:.3g} ({ratio:.3g} x threshold)")

    def _decision(self, volume):
        """The ``stop`` test of :meth:`LBFGS.run` for ``decide=True``.

        LBFGS calls it every ``stop_every`` (10) iterations; it must not
        throttle itself again (it did: every 100 iterations on the compiled
        path).
        """
        threshold = self.energy_threshold * volume
        safety, k_min, share = self.decide_safety, self._k_min, self.repulsion_share
        calc, cell, dim = self.path.atoms.calc, self.path.atoms.cell.array, self.dim

        def stop(energy, gradient, x):
            if energy <= threshold:
                return None
            rest = safety * float(gradient @ gradient) / (2.0 * k_min)
            if energy - rest <= threshold:
                return None
            if self.eps_j_coarse is not None:
                return "decided: stressed"
            parts = calc.evaluate(x.reshape(-1, dim), cell, forces=False)
            # settled on the side of the jamming criterion (_jammed) it is on
            if abs(parts["energy_repulsion"] / energy - share) > rest / energy:
                return "decided: stressed, H_rep/H settled"
            return None
        return stop

    def _stressed(self, rec):
        return stressed(rec["energy_density"], self.energy_threshold)

    def _jammed(self, rec):
        return jammed(rec["energy_density"], rec["repulsion_fraction"], self.energy_threshold,
                      self.repulsion_share)

    # -- refinement --------------------------------------------------------------------

    def _refine(self, saved, eps_lo, eps_hi, test, n_sub, lo_rec=None, what="transition"):
        """First point of the grid ε_lo + (ε_hi − ε_lo) k/n_sub, k = 1..n_sub, passing ``test``.

        From ``saved`` (the state at ε_lo, which does not pass); ε_hi is taken
        to pass. ``refine_search='bisect'``: bisection, every trial strained
        from the most compressed state known not to pass; ``'scan'``: sub-steps
        k = 1, 2, ... from ε_lo. Runs on a copy of the atoms with its own
        calculator, so the coarse run (positions, Verlet lists) is untouched.

        With ``certain=True`` every trial is made certain, and so is the
        state at ε_lo when its record ``lo_rec`` is not (it was ended by the
        decided-state estimate): first, or with ``bracket=True`` only if it
        ends as the lower end of the bracket. Returns the value, the records,
        and why the value is not certain ('' if it is); ``_refined_atoms`` is
        then a copy of the state at the value, or None when it is ε_hi (the
        caller's state).
        """
        main = self.path
        sub = main.copy()
        sub.restore(saved)
        records = []
        reasons = []
        lo, hi = 0, n_sub
        self.path = sub
        self._refined_atoms = None

        def settle_lower(lo_rec):
            """``lo_rec`` made certain (the current state is the one at ε_lo), or the
            reason why the transition is at or before ε_lo."""
            rec = self._settle(lo_rec)
            records.append(rec)
            if test(rec):
                self._refined_atoms = sub.atoms.copy()
                return rec, (f"{what}: the state at eps = {eps_lo:.4g} before it passes once "
                             "relaxed further (the transition is at or before it)")
            return rec, ""

        settle_first = (lo_rec is not None and not lo_rec["certain"] and self.certain
                        and not self.bracket)
        try:
            if settle_first:
                lo_rec, passed = settle_lower(lo_rec)
                if passed:
                    return eps_lo, records, passed
            if lo_rec is not None and not self.bracket:
                reasons.append(self._reason(lo_rec, what))
            while hi - lo > 1:
                k = (lo + hi) // 2 if self.refine_search == "bisect" else lo + 1
                before = sub.save()
                # Every trial decides the refined value: made certain (certain=True).
                rec = self._relax(eps_lo + (eps_hi - eps_lo) * k / n_sub, settle=self.certain)
                records.append(rec)
                reasons.append(self._reason(rec, what))
                if test(rec):
                    hi = k
                    # the state at the value so far (a copy: no relaxation changes)
                    self._refined_atoms = sub.atoms.copy()
                    sub.restore(before)  # back to the state at lo
                else:
                    lo = k
            if self.bracket and lo == 0 and lo_rec is not None:
                # The state at ε_lo is the lower end of the bracket: it decides too.
                if self.certain and not lo_rec["certain"]:
                    sub.restore(saved)
                    lo_rec, passed = settle_lower(lo_rec)
                    if passed:
                        return eps_lo, records, passed
                reasons.append(self._reason(lo_rec, what))
        finally:
            self.path = main
        return eps_lo + (eps_hi - eps_lo) * hi / n_sub, records, "; ".join(r for r in reasons if r)

    # -- the run -------------------------------------------------------------------------

    def run(self):
        """Compress step by step; returns self.

        Once per instance: the run leaves the atoms compressed past jamming and
        the attributes are its results, so a second call raises
        ``RuntimeError`` (make a new :class:`UniaxialCompression` from a fresh
        sample instead).
        """
        if getattr(self, "_running", False):
            raise RuntimeError("UniaxialCompression.run() was already called: it compresses "
                               "its atoms once (they are now past jamming); build a fresh "
                               "sample and a new UniaxialCompression to run again")
        self._running = True
        start = time.perf_counter()
        self._log_file, close_log = _open_logfile(self.logfile)
        try:
            writer = self._open_trajectory()
            return self._run(start, writer)
        finally:
            if close_log is not None:
                close_log()
            self._log_file = None

    def _run(self, start, writer):
        # A schedule (steps of d_eps, `coarsen` of them at once between ε_c and ε_j), the
        # relaxation with this protocol's stopping tests, a measurement that decides and
        # refines the transitions, and a stop some steps after jamming, on the one path.
        records, self.refinements = [], []
        self._seeking_eps_c = True  # no decided-state stops until ε_c is known
        last = dict(state=self.path.save(), eps=0.0, after_jam=None, factor=1)

        def schedule():
            k = 0  # strain in units of d_eps
            k_max = int(np.floor(self.eps_max / self.d_eps + 1e-9))
            while True:
                stretching = self.eps_c_coarse is not None and self.eps_j_coarse is None
                k_new = min(k + (self.coarsen if stretching else 1), k_max)
                if k_new <= k:
                    return
                last["factor"], k = k_new - k, k_new
                yield k * self.d_eps, 0.0

        def measure(path, res):
            eps = path.eps
            # With certain=True a state that may be ε_c (every state until it is
            # found) is relaxed until its classification is certain.
            rec = self._measure(eps, res, settle=self.certain and self._seeking_eps_c)
            if self.eps_j_coarse is None and self._jammed(rec):
                rec = self._settle(rec)  # the first jammed state decides ε_j
            records.append(rec)
            self._log(rec)
            if writer is not None:
                writer(rec)
            prev_state, prev_eps = last["state"], last["eps"]
            if self.eps_c_coarse is None and self._stressed(rec):
                self.eps_c_coarse = eps
                self.eps_c = eps
                reason = self._reason(rec, "eps_c")
                if self.refine:
                    self.eps_c, sub, why = self._refine(prev_state, prev_eps, eps, self._stressed,
                                                        self.refine, what="eps_c")
                    self.refinements.extend(sub)
                    reason = "; ".join(r for r in (reason, why) if r)
                self.eps_c_certain, self.eps_c_reason = not reason, reason
                self._seeking_eps_c = False
            if self.eps_j_coarse is None and self._jammed(rec):
                self.eps_j = eps
                self.atoms_eps_j = self.path.atoms.copy()
                reason = self._reason(rec, "eps_j")
                n_sub = max(self.refine, 1) * last["factor"]
                # The state before decides too: it was not jammed, but perhaps only by
                # the decided-state estimate (records[-2] is its record).
                lo_rec = records[-2] if len(records) > 1 else None
                if n_sub > 1 or (self.certain and lo_rec is not None and not lo_rec["certain"]):
                    # before eps_j_coarse is set: sub-steps settle H_rep/H
                    self.eps_j, sub, why = self._refine(prev_state, prev_eps, eps, self._jammed,
                                                        n_sub, lo_rec=lo_rec, what="eps_j")
                    self.refinements.extend(sub)
                    if self._refined_atoms is not None:
                        self.atoms_eps_j = self._refined_atoms
                elif lo_rec is not None:
                    why = self._reason(lo_rec, "eps_j")
                else:
                    why = ""
                reason = "; ".join(r for r in (reason, why) if r)
                self.eps_j_certain, self.eps_j_reason = not reason, reason
                self.eps_j_coarse = eps
                last["after_jam"] = 0
            elif last["after_jam"] is not None:
                last["after_jam"] += 1
            if not done(rec):
                last["state"], last["eps"] = self.path.save(), eps
            return rec

        def done(rec):
            return last["after_jam"] is not None and last["after_jam"] >= self.steps_after_jamming

        self.path.sweep(schedule(), measure, stop=done,
                        relax=lambda path: self._relax_here(decide=True))
        # 'stop' (how each relaxation ended) stays in the log: string arrays do not store.
        keys = [key for key in records[0] if key != "stop"] if records else ()
        self.steps = {key: np.array([r[key] for r in records]) for key in keys}
        self.converged = bool(all(r["converged"] for r in records + self.refinements))
        self.seconds = time.perf_counter() - start
        if self._close is not None:
            self._close()
        return self

    def to_dict(self):
        """Scalars (None where not reached) and per-step arrays, for storage."""
        if self.steps is None:
            raise RuntimeError("call run() first")
        return dict(eps_c=self.eps_c, eps_j=self.eps_j, eps_c_coarse=self.eps_c_coarse,
                    eps_j_coarse=self.eps_j_coarse, eps_c_certain=self.eps_c_certain,
                    eps_j_certain=self.eps_j_certain, eps_c_reason=self.eps_c_reason,
                    eps_j_reason=self.eps_j_reason, converged=self.converged,
                    n_unconverged=int(np.sum(~self.steps["converged"]))
                    + sum(not r["converged"] for r in self.refinements),
                    seconds=self.seconds, steps=dict(self.steps))

    def row(self):
        """The result as one row of the rope-model figures (:mod:`asestiff.plot`): the
        scalars of :meth:`to_dict` with ``dim``, ``n``, ``phi0``, ``lambda_c``, and the
        per-step arrays as ``data``. :func:`asestiff.plot.compression_plot` draws it (the
        per-step H/V against ε with ε_c and ε_j marked)."""
        result = self.to_dict()
        steps = result.pop("steps")
        return dict(result, dim=self.dim, n=len(self.atoms), data=steps,
                    phi0=self.atoms.info.get("phi0", float("nan")),
                    lambda_c=self.atoms.calc.lambda_c)

    def plot(self, ax=None, quantity="energy_density"):
        """Per-step ``quantity`` against ε with ε_c and ε_j marked; returns the Axes
        (:func:`asestiff.plot.compression_plot`, drawn through the figure plug-in
        :mod:`asestiff.figures`: a protocol imports no figure code, and
        matplotlib is loaded on first use)."""
        return figures.draw("compression", self, ax=ax, quantity=quantity)

    # -- output ----------------------------------------------------------------------------

    def _log(self, rec):
        log = getattr(self, "_log_file", None)
        if log is None or rec is None:
            return
        log.write(
            f"eps {rec['eps']:7.3f}  H/V {rec['energy_density']:10.3e}  "
            f"rope {rec['rope_fraction']:5.3f}  rep {rec['repulsion_fraction']:5.3f}  "
            f"taut {rec['n_taut']:5d}  contacts {rec['n_contacts']:5d}  "
            f"nit {rec['nit']:6d}  {'ok' if rec['converged'] else 'NOT CONVERGED'}\n")
        log.flush()

    def _open_trajectory(self):
        """One frame per coarse step through :class:`asestiff.trajectory.TrajectoryWriter`."""
        self._close = None
        if self.trajectory is None:
            return None
        writer = TrajectoryWriter(self.trajectory, self.atoms)
        self._close = writer.close

        def write(rec):
            writer.write(info={key: rec[key] for key in
                               ("eps", "energy_density", "rope_fraction", "repulsion_fraction")})
        # Frame 0: the sample as built at ε = 0 (stress-free; the protocol does not relax it).
        out = self.path.evaluate()
        energy = out["energy"]
        write(dict(eps=0.0, energy_density=energy / self.path.volume,
                   **{f"{part}_fraction": out[f"energy_{part}"] / energy if energy > 0 else 0.0
                      for part in ("rope", "repulsion")}))
        return write


def sample_digest(atoms):
    """16 hex digits identifying a rope-model sample: its positions, cell, radii and ropes.

    Two rows describe the same sample only if their digests agree: a change of
    the packing code gives other samples for the same seed (asestiff 0.1 and
    0.2 did), and comparisons between protocols must be made on one sample.
    """
    calc = atoms.calc
    h = hashlib.sha1()
    for array in (atoms.positions, atoms.cell.array, calc.radii, calc.ropes, calc.shifts,
                  calc.rest_lengths):
        h.update(np.ascontiguousarray(array).tobytes())
    return "s" + h.hexdigest()[:15]


def run_sample(dim, n, phi0, lambda_c=1.0, seed=0, mu=1e-5, mu_p=1.0, growth_steps=20,
               trajectory=None, certain=False, **protocol):
    """Build one sample, compress it, and return a record for :mod:`asestiff.store`.

    ``certain`` and ``protocol`` go to :class:`UniaxialCompression`. Returns
    ``{'atoms': the state at ε_j (no calculator), 'key_value_pairs': {...},
    'data': {...}}`` with key-value pairs dim, n, phi0, lambda_c, seed, mu,
    mu_p, the protocol parameters, ``sample`` (:func:`sample_digest` of the
    packing), eps_c, eps_j, eps_c_coarse, eps_j_coarse
    (None when not reached), converged, n_unconverged, seconds; data holds
    the per-step arrays. The atoms are the relaxed state at ε_j
    (:attr:`UniaxialCompression.atoms_eps_j`: what a row shows in ``ase gui``),
    or the last, most compressed state where ε_j was not reached; they carry
    ``arrays['radii']``.

    ``certain`` defaults to **False** here, unlike :class:`UniaxialCompression`
    (True): this is the task function of :class:`~asestiff.PhaseDiagram`, whose
    task keys hash the protocol dict, and the rows of a protocol that does not
    name ``certain`` (``protocol={}``, ``benchmarks/rope_sweep.py``'s 0.3
    configurations) were computed with False; a True default would give other
    results under those keys. Name it in the protocol (the CLI passes
    ``certain=True``).
    """
    start = time.perf_counter()
    atoms = rope_packing(dim, n, phi0, seed, lambda_c=lambda_c, mu=mu, mu_p=mu_p,
                         growth_steps=growth_steps)
    seconds_packing = time.perf_counter() - start
    digest = sample_digest(atoms)
    comp = UniaxialCompression(atoms, trajectory=trajectory, certain=certain, **protocol).run()
    result = comp.to_dict()
    steps = result.pop("steps")
    kvp = dict(dim=int(dim), n=int(n), phi0=float(phi0), lambda_c=float(lambda_c),
               seed=int(seed), mu=float(mu), mu_p=float(mu_p), n_ropes=len(atoms.calc.ropes),
               d_eps=comp.d_eps, force_tol=comp.fmax, refine=comp.refine, decide=comp.decide,
               certain=comp.certain,
               energy_threshold=comp.energy_threshold, seconds_packing=seconds_packing,
               sample=digest)
    kvp.update(result)
    kvp["seconds"] = time.perf_counter() - start
    # The state at ε_j, what a user looks at (the run ends steps_after_jamming past it).
    final = (comp.atoms_eps_j if comp.atoms_eps_j is not None else atoms).copy()
    final.calc = None
    final.info = {}
    data = dict(steps)
    final.arrays["radii"] = atoms.calc.radii.copy()
    return dict(atoms=final, key_value_pairs=kvp, data=data)


#: The rope model's compression task (:func:`run_sample`): a packing of ``n`` particles
#: in ``dim`` dimensions at initial fraction ``phi0`` with rope slack ``lambda_c``, seed
#: ``seed`` (defaults from :func:`run_sample`'s signature). The model's first protocol:
#: the protocol name is implied and, like the model name, not in the key, so the keys are
#: those asestiff <= 0.3 wrote. The store's default schema and ``asestiff.store.ROPE_SCHEMA``.
#: Its code is pinned at 0.6: asestiff 0.7 changed the composite's results only (which
#: linear-response moduli are flagged). Bump the pin with any change to the rope
#: model's results.
ROPE_COMPRESSION = register(
    TaskSpec("rope", "compression", run_sample,
             [("dim", int), ("n", int), ("phi0", float), "lambda_c", "seed"],
             implied_protocol=True, key_includes_model=False, code="0.6",
             rows_without_model=True),
    store_name="ROPE_SCHEMA", default=True)
