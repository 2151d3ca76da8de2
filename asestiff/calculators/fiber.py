"""ASE calculator for fiber networks with rigid inclusions (Shivers et al., Methods).

Energy (paper, H = H_S + H_B + H_R)::

    H_S   = (μ/2)   Σ_bonds (ℓ_ij − ℓ_ij,0)² / ℓ_ij,0
    H_B   = (κ/2)   Σ_bends (θ_ijk − θ_ijk,0)² / ℓ_ijk,0,   ℓ_ijk,0 = (ℓ_ij,0 + ℓ_jk,0) / 2
    H_R,a = (μ_R/2) Σ_{m<n} (1 − u_mn / (r_m + r_n))² Θ(·)       inclusion centres
    H_R,b = (μ_R/2) Σ_m Σ_i (1 − u_mi / r_m)² Θ(·)              centre m and any other atom i

with θ = atan2(|a × b|, a · b) the unsigned angle between the two segments at
their shared node (:mod:`asestiff.kernels.bend`). A centre does not repel the
anchors of its own inclusion. The calculator knows nothing of rigidity:
anchors and centres are ordinary atoms here, and
:class:`asestiff.RigidBodyFilter` makes the inclusions rigid.
"""

import numpy as np

from ..kernels.bend import bend_angles
from ..kernels.central import REPULSIVE, SPRING
from ..kernels.neighbors import (_centre_pairs, _shift_offsets,
                                 check_fractional_range)
from .base import (StiffCalculator, as_float_array, as_index_array, as_shift_array,
                   image_shifts)
from .terms import Term, empty_list

__all__ = ["FiberCalculator", "rest_geometry", "bend_triples", "InclusionRepulsionTerm",
           "StretchTerm", "BendTerm", "FIBER_DEFAULTS"]


class InclusionRepulsionTerm(Term):
    """H_R: inclusion centres against each other and against every other atom but their own
    anchors (module docstring), the pairs within contact + skin of ``calc.inclusions``."""

    name = "energy_repulsion"
    kind = "central"
    parameters = {"mu_R": 100.0}
    zero_allowed = ("mu_R",)
    searched = True

    def build(self, calc, ctx):
        inc = calc.inclusions
        if inc is None or len(inc["centres"]) == 0:
            return empty_list("central", ctx.dim)
        reduced, _, _, reduced_inv, widths = ctx.geometry.reduced
        reach = 2.0 * float(inc["radii"].max()) + ctx.skin
        if reach >= widths.min():
            raise ValueError(f"cell: its narrowest width {widths.min():.4g} is below the "
                             f"inclusion contact range {reach:.4g} (2 r + skin): an inclusion "
                             "would meet its own image")
        check_fractional_range(ctx.x_nc, reduced_inv)
        i_p, j_p, shift_red, thr_p = _centre_pairs(ctx.x_nc, inc["centres"], inc["radii"],
                                                   inc["body"], reduced, ctx.skin,
                                                   bool(reach > 0.5 * widths.min()))
        off_pc = _shift_offsets(shift_red, reduced)
        return i_p, j_p, off_pc, thr_p, calc.parameters["mu_R"] / thr_p**2, REPULSIVE


class StretchTerm(Term):
    """H_S = (μ/2) Σ_bonds (ℓ − ℓ_0)² / ℓ_0 over ``calc.bonds`` (all active)."""

    name = "energy_stretch"
    kind = "central"
    parameters = {"mu": 1.0}
    zero_allowed = ("mu",)

    def build(self, calc, ctx):
        i_m = np.ascontiguousarray(calc.bonds[:, 0])
        j_m = np.ascontiguousarray(calc.bonds[:, 1])
        return (i_m, j_m, ctx.offsets(calc.shifts, i_m, j_m), calc.rest_lengths,
                calc.bond_stiffnesses(), SPRING)

    def tensions(self, calc, length_m):
        """Tension μ (ℓ − ℓ_0)/ℓ_0 of each bond at lengths ``length_m`` (M,) (> 0 stretched)."""
        return calc.parameters["mu"] * (length_m - calc.rest_lengths) / calc.rest_lengths


class BendTerm(Term):
    """H_B = (κ/2) Σ_bends (θ − θ_0)² / ℓ_ijk,0 over ``calc.bend_pairs``."""

    name = "energy_bend"
    kind = "bend"
    parameters = {"kappa": 1e-4}
    zero_allowed = ("kappa",)

    def build(self, calc, ctx):
        if not len(calc.bend_pairs):
            return empty_list("bend", ctx.dim)
        c, a, b, sa, sb = calc.bend_segments()
        # u = x_a − x_c + sa @ cell: a term from c to a, and likewise to b.
        return (c, a, b, ctx.offsets(sa, c, a), ctx.offsets(sb, c, b), calc.rest_angles,
                calc.bend_stiffnesses())


def _bend_inputs(bonds, shifts, bend_pairs, n_max):
    bonds = as_index_array(bonds, "bonds", 2, n_max, "atoms")
    m = len(bonds)
    shifts = as_shift_array(shifts, "shifts", m)
    bend_pairs = as_index_array(bend_pairs, "bend_pairs", 2, max(m, 1), "bonds")
    if m == 0 and len(bend_pairs):
        raise ValueError("bend_pairs given without bonds")
    return bonds, shifts, bend_pairs


def bend_triples(bonds, shifts, bend_pairs):
    """Shared node and the two segments of each bend.

    Parameters
    ----------
    bonds : (M, 2) int
    shifts : (M, 3) int
    bend_pairs : (K, 2) int
        Indices into ``bonds`` of two bonds that share exactly one atom.

    Returns
    -------
    c, a, b : (K,) int64
        Shared atom and far ends.
    shift_a, shift_b : (K, 3) int64
        Lattice shifts of the segments c→a and c→b: ``u = x_a − x_c + shift_a @ cell``.

    Raises ``ValueError`` (naming the argument) for arrays of the wrong shape or
    type and indices out of range.
    """
    flat = np.asarray(bonds)
    n_max = int(flat.max()) + 1 if flat.size and np.issubdtype(flat.dtype, np.integer) else 1
    bonds, shifts, bend_pairs = _bend_inputs(bonds, shifts, bend_pairs, max(n_max, 1))
    k1, k2 = bend_pairs[:, 0], bend_pairs[:, 1]
    (i1, j1), (i2, j2) = bonds[k1].T, bonds[k2].T
    s1, s2 = shifts[k1], shifts[k2]
    cases = [(i1 == i2), (i1 == j2), (j1 == i2), (j1 == j2)]
    count = np.sum(cases, axis=0)
    if np.any(count != 1) or np.any(k1 == k2):
        bad = int(np.flatnonzero((count != 1) | (k1 == k2))[0])
        raise ValueError(f"bend_pairs: row {bad} (bonds {k1[bad]}, {k2[bad]}) must name two "
                         "bonds that share exactly one atom")
    first_at_i = cases[0] | cases[1]   # the shared atom is bond 1's first atom
    second_at_i = cases[0] | cases[2]  # ... and bond 2's first atom
    c = np.where(first_at_i, i1, j1)
    a = np.where(first_at_i, j1, i1)
    b = np.where(second_at_i, j2, i2)
    shift_a = np.where(first_at_i[:, None], s1, -s1)
    shift_b = np.where(second_at_i[:, None], s2, -s2)
    return (np.ascontiguousarray(c), np.ascontiguousarray(a), np.ascontiguousarray(b),
            np.ascontiguousarray(shift_a), np.ascontiguousarray(shift_b))


def rest_geometry(positions, cell, bonds, shifts, bend_pairs):
    """Bond lengths and bend angles of a configuration: its stress-free rest state.

    Parameters
    ----------
    positions : (N, 3) or (N, 2) float
        Positions (a 2D system may give only its in-plane columns).
    cell : (3, 3) float
        Lattice vectors as rows (or (2, 2) with (N, 2) positions).
    bonds : (M, 2) int
    shifts : (M, 3) int
    bend_pairs : (K, 2) int

    Returns
    -------
    rest_lengths : (M,) float
    rest_angles : (K,) float
        θ = atan2(|u × v|, u · v) ∈ [0, π].

    Raises ``ValueError`` (naming the argument) for arrays of the wrong shape,
    non-finite values or indices out of range, before any kernel runs.
    """
    x = as_float_array(positions, "positions")
    if x.ndim != 2 or x.shape[1] not in (2, 3):
        raise ValueError(f"positions must have shape (N, 3) or (N, 2), got {x.shape}")
    d = x.shape[1]
    cell = as_float_array(cell, "cell")
    if cell.shape not in ((3, 3), (d, d)):
        raise ValueError(f"cell must have shape (3, 3), got {cell.shape}")
    h = np.ascontiguousarray(cell[:d, :d])
    bonds, shifts, bend_pairs = _bend_inputs(bonds, shifts,
                                             np.zeros((0, 2), np.int64) if bend_pairs is None
                                             else bend_pairs, len(x))
    vec = x[bonds[:, 1]] - x[bonds[:, 0]] + shifts[:, :d] @ h
    lengths = np.linalg.norm(vec, axis=1)
    c, a, b, sa, sb = bend_triples(bonds, shifts, bend_pairs)
    if len(c) == 0:
        return lengths, np.zeros(0)
    angles = bend_angles(x, c, a, b, np.ascontiguousarray(sa[:, :d] @ h, dtype=float),
                         np.ascontiguousarray(sb[:, :d] @ h, dtype=float))
    return lengths, angles


class FiberCalculator(StiffCalculator):
    """Fiber network with bending and repulsive rigid inclusions (module docstring).

    Parameters
    ----------
    bonds : (M, 2) int
        Atom indices (i, j) of each bond (network segment).
    rest_lengths : (M,) float
        ℓ_0 > 0.
    shifts : (M, 3) int, optional
        Lattice shifts: a bond's vector is ``x[j] − x[i] + shift @ cell`` in
        the reference configuration (the first evaluation, or
        :meth:`set_reference`); afterwards the images of the atoms are
        followed by continuity, so wrapping atoms changes nothing
        (:mod:`asestiff.calculators.base`, "Image flags").
    bend_pairs : (K, 2) int, optional
        Indices into ``bonds`` of two bonds that share one atom.
    rest_angles : (K,) float, optional
        θ_0 ∈ [0, π] of each bend (required with ``bend_pairs``).
    mu, kappa, mu_R : float
        Stretching, bending and repulsive moduli (≥ 0).
    inclusions : dict, optional
        ``centres`` (I,) atom indices of the inclusion centres, ``radii`` (I,)
        their radii (> 0), ``body`` (N,) int per atom: −1 for a network node,
        k for the centre and the anchors of inclusion k.
    skin : float
        Verlet skin of the inclusion pair list.
    n_atoms : int, optional
        Number of atoms; default ``len(body)`` or 1 + the largest bond index.

    Notes
    -----
    Properties: ``energy``, ``free_energy``, ``forces``, ``stress`` (ASE
    Voigt), ``energy_stretch``, ``energy_bend``, ``energy_repulsion``.
    :meth:`get_hessian` (exact, sparse) and :meth:`nonaffine_force`
    (Ξ = ∂²H/∂x∂γ and ∂²H/∂γ²) serve the linear-response shear modulus.
    """

    terms = (InclusionRepulsionTerm(), StretchTerm(), BendTerm())
    _defaults = {**StretchTerm.parameters, **BendTerm.parameters,
                 **InclusionRepulsionTerm.parameters}

    def __init__(self, bonds, rest_lengths, shifts=None, bend_pairs=None, rest_angles=None,
                 mu=_defaults["mu"], kappa=_defaults["kappa"], mu_R=_defaults["mu_R"],
                 inclusions=None, skin=StiffCalculator.default_skin, *, n_atoms=None,
                 **kwargs):
        extra = self._init_base(kwargs)
        self.set_topology(bonds, rest_lengths, shifts, bend_pairs, rest_angles, inclusions,
                          n_atoms=n_atoms)
        self.set(mu=mu, kappa=kappa, mu_R=mu_R, skin=skin, **extra)

    # -- topology ----------------------------------------------------------------

    def set_topology(self, bonds, rest_lengths, shifts=None, bend_pairs=None, rest_angles=None,
                     inclusions=None, *, n_atoms=None):
        """Replace the topology (validated); resets results and lists."""
        body = None
        if inclusions is not None:
            body = np.asarray(inclusions.get("body"))
            if body.ndim != 1 or not np.issubdtype(body.dtype, np.integer):
                raise ValueError("inclusions['body'] must be a 1D integer array")
        if n_atoms is None:
            if body is not None:
                n_atoms = len(body)
            else:
                flat = np.asarray(bonds).ravel()
                n_atoms = int(flat.max()) + 1 if flat.size else 0
        n_atoms = int(n_atoms)
        if n_atoms < 1:
            raise ValueError(f"n_atoms must be >= 1, got {n_atoms}")
        bonds = as_index_array(bonds, "bonds", 2, n_atoms, "atoms")
        m = len(bonds)
        shifts = as_shift_array(shifts, "shifts", m)
        self_bond = (bonds[:, 0] == bonds[:, 1]) & np.all(shifts == 0, axis=1)
        if np.any(self_bond):
            raise ValueError(f"bonds: bond {int(np.flatnonzero(self_bond)[0])} joins an atom "
                             "to itself with zero shift")
        rest_lengths = as_float_array(rest_lengths, "rest_lengths", (m,))
        if np.any(rest_lengths < 1e-300):
            raise ValueError("rest_lengths must be >= 1e-300 (mu / rest_length must be finite)")
        if (bend_pairs is None) != (rest_angles is None):
            raise ValueError("bend_pairs and rest_angles go together: give both or neither")
        if bend_pairs is None:
            bend_pairs = np.zeros((0, 2), np.int64)
        bend_pairs = as_index_array(bend_pairs, "bend_pairs", 2, max(m, 1), "bonds")
        if m == 0 and len(bend_pairs):
            raise ValueError("bend_pairs given without bonds")
        k = len(bend_pairs)
        rest_angles = as_float_array(np.zeros(0) if rest_angles is None else rest_angles,
                                     "rest_angles", (k,))
        if np.any(rest_angles < 0) or np.any(rest_angles > np.pi):
            raise ValueError("rest_angles must lie in [0, pi]")
        triples = bend_triples(bonds, shifts, bend_pairs)
        self.bonds, self.rest_lengths, self.shifts = bonds, rest_lengths, shifts
        self.bend_pairs, self.rest_angles = bend_pairs, rest_angles
        self._triples = triples
        self._ell_bend = 0.5 * (rest_lengths[bend_pairs[:, 0]] + rest_lengths[bend_pairs[:, 1]]) \
            if k else np.zeros(0)
        self.inclusions = self._check_inclusions(inclusions, n_atoms)
        self._n_atoms = n_atoms
        self._topology_changed()

    @staticmethod
    def _check_inclusions(inclusions, n_atoms):
        if inclusions is None:
            return None
        missing = {"centres", "radii", "body"} - set(inclusions)
        if missing:
            raise ValueError(f"inclusions needs keys centres, radii, body; missing {sorted(missing)}")
        body = np.ascontiguousarray(inclusions["body"], dtype=np.int64)
        if body.shape != (n_atoms,):
            raise ValueError(f"inclusions['body'] must have shape ({n_atoms},), got {body.shape}")
        centres = np.ascontiguousarray(inclusions["centres"], dtype=np.int64).reshape(-1)
        count = len(centres)
        radii = as_float_array(inclusions["radii"], "inclusions['radii']", (count,))
        if np.any(radii <= 0):
            raise ValueError("inclusions['radii'] must be > 0")
        if count and (centres.min() < 0 or centres.max() >= n_atoms):
            raise ValueError(f"inclusions['centres'] index atoms outside 0..{n_atoms - 1}")
        if np.any(body < -1) or np.any(body >= count):
            raise ValueError(f"inclusions['body'] must lie in -1..{count - 1}")
        if count and np.any(body[centres] != np.arange(count)):
            raise ValueError("inclusions['body'] must be k at the centre of inclusion k")
        return {"centres": centres, "radii": radii, "body": body}

    @property
    def n_atoms(self):
        return self._n_atoms

    def topology_shifts(self):
        return (("shifts", self.shifts),)

    def contact_range(self):
        inc = self.inclusions
        if inc is None or len(inc["centres"]) == 0:
            return 0.0
        return 2.0 * float(inc["radii"].max())

    def copy(self):
        """A new calculator with the same topology, parameters and reference (no lists, no results)."""
        return self._copy_reference_to(
            type(self)(self.bonds, self.rest_lengths, self.shifts, self.bend_pairs,
                       self.rest_angles, inclusions=self.inclusions, n_atoms=self.n_atoms,
                       **self.scalar_parameters()))

    # -- term lists --------------------------------------------------------------

    def skin_limit(self, cell, dim):
        """As :meth:`StiffCalculator.skin_limit`, and below width − 2 r_max with inclusions
        (an inclusion's list must not reach its own image)."""
        limit = StiffCalculator.skin_limit(self, cell, dim)
        inc = self.inclusions
        if inc is not None and len(inc["centres"]):
            width = float(self.geometry(cell, dim).widths.min())
            limit = min(limit, width - 2.0 * float(inc["radii"].max()))
        return limit

    def bond_stiffnesses(self):
        """μ / ℓ_0 per bond (M,)."""
        return self.parameters["mu"] / self.rest_lengths

    def bend_stiffnesses(self):
        """κ / ℓ_ijk,0 per bend (K,), ℓ_ijk,0 the mean rest length of its two bonds."""
        return self.parameters["kappa"] / self._ell_bend

    def bend_segments(self):
        """``(c, a, b, shift_a, shift_b)`` of the bends (:func:`bend_triples`)."""
        return self._triples

    def check_parameters(self):
        """The bond and bend stiffnesses finite (a rest length too short for the moduli)."""
        with np.errstate(over="ignore", divide="ignore"):
            values = (("rest_lengths: mu / rest_length", self.bond_stiffnesses()),
                      ("rest_lengths: kappa / (mean rest length at a bend)",
                       self.bend_stiffnesses()))
        for name, value in values:
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{name} overflows (a rest length too short for the moduli)")

    # -- derived quantities ------------------------------------------------------

    def bond_shifts(self, atoms):
        """(M, dim) shifts of the bonds for the images ``atoms.positions`` holds now."""
        x_nc, cell = self._positions(atoms)
        flags = self.image_flags_at(x_nc, cell)
        return self.shifts_in_cell(image_shifts(self.shifts, self.bonds[:, 0], self.bonds[:, 1],
                                                flags))

    def bond_tensions(self, atoms):
        """Per-bond length ℓ and tension μ (ℓ − ℓ_0)/ℓ_0 (> 0 stretched), both (M,)."""
        x, cell = self._positions(atoms)
        dim = x.shape[1]
        d = x[self.bonds[:, 1]] - x[self.bonds[:, 0]] + self.bond_shifts(atoms) @ cell[:dim, :dim]
        length = np.linalg.norm(d, axis=1)
        return length, StretchTerm().tensions(self, length)


#: The fiber model's parameters and their defaults, from its terms (μ, κ, μ_R, skin):
#: what the builders and the sweeps default to.
FIBER_DEFAULTS = dict(FiberCalculator.default_parameters)
