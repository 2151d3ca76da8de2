"""Quasistatic strain paths: strain an increment, relax, measure, repeat.

The mechanism every strain protocol shares (uniaxial compression of the rope
model, the composite's rheology, the shear modulus by finite differences):
the strain (ε, γ) is always measured from one reference cell and applied as
an increment to the *current* relaxed state (:func:`asestiff.apply_strain`,
conventions in :mod:`asestiff.cell`); systems with rigid bodies (a per-atom
``body`` array with an inclusion in it) are strained and relaxed through
:class:`asestiff.RigidBodyFilter`, so that inclusion centres move affinely
and their anchors rigidly. States can be saved and restored, and a path can
be copied (with its own calculator) to explore side branches, such as the
±dγ states of a modulus or the sub-steps of a refinement, without touching
the main path.
"""

import numpy as np

from ..cell import (apply_strain, cell_volume, reference_cell_of, strain_of_cell,  # noqa: F401
                    system_dimension)
from ..optimize import LBFGS, OptimizeResult
from ..rigid import RigidBodyFilter

__all__ = ["QuasistaticPath", "has_rigid_bodies", "reference_cell_of"]

#: |ε|, |γ| read off a cell below which a state counts as unstrained (round-off of
#: Λ = ref⁻¹ cell; a strain step is ≥ 1e-4).
_ZERO_STRAIN = 1e-12


def has_rigid_bodies(atoms):
    """True if ``atoms.arrays['body']`` names at least one rigid body."""
    body = atoms.arrays.get("body")
    return body is not None and bool(np.any(np.asarray(body) >= 0))


#: Iteration budget of the compiled block-Jacobi stage before the exact Hessian's
#: preconditioner takes over (its relaxations take ~2000-4000 at 3D L = 15).
_BLOCK_STEPS = 50_000
#: Where the block-Jacobi stage hands over to the exact Hessian's: near the minimum the
#: Hessian is positive definite and its preconditioner converges like Newton (3D L = 15,
#: φ0 = 0.4, 1e-6 → 1e-10: 31 iterations and one factorisation, against ~1600
#: block-Jacobi iterations).
_BLOCK_FMAX = 1e-6


def _joined(first, second, stage):
    """The record of two stages run one after the other: sums, the second's outcome,
    and the second's iterations and evaluations counted as ``stage`` ('block' or
    'precon', the :class:`asestiff.OptimizeResult` fields ``<stage>_nit/_nfev``)."""
    counts = {f"{name}_{kind}": getattr(first, f"{name}_{kind}")
              for name in ("block", "precon") for kind in ("nit", "nfev")}
    counts[f"{stage}_nit"] += second.nit
    counts[f"{stage}_nfev"] += second.nfev
    return OptimizeResult(converged=second.converged, nit=first.nit + second.nit,
                          nfev=first.nfev + second.nfev, fmax=second.fmax, energy=second.energy,
                          message=second.message,
                          n_factorizations=first.n_factorizations + second.n_factorizations,
                          seconds=first.seconds + second.seconds, **counts)


class QuasistaticPath:
    """A system on a quasistatic strain path.

    Parameters
    ----------
    atoms : ase.Atoms
        A periodic asestiff system with its calculator; modified in place.
    reference_cell : (3, 3) float, optional
        The cell of zero strain. Default ``atoms.info['reference_cell']`` or
        the current cell.
    memory : int
        L-BFGS memory of the relaxations.
    strategy : {'auto', 'lbfgs', 'preconditioned'}
        How states are relaxed. ``'lbfgs'``: the compiled L-BFGS loop.
        ``'preconditioned'``: the compiled L-BFGS loop until fmax ≤
        ``warmup_fmax`` (at most ``warmup`` iterations), then L-BFGS whose
        initial inverse Hessian is (H + s I)⁻¹ of the exact Hessian with the
        smallest shift s (×10 steps) that makes it positive definite,
        refactorised every ``precon_max_age`` iterations, in the precision
        ``precon_dtype`` and with the fill-reducing ordering ``precon_order``
        (:class:`asestiff.LBFGS`). The warm-up picks
        the basin as first-order methods do: from the affine state a
        Newton-like method can jump to another minimum (3D L = 15, φ0 = 0.4,
        ε −0.01 → −0.02: 0.6 % lower in energy with 500 warm-up iterations,
        while plain L-BFGS, ASE's LBFGS and SciPy's L-BFGS-B all reach the
        one that the warm-up to 1e-4 then gives, in half the time).
        ``warmup_fmax`` is 3e-4 from asestiff 0.9 (1e-4 before): with the block
        stage after it, handing over earlier saves 1.2–1.35× on issue 27's
        step, at the same minimum there, and it passed the paired basin test
        against 1e-4 at L = 10 (6 of 6 groups, max |Δmean|/sd 0.22) and
        L = 15 (6 of 6, 0.72; ``data/basin/``, README "Basin policy").
        With ``precon='block'`` a compiled stage comes between the two: L-BFGS
        (memory ``block_memory``, default 40: on issue 27's step 1.33 evaluations per
        iteration and 32 % fewer evaluations than memory 20, the same minimum, and the
        basin test passed at L = 10 and 15; 20 was 0.9's first default) whose initial inverse Hessian is the inverse of the Hessian's
        diagonal blocks (:class:`asestiff.LBFGS`, ``precon='block'``), run to
        fmax 1e-6, after which the exact Hessian is positive definite and its
        stage converges like Newton (3D L = 15, φ0 = 0.4, fmax 1e-6 → 1e-10: 31
        iterations and one factorisation, against ~1600 block iterations). The
        slide out of the warm-up's saddle, which took the exact stage hundreds
        of iterations at 4–7 evaluations each, costs 1.3–1.6 evaluations per
        cheap compiled iteration: one strain step is 3.6× 0.7's on issue 27's
        benchmark (``benchmarks/composite_step.py``). ``precon='block'`` is the
        default from asestiff 0.9: it passed the paired basin test at L = 10 and
        15 (README, "Basin policy"). ``precon='exact'``: no block stage, asestiff
        0.8's relaxations (as fast at L ≤ 10, where the factorisation is cheap).
        ``'auto'``: preconditioned for systems with bending terms (fiber
        networks: κ/μ = 1e-4 makes them stiff ODEs that plain L-BFGS needs
        >2·10⁵ iterations for at L = 15, against ~500 preconditioned; see
        ``benchmarks/fiber.py``), plain L-BFGS otherwise (the rope model).
    contact_reach : float
        The preconditioned stages' anticipation of contacts (:class:`asestiff.LBFGS`
        ``precon_reach``): repulsive pairs within this relative gap count as touching,
        and the block stage takes one block per cluster of particles and bodies
        joined by contacts. Default 0 (asestiff ≤ 0.9's relaxations). 3e-4 is what
        detached inclusions (Fig. S12) need: held only by stiff contacts with nodes of
        a soft network, they relax in 3.1× fewer iterations with it, and at L = 15 they
        converge where 0 exceeds 10⁵ iterations a step (``benchmarks/detached_relax.py``).
        Not the default: attached composites have not been through the basin test
        with it.

    Attributes
    ----------
    atoms : ase.Atoms
    dim : int
    reference_cell : (3, 3) float
    rigid : RigidBodyFilter or None
        The filter the relaxations run through, if the system has rigid bodies.
    eps, gamma : float
        The strain of the current state: at construction read off the cell
        (``ValueError`` if it is not Λ(γ, ε) applied to the reference cell),
        then the last :meth:`strain`.
    """

    def __init__(self, atoms, reference_cell=None, memory=5, strategy="auto", warmup=20_000,
                 warmup_fmax=3e-4, precon_max_age=50, precon_dtype="float32",
                 precon_order="auto", precon="block", block_memory=40, contact_reach=0.0):
        if getattr(atoms, "calc", None) is None:
            raise ValueError("atoms: no calculator attached")
        self.atoms = atoms
        self.dim = system_dimension(atoms.cell.array, atoms.pbc)
        self.reference_cell = reference_cell_of(atoms, reference_cell)
        self.memory = int(memory)
        if self.memory < 1:
            raise ValueError(f"memory must be >= 1, got {memory}")
        if strategy not in ("auto", "lbfgs", "preconditioned"):
            raise ValueError(f"strategy must be 'auto', 'lbfgs' or 'preconditioned', got {strategy!r}")
        if strategy == "auto":
            bends = getattr(atoms.calc, "bend_pairs", None)
            strategy = "preconditioned" if bends is not None and len(bends) else "lbfgs"
        self.strategy = strategy
        self.warmup = int(warmup)
        self.warmup_fmax = float(warmup_fmax)
        if not (self.warmup >= 0 and np.isfinite(self.warmup_fmax) and self.warmup_fmax > 0):
            raise ValueError(f"warmup must be >= 0 and warmup_fmax finite and > 0, got "
                             f"{warmup}, {warmup_fmax}")
        self.precon_max_age = int(precon_max_age)
        if precon_dtype not in ("float64", "float32"):
            raise ValueError(f"precon_dtype must be 'float64' or 'float32', got {precon_dtype!r}")
        self.precon_dtype = precon_dtype
        if precon_order not in ("auto", "mmd", "metis"):
            raise ValueError(f"precon_order must be 'auto', 'mmd' or 'metis', got {precon_order!r}")
        self.precon_order = precon_order
        if precon not in ("exact", "block"):
            raise ValueError(f"precon must be 'exact' or 'block', got {precon!r}")
        self.precon = precon
        self.block_memory = int(block_memory)
        if self.block_memory < 1:
            raise ValueError(f"block_memory must be >= 1, got {block_memory}")
        if isinstance(contact_reach, bool) or not (
                isinstance(contact_reach, (int, float, np.floating, np.integer))
                and np.isfinite(contact_reach) and contact_reach >= 0):
            raise ValueError(f"contact_reach must be a finite number >= 0, got {contact_reach!r}")
        self.contact_reach = float(contact_reach)
        if self.contact_reach and self.strategy == "lbfgs":
            raise ValueError("contact_reach: the 'lbfgs' strategy has no preconditioner to "
                             "anticipate contacts in (systems without bending terms relax "
                             "by plain L-BFGS); use strategy='preconditioned' with it")
        # The strain of the state as given (a sample strained before, e.g. by
        # RigidBodyFilter.apply_strain, which records its reference cell).
        self.eps, self.gamma = strain_of_cell(atoms.cell.array, self.reference_cell, self.dim)
        self.rigid = self._new_filter()

    def require_unstrained(self, who):
        """``ValueError`` unless the state is at ε = γ = 0 (to round-off): protocols that
        start from zero strain (``who`` names one in the message) must not label a
        strained state ε = 0."""
        if abs(self.eps) > _ZERO_STRAIN or abs(self.gamma) > _ZERO_STRAIN:
            raise ValueError(
                f"atoms: the cell is strained (eps = {self.eps:.6g}, gamma = {self.gamma:.6g}) "
                f"from the reference cell (atoms.info['reference_cell']), and {who} starts at "
                f"zero strain; pass the unstrained sample, or delete "
                f"atoms.info['reference_cell'] to take this cell as zero strain")

    def _new_filter(self):
        if not has_rigid_bodies(self.atoms):
            return None
        return RigidBodyFilter(self.atoms)

    @property
    def volume(self):
        """Volume (area in 2D) of the current cell."""
        return cell_volume(self.atoms.cell.array, self.dim)

    def strain(self, eps, gamma=0.0):
        """Set the strain to (ε, γ) from the reference cell, moving the current state affinely
        (inclusion centres affinely and anchors rigidly)."""
        if self.rigid is not None:
            self.rigid.apply_strain(eps, gamma, reference_cell=self.reference_cell)
        else:
            apply_strain(self.atoms, eps, gamma, reference_cell=self.reference_cell)
        self.eps, self.gamma = float(eps), float(gamma)

    def optimizer(self, **kwargs):
        """A fresh :class:`asestiff.LBFGS` over the path's degrees of freedom."""
        kwargs.setdefault("memory", self.memory)
        if self.rigid is not None:
            self.rigid.rebase()
            return LBFGS(self.rigid, **kwargs)
        return LBFGS(self.atoms, **kwargs)

    def relax(self, fmax, steps, energy_target=None, stop=None, stop_every=10):
        """Relax the current state by :attr:`strategy`; returns an :class:`asestiff.OptimizeResult`.

        With the preconditioned strategy the record sums both stages
        (iterations, evaluations, factorisations, seconds).
        """
        opt = self.optimizer()
        if self.strategy != "preconditioned":
            opt.run(fmax=fmax, steps=steps, energy_target=energy_target, stop=stop,
                    stop_every=stop_every)
            return opt.result
        first = min(steps, self.warmup)
        opt.run(fmax=max(fmax, self.warmup_fmax), steps=first, energy_target=energy_target,
                stop=stop, stop_every=stop_every)
        res = opt.result
        # Done if it met fmax itself, or an energy target or stop test ended it
        # (its message then is not "converged"), or no iterations are left.
        if (res.converged and (res.fmax <= fmax or res.message != "converged")) \
                or steps <= res.nit:
            return res
        if self.precon == "block":
            opt_b = self.optimizer(precon="block", memory=self.block_memory,
                                   precon_max_age=self.precon_max_age,
                                   precon_dtype=self.precon_dtype,
                                   precon_reach=self.contact_reach)
            opt_b.run(fmax=max(fmax, _BLOCK_FMAX), steps=min(steps - res.nit, _BLOCK_STEPS),
                      energy_target=energy_target, stop=stop, stop_every=stop_every)
            res = _joined(res, opt_b.result, "block")
            # The exact Hessian's preconditioner takes over from where it stopped: at
            # _BLOCK_FMAX, or if its iterations ran out or its line search failed.
            if (res.converged and (res.fmax <= fmax or res.message != "converged")) \
                    or steps <= res.nit or "non-finite" in res.message:
                return res
        opt2 = self.optimizer(precon="exact", memory=10, precon_shift=1e-4,
                              precon_max_age=self.precon_max_age,
                              precon_dtype=self.precon_dtype,
                              precon_order=self.precon_order,
                              precon_reach=self.contact_reach)
        opt2.run(fmax=fmax, steps=steps - res.nit, energy_target=energy_target, stop=stop,
                 stop_every=stop_every)
        return _joined(res, opt2.result, "precon")

    def positions(self):
        """Contiguous (N, dim) positions of the current state."""
        return np.ascontiguousarray(self.atoms.positions[:, : self.dim])

    def evaluate(self, forces=False):
        """The calculator's :meth:`evaluate` dict at the current state (energy parts, counts)."""
        return self.atoms.calc.evaluate(self.positions(), self.atoms.cell.array, forces=forces)

    # -- states and branches ------------------------------------------------------

    def save(self):
        """The current state (positions, cell, strain, the calculator's image tracking),
        for :meth:`restore`."""
        image = getattr(self.atoms.calc, "image_state", None)
        return (self.atoms.positions.copy(), self.atoms.cell.array.copy(), self.eps, self.gamma,
                image() if image is not None else None)

    def restore(self, state):
        """Return to a state from :meth:`save` (of this path or of a copy of it). The image
        tracking returns with it: a saved state may lie more than half a cell width from
        where the particles went since (thin cells), which tracking from there would take
        for a wrap. A state without it, ``(positions, cell, eps, gamma)`` (e.g. read back
        from a file), keeps the calculator's tracking."""
        positions, cell, self.eps, self.gamma, *rest = state
        image = rest[0] if rest else None
        self.atoms.set_cell(cell, scale_atoms=False)
        self.atoms.positions[:] = positions
        if image is not None:
            self.atoms.calc.set_image_state(image)
        self.rigid = self._new_filter()

    @property
    def options(self):
        """The relaxation options of this path (constructor keywords), e.g. for a path on
        another copy of the system that must relax the same way."""
        return dict(memory=self.memory, strategy=self.strategy, warmup=self.warmup,
                    warmup_fmax=self.warmup_fmax, precon_max_age=self.precon_max_age,
                    precon_dtype=self.precon_dtype, precon_order=self.precon_order,
                    precon=self.precon, block_memory=self.block_memory,
                    contact_reach=self.contact_reach)

    def copy(self):
        """An independent path at the same state, with its own calculator (``calc.copy()``)."""
        atoms = self.atoms.copy()
        atoms.calc = self.atoms.calc.copy()
        new = QuasistaticPath(atoms, self.reference_cell, **self.options)
        new.eps, new.gamma = self.eps, self.gamma
        return new

    def sweep(self, strains, measure, fmax=None, steps=None, stop=None, relax=None):
        """Step through ``strains``, an iterable of (ε, γ) from the reference cell: each is
        applied (:meth:`strain`), relaxed and measured, ``record = measure(path, result)``
        with ``result`` the relaxation's :class:`asestiff.OptimizeResult` (an unconverged
        state is the measurer's to flag). ``stop(record)`` true ends the sweep after that
        step. Returns the list of records.

        A protocol is a schedule, a measurement and criteria on this one loop. The
        relaxation is :meth:`relax` to ``fmax`` in at most ``steps`` iterations, or
        ``relax(path)`` (a protocol's own stopping tests). ``strains`` may be a generator
        that reads what ``measure`` has found so far: it is advanced after each step's
        measurement (an adaptive schedule, e.g. coarser steps between two transitions).
        """
        if relax is None and (fmax is None or steps is None):
            raise ValueError("fmax and steps: give both, or a relax(path) function")
        records = []
        for eps, gamma in strains:
            self.strain(eps, gamma)
            res = relax(self) if relax is not None else self.relax(fmax, steps)
            records.append(measure(self, res))
            if stop is not None and stop(records[-1]):
                break
        return records
