r"""Rheology of the fiber composite: G(ε) under uniaxial compression and extension.

The paper's protocol (Methods, "Rheology simulation"): from the relaxed state
at ε = 0, uniaxial strain is applied in steps of dε with zero lateral strain
(:class:`~asestiff.QuasistaticPath`; inclusion centres affinely, anchors
rigidly through :class:`~asestiff.RigidBodyFilter`), each state is relaxed,
and at every step the shear modulus G is measured
(:class:`~asestiff.ShearModulus`: the paper's ±dγ secant, or the exact
linear-response modulus) together with

- the energy shares H_S/H, H_B/H, H_R/H and the energy density H/V;
- the nonaffinity Γ of the inclusion centres (:func:`nonaffinity`);
- the largest bond stretch max ℓ/ℓ0 (Fig. S11), of all bonds and of the bonds that
  do not bridge two inclusions (:func:`bridging_bonds`);
- the relaxation's convergence, iterations and time.

Compression goes from 0 to ``eps_min`` and stops after the first *jammed*
step, H_R/H > ``jam_fraction`` (the rope model's criterion, with the
inclusions' repulsion in the role of the particles'); extension goes from 0
to ``eps_max``. The default ½ is the rope model's, where the ropes are soft
(μ = 1e-5 against μ_p = 1); in the composite (μ = 1, μ_R = 100) the contacts
of nearly touching inclusions can hold half of a still small energy well
before the inclusions jam (3D L = 15, φ0 = 0.5: H_R/H = 0.53 at ε = −0.075,
ε_j = φ0/0.64 − 1 = −0.22), so pass ``jam_fraction=0.95`` (or a strain range)
to compress dense composites to jamming. The two branches start from the same relaxed ε = 0 state
and are independent, so a sweep runs them as separate tasks
(``branch='compression'`` or ``'extension'``) and either can be rerun alone.

:func:`run_rheology` is the task function of a sweep
(:class:`RheologySweep`, rows as in :mod:`asestiff.store`; its task spec
:data:`FIBER_RHEOLOGY`, whose schema is ``asestiff.store.FIBER_SCHEMA``).
"""

import hashlib
import os
import pickle
import sys
import time
import warnings

import numpy as np

from .._version import code_digest
from ..structures import fiber_network
from ..cell import deformation_gradient
from ..calculators.base import finite_float, integer_at_least
from ..calculators.fiber import FIBER_DEFAULTS
from ..defaults import RHEOLOGY_DGAMMA, RHEOLOGY_METHOD
from .quasistatic import QuasistaticPath
from .shear import METHODS, ShearModulus
from .sweep import ProductSweep, _parameter, as_tuple
from .tasks import TaskSpec, register

__all__ = ["Rheology", "RheologySweep", "nonaffinity", "bridging_bonds", "run_rheology",
           "step_logger", "BRANCHES", "STEP_FIELDS", "FIBER_RHEOLOGY"]

BRANCHES = ("compression", "extension", "both")

#: The :class:`~asestiff.QuasistaticPath` options that ``Rheology(relax=...)`` passes on.
_RELAX_OPTIONS = ("warmup_fmax", "precon_max_age", "precon_dtype", "precon_order", "precon", "warmup",
                  "memory", "block_memory", "contact_reach")

#: H/V at or below which a state's energy is round-off (a stress-free network is
#: built at H/V ~ 1e-33; the first strain step of 0.01 gives > 1e-10): its energy
#: shares are then NaN, not the ratio of two round-off numbers.
ROUNDOFF_ENERGY_DENSITY = 1e-20

#: Per-step record of :class:`Rheology` (each a float or a bool); ``G_<method>``
#: and ``G_<method>_converged`` are added for every method measured, and with the
#: Hessian ``G_hessian_negative_pivots`` (> 0: not a minimum; −1: the solve
#: failed) and ``G_hessian_residual``.
STEP_FIELDS = ("eps", "G", "G_converged", "energy_density", "stretch_fraction",
               "bend_fraction", "repulsion_fraction", "nonaffinity", "max_stretch",
               "max_stretch_fibers", "n_contacts", "converged", "fmax", "nit", "nfev",
               "seconds", "seconds_G")


def nonaffinity(positions, affine_positions, r, eps):
    r"""The nonaffinity Γ of a set of particles (the paper's eq. for Γ):

    .. math:: Γ(ε) = \frac{⟨|\vec u_i(ε) − \vec u_{i,\rm aff}(ε)|^2⟩}{r^2 ε^2}

    Parameters
    ----------
    positions : (K, d) float
        The relaxed positions u_i(ε), *unwrapped* (continuous along the path).
    affine_positions : (K, d) float
        The positions under the affine deformation of the initial configuration,
        Λ(ε) x_i(0).
    r : float
        Particle (inclusion) radius, > 0.
    eps : float
        The applied strain, ≠ 0.

    Each set is shifted so that its mean is the origin (the paper's rule for
    periodic systems: a uniform translation is not a rearrangement). Returns
    NaN for an empty set; ``d_Γ = r |ε| √Γ`` is the mean nonaffine distance.
    """
    x = np.asarray(positions, dtype=float)
    xa = np.asarray(affine_positions, dtype=float)
    if x.ndim != 2 or x.shape != xa.shape:
        raise ValueError(f"positions and affine_positions must be (K, d) arrays of one shape, "
                         f"got {x.shape} and {xa.shape}")
    r = finite_float(r, "r")
    if r <= 0:
        raise ValueError(f"r must be > 0, got {r}")
    eps = finite_float(eps, "eps")
    if eps == 0:
        raise ValueError("eps must be nonzero (Γ is normalised by ε²)")
    if not len(x):
        return float("nan")
    du = (x - x.mean(axis=0)) - (xa - xa.mean(axis=0))
    return float((du**2).sum(axis=1).mean() / (r * r * eps * eps))


def bridging_bonds(atoms):
    """(M,) bool: the bonds of ``atoms.calc`` whose two ends belong to two different rigid
    bodies (``atoms.arrays['body']``), i.e. segments bridging the gap between two inclusions.

    Their rest lengths are the gaps (≥ the builder's ``min_segment``), so a small change of
    a gap stretches them by large factors: ``max_stretch_fibers`` (per step) is max ℓ/ℓ0
    without them, the network's own stretch (Fig. S11's question).
    """
    bonds = np.asarray(atoms.calc.bonds)
    body = atoms.arrays.get("body")
    if body is None or not len(bonds):
        return np.zeros(len(bonds), bool)
    b0, b1 = np.asarray(body)[bonds[:, 0]], np.asarray(body)[bonds[:, 1]]
    return (b0 >= 0) & (b1 >= 0) & (b0 != b1)


def _methods(method):
    methods = (method,) if isinstance(method, str) else tuple(method)
    if not methods or any(m not in METHODS for m in methods) or len(set(methods)) != len(methods):
        raise ValueError(f"method must be one of {METHODS} or a sequence of distinct ones, "
                         f"got {method!r}")
    return methods


class Rheology:
    """G(ε) and the energy shares along a quasistatic uniaxial strain sweep.

    Parameters
    ----------
    atoms : ase.Atoms
        A fiber network or composite with its :class:`~asestiff.FiberCalculator`
        (any asestiff system works), stress-free as built or not: the state at
        ε = 0 is relaxed first. Not modified (the sweep runs on a copy).
    branch : {'both', 'compression', 'extension'}
    d_eps : float
        Strain step magnitude (> 0; the paper's 0.01), used in both directions.
    fine_d_eps, fine_until : float, optional
        A finer first segment: steps of ``fine_d_eps`` (< ``d_eps``) for |ε| below
        ``fine_until``, then the grid of ``d_eps`` from its first multiple at or above
        ``fine_until`` (so the coarse grid's strains are all measured). At φ0 ≥ 0.4 the
        minimum of G and, under extension, ε_c,ext and H_S/H = ½ lie within the first
        step of 0.025 and even of the paper's 0.01 (``benchmarks/step_size.py``);
        e.g. ``fine_d_eps=0.0025, fine_until=0.025`` resolves them for nine more steps a
        branch. Default None: no finer segment.
    eps_min : float
        Last compression strain, in (−1, 0).
    eps_max : float
        Last extension strain, > 0.
    jam_fraction : float
        Compression stops after the first step with H_R/H above it (jammed).
    method : str or sequence of str
        :class:`~asestiff.ShearModulus` method(s) at every step; the first gives
        the ``G`` column, each gives ``G_<method>`` (``'finite-difference'``
        writes ``G_fd``, ``'hessian'`` writes ``G_hessian``). Default the
        paper's finite differences.
    dgamma : float
        Shear step of the finite differences.
    fmax : float
        Force tolerance of every relaxation (the filter's generalized forces).
    steps : int
        Iteration limit of every relaxation.
    strategy : str
        :class:`~asestiff.QuasistaticPath` relaxation strategy.
    relax : dict, optional
        Further :class:`~asestiff.QuasistaticPath` options of the relaxations
        (``warmup_fmax``, ``precon_max_age``, ``precon_dtype``, ``precon_order``,
        ``warmup``, ``memory``); default the path's own. Part of a sweep's task key when
        given, so rows of other settings are other tasks.
    callback : callable, optional
        ``callback(branch, record, path)`` after every step (progress, trajectories);
        on a resumed run only for the steps computed in it.
    checkpoint : str or path-like, optional
        A file that keeps the finished steps: after each step the records so far
        and the paths (:class:`~asestiff.QuasistaticPath`, pickled whole: positions,
        cell, strain, image tracking, rigid-body frames and neighbour lists) of the
        branch and of the relaxed ε = 0 state are written to it (atomically: a
        temporary file, then ``os.replace``). A run
        that finds it resumes after its last finished step; one of another system or
        other parameters raises ``ValueError``. The per-step records of a resumed run
        equal those of an uninterrupted one (their ``seconds`` aside; a path restored
        from :meth:`QuasistaticPath.save` alone differs by round-off, enough to reach
        another minimum at a step with contacts);
        ``seconds`` sums the runs. The file is left in place (delete it once the
        results are stored).

    Attributes (after :meth:`run`)
    ------------------------------
    steps : list of dict
        One record per step (:data:`STEP_FIELDS` and the ``G_<method>`` columns),
        ordered by ε: compression from the most compressed, then ε = 0, then
        extension.
    G0 : float
        G at ε = 0.
    eps_jam : float or None
        The first jammed strain (None: not reached).
    converged : bool
        Every relaxation and every G converged.
    seconds : float
    final_path : QuasistaticPath
        The path at the last step run (of extension when both branches ran).
    """

    def __init__(self, atoms, branch="both", d_eps=0.01, eps_min=-0.4, eps_max=0.5,
                 jam_fraction=0.5, method=RHEOLOGY_METHOD, dgamma=RHEOLOGY_DGAMMA, fmax=1e-10,
                 steps=100_000, strategy="auto", relax=None, callback=None, checkpoint=None,
                 fine_d_eps=None, fine_until=None):
        if atoms.calc is None:
            raise ValueError("atoms: no calculator attached")
        if branch not in BRANCHES:
            raise ValueError(f"branch must be one of {BRANCHES}, got {branch!r}")
        self.d_eps = finite_float(d_eps, "d_eps")
        if not 0 < self.d_eps < 1:
            raise ValueError(f"d_eps must be in (0, 1) (a magnitude), got {d_eps}")
        self.eps_min = finite_float(eps_min, "eps_min")
        if not -1 < self.eps_min < 0:
            raise ValueError(f"eps_min must be in (-1, 0), got {eps_min}")
        self.eps_max = finite_float(eps_max, "eps_max")
        if not self.eps_max > 0:
            raise ValueError(f"eps_max must be > 0, got {eps_max}")
        for name, limit, used in (("eps_min", -self.eps_min, branch in ("both", "compression")),
                                  ("eps_max", self.eps_max, branch in ("both", "extension"))):
            if used and self.d_eps > limit * (1 + 1e-9):
                raise ValueError(f"d_eps = {d_eps} is larger than |{name}| = {limit}: the "
                                 f"branch would have no strain step")
        if (fine_d_eps is None) != (fine_until is None):
            raise ValueError("fine_d_eps and fine_until go together (a finer first segment), "
                             f"got fine_d_eps={fine_d_eps!r}, fine_until={fine_until!r}")
        self.fine_d_eps = self.fine_until = None
        if fine_d_eps is not None:
            self.fine_d_eps = finite_float(fine_d_eps, "fine_d_eps")
            if not 0 < self.fine_d_eps < self.d_eps:
                raise ValueError(f"fine_d_eps must be in (0, d_eps = {self.d_eps:g}), "
                                 f"got {fine_d_eps}")
            self.fine_until = finite_float(fine_until, "fine_until")
            if not self.fine_d_eps < self.fine_until:
                raise ValueError(f"fine_until must be larger than fine_d_eps = "
                                 f"{self.fine_d_eps:g}, got {fine_until}")
        self.jam_fraction = finite_float(jam_fraction, "jam_fraction")
        if not 0 < self.jam_fraction <= 1:
            raise ValueError(f"jam_fraction must be in (0, 1], got {jam_fraction}")
        self.methods = _methods(method)
        self.dgamma = finite_float(dgamma, "dgamma")
        if not self.dgamma > 0:
            raise ValueError(f"dgamma must be > 0, got {dgamma}")
        self.fmax = finite_float(fmax, "fmax")
        if not self.fmax > 0:
            raise ValueError(f"fmax must be > 0, got {fmax}")
        self.max_steps = integer_at_least(steps, "steps", 1)
        if callback is not None and not callable(callback):
            raise ValueError(f"callback must be callable, got {callback!r}")
        if checkpoint is not None and not (isinstance(checkpoint, (str, os.PathLike))
                                           and os.fspath(checkpoint)):
            raise ValueError(f"checkpoint must be a file path, got {checkpoint!r}")
        self.checkpoint = None if checkpoint is None else os.fspath(checkpoint)
        self.branch = branch
        self.strategy = strategy
        self.callback = callback
        work = atoms.copy()
        work.calc = atoms.calc.copy()
        relax = {} if relax is None else relax
        unknown = sorted(set(relax) - set(_RELAX_OPTIONS)) if isinstance(relax, dict) else None
        if unknown is None or unknown:
            raise ValueError(f"relax must be a dict of QuasistaticPath options "
                             f"{_RELAX_OPTIONS}, got {relax!r}")
        self.path = QuasistaticPath(work, strategy=strategy, **relax)
        self.path.require_unstrained("Rheology")
        self.relax = dict(relax)
        self._identity = self._fingerprint()
        self._results = None

    def __repr__(self):
        fine = ("" if self.fine_d_eps is None else
                f", fine_d_eps={self.fine_d_eps:g}, fine_until={self.fine_until:g}")
        return (f"Rheology({self.path.atoms.get_chemical_formula()!r}, branch={self.branch!r}, "
                f"d_eps={self.d_eps:g}{fine}, eps_min={self.eps_min:g}, "
                f"eps_max={self.eps_max:g}, method={self.methods!r}, dgamma={self.dgamma:g}, "
                f"fmax={self.fmax:g})")

    def strains(self, last):
        """The |ε| of a branch's steps up to |``last``|: the finer first segment, if any,
        then the multiples of ``d_eps`` (1D array, increasing)."""
        n = int(np.floor(abs(last) / self.d_eps + 1e-9))
        coarse = self.d_eps * np.arange(1, n + 1)
        if self.fine_d_eps is None:
            return coarse
        m = int(np.ceil(self.fine_until / self.fine_d_eps - 1e-9))
        fine = self.fine_d_eps * np.arange(1, m)
        fine = fine[fine < min(self.fine_until, abs(last)) * (1 - 1e-9)]
        return np.concatenate([fine, coarse[coarse >= self.fine_until * (1 - 1e-9)]])

    # -- results --------------------------------------------------------------------------

    def _result(self, name):
        if self._results is None:
            raise RuntimeError(f"Rheology.{name} is known after run(); call run() first")
        return self._results[name]

    steps = property(lambda self: [dict(s) for s in self._result("steps")])
    G0 = property(lambda self: self._result("G0"))
    eps_jam = property(lambda self: self._result("eps_jam"))
    converged = property(lambda self: self._result("converged"))
    seconds = property(lambda self: self._result("seconds"))

    def arrays(self):
        """The per-step records as a dict of 1D arrays (one entry per field)."""
        steps = self._result("steps")
        return {k: np.array([s[k] for s in steps]) for k in steps[0]}

    def to_dict(self):
        """Parameters and results as plain values (``steps`` as a dict of arrays)."""
        fine = ({} if self.fine_d_eps is None
                else dict(fine_d_eps=self.fine_d_eps, fine_until=self.fine_until))
        return dict(branch=self.branch, d_eps=self.d_eps, **fine, eps_min=self.eps_min,
                    eps_max=self.eps_max, jam_fraction=self.jam_fraction,
                    method=",".join(self.methods), dgamma=self.dgamma, force_tol=self.fmax,
                    max_steps=self.max_steps, G0=self.G0, eps_jam=self.eps_jam,
                    converged=self.converged,
                    n_unconverged=sum(not s["converged"] for s in self._result("steps")),
                    n_G_unconverged=sum(not s["G_converged"] for s in self._result("steps")),
                    seconds=self.seconds, steps=self.arrays())

    # -- the sweep ------------------------------------------------------------------------

    def _inclusions(self):
        inc = getattr(self.path.atoms.calc, "inclusions", None)
        if not inc or not len(inc.get("centres", ())):
            return None, None
        return np.asarray(inc["centres"]), np.asarray(inc["radii"], dtype=float)

    def _measure(self, path, eps, res, centres, radius, x0_centres):
        t0 = time.perf_counter()
        rec = dict(eps=float(eps))
        out = path.evaluate()
        energy = out["energy"]
        # A state with no energy beyond round-off (ε = 0 as built) has no shares.
        shared = energy / path.volume > ROUNDOFF_ENERGY_DENSITY
        share = (lambda part: float(part / energy) if shared else float("nan"))
        rec.update(energy_density=float(energy / path.volume),
                   stretch_fraction=share(out["energy_stretch"]),
                   bend_fraction=share(out["energy_bend"]),
                   repulsion_fraction=share(out["energy_repulsion"]))
        if centres is not None and eps != 0:
            lam = deformation_gradient(0.0, eps, path.dim)
            x = path.atoms.positions[centres, :path.dim]
            rec["nonaffinity"] = nonaffinity(x, x0_centres @ lam.T, float(radius.mean()), eps)
        else:
            rec["nonaffinity"] = float("nan")
        calc = path.atoms.calc
        rec["max_stretch"] = rec["max_stretch_fibers"] = float("nan")
        if hasattr(calc, "bond_tensions") and len(getattr(calc, "bonds", ())):
            length, _ = calc.bond_tensions(path.atoms)
            stretch = length / calc.rest_lengths
            rec["max_stretch"] = float(np.max(stretch))
            fibers = ~bridging_bonds(path.atoms)
            if fibers.any():
                rec["max_stretch_fibers"] = float(np.max(stretch[fibers]))
        # n_active counts each term's nonzero entries by name: the repulsion's are contacts.
        rec["n_contacts"] = int(out.get("n_active", {}).get("energy_repulsion", 0))
        rec.update(converged=bool(res.converged), fmax=float(res.fmax), nit=int(res.nit),
                   nfev=int(res.nfev), seconds=float(res.seconds))
        g_ok = True
        for k, method in enumerate(self.methods):
            name = "G_fd" if method == "finite-difference" else "G_hessian"
            try:
                # ShearModulus warns of its own failures; they are recorded per step here
                # (G_<method>_converged) and summarised once by run().
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    sm = ShearModulus(path, method=method, dgamma=self.dgamma, fmax=self.fmax,
                                      steps=self.max_steps).run()
                g, ok = float(sm.G), bool(sm.converged)
                if method == "hessian":
                    rec["G_hessian_negative_pivots"] = int(sm.details["n_negative_pivots"])
                    rec["G_hessian_residual"] = float(sm.details["residual"])
            except (RuntimeError, np.linalg.LinAlgError) as exc:
                warnings.warn(f"Rheology: G ({method}) failed at eps = {eps:.4g}: {exc}",
                              RuntimeWarning, stacklevel=3)
                g, ok = float("nan"), False
                if method == "hessian":
                    rec["G_hessian_negative_pivots"] = -1
                    rec["G_hessian_residual"] = float("nan")
            rec[name], rec[name + "_converged"] = g, ok
            if k == 0:
                rec["G"], g_ok = g, ok
        rec["G_converged"] = g_ok
        rec["seconds_G"] = time.perf_counter() - t0
        return rec

    # -- checkpoints ----------------------------------------------------------------------

    def _fingerprint(self):
        """What a checkpoint must match: the parameters and the input system (its
        positions, cell and species, bit for bit)."""
        atoms = self.path.atoms
        digest = hashlib.sha256()
        for array in (atoms.positions, atoms.cell.array, atoms.numbers):
            digest.update(np.ascontiguousarray(array).tobytes())
        return (f"{self!r} jam_fraction={self.jam_fraction!r} steps={self.max_steps} "
                f"strategy={self.strategy!r} relax={sorted(self.relax.items())!r} "
                f"atoms={len(atoms)}:{digest.hexdigest()}")

    def _load_checkpoint(self):
        """The checkpoint's contents, or None when there is none to resume.

        The file holds two pickles: a header (the run's identity and the
        :func:`asestiff._version.code_digest` of the code that wrote it), then the state.
        A checkpoint of other code (another commit, or one from before the header) is
        not unpickled: its paths are that code's objects. The branch then starts afresh,
        with a warning, and its first step overwrites the file.
        """
        if self.checkpoint is None or not os.path.exists(self.checkpoint):
            return None
        try:
            with open(self.checkpoint, "rb") as f:
                head = pickle.load(f)
                other_code = isinstance(head, dict) and head.get("code") != code_digest()
                if isinstance(head, dict) and head.get("identity") == self._identity \
                        and not other_code:
                    return dict(pickle.load(f), identity=head["identity"])
        except (AttributeError, ImportError, TypeError) as exc:
            # A class or attribute the pickle names is not this code's: other code's file.
            head = dict(identity=self._identity, code=f"unreadable here, {type(exc).__name__}")
        except (OSError, pickle.UnpicklingError, EOFError, ValueError) as exc:
            raise ValueError(f"checkpoint {self.checkpoint} cannot be read ({type(exc).__name__}: "
                             f"{exc}); delete it to start the branch afresh") from None
        if not isinstance(head, dict) or head.get("identity") != self._identity:
            raise ValueError(f"checkpoint {self.checkpoint} belongs to another system or other "
                             "Rheology parameters; delete it or pass another checkpoint path")
        warnings.warn(f"checkpoint {self.checkpoint} was written by other asestiff code "
                      f"(code {head.get('code', 'before 0.9')}, this is {code_digest()}); "
                      "its branch starts afresh", RuntimeWarning, stacklevel=3)
        return None

    def _save_checkpoint(self, state, start):
        if self.checkpoint is None:
            return
        state = dict(state, elapsed=state["elapsed"] + time.perf_counter() - start)
        tmp = f"{self.checkpoint}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            pickle.dump(dict(identity=state["identity"], code=code_digest()), f,
                        protocol=pickle.HIGHEST_PROTOCOL)
            pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, self.checkpoint)

    # -- the sweep ------------------------------------------------------------------------

    def _branch(self, base, sign, last, centres, radius, x0, records, state, start):
        name = "compression" if sign < 0 else "extension"
        saved = state["branches"].get(name)
        if saved is None:
            path = base.copy()
        else:
            records.extend(saved["records"])
            path = saved["path"]
            if saved["done"]:
                return saved["eps_jam"], path
        # A schedule (the strains left), a measurement (with the checkpoint and the
        # callback after each step) and a criterion (jamming), on the one strain path.
        grid = self.strains(last)
        n = len(grid)
        schedule = [(sign * float(e), 0.0) for e in grid[len(records):]]

        def jammed(rec):
            return sign < 0 and rec["repulsion_fraction"] > self.jam_fraction

        def measure(path, res):
            eps = path.eps
            if not res.converged:
                warnings.warn(f"Rheology: the relaxation at eps = {eps:.4g} did not converge "
                              f"(fmax {res.fmax:.3g} > {self.fmax:g} after {res.nit} "
                              "iterations); its G is unreliable", RuntimeWarning, stacklevel=4)
            rec = self._measure(path, eps, res, centres, radius, x0)
            records.append(rec)
            state["branches"][name] = dict(records=list(records), path=path,
                                           done=jammed(rec) or len(records) == n,
                                           eps_jam=eps if jammed(rec) else None)
            self._save_checkpoint(state, start)
            if self.callback is not None:
                self.callback(name, rec, path)
            return rec

        done = path.sweep(schedule, measure, self.fmax, self.max_steps, stop=jammed)
        if done and jammed(done[-1]):
            return done[-1]["eps"], path
        return None, path

    def run(self):
        """Relax ε = 0, then run the branch(es); returns self.

        With a ``checkpoint`` file from an interrupted run, resumes after its last
        finished step instead.
        """
        start = time.perf_counter()
        base = self.path
        centres, radius = self._inclusions()
        state = self._load_checkpoint()
        if state is None:
            res = base.relax(self.fmax, self.max_steps)
            x0 = base.atoms.positions[centres, :base.dim].copy() if centres is not None else None
            zero = self._measure(base, 0.0, res, centres, radius, x0)
            state = dict(identity=self._identity, elapsed=0.0, base=base, zero=zero, x0=x0,
                         branches={})
            self._save_checkpoint(state, start)
            if self.callback is not None:
                self.callback("zero", zero, base)
        else:
            base = self.path = state["base"]
            zero, x0 = state["zero"], state["x0"]
        compressed, extended, eps_jam, last = [], [], None, base
        if self.branch in ("compression", "both"):
            eps_jam, last = self._branch(base, -1.0, self.eps_min, centres, radius, x0,
                                         compressed, state, start)
        if self.branch in ("extension", "both"):
            _, last = self._branch(base, 1.0, self.eps_max, centres, radius, x0, extended,
                                   state, start)
        self.final_path = last
        steps = compressed[::-1] + [zero] + extended
        bad = [s["eps"] for s in steps if not s["G_converged"]]
        if bad:
            warnings.warn(f"Rheology: G ({self.methods[0]}) did not converge at "
                          f"{len(bad)} of {len(steps)} strains (eps = "
                          f"{', '.join(f'{e:.3g}' for e in bad[:8])}"
                          f"{', ...' if len(bad) > 8 else ''}); see G_converged",
                          RuntimeWarning, stacklevel=2)
        self._results = dict(
            steps=steps, G0=zero["G"], eps_jam=eps_jam,
            converged=all(s["converged"] and s["G_converged"] for s in steps),
            seconds=state["elapsed"] + time.perf_counter() - start)
        return self


def _log_line(line, file=None):
    """One progress line on ``file`` (default stderr), through ``tqdm.write`` when tqdm
    is installed, so that a progress bar of this process stays intact."""
    out = sys.stderr if file is None else file
    try:
        from tqdm import tqdm
    except ImportError:
        print(line, file=out, flush=True)
    else:
        tqdm.write(line, file=out)


def step_logger(label, file=None):
    """A :class:`Rheology` callback that writes one line per finished step,
    ``LABEL: eps = …, G = …, … s`` (the seconds of the step's relaxation and
    measurement), to ``file`` (default stderr)."""

    def log(branch, record, path):
        _log_line(f"{label}: eps = {record['eps']:+.4f}, G = {record['G']:.4g}, "
                  f"{record['seconds'] + record['seconds_G']:.1f} s", file)

    return log


def run_rheology(dim: int, L: int, z: float, phi0: float, kappa: float, attached: bool,
                 seed: int, branch: str = "both", mu=FIBER_DEFAULTS["mu"],
                 mu_R=FIBER_DEFAULTS["mu_R"], radius=2.0,
                 placement="auto", checkpoint=None, progress=False, **protocol):
    """Build one composite, run :class:`Rheology` on it, and return a record for
    :mod:`asestiff.store` (the task function of :class:`RheologySweep`).

    ``placement`` goes to :func:`asestiff.fiber_network` (how the inclusions are
    placed), ``protocol`` to :class:`Rheology`. ``checkpoint`` (a file) resumes an
    interrupted branch (:class:`Rheology`; ``seconds`` then sums the runs);
    ``progress`` prints one line per step to stderr (:func:`step_logger`). Neither
    enters the result otherwise. Returns ``{'atoms': final state of the last branch
    run (no calculator), 'key_value_pairs': {...}, 'data': {...}}``:
    key-value pairs of the parameters, the construction (``n_atoms``,
    ``n_inclusions``, ``phi0_actual``, ``z_actual``, ``z0``, ``n_merged``), and the
    results (``G0``, ``eps_jam`` when jammed, ``converged``, ``n_unconverged``,
    ``seconds``); data ``steps`` (per-step arrays, :data:`STEP_FIELDS`).
    """
    start = time.perf_counter()
    atoms = fiber_network(z=z, phi0=phi0, L=L, dim=dim, seed=seed, radius=radius,
                          kappa=kappa, mu=mu, mu_R=mu_R, attached=attached, placement=placement)
    seconds_build = time.perf_counter() - start
    if not isinstance(progress, bool):
        raise ValueError(f"progress must be True or False, got {progress!r}")
    label = f"rheology seed {seed}, phi0 {phi0:g}, z {z:g}, kappa {kappa:g}, {branch}"
    callback = step_logger(label) if progress else None
    if progress and checkpoint is not None and os.path.exists(checkpoint):
        _log_line(f"{label}: resuming from {checkpoint}")
    rheo = Rheology(atoms, branch=branch, checkpoint=checkpoint, callback=callback,
                    **protocol)
    started = time.perf_counter()
    rheo.run()
    # The time that earlier, interrupted runs of this branch spent (0 without them).
    earlier = max(0.0, rheo.seconds - (time.perf_counter() - started))
    result = rheo.to_dict()
    steps = result.pop("steps")
    info = atoms.info
    kvp = dict(dim=int(dim), L=int(L), z=float(z), phi0=float(phi0), kappa=float(kappa),
               attached=bool(attached), seed=int(seed), mu=float(mu), mu_R=float(mu_R),
               radius=float(radius), n_atoms=len(atoms),
               n_inclusions=int(info.get("n_inclusions", 0)),
               phi0_actual=float(info.get("phi0", 0.0)), z_actual=float(info.get("z", z)),
               z0=float(info.get("z0", np.nan)), n_merged=int(info.get("n_merged", 0)),
               placement=str(info.get("placement", placement)),
               seconds_build=seconds_build)
    kvp.update(result)
    kvp["seconds"] = time.perf_counter() - start + earlier
    final = rheo.final_path.atoms.copy()
    final.calc = None
    final.info = {}
    return dict(atoms=final, key_value_pairs=kvp, data=dict(steps=steps))


#: The composite's rheology task (:func:`run_rheology`): a ``dim``-dimensional network of
#: L^dim nodes diluted to ``z``, bending ``kappa``, inclusions at ``phi0`` (attached by
#: free joints or not), one strain ``branch`` (``'compression'``, ``'extension'`` or
#: ``'both'``), seed ``seed``; names, types and defaults from :func:`run_rheology`'s
#: signature. The model's first protocol: the protocol name is implied (not in the key,
#: not in the rows), so the keys are those written before task specs.
#: ``asestiff.store.FIBER_SCHEMA``. Its code is pinned at 0.7: asestiff 0.6 changed the
#: rope model's protocol only, 0.7 which linear-response moduli are flagged as not
#: converged (marginal negative curvatures are not an instability). 0.8 keeps it: its
#: preconditioner (METIS ordering, single precision) moves the relaxations' round-off
#: only, like another CPU, and the paired statistics of ``benchmarks/basin_statistics.py``
#: pass (README, "Basin policy"). Bump the pin with any other change to the composite's
#: results (builders, calculator, optimizer, Rheology).
FIBER_RHEOLOGY = register(
    TaskSpec("fiber", "rheology", run_rheology,
             ["dim", "L", "z", "phi0", "kappa", "attached", "branch", "seed"],
             implied_protocol=True, code="0.7"),
    store_name="FIBER_SCHEMA")


class RheologySweep(ProductSweep):
    """G(ε) curves over φ0, z, κ, branches and seeds, stored in an ``ase.db`` database.

    The composite's sweep: a :class:`~asestiff.protocols.sweep.ProductSweep` of its
    rheology task (:data:`FIBER_RHEOLOGY`), run on the same
    :class:`~asestiff.protocols.sweep.SweepRunner` as the rope model's
    :class:`~asestiff.PhaseDiagram` (execution, resume, one row per task). The
    tasks are the product

        seeds × φ0 × z × κ × branches

    in that order (seed-major: an interrupted sweep leaves every point with about
    the same number of samples), at fixed dim, L and ``attached``.

    Parameters
    ----------
    phi0 : float or sequence of float
        Inclusion volume fractions, each in [0, 0.7).
    dim : {2, 3}
    L : int
        Box side in node spacings (L^dim nodes before cutting), ≥ 4.
    z : float or sequence of float
        Target connectivities, each in (2, z0).
    kappa : float or sequence of float
        Bending moduli, each > 0.
    attached : bool
        Inclusions attached to the network by free joints (the paper's main
        model) or detached (Fig. S12).
    branches : sequence of {'compression', 'extension', 'both'}
        One task per branch (default both branches as separate tasks).
    samples, seed0 : int
        Seeds ``seed0 .. seed0 + samples − 1``.
    db : str, path-like or ase.db Database
    protocol : dict, optional
        Keyword arguments of :func:`run_rheology` / :class:`Rheology` beyond the
        schema's parameters (``d_eps``, ``eps_min``, ``method``, ...). Part of each
        task's key.
    workers, scheduler, task, progress
        As for :class:`~asestiff.PhaseDiagram`; with ``progress`` the default task
        also prints a line per strain step (:func:`step_logger`). The default task
        keeps each branch's finished steps in ``<db>.checkpoints/<task key>.pkl``
        (a local database, no ``scheduler``), so that a rerun resumes an
        interrupted branch after its last step (:class:`Rheology`'s ``checkpoint``).
    keep_atoms : bool
        Store each row's final state (default); False: compact rows without
        positions (:class:`~asestiff.protocols.sweep.SweepRunner`).
    """

    dim, L, attached, phi0, z, kappa = (_parameter(k) for k in
                                        ("dim", "L", "attached", "phi0", "z", "kappa"))
    branches = _parameter("branch")

    def __init__(self, phi0, *, dim=3, L=15, z=4.0, kappa=FIBER_DEFAULTS["kappa"], attached=True,
                 branches=("compression", "extension"), samples=1, seed0=0, db="fiber.db",
                 protocol=None, workers=None, scheduler=None, task=None, progress=True,
                 keep_atoms=True):
        if isinstance(dim, bool) or dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim!r}")
        L = integer_at_least(L, "L", 4)
        axes = dict(phi0=as_tuple(phi0, "phi0", lambda v: 0.0 <= v < 0.7),
                    z=as_tuple(z, "z", lambda v: v > 2.0),
                    kappa=as_tuple(kappa, "kappa", lambda v: v > 0.0))
        if not isinstance(attached, bool):
            raise ValueError(f"attached must be True or False, got {attached!r}")
        branches = (branches,) if isinstance(branches, str) else tuple(branches)
        if not branches or any(b not in BRANCHES for b in branches):
            raise ValueError(f"branches must be a sequence of {BRANCHES}, got {branches!r}")
        axes["branch"] = tuple(dict.fromkeys(branches))
        super().__init__(FIBER_RHEOLOGY, dict(dim=int(dim), L=L, attached=attached), axes,
                         samples=samples, seed0=seed0, db=db, protocol=protocol,
                         workers=workers, scheduler=scheduler, task=task, progress=progress,
                         keep_atoms=keep_atoms, selection=("dim", "L"),
                         integer=integer_at_least)

    def __repr__(self):
        return (f"RheologySweep(phi0={self.phi0}, dim={self.dim}, L={self.L}, z={self.z}, "
                f"kappa={self.kappa}, attached={self.attached}, branches={self.branches}, "
                f"samples={self.samples}, seed0={self.seed0}, db={self.db!r}, "
                f"protocol={self.protocol!r}, workers={self.workers}, "
                f"scheduler={self.scheduler!r})")
