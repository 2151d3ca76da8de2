"""ASE calculator for the rope model of Shivers et al.

Energy (paper, eqs. for H_rope and H_repulsion)::

    H = (μ/2) Σ_ropes (ℓ − λ_c ℓ_0)² / (λ_c ℓ_0) Θ(ℓ − λ_c ℓ_0)
      + (μ_p/2) Σ_pairs (1 − ℓ/σ)² Θ(1 − ℓ/σ),   σ = r_m + r_n.

Forces, stress and the analytic Hessian follow from the central-pair
expressions in :mod:`asestiff.kernels.central`; conventions are in
:mod:`asestiff.cell`.
"""

import numpy as np

from ..cell import system_dimension
from ..kernels.central import REPULSIVE, ROPE, select_ropes
from ..kernels.neighbors import (_basis_shift_offsets, _pair_search_table, _shift_offsets,
                                 check_fractional_range)
from .base import StiffCalculator, as_float_array, as_index_array, as_shift_array, image_shifts
from .terms import Term

__all__ = ["RopeCalculator", "rope_tensions", "RepulsionTerm", "RopeTerm", "ENERGY_THRESHOLD",
           "REPULSION_SHARE", "stressed", "jammed"]

# -- the rope model's criteria (paper, "Rope model"; asestiff.cell) -----------------

#: H/V above which a relaxed state is stressed: tension has propagated (ε_c).
ENERGY_THRESHOLD = 1e-11
#: H_rep/H above which a stressed state is jammed (ε_j).
REPULSION_SHARE = 0.5


def stressed(energy_density, threshold=ENERGY_THRESHOLD):
    """True if a relaxed state of energy density H/V is stressed (above ``threshold``)."""
    return energy_density > threshold


def jammed(energy_density, repulsion_fraction, threshold=ENERGY_THRESHOLD,
           share=REPULSION_SHARE):
    """True if a relaxed state is stressed and its repulsion carries more than ``share`` of
    the energy (H_rep/H = ``repulsion_fraction``)."""
    return stressed(energy_density, threshold) and repulsion_fraction > share


class RepulsionTerm(Term):
    """H_repulsion = (μ_p/2) Σ_pairs (1 − ℓ/σ)² Θ(1 − ℓ/σ), σ = r_m + r_n: the pairs within
    σ + skin, found by the calculator's pair search over ``calc.radii``."""

    name = "energy_repulsion"
    kind = "central"
    parameters = {"mu_p": 1.0}
    zero_allowed = ("mu_p",)
    searched = True

    def build(self, calc, ctx):
        reduced, transform, identity, reduced_inv, _ = ctx.geometry.reduced
        check_fractional_range(ctx.x_nc, reduced_inv)
        sigma_max = 2.0 * float(calc.radii.max())
        nb, reach, table_bin, table_shift = ctx.geometry.layout(sigma_max + ctx.skin,
                                                                len(ctx.x_nc))
        i_p, j_p, shift_red = _pair_search_table(ctx.x_nc, reduced, calc.radii, ctx.skin, nb,
                                                 reach, table_bin, table_shift)
        if identity:
            off_pc = _shift_offsets(shift_red, ctx.geometry.h)
        else:
            off_pc = _basis_shift_offsets(shift_red, transform, ctx.geometry.h)
        sigma_p = calc.radii[i_p] + calc.radii[j_p]
        return i_p, j_p, off_pc, sigma_p, calc.parameters["mu_p"] / sigma_p**2, REPULSIVE


class RopeTerm(Term):
    """H_rope = (μ/2) Σ_ropes (ℓ − λ_c ℓ_0)² / (λ_c ℓ_0) Θ(ℓ − λ_c ℓ_0): the ropes
    ``calc.ropes`` that may turn taut before the next build.

    The rope law (the kernels' ``ROPE`` mode), its taut test (ℓ > λ_c ℓ_0) and its
    tension are this term's; :meth:`tensions` is the observable.
    """

    name = "energy_rope"
    kind = "central"
    parameters = {"mu": 1e-5, "lambda_c": 1.0}
    zero_allowed = ("mu",)
    searched = True

    @staticmethod
    def slack_lengths(calc):
        """λ_c ℓ_0 per rope (M,): a rope is taut beyond it."""
        return calc.parameters["lambda_c"] * calc.rest_lengths

    def build(self, calc, ctx):
        # Ropes shorter than λ_c ℓ_0 − skin stay slack until the next rebuild (no
        # particle moves more than skin/2), so they are left out. The shifts count the
        # rows of the reference's lattice basis.
        rope_thr, rope_k, i_m, j_m = calc.rope_constants()
        return select_ropes(ctx.x_nc, i_m, j_m, calc.shifts, ctx.flags, ctx.h_topology,
                            rope_thr, rope_k, ctx.skin) + (ROPE,)

    def tensions(self, calc, length_m):
        """Tension μ (ℓ − L)/L of each rope at lengths ``length_m`` (M,), L = λ_c ℓ_0; 0 when
        slack (the force a taut rope exerts on each end)."""
        slack = self.slack_lengths(calc)
        return calc.parameters["mu"] * np.maximum(length_m - slack, 0.0) / slack


class RopeCalculator(StiffCalculator):
    """Repulsive particles tied by rope-like springs (the paper's rope model).

    Parameters
    ----------
    radii : (N,) float
        Particle radii (> 0). Kept here, not in ``atoms.arrays``, because ASE's
        state comparison ignores custom per-atom arrays.
    ropes : (M, 2) int
        Particle indices (i, j) of each rope.
    rest_lengths : (M,) float
        Rest lengths ℓ_0 (> 0); a rope is taut for ℓ > λ_c ℓ_0.
    shifts : (M, 3) int, optional
        Lattice shift of each rope: its vector is
        ``x[j] - x[i] + shifts @ cell`` in the *reference configuration*, the
        positions of the first evaluation (or :meth:`set_reference`). Later
        the calculator follows each particle's image by continuity, so which
        periodic image ``atoms.positions`` holds (``atoms.wrap()``) does not
        matter (:mod:`asestiff.calculators.base`, "Image flags"; assumes a
        nonaffine displacement below half a cell width since the reference).
        Zeros if omitted. In 2D the third component must be zero.
    mu : float
        Rope modulus μ (default 1e-5).
    mu_p : float
        Repulsive modulus μ_p (default 1).
    lambda_c : float
        Slack extension λ_c (> 0, default 1).
    skin : float
        Verlet skin (length). Pair and rope lists are rebuilt when the cell
        changes or a particle has moved more than ``skin / 2``.

    Notes
    -----
    A particle in a periodic cell narrower than its contact distance touches
    its own images; those contacts are counted (each once), as periodic
    boundary conditions demand. A 3D cell in which all particles lie in one
    lattice plane, thinner across it than 2 max(radii), is rejected as a 2D
    sample given ``pbc = True`` (:meth:`check_geometry`).

    Properties: ``energy``, ``free_energy`` (equal: no entropy), ``forces``,
    ``stress`` (ASE Voigt, σ = (1/V) ∂E/∂ε), ``energy_rope``,
    ``energy_repulsion``. Only what is requested is computed: an energy-only
    request skips forces and virial. :meth:`get_hessian` gives the exact
    sparse Hessian. The fast path for optimizers is :meth:`evaluate`, which
    works on ``(N, dim)`` position arrays without the ASE state machinery.
    """

    terms = (RepulsionTerm(), RopeTerm())
    size_name = "radii"
    _defaults = {**RopeTerm.parameters, **RepulsionTerm.parameters}

    def __init__(self, radii, ropes, rest_lengths, shifts=None, mu=_defaults["mu"],
                 mu_p=_defaults["mu_p"], lambda_c=_defaults["lambda_c"],
                 skin=StiffCalculator.default_skin, **kwargs):
        extra = self._init_base(kwargs)
        self.set_topology(radii, ropes, rest_lengths, shifts)
        self.set(mu=mu, mu_p=mu_p, lambda_c=lambda_c, skin=skin, **extra)

    # -- parameters and topology ---------------------------------------------

    def set_topology(self, radii, ropes, rest_lengths, shifts=None):
        """Replace radii and ropes (validated); resets results and lists."""
        radii = as_float_array(radii, "radii")
        if radii.ndim != 1 or radii.size == 0:
            raise ValueError(f"radii must be a non-empty 1D array, got shape {radii.shape}")
        if np.any(radii <= 0):
            raise ValueError("radii must be > 0")
        ropes = as_index_array(ropes, "ropes", 2, len(radii))
        m = len(ropes)
        rest_lengths = as_float_array(rest_lengths, "rest_lengths", (m,))
        if np.any(rest_lengths < 1e-300):
            raise ValueError("rest_lengths must be >= 1e-300 (mu / rest_length must be finite)")
        self.radii = radii
        self.ropes = ropes
        self.rest_lengths = rest_lengths
        self.shifts = as_shift_array(shifts, "shifts", m)
        self._topology_changed()

    @property
    def n_atoms(self):
        return len(self.radii)

    def topology_shifts(self):
        return (("shifts", self.shifts),)

    def contact_range(self):
        return 2.0 * float(self.radii.max())

    def copy(self):
        """A new calculator with the same topology, parameters and reference (no lists, no results)."""
        return self._copy_reference_to(
            type(self)(self.radii, self.ropes, self.rest_lengths, self.shifts,
                       **self.scalar_parameters()))

    def rope_shifts(self, atoms):
        """(M, dim) rope shifts for the images ``atoms.positions`` holds now.

        ``x[j] − x[i] + rope_shifts(atoms) @ cell`` are the rope vectors, also
        after the atoms were wrapped (:attr:`shifts` hold for the reference).
        """
        x_nc, cell = self._positions(atoms)
        flags = self.image_flags_at(x_nc, cell)
        return self.shifts_in_cell(image_shifts(self.shifts, self.ropes[:, 0], self.ropes[:, 1],
                                                flags))

    @property
    def mu(self):
        return self.parameters["mu"]

    @property
    def mu_p(self):
        return self.parameters["mu_p"]

    @property
    def lambda_c(self):
        return self.parameters["lambda_c"]

    @property
    def n_list_builds(self):
        """Verlet rebuilds since the last parameter or topology change."""
        return self.verlet.n_builds

    # -- term lists (built by the terms) --------------------------------------

    def rope_constants(self):
        """Rope thresholds λ_c ℓ_0 and stiffnesses μ / (λ_c ℓ_0), checked, and the rope ends
        (contiguous); kept while the parameters and the topology stay."""
        params = self.parameters
        key = (params["lambda_c"], params["mu"], params["mu_p"])
        cached = getattr(self, "_rope_constants", None)
        if (cached is not None and cached[0] == key and cached[1] is self.rest_lengths
                and cached[2] is self.radii):
            return cached[3]
        with np.errstate(over="ignore", divide="ignore", invalid="ignore", under="ignore"):
            rope_thr = RopeTerm.slack_lengths(self)
            rope_k = params["mu"] / rope_thr if len(rope_thr) else rope_thr
        bad = ~(np.isfinite(rope_k) & (rope_thr > 0))
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"rest_lengths: rope {k} has lambda_c * rest_length = "
                             f"{rope_thr[k]:.3g}, so its stiffness mu / (lambda_c rest_length) "
                             f"is {rope_k[k]:.3g}: not a finite energy")
        sigma_min = 2.0 * self.radii.min()  # np.float64: overflow gives inf, not an exception
        with np.errstate(over="ignore", divide="ignore", under="ignore"):
            k_max = params["mu_p"] / sigma_min**2
        if not np.isfinite(k_max):
            raise ValueError(f"radii: mu_p / (r_i + r_j)^2 overflows for radii "
                             f"{0.5 * sigma_min:.3g}")
        ropes = np.ascontiguousarray(self.ropes)
        values = (rope_thr, np.ascontiguousarray(rope_k), np.ascontiguousarray(ropes[:, 0]),
                  np.ascontiguousarray(ropes[:, 1]))
        self._rope_constants = (key, self.rest_lengths, self.radii, values)
        return values

    def check_parameters(self):
        """The rope stiffnesses and the repulsion finite (:meth:`rope_constants`)."""
        self.rope_constants()

    def evaluate(self, x_nc, cell, forces=True, stress=False):
        """As :meth:`StiffCalculator.evaluate`, plus ``n_contacts`` and ``n_taut``."""
        out = StiffCalculator.evaluate(self, x_nc, cell, forces=forces, stress=stress)
        out["n_contacts"] = out["n_active"][RepulsionTerm.name]
        out["n_taut"] = out["n_active"][RopeTerm.name]
        return out


def rope_tensions(atoms):
    """Per-rope stretch ℓ/ℓ_0 and tension, and per-particle summed tension, of ``atoms``
    with a :class:`RopeCalculator` attached.

    Tension of a taut rope: μ (ℓ − L)/L with L = λ_c ℓ_0 (the force it
    exerts on each end), 0 when slack.

    Returns
    -------
    stretch_m : (M,) float
    tension_m : (M,) float
    tension_n : (N,) float
        Sum of the tensions of the ropes attached to each particle (for
        colouring trajectories).
    """
    calc = atoms.calc
    dim = system_dimension(atoms.cell.array, atoms.pbc)
    x = atoms.positions[:, :dim]
    i, j = calc.ropes[:, 0], calc.ropes[:, 1]
    # The shifts for the images the positions hold now (atoms may have been wrapped).
    d = x[j] - x[i] + calc.rope_shifts(atoms)[:, :dim] @ atoms.cell.array[:dim, :dim]
    length = np.linalg.norm(d, axis=1)
    tension = RopeTerm().tensions(calc, length)
    per_particle = (np.bincount(i, tension, minlength=len(atoms))
                    + np.bincount(j, tension, minlength=len(atoms)))
    return length / calc.rest_lengths, tension, per_particle
