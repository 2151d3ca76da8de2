"""What every asestiff calculator shares: terms, validation, ASE plumbing.

A model is a set of terms (:mod:`asestiff.calculators.terms`): each a named
energy part (``energy_repulsion``, ``energy_rope``, ``energy_stretch``,
``energy_bend``) whose list of a kind of compiled law is built from the
calculator's topology and parameters. The kinds are

``'central'``
    functions of one distance (:mod:`asestiff.kernels.central`: repulsion,
    ropes, network bonds), lists ``(i_p, j_p, off_pc, thr_p, k_p, mode)``;
``'bend'``
    angles at a shared node (:mod:`asestiff.kernels.bend`), lists
    ``(c_t, a_t, b_t, offa_tc, offb_tc, theta0_t, kb_t)``.

A model subclass says which terms it has (:attr:`StiffCalculator.terms`, in
the order of the energy sum) and holds their topology; its parameters and
their defaults are the union of its terms' (:func:`~asestiff.calculators.terms.parameters_of`).
Energies, forces, stress, the Hessian and its diagonal blocks, the nonaffine
force Ξ and the optimizer's compiled loop (:mod:`asestiff.kernels.relax`) are
the same code for every term of a kind and every model; results and active
counts are keyed by the terms' names.

Image flags
-----------
A fixed-topology term carries an integer lattice shift written for one
configuration, the *reference*: the positions of the first evaluation after
the topology was set (or those given to :meth:`StiffCalculator.set_reference`).
Energy, forces, stress, Hessian and Ξ must not depend on which periodic image
of a particle ``atoms.positions`` holds (``atoms.wrap()``, or any particle
moved by a lattice vector). So, as LAMMPS does with its image flags, every
build of the term lists computes per-particle image flags by continuity
*from the previous build*,

    n_i = round(s_i − u_i),   s = x @ inv(cell)   (fractional coordinates),

where u_i are the particle's unwrapped fractional coordinates at the previous
build (at the first, u = s_ref and n = 0), and then sets u_i = s_i − n_i. The
lists use the shift ``shift − n_j + n_i`` for a term from i to j (its vector
``x_j − x_i + (shift − n_j + n_i) @ cell`` is the one at the reference,
followed continuously). Fractional coordinates do not change under
``set_cell(..., scale_atoms=True)``, so strain leaves the flags alone. Between
two builds no particle moves more than skin/2, and the skin is kept below the
narrowest cell width (:meth:`StiffCalculator.check_geometry`,
:meth:`StiffCalculator.skin_limit`), so the non-lattice part of s − u stays
below ½ and rounds away; a wrap moves a particle by a whole lattice vector,
which the Verlet list sees as a displacement and rebuilds for. The compiled
optimizer loop therefore needs no flags of its own. Following the particles
from build to build, not from the reference, matters in thin cells: a 3D rope
sample compressed to ε = −0.91 is 3.9 wide, and particles pushed there by
more than half of it from their affine places were taken for wraps (asestiff
0.4.0 and before: a rope tied to the wrong image, energies that depended on
when the lists were rebuilt, failed line searches). **Assumption:** positions
evaluated far from the last build's (more than half a cell width, not by a
lattice vector) are taken for a jump to another image; give an unrelated
configuration its own :meth:`StiffCalculator.set_reference`. A cell change
*without* scaling the atoms (``set_cell(..., scale_atoms=False)``) is such a
displacement in fractional terms: for a particle m cells from the origin it
moves s by about m times the relative change of the cell.

Changes of lattice basis
------------------------
A cell that spans the same lattice with other rows, ``h' = R h`` with R an
integer matrix of determinant ±1 (a Lees-Edwards flip: shear to γ = 1, then
the rows of γ = 0 with ``scale_atoms=False``; a cell reduction), leaves the
physics as it is, but not the fractional coordinates (s' = s R⁻¹) nor the
meaning of a shift, which counts rows of h. The calculator keeps the
topology's shifts and u in the reference's basis and the integer matrix
B (h = B h_int, h_int the reference's rows carried along continuously): it
evaluates every shift against h_int = B⁻¹ h and the flags on s B. B is
updated when a list build sees more than :data:`_MOTION_RESIDUAL` of a
lattice row of non-integer change in s B − u (no particle moves that much
between builds) and the new rows are R times the last build's, R an integer
unimodular matrix other than 1, under which the change becomes integer; a
change that is not a change of basis is left to the assumption above. So a
flip is recognised against the last evaluation: evaluate the sheared state
before flipping its rows (the shear itself moves particles by up to a row).
:meth:`StiffCalculator.internal_cell` and
:meth:`StiffCalculator.shifts_in_cell` convert; ``rope_shifts`` and
``bond_shifts`` return shifts in the rows of the current cell.
"""

import numpy as np
import scipy.sparse as sp
from ase.calculators.calculator import Calculator, all_changes
from ase.stress import full_3x3_to_voigt_6_stress

from ..cell import cell_volume, reduced_cell, system_dimension
from ..kernels.neighbors import _bin_table, bin_layout, check_cell
from .checks import (as_float_array, as_index_array, as_shift_array, finite_float,  # noqa: F401
                     integer_at_least, positive_scalar)
from .terms import KINDS, BuildContext, TermLists, empty_list, parameters_of
from .verlet import VerletList  # noqa: F401  (re-exported)

__all__ = ["StiffCalculator", "VerletList", "CellGeometry", "empty_central", "empty_bends", "as_float_array",
           "finite_float", "integer_at_least",
           "positive_scalar", "as_index_array", "as_shift_array", "image_shifts",
           "perpendicular_widths"]


#: Largest non-integer part of s − u (fractional coordinates since the last build)
#: that the image flags take for motion; beyond it, a cell that is a change of
#: lattice basis is looked for (module docstring).
_MOTION_RESIDUAL = 0.25


def image_shifts(shift_mc, i_m, j_m, flags_nc):
    """Shifts of terms i → j for positions with image flags ``flags_nc`` (module docstring).

    Parameters
    ----------
    shift_mc : (M, 3) int
        Shifts written for the reference configuration.
    i_m, j_m : (M,) int
        Start and end particle of each term.
    flags_nc : (N, dim) int
        Image flags ``round(s − s_ref)``.

    Returns
    -------
    (M, dim) int64 contiguous: ``shift − n_j + n_i``.
    """
    dim = flags_nc.shape[1]
    return np.ascontiguousarray(shift_mc[:, :dim] - flags_nc[j_m] + flags_nc[i_m],
                                dtype=np.int64)


def perpendicular_widths(h):
    """Perpendicular widths V / |face| of the cell rows ``h`` (dim, dim): 1 / |column k of h⁻¹|."""
    return 1.0 / np.linalg.norm(np.linalg.inv(h), axis=0)


def empty_central(dim, mode):
    """A central term list with no terms."""
    return KINDS["central"].empty(dim, mode)


def empty_bends(dim):
    """A bend list with no terms."""
    return empty_list("bend", dim)


class CellGeometry:
    """What the builders of term lists need of one cell, computed once for it.

    An optimizer run rebuilds its lists tens of times in one cell; the lattice
    reduction (spglib, which also emits and filters a DeprecationWarning on
    every call), the inverse, the widths and the bin layout of the pair search
    do not change with the positions, so they are worked out when the cell
    changes (:meth:`StiffCalculator.geometry`), not at every build.

    Parameters
    ----------
    cell : (3, 3) float
        Lattice vectors as rows (validated by the caller).
    dim : int
        2 or 3.

    Attributes
    ----------
    cell : (3, 3) float
        A copy of the cell.
    h, inv : (dim, dim) float
        ``cell[:dim, :dim]`` and its inverse (contiguous).
    widths : (dim,) float
        Perpendicular widths of ``h`` (:func:`perpendicular_widths`).
    """

    def __init__(self, cell, dim):
        self.cell = np.array(cell, dtype=float)
        self.dim = int(dim)
        self.h = np.ascontiguousarray(self.cell[:dim, :dim])
        self.inv = np.linalg.inv(self.h)
        self.widths = perpendicular_widths(self.h)
        self._reduced = None
        self._layouts = {}

    def matches(self, cell, dim):
        """True if this is the geometry of ``cell`` in ``dim`` dimensions."""
        return dim == self.dim and np.array_equal(cell, self.cell)

    @property
    def reduced(self):
        """``(reduced, transform, identity, reduced_inv, reduced_widths)`` of the lattice.

        :func:`asestiff.cell.reduced_cell` (``reduced = transform @ h``),
        ``identity`` true when the transform is the identity; the reduced
        cell passed the pair search's singularity test
        (:func:`asestiff.kernels.neighbors.check_cell`).
        """
        if self._reduced is None:
            reduced, transform = reduced_cell(self.cell, self.dim)
            reduced = np.ascontiguousarray(reduced, dtype=float)
            check_cell(reduced)
            transform = np.ascontiguousarray(transform, dtype=np.int64)
            identity = bool(np.array_equal(transform, np.eye(self.dim, dtype=np.int64)))
            self._reduced = (reduced, transform, identity, np.linalg.inv(reduced),
                             perpendicular_widths(reduced))
        return self._reduced

    def layout(self, rc, n):
        """Bin layout of a search with cutoff ``rc`` over ``n`` particles in the reduced cell.

        Returns ``(nb, reach, table_bin, table_shift)``: the bins per axis and
        bins scanned per side of :func:`asestiff.kernels.neighbors.bin_layout`
        (which raises for a cell too thin for ``rc``) and the neighbour-bin table of
        :func:`asestiff.kernels.neighbors._bin_table`, kept for the few
        cutoffs one cell sees (a table over 2^18 entries, 8 MiB, is rebuilt
        each time instead).
        """
        key = (float(rc), int(n))
        out = self._layouts.get(key)
        if out is None:
            nb, reach = bin_layout(self.reduced[0], rc, n)
            table_bin, table_shift = _bin_table(nb, reach)
            out = (nb, reach, table_bin, table_shift)
            if table_bin.size <= 1 << 18:
                if len(self._layouts) >= 8:
                    self._layouts.clear()
                self._layouts[key] = out
        return out


def contact_blocks(k, d):
    """(P, dim, dim) k n nᵀ, n = d/|d|: the stiffness of contacts at touch (k (P,), d (P, dim))."""
    n = d / np.linalg.norm(d, axis=1)[:, None]
    return k[:, None, None] * n[:, :, None] * n[:, None, :]


def _anticipated_contacts(contacts, dim):
    """COO ``(rows, cols, vals)`` of k n nᵀ on (i,i), (j,j) and −k n nᵀ on (i,j), (j,i) for
    the contacts (:meth:`StiffCalculator.contacts`) with a gap ≥ 0: those not touching,
    whose Hessian is zero."""
    out = {key: val[contacts["gap"] >= 0] for key, val in contacts.items()}
    i, j = out["i"], out["j"]
    blk = contact_blocks(out["k"], out["d"])                         # (P, dim, dim)
    c = np.arange(dim)
    rows, cols, vals = [], [], []
    for a, b, sign in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
        rows.append(np.broadcast_to((dim * a)[:, None, None] + c[None, :, None], blk.shape).ravel())
        cols.append(np.broadcast_to((dim * b)[:, None, None] + c[None, None, :], blk.shape).ravel())
        vals.append((sign * blk).ravel())
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


class StiffCalculator(Calculator):
    """Base of the asestiff calculators (see the module docstring).

    Subclasses define :attr:`terms` (:class:`~asestiff.calculators.terms.Term`
    instances, in the order of the energy sum), :meth:`copy` and
    :attr:`n_atoms`; :attr:`default_parameters`, :attr:`parameter_names`
    (validated by :meth:`set`), :attr:`zero_allowed` and :attr:`part_names`
    (the energy parts' result names) follow from the terms.

    Properties: ``energy``, ``free_energy`` (equal: no entropy), ``forces``,
    ``stress`` (ASE Voigt, σ = (1/V) ∂E/∂ε) and the energy parts. Only what
    is requested is computed: an energy-only request skips forces and virial.
    """

    #: The model's terms, in the order of the energy sum.
    terms = ()
    #: Verlet skin (length) of the term lists, a parameter of every model.
    default_skin = 0.3
    default_parameters = {"skin": default_skin}
    zero_allowed = ("skin",)
    parameter_names = ("skin",)
    part_names = ()
    #: What fixes the number of particles (for error messages).
    size_name = "the topology"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # One source for the parameters: the terms' defaults (and the skin).
        defaults, zero = parameters_of(cls.terms, skin=cls.default_skin)
        cls.default_parameters = defaults
        cls.parameter_names = tuple(defaults)
        cls.zero_allowed = zero + ("skin",)
        cls.part_names = tuple(term.name for term in cls.terms)

    def _init_base(self, kwargs):
        """ASE's set-up; returns the keyword arguments that are the model's parameters
        (of a term the constructor does not name, e.g. one a subclass added), for
        :meth:`set` once the topology is in place."""
        parameters = {k: kwargs.pop(k) for k in list(kwargs) if k in self.parameter_names}
        unknown = set(kwargs) - {"label", "atoms", "directory"}
        if unknown:
            raise TypeError(f"{type(self).__name__} got unknown arguments {sorted(unknown)}")
        # Before Calculator.__init__, which may call set().
        self.verlet = VerletList(self._build_terms_checked, self.default_skin,
                                 limit=self.skin_limit)
        self._s_ref = None
        self._s_unwrapped = None  # u of the module docstring: at the last build
        self._h_unwrapped = None  # the cell of u, in the reference's lattice basis
        self._basis = None  # B of the module docstring (None: the reference's basis)
        self._geometry = None  # CellGeometry of the last cell a list was built in
        self._checked_cell = None  # (cell, dim) that last passed _check_arrays
        #: (N, dim) int64 image flags of the last build of the term lists (module docstring).
        self.image_flags = None
        Calculator.__init__(self, **kwargs)
        return parameters

    def _topology_changed(self):
        """After a new topology: no results, no lists, no reference configuration."""
        self.reset()
        self.verlet.invalidate()
        self._s_ref = None
        self._s_unwrapped = None
        self._h_unwrapped = None
        self._basis = None
        self.image_flags = None

    @property
    def implemented_properties(self):
        return ["energy", "free_energy", "forces", "stress"] + list(self.part_names)

    # -- parameters ------------------------------------------------------------------

    def set(self, **kwargs):
        """Set scalar parameters (:attr:`parameter_names`).

        Unknown names raise ``TypeError``; values are validated (finite,
        ≥ 0 or > 0, the name in the message); any change resets the results
        and the term lists (ASE's base class does not reset on its own).
        """
        unknown = set(kwargs) - set(self.parameter_names)
        if unknown:
            raise TypeError(f"unknown {type(self).__name__} parameters {sorted(unknown)}; "
                            f"known: {list(self.parameter_names)}")
        checked = {name: positive_scalar(value, name, allow_zero=name in self.zero_allowed)
                   for name, value in kwargs.items()}
        changed = Calculator.set(self, **checked)
        self.reset()
        if "skin" in checked:
            self.verlet.default_skin = checked["skin"]
        self.verlet.invalidate()
        return changed

    def scalar_parameters(self):
        """The scalar parameters as a dict (what :meth:`copy` passes on)."""
        return {name: self.parameters[name] for name in self.parameter_names}

    # -- reference configuration and image flags ---------------------------------

    @property
    def reference_fractional(self):
        """(N, dim) fractional coordinates the topology's shifts refer to (None until set).

        Taken at the first evaluation after the topology was set, or by
        :meth:`set_reference`; kept by parameter changes, :meth:`reset` and
        :meth:`copy`.
        """
        return None if self._s_ref is None else self._s_ref.copy()

    def set_reference(self, positions, cell=None):
        """Declare the configuration the topology's shifts were written for.

        Parameters
        ----------
        positions : ase.Atoms or (N, dim) float
            The atoms (their positions and cell), or positions in ``cell``.
        cell : (3, 3) float
            Needed with an array of positions.

        Needed only if the positions of the first evaluation are not those
        the shifts were built for (e.g. the atoms were wrapped after the
        topology was made but before they were first evaluated).
        """
        if cell is None:
            if not hasattr(positions, "cell"):
                raise ValueError("cell is required when positions is an array")
            x_nc, cell = self._positions(positions)
        else:
            x_nc, cell = self._check_arrays(np.ascontiguousarray(positions, dtype=float), cell,
                                            reference=False)
        dim = x_nc.shape[1]
        self._s_ref = x_nc @ np.linalg.inv(cell[:dim, :dim])
        self._s_unwrapped = self._s_ref.copy()
        self._h_unwrapped = cell[:dim, :dim].copy()
        self._basis = None
        self.image_flags = None
        self.reset()
        self.verlet.invalidate()

    def image_state(self):
        """The image-flag tracking state (module docstring): a copy of (s_ref, u, the
        cell of u, B), or None before the first build. A configuration saved with it
        can be restored with :meth:`set_image_state` after the particles have moved on
        by any amount."""
        if self._s_unwrapped is None:
            return None
        return (self._s_ref.copy(), self._s_unwrapped.copy(),
                None if self._h_unwrapped is None else self._h_unwrapped.copy(),
                None if self._basis is None else self._basis.copy())

    def set_image_state(self, state):
        """Restore :meth:`image_state` (with the positions it was taken at); invalidates
        the lists and results. ``None`` (no state was taken) leaves the tracking as it is."""
        if state is None:
            return
        s_ref, s_unwrapped, h_unwrapped, basis = state
        self._s_ref, self._s_unwrapped = np.array(s_ref, float), np.array(s_unwrapped, float)
        self._h_unwrapped = None if h_unwrapped is None else np.array(h_unwrapped, float)
        self._basis = None if basis is None else np.array(basis, np.int64)
        self.image_flags = None
        self.reset()
        self.verlet.invalidate()

    def image_flags_at(self, x_nc, cell):
        """Image flags n = round(s − u) (N, dim) int64 of positions ``x_nc`` in ``cell``.

        u are the unwrapped fractional coordinates of the last build of the lists
        (module docstring), so ``x_nc`` must lie within half a cell width of that
        state, up to lattice vectors (the current state does). The first call after
        the topology was set (with no :meth:`set_reference`) makes ``x_nc`` the
        reference and returns zeros. Does not move u (only a build does).
        """
        x_nc = np.asarray(x_nc, dtype=float)
        if x_nc.ndim != 2 or x_nc.shape[0] != self.n_atoms or x_nc.shape[1] not in (2, 3):
            raise ValueError(f"x_nc must have shape ({self.n_atoms}, dim), got {x_nc.shape}")
        dim = x_nc.shape[1]
        return self._image_flags(x_nc, np.linalg.inv(np.asarray(cell, dtype=float)[:dim, :dim]))

    def _image_flags(self, x_nc, inv, track=False):
        """:meth:`image_flags_at` for checked positions, given ``inv`` = cell[:dim, :dim]⁻¹;
        ``track=True`` (a build of the lists) makes ``x_nc`` the new u."""
        s_nc = x_nc @ inv
        if self._s_ref is None:
            self._s_ref = s_nc
            self._h_unwrapped = np.linalg.inv(inv)
            self._basis = None
        elif self._s_ref.shape != s_nc.shape:
            raise ValueError(f"x_nc: shape {x_nc.shape}, but the reference configuration of this "
                             f"calculator has shape {self._s_ref.shape}")
        if self._s_unwrapped is None:
            self._s_unwrapped = self._s_ref.copy()
        s_int = s_nc if self._basis is None else s_nc @ self._basis
        motion = s_int - self._s_unwrapped
        flags = np.rint(motion)
        if len(motion) and np.abs(motion - flags).max() > _MOTION_RESIDUAL:
            changed = self._basis_change(s_nc, inv)
            if changed is not None:
                s_int, flags = changed
        if track:
            self._s_unwrapped = s_int - flags
            self._h_unwrapped = self.internal_cell(np.linalg.inv(inv))
        return flags.astype(np.int64)

    def _basis_change(self, s_nc, inv):
        """Fractional coordinates and flags in a new basis B if the cell is a change of
        lattice basis since the last build (module docstring), else None."""
        if self._h_unwrapped is None:
            return None
        dim = inv.shape[0]
        turn = np.rint(self.internal_cell(np.linalg.inv(inv)) @ np.linalg.inv(self._h_unwrapped))
        if np.array_equal(turn, np.eye(dim)) or round(abs(np.linalg.det(turn))) != 1:
            return None
        old = np.eye(dim, dtype=np.int64) if self._basis is None else self._basis
        basis = old @ turn.astype(np.int64)
        s_int = s_nc @ basis
        motion = s_int - self._s_unwrapped
        flags = np.rint(motion)
        if np.abs(motion - flags).max() > _MOTION_RESIDUAL:
            return None  # not a change of basis after all: left to the assumption
        self._basis = None if np.array_equal(basis, np.eye(dim)) else basis
        return s_int, flags

    def internal_cell(self, h):
        """The cell rows ``h`` (dim, dim) in the lattice basis of the reference: B⁻¹ h.

        The topology's shifts count these rows (module docstring, "Changes of
        lattice basis"); ``h`` itself while the basis has not changed.
        """
        if self._basis is None:
            return h
        return np.rint(np.linalg.inv(self._basis)) @ h

    def shifts_in_cell(self, shift_mc):
        """(M, dim) shifts in the reference's basis → the same lattice vectors in the
        current cell's rows (integer; unchanged while the basis has not changed)."""
        if self._basis is None:
            return shift_mc
        dim = self._basis.shape[0]
        return np.ascontiguousarray(
            shift_mc[:, :dim] @ np.rint(np.linalg.inv(self._basis)).astype(np.int64))

    def contact_range(self):
        """Largest centre distance at which a particle meets another (or its own image)."""
        return 0.0

    def _copy_reference_to(self, other):
        """Give ``other`` (a copy) this calculator's reference configuration."""
        other._s_ref = None if self._s_ref is None else self._s_ref.copy()
        other._s_unwrapped = None if self._s_unwrapped is None else self._s_unwrapped.copy()
        other._h_unwrapped = None if self._h_unwrapped is None else self._h_unwrapped.copy()
        other._basis = None if self._basis is None else self._basis.copy()
        return other

    # -- arrays --------------------------------------------------------------------

    def _build_terms_checked(self, x_nc, cell, skin):
        # verlet.ensure / rebuild are public too: check before any kernel sees the arrays
        # (build_terms may then call the unchecked kernels).
        x_nc, cell = self._check_arrays(x_nc, cell)
        dim = x_nc.shape[1]
        skin = float(skin)
        if not (np.isfinite(skin) and skin >= 0):
            raise ValueError(f"skin must be finite and >= 0, got {skin}")
        self.check_geometry(x_nc, cell, skin)
        return self.build_terms(x_nc, cell, dim, skin)

    def build_terms(self, x_nc, cell, dim, skin):
        """The lists of every term at ``x_nc`` (:class:`~asestiff.calculators.terms.TermLists`).

        The image flags of ``x_nc`` are followed once per build (:attr:`image_flags`)
        and shared with every term through a
        :class:`~asestiff.calculators.terms.BuildContext`. ``x_nc``, ``cell`` and
        ``skin`` are those checked by the Verlet list's build
        (:meth:`check_geometry`), so the terms may call the unchecked kernels.
        """
        self.check_parameters()
        geometry = self.geometry(cell, dim)
        flags = self._image_flags(x_nc, geometry.inv, track=True)
        self.image_flags = flags
        ctx = BuildContext(x_nc, cell, dim, skin, geometry, flags,
                           self.internal_cell(geometry.h))
        return TermLists(self.terms, [term.build(self, ctx) for term in self.terms], dim)

    def check_parameters(self):
        """Model-wide checks of the parameters against the topology before a build
        (``ValueError`` naming the argument); none by default."""

    def term_list(self, name, x_nc=None, cell=None):
        """The list of the term ``name`` (a tuple of its kind's arrays): of the last build,
        or, given positions and cell, built or kept for them (:meth:`VerletList.ensure`)."""
        lists = self.verlet.terms if x_nc is None else self.verlet.ensure(x_nc, cell)
        if lists is None:
            raise ValueError("no term lists yet: evaluate a configuration first")
        if name not in lists.by_name:
            raise ValueError(f"name: no term {name!r} in {type(self).__name__} "
                             f"(terms: {list(self.part_names)})")
        return lists.by_name[name]

    def geometry(self, cell, dim):
        """The :class:`CellGeometry` of ``cell`` (a (3, 3) array), kept while the cell stays."""
        geometry = self._geometry
        if geometry is None or not geometry.matches(cell, dim):
            geometry = self._geometry = CellGeometry(cell, dim)
        return geometry

    def skin_limit(self, cell, dim):
        """Largest Verlet skin (exclusive) whose lists can be built in ``cell``.

        Here: the narrowest perpendicular width (:meth:`check_geometry`'s
        image-flag rule). Calculators with a longer-ranged list (the inclusions of
        :class:`~asestiff.FiberCalculator`) lower it. The optimizer's adaptive
        skin stays below it.
        """
        return float(self.geometry(cell, dim).widths.min())

    def check_geometry(self, x_nc, cell, skin=None):
        """Reject cells in which these positions cannot be evaluated correctly.

        * ``skin`` must stay below the narrowest perpendicular width of the
          cell: between two builds a particle then moves less than half a
          width, which the image flags tell from a wrap (a move by a lattice
          vector, which rebuilds the lists; module docstring).
        * A 3D cell in which every particle (three or more, spread over the
          plane) lies in one lattice plane and the cell is thinner across that
          plane than :meth:`contact_range` is a 2D sample given ``pbc = True``: each particle would overlap its own
          periodic images across the plane (rope model: E ≈ 3.7 instead of
          9e-6). It raises, with the 2D set-up in the message. Contacts with
          own images in a genuinely 3D (or 2D) small cell are legitimate
          periodic physics and are counted by the pair search.
        """
        dim = x_nc.shape[1]
        geometry = self.geometry(cell, dim)
        width = geometry.widths
        reach = self.contact_range()
        # The sheet test below can only fail across a width below the contact range.
        if dim == 3 and reach > 0 and len(x_nc) >= 3 and width.min() < reach:
            s_nc = x_nc @ geometry.inv
            spread = np.ptp(s_nc, axis=0) > 1e-9
            for k in range(3):
                # Flat along k but spread along both other axes: a sheet, not a
                # single particle or particles all at one point or on one line.
                if width[k] < reach and not spread[k] and np.sum(spread) == 2:
                    raise ValueError(
                        f"cell: every particle lies in one lattice plane and the cell is only "
                        f"{width[k]:.4g} thick across it, less than the contact distance "
                        f"{reach:.4g}: each particle would overlap its own periodic images. "
                        "This looks like a 2D sample: use pbc=(True, True, False) with "
                        "cell[2] = (0, 0, 1) (see asestiff.cell)")
        skin = self.verlet.skin_for(cell, dim) if skin is None else float(skin)
        if skin >= width.min():
            raise ValueError(f"cell: its narrowest width {width.min():.4g} is not above the "
                             f"Verlet skin ({skin:.4g}), so a particle moving half a skin "
                             "between two builds could be taken for one wrapped to another "
                             "image: the cell is too thin (or the skin too large)")

    def check_atoms(self, atoms):
        """Validate ``atoms`` against the topology; return its dimension (2 or 3)."""
        dim = system_dimension(atoms.cell.array, atoms.pbc)
        n = len(atoms)
        if n != self.n_atoms:
            raise ValueError(f"atoms has {n} particles but {self.size_name} has {self.n_atoms}")
        pos = atoms.positions
        if not np.all(np.isfinite(pos)):
            raise ValueError("atoms.positions contain NaN or inf")
        if dim == 2:
            if np.any(pos[:, 2] != 0.0):
                raise ValueError("atoms.positions: a 2D system must lie in z = 0")
            for name, shifts in self.topology_shifts():
                if np.any(shifts[:, 2] != 0):
                    raise ValueError(f"{name}: a 2D topology must have zero z shifts")
        return dim

    def topology_shifts(self):
        """``(name, (M, 3) shifts)`` of each fixed-topology list (for validation)."""
        return ()

    def _check_arrays(self, x_nc, cell, reference=True):
        """Shape, dtype and value checks of the array-level entry points (before any kernel).

        ``x_nc`` must be a finite float64 array (N, dim) with N the number of
        particles and dim 2 or 3 (that of the reference configuration, once
        there is one); ``cell`` a finite, non-degenerate (3, 3) array, 2D
        (``cell[2] = (0, 0, 1)``) for (N, 2) positions. Non-contiguous
        positions are copied.
        """
        if not isinstance(x_nc, np.ndarray) or x_nc.dtype != np.float64 or x_nc.ndim != 2:
            raise ValueError("x_nc must be a float64 array of shape (N, dim), got "
                             f"{type(x_nc).__name__} {getattr(x_nc, 'dtype', '')} "
                             f"{getattr(x_nc, 'shape', '')}")
        if x_nc.shape[0] != self.n_atoms or x_nc.shape[1] not in (2, 3):
            raise ValueError(f"x_nc must have shape ({self.n_atoms}, dim) with dim 2 or 3 "
                             f"({self.size_name} has {self.n_atoms} particles), got {x_nc.shape}")
        dim = x_nc.shape[1]
        if reference and self._s_ref is not None and self._s_ref.shape[1] != dim:
            ref = self._s_ref.shape[1]
            raise ValueError(f"x_nc: this calculator was set up for a {ref}D system (its "
                             f"reference positions are (N, {ref})), got (N, {dim}) positions"
                             + ("; pass x[:, :2] of a 2D system" if ref == 2 else ""))
        if not np.all(np.isfinite(x_nc)):
            raise ValueError("x_nc contains NaN or inf")
        if not x_nc.flags.c_contiguous:
            x_nc = np.ascontiguousarray(x_nc)
        checked = self._checked_cell
        if (checked is not None and checked[1] == dim and isinstance(cell, np.ndarray)
                and cell.shape == (3, 3) and np.array_equal(cell, checked[0])):
            return x_nc, checked[0]  # the cell that passed last time (lists are built often)
        try:
            cell = np.asarray(cell, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("cell must be a finite (3, 3) array of numbers") from None
        if cell.shape != (3, 3) or not np.all(np.isfinite(cell)):
            raise ValueError(f"cell must be a finite (3, 3) array, got shape {cell.shape}")
        if dim == 2 and not (np.allclose(cell[2], (0.0, 0.0, 1.0))
                             and np.allclose(cell[:2, 2], 0.0)):
            raise ValueError("cell: (N, 2) positions need a 2D cell (cell[2] = (0, 0, 1))")
        if cell_volume(cell, dim) <= 1e-300:
            raise ValueError(f"cell: degenerate cell (zero volume): {cell.tolist()}")
        self._checked_cell = (cell.copy(), dim)
        return x_nc, cell

    def evaluate(self, x_nc, cell, forces=True, stress=False):
        """Energy parts, forces and virial for positions ``x_nc`` (N, dim).

        The array-level fast path (no ASE state machinery); shapes, types
        and finiteness are checked (:meth:`_check_arrays`), the cell when the
        lists are rebuilt (:meth:`check_geometry`, the pair search).

        Returns
        -------
        dict with ``energy``, the energy parts (:attr:`part_names`),
        ``n_active`` ({part name: active terms}), ``signature`` (changes with the
        set of active terms) and, if requested, ``forces`` (N, dim) and
        ``virial`` (dim, dim) = V σ.
        """
        x_nc, cell = self._check_arrays(x_nc, cell)
        dim = x_nc.shape[1]
        lists = self.verlet.ensure(x_nc, cell)
        f_nc = np.zeros_like(x_nc)
        vir = np.zeros((dim, dim))
        want = bool(forces or stress)
        out = {"energy": 0.0, "n_active": {}}
        signature = []
        for term, lst in lists.items():
            energy, n_active, sig = KINDS[term.kind].energy(x_nc, lst, want, f_nc, vir)
            out["energy"] += energy
            out[term.name] = energy
            out["n_active"][term.name] = n_active
            signature += [int(sig), int(n_active)]
        out["signature"] = tuple(signature)
        if want:
            out["forces"] = f_nc
            out["virial"] = vir
        return out

    def contacts(self, x_nc, cell, reach=0.0):
        """The one-sided repulsive terms in contact or within ``reach`` of it at ``x_nc``.

        A term of a repulsive list (``energy_repulsion``: φ = k (ℓ − σ)²/2 for ℓ < σ) is
        counted if its relative gap ℓ/σ − 1 is below ``reach`` (≥ 0, dimensionless; 0:
        the overlapping pairs only). Returns a dict of (P,) arrays ``i``, ``j`` (particle
        indices), ``gap`` (negative: overlap), ``k`` (the contact stiffness k = μ_p/σ²,
        energy/length²) and ``d`` (P, dim) = x_j − x_i (minimum image, length), every
        repulsive list's contacts in list order.
        """
        reach = finite_float(reach, "reach")
        if reach < 0:
            raise ValueError(f"reach must be >= 0, got {reach}")
        x_nc, cell = self._check_arrays(x_nc, cell)
        dim = x_nc.shape[1]
        lists = self.verlet.ensure(x_nc, cell)
        found = {"i": [], "j": [], "gap": [], "k": [], "d": []}
        for term, lst in lists.items():
            near = KINDS[term.kind].near
            if near is None:
                continue
            a, gap, d = near(x_nc, lst, reach)
            found["i"].append(lst[0][a])
            found["j"].append(lst[1][a])
            found["gap"].append(gap)
            found["k"].append(lst[4][a])
            found["d"].append(d)
        if not found["i"]:
            return {"i": np.zeros(0, np.int64), "j": np.zeros(0, np.int64), "gap": np.zeros(0),
                    "k": np.zeros(0), "d": np.zeros((0, dim))}
        return {key: np.concatenate(val) for key, val in found.items()}

    def hessian(self, x_nc, cell, psd=False, reach=0.0):
        """Exact sparse Hessian (CSR, ``(dim N, dim N)``) at ``x_nc``.

        Degree of freedom ``dim * n + c``. Inactive one-sided terms contribute
        exactly zero. ``psd=True`` drops the negative geometric terms of
        compressed central terms (a preconditioner for the optimizer; it
        leaves bends exact). ``reach`` > 0 (a preconditioner's anticipation, no
        longer the Hessian of the energy): the repulsive terms that are not in
        contact but within ``reach`` of it (:meth:`contacts`) are counted with
        their stiffness at contact, k n nᵀ (n = d/ℓ), as if touching: a step that
        closes them then meets their stiffness in the model instead of in the line
        search.
        """
        x_nc, cell = self._check_arrays(x_nc, cell)
        dim = x_nc.shape[1]
        lists = self.verlet.ensure(x_nc, cell)
        parts = [KINDS[term.kind].hessian(x_nc, lst, psd) for term, lst in lists.items()]
        if reach:
            parts.append(_anticipated_contacts(self.contacts(x_nc, cell, reach), dim))
        ndof = dim * len(x_nc)
        return sp.coo_matrix(
            (np.concatenate([p[2] for p in parts]),
             (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))),
            shape=(ndof, ndof)).tocsr()

    def hessian_blocks(self, x_nc, cell, psd=True):
        """Diagonal blocks ∂²E/∂x_n∂x_n of the Hessian, shape (N, dim, dim).

        The blocks of :meth:`hessian` (same ``psd`` rule) on its diagonal,
        computed in one compiled pass over the terms without assembling the
        matrix (a block-Jacobi preconditioner, refreshed every few dozen
        iterations, needs them at the cost of about one evaluation).
        """
        x_nc, cell = self._check_arrays(x_nc, cell)
        n, dim = x_nc.shape
        lists = self.verlet.ensure(x_nc, cell)
        blocks = np.zeros((n, dim, dim))
        for term, lst in lists.items():
            KINDS[term.kind].blocks(x_nc, lst, psd, blocks)
        return blocks

    def affine_response(self, x_nc, cell):
        """Ξ = ∂²H/∂x∂γ, shape (N, dim), and ∂²H/∂γ² for the protocol's shear.

        γ is the simple shear of :mod:`asestiff.cell` (x along the uniaxial
        axis, the last periodic one); derivatives at fixed positions moved
        affinely (the Born term). The linear-response shear modulus is
        G = (∂²H/∂γ² − Ξᵀ H⁺ Ξ) / V.
        """
        x_nc, cell = self._check_arrays(x_nc, cell)
        dim = x_nc.shape[1]
        lists = self.verlet.ensure(x_nc, cell)
        xi = np.zeros_like(x_nc)
        axis = dim - 1
        born = 0.0
        for term, lst in lists.items():
            born += KINDS[term.kind].affine(x_nc, lst, axis, xi)
        return xi, float(born)

    # -- ASE interface -------------------------------------------------------------

    def _positions(self, atoms):
        dim = self.check_atoms(atoms)
        return np.ascontiguousarray(atoms.positions[:, :dim]), atoms.cell.array

    def get_hessian(self, atoms=None):
        """Exact sparse Hessian of ``atoms`` (``(dim N, dim N)``, CSR)."""
        return self.hessian(*self._positions(atoms if atoms is not None else self.atoms))

    def nonaffine_force(self, atoms=None):
        """``(Ξ, ∂²H/∂γ²)`` of ``atoms``: Ξ (N, dim) = ∂²H/∂x∂γ (see :meth:`affine_response`)."""
        return self.affine_response(*self._positions(atoms if atoms is not None else self.atoms))

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        Calculator.calculate(self, atoms, properties, system_changes)
        x_nc, cell = self._positions(self.atoms)
        out = self.evaluate(x_nc, cell, forces="forces" in properties,
                            stress="stress" in properties)
        self.results = self.ase_results(out, cell)

    def ase_results(self, out, cell):
        """ASE ``results`` (energies, (N, 3) forces, Voigt stress) from :meth:`evaluate`'s dict."""
        res = {"energy": out["energy"], "free_energy": out["energy"]}
        res.update({name: out[name] for name in self.part_names})
        if "forces" in out:
            f = out["forces"]
            n, dim = f.shape
            forces = np.zeros((n, 3))
            forces[:, :dim] = f
            res["forces"] = forces
            full = np.zeros((3, 3))
            full[:dim, :dim] = out["virial"] / cell_volume(cell, dim)
            res["stress"] = full_3x3_to_voigt_6_stress(full)
        return res

    def store_results(self, atoms, out):
        """Make ``out`` (from :meth:`evaluate` at ``atoms``' positions) the current results.

        Used by the optimizer after a relaxation, so that
        ``atoms.get_potential_energy()`` afterwards costs nothing.
        """
        self.atoms = atoms.copy()
        self.results = self.ase_results(out, atoms.cell.array)
