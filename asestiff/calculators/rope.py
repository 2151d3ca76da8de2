"""ASE calculator for the rope model of Shivers et al.

Energy (paper, eqs. for H_rope and H_repulsion)::

    H = (μ/2) Σ_ropes (ℓ − λ_c ℓ_0)² / (λ_c ℓ_0) Θ(ℓ − λ_c ℓ_0)
      + (μ_p/2) Σ_pairs (1 − ℓ/σ)² Θ(1 − ℓ/σ),   σ = r_m + r_n.

Forces, stress and the analytic Hessian follow from the central-pair
expressions in :mod:`asestiff.kernels.rope`; conventions are in
:mod:`asestiff.cell`.
"""

import numpy as np
import scipy.sparse as sp
from ase.calculators.calculator import Calculator, all_changes

from ..cell import cell_volume, reduced_cell, system_dimension
from ..kernels.neighbors import max_displacement_sq, pair_search, shift_offsets
from ..kernels.rope import filter_ropes, pair_terms, pair_terms_hessian

__all__ = ["RopeCalculator"]


def _as_float_array(value, name, shape=None):
    arr = np.ascontiguousarray(value, dtype=float)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _positive_scalar(value, name, allow_zero=True):
    value = float(value)
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value}")
    return value


class RopeCalculator(Calculator):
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
        ``x[j] - x[i] + shifts @ cell``. Zeros if omitted. In 2D the third
        component must be zero.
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
    Properties: ``energy``, ``free_energy`` (equal: no entropy), ``forces``,
    ``stress`` (ASE Voigt, σ = (1/V) ∂E/∂ε), ``energy_rope``,
    ``energy_repulsion``. Only what is requested is computed: an energy-only
    request skips forces and virial. :meth:`get_hessian` gives the exact
    sparse Hessian. The fast path for optimizers is :meth:`evaluate`, which
    works on ``(N, dim)`` position arrays without the ASE state machinery.
    """

    implemented_properties = [
        "energy",
        "free_energy",
        "forces",
        "stress",
        "energy_rope",
        "energy_repulsion",
    ]
    default_parameters = {"mu": 1e-5, "mu_p": 1.0, "lambda_c": 1.0, "skin": 0.3}
    _scalar_names = ("mu", "mu_p", "lambda_c", "skin")

    def __init__(self, radii, ropes, rest_lengths, shifts=None, mu=1e-5, mu_p=1.0,
                 lambda_c=1.0, skin=0.3, **kwargs):
        unknown = set(kwargs) - {"label", "atoms", "directory"}
        if unknown:
            raise TypeError(f"RopeCalculator got unknown arguments {sorted(unknown)}")
        Calculator.__init__(self, **kwargs)
        self.set_topology(radii, ropes, rest_lengths, shifts)
        self.set(mu=mu, mu_p=mu_p, lambda_c=lambda_c, skin=skin)

    # -- parameters and topology ---------------------------------------------

    def set_topology(self, radii, ropes, rest_lengths, shifts=None):
        """Replace radii and ropes (validated); resets results and lists."""
        radii = _as_float_array(radii, "radii")
        if radii.ndim != 1 or radii.size == 0:
            raise ValueError(f"radii must be a non-empty 1D array, got shape {radii.shape}")
        if np.any(radii <= 0):
            raise ValueError("radii must be > 0")
        ropes = np.asarray(ropes)
        if ropes.size == 0:
            ropes = ropes.reshape(0, 2)
        if ropes.ndim != 2 or ropes.shape[1] != 2:
            raise ValueError(f"ropes must have shape (M, 2), got {ropes.shape}")
        if not np.issubdtype(ropes.dtype, np.integer):
            raise ValueError("ropes must be integer particle indices")
        ropes = np.ascontiguousarray(ropes, dtype=np.int64)
        m = len(ropes)
        if m and (ropes.min() < 0 or ropes.max() >= len(radii)):
            raise ValueError(f"ropes index particles outside 0..{len(radii) - 1}")
        rest_lengths = _as_float_array(rest_lengths, "rest_lengths", (m,))
        if np.any(rest_lengths <= 0):
            raise ValueError("rest_lengths must be > 0")
        if shifts is None:
            shifts = np.zeros((m, 3), np.int64)
        shifts = np.asarray(shifts)
        if shifts.size == 0:
            shifts = shifts.reshape(0, 3)
        if shifts.shape != (m, 3):
            raise ValueError(f"shifts must have shape ({m}, 3), got {shifts.shape}")
        if not (np.issubdtype(shifts.dtype, np.integer)
                or np.array_equal(shifts, np.rint(shifts))):
            raise ValueError("shifts must be integers")
        self.radii = radii
        self.ropes = ropes
        self.rest_lengths = rest_lengths
        self.shifts = np.ascontiguousarray(shifts, dtype=np.int64)
        self._invalidate()

    def set(self, **kwargs):
        """Set scalar parameters (``mu``, ``mu_p``, ``lambda_c``, ``skin``).

        Unknown names raise ``TypeError``; any change resets the results (ASE's
        base class does not reset on its own).
        """
        unknown = set(kwargs) - set(self._scalar_names)
        if unknown:
            raise TypeError(f"unknown RopeCalculator parameters {sorted(unknown)}; "
                            f"known: {list(self._scalar_names)}")
        checked = {}
        for name, value in kwargs.items():
            checked[name] = _positive_scalar(value, name, allow_zero=name in ("mu", "mu_p", "skin"))
        changed = Calculator.set(self, **checked)
        self.reset()
        self._invalidate()
        return changed

    @property
    def mu(self):
        return self.parameters["mu"]

    @property
    def mu_p(self):
        return self.parameters["mu_p"]

    @property
    def lambda_c(self):
        return self.parameters["lambda_c"]

    def _invalidate(self):
        self._lists = None
        self.n_list_builds = 0  # Verlet rebuilds since the last parameter change

    # -- array-level interface ---------------------------------------------------

    def check_atoms(self, atoms):
        """Validate ``atoms`` against the topology; return its dimension."""
        dim = system_dimension(atoms.cell.array, atoms.pbc)
        n = len(atoms)
        if n != len(self.radii):
            raise ValueError(f"atoms has {n} particles but radii has {len(self.radii)}")
        pos = atoms.positions
        if not np.all(np.isfinite(pos)):
            raise ValueError("atoms.positions contain NaN or inf")
        if dim == 2:
            if np.any(pos[:, 2] != 0.0):
                raise ValueError("atoms.positions: a 2D system must lie in z = 0")
            if np.any(self.shifts[:, 2] != 0):
                raise ValueError("shifts: 2D ropes must have zero z shift")
        return dim

    def _build_lists(self, x_nc, cell, dim, skin=None):
        """Verlet lists of pairs and near-taut ropes for this cell and positions.

        ``skin`` overrides the calculator's for this build (the optimizer's
        compiled loop widens it while particles make large moves).
        """
        skin = self.parameters["skin"] if skin is None else float(skin)
        reduced, transform = reduced_cell(cell, dim)
        i_p, j_p, shift_red = pair_search(x_nc, reduced, self.radii, skin)
        shift_pc = shift_red @ transform
        h = np.ascontiguousarray(cell[:dim, :dim])
        off_pc = shift_offsets(np.ascontiguousarray(shift_pc), h)
        sigma_p = self.radii[i_p] + self.radii[j_p]
        rope_thr = self.parameters["lambda_c"] * self.rest_lengths
        rope_shift = np.ascontiguousarray(self.shifts[:, :dim])
        rope_off = shift_offsets(rope_shift, h)
        keep = filter_ropes(x_nc, self.ropes[:, 0], self.ropes[:, 1], rope_off, rope_thr, skin)
        self._lists = dict(
            cell_bytes=np.ascontiguousarray(cell, dtype=float).tobytes(),
            x_ref=x_nc.copy(),
            half_skin_sq=(0.5 * skin) ** 2,
            skin=skin,
            pair=(i_p, j_p, off_pc, sigma_p, self.parameters["mu_p"] / sigma_p**2),
            rope=(np.ascontiguousarray(self.ropes[keep, 0]), np.ascontiguousarray(self.ropes[keep, 1]),
                  np.ascontiguousarray(rope_off[keep]), np.ascontiguousarray(rope_thr[keep]),
                  self.parameters["mu"] / rope_thr[keep]),
        )
        self.n_list_builds += 1

    def _ensure_lists(self, x_nc, cell, dim):
        lists = self._lists
        if (lists is None or lists["x_ref"].shape != x_nc.shape
                or lists["cell_bytes"] != cell.tobytes()
                or max_displacement_sq(x_nc, lists["x_ref"]) > lists["half_skin_sq"]):
            self._build_lists(x_nc, cell, dim)
        return self._lists

    def evaluate(self, x_nc, cell, forces=True, stress=False):
        """Energy parts, forces and virial for positions ``x_nc`` (N, dim).

        The array-level fast path (no ASE state checks). ``cell`` is the (3, 3)
        cell; inputs are assumed validated (see :meth:`check_atoms`).

        Returns
        -------
        dict with ``energy_rope``, ``energy_repulsion``, ``energy``,
        ``n_taut``, ``n_contacts``, ``signature`` (changes with the active
        set), and, if requested, ``forces`` (N, dim) and ``virial``
        (dim, dim) = V σ.
        """
        dim = x_nc.shape[1]
        lists = self._ensure_lists(x_nc, cell, dim)
        f_nc = np.zeros_like(x_nc)
        vir = np.zeros((dim, dim))
        want = bool(forces or stress)
        e_rep, n_contacts, sig_p = pair_terms(x_nc, *lists["pair"], True, want, f_nc, vir)
        e_rope, n_taut, sig_r = pair_terms(x_nc, *lists["rope"], False, want, f_nc, vir)
        out = dict(energy_rope=e_rope, energy_repulsion=e_rep, energy=e_rope + e_rep,
                   n_taut=n_taut, n_contacts=n_contacts,
                   signature=(int(sig_p), int(sig_r), n_contacts, n_taut))
        if want:
            out["forces"] = f_nc
            out["virial"] = vir
        return out

    def hessian(self, x_nc, cell, psd=False):
        """Exact sparse Hessian (CSR, ``(dim N, dim N)``) at ``x_nc``.

        Degree of freedom ``dim * n + c``. Inactive terms (slack ropes, open
        contacts) contribute exactly zero. ``psd=True`` drops the negative
        geometric terms of compressed contacts (a positive semidefinite
        approximation, used as preconditioner).
        """
        dim = x_nc.shape[1]
        lists = self._ensure_lists(x_nc, cell, dim)
        r1, c1, v1 = pair_terms_hessian(x_nc, *lists["pair"], True, psd)
        r2, c2, v2 = pair_terms_hessian(x_nc, *lists["rope"], False, psd)
        ndof = dim * len(x_nc)
        return sp.coo_matrix(
            (np.concatenate([v1, v2]), (np.concatenate([r1, r2]), np.concatenate([c1, c2]))),
            shape=(ndof, ndof),
        ).tocsr()

    # -- ASE interface -------------------------------------------------------------

    def get_hessian(self, atoms=None):
        """Exact sparse Hessian of ``atoms`` (``(dim N, dim N)``, CSR)."""
        atoms = atoms if atoms is not None else self.atoms
        dim = self.check_atoms(atoms)
        x_nc = np.ascontiguousarray(atoms.positions[:, :dim])
        return self.hessian(x_nc, atoms.cell.array)

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        Calculator.calculate(self, atoms, properties, system_changes)
        atoms = self.atoms
        dim = self.check_atoms(atoms)
        x_nc = np.ascontiguousarray(atoms.positions[:, :dim])
        want_forces = "forces" in properties
        want_stress = "stress" in properties
        out = self.evaluate(x_nc, atoms.cell.array, forces=want_forces, stress=want_stress)
        self.results = {k: out[k] for k in ("energy", "energy_rope", "energy_repulsion")}
        self.results["free_energy"] = out["energy"]
        self.results.update(self._ase_arrays(out, dim, atoms.cell.array, len(atoms)))

    @staticmethod
    def _ase_arrays(out, dim, cell, n):
        """Convert kernel forces / virial to ASE's (N, 3) forces and Voigt stress."""
        res = {}
        if "forces" in out:
            forces = np.zeros((n, 3))
            forces[:, :dim] = out["forces"]
            res["forces"] = forces
            full = np.zeros((3, 3))
            full[:dim, :dim] = out["virial"] / cell_volume(cell, dim)
            res["stress"] = full[[0, 1, 2, 1, 0, 0], [0, 1, 2, 2, 2, 1]]
        return res
