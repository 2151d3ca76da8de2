"""Cell geometry: conventions, deformation gradients, Lees-Edwards cells.

This module docstring is the one place where asestiff's conventions are
written down; everything else refers here.

Conventions
-----------
Units
    Dimensionless. Rope model: spheres of radius 1 (3D), a 50:50 mixture of
    disks of radii 1 and 1.4 (2D).
Cells
    ASE row vectors: ``cell[k]`` is the k-th lattice vector. A 3D system has
    ``pbc = (True, True, True)``. A 2D system lies in the xy-plane with
    ``z = 0``, ``cell[2] = (0, 0, 1)``, ``pbc = (True, True, False)``, and its
    "volume" V is the area ``|det cell[:2, :2]|``. Kernels see only the
    ``dim`` in-plane components: 2D code paths carry no third coordinate.
Deformation
    Λ(γ, ε) = S(γ) · U(ε) with U = diag(1, …, 1, 1 + ε) along the *uniaxial
    axis*, the last periodic axis (z in 3D, y in 2D), and
    S(γ) = I + γ e_x ⊗ e_axis (simple shear of x along the axis). A strained
    cell is ``cell = cell0 @ Λ.T``. ε < 0 is compression; ε ≤ −1 is an error.
    Strain is applied quasistatically: each increment maps the *current*
    positions affinely (``Atoms.set_cell(..., scale_atoms=True)``), so the
    nonaffine relaxation of earlier steps is kept.
Topology
    A rope, bond or pair is ``(i, j, shift)`` with an integer lattice shift;
    its vector is ``d = x_j − x_i + shift @ cell`` and points from i to j.
    Because the shift counts lattice vectors, it stays right under any later
    cell change that moves the atoms with it (``set_cell(...,
    scale_atoms=True)``, :func:`apply_strain`) and under a change of lattice
    basis that leaves them in place (a Lees-Edwards flip γ → γ − 1, a cell
    reduction; the calculators follow the basis,
    :mod:`asestiff.calculators.base`). Positions are never wrapped by the
    library; pair searches wrap internally.
Stress
    ASE's convention: σ = (1/V) ∂E/∂ε (ε the symmetric strain), Voigt order
    xx, yy, zz, yz, xz, xy, tension positive. For a central pair energy
    φ(ℓ), σ_ab = (1/V) Σ φ'(ℓ) d_a d_b / ℓ. The protocol's shear stress is
    σ_xz = stress[4] (3D) or σ_xy = stress[5] (2D) and equals (1/V) ∂H/∂γ.
Energies
    The paper's equations exactly; their parts are calculator results next to
    ``energy`` (rope model ``energy_rope``, ``energy_repulsion``; fiber model
    ``energy_stretch``, ``energy_bend``, ``energy_repulsion``) and sum to it.
    A bending angle θ ∈ [0, π] is the unsigned angle between the two segments
    at their shared node, θ = atan2(|a × b|, a · b) (a straight fiber has θ = π).
Critical strains (rope model)
    ε_c is the first strain whose relaxed H/V exceeds the threshold (1e-11);
    ε_j the first whose relaxed H/V exceeds it *and* whose H_rep/H exceeds 0.5
    (in floppy states, H/V ~ 1e-22, the share is noise). Relaxations for
    them go to fmax ≤ 1e-9: a force f left on a taut rope leaves ~f² ℓ_0/(2μ)
    of energy, so fmax = 1e-8 puts floppy states at H/V ~ 1e-12, next to the
    threshold.
"""

import warnings

import numpy as np

__all__ = [
    "system_dimension",
    "cell_volume",
    "deformation_gradient",
    "strained_cell",
    "reference_cell_of",
    "apply_strain",
    "reduced_cell",
    "check_strain",
    "strain_of_cell",
]


def system_dimension(cell, pbc):
    """Return 2 or 3 for a valid asestiff cell, or raise ``ValueError``.

    Parameters
    ----------
    cell : (3, 3) float
        Lattice vectors as rows.
    pbc : (3,) bool
        Periodicity flags.
    """
    cell = np.asarray(cell, dtype=float)
    pbc = tuple(bool(p) for p in np.broadcast_to(pbc, 3))
    if cell.shape != (3, 3) or not np.all(np.isfinite(cell)):
        raise ValueError(f"cell must be a finite (3, 3) array, got {cell!r}")
    if pbc == (True, True, True):
        dim = 3
    elif pbc == (True, True, False):
        if not (np.allclose(cell[2], (0.0, 0.0, 1.0)) and np.allclose(cell[:2, 2], 0.0)):
            raise ValueError(
                "cell: a 2D system (pbc = (True, True, False)) needs in-plane "
                f"lattice vectors and cell[2] = (0, 0, 1), got {cell.tolist()}"
            )
        dim = 2
    else:
        raise ValueError(
            f"pbc: asestiff needs a periodic cell, pbc = (T, T, T) in 3D or "
            f"(T, T, F) in 2D, got {pbc}"
        )
    if cell_volume(cell, dim) <= 1e-300:
        raise ValueError(f"cell: degenerate cell (zero volume): {cell.tolist()}")
    return dim


def cell_volume(cell, dim):
    """Volume (3D) or area (2D) of ``cell`` (rows), always positive."""
    cell = np.asarray(cell, dtype=float)
    return abs(float(np.linalg.det(cell[:dim, :dim])))


def check_strain(eps, gamma=0.0):
    """Raise ``ValueError`` unless ε > −1 and both strains are finite."""
    if not np.isfinite(eps):
        raise ValueError(f"eps must be finite, got {eps}")
    if not np.isfinite(gamma):
        raise ValueError(f"gamma must be finite, got {gamma}")
    if eps <= -1.0:
        raise ValueError(f"eps must be > -1 (eps = -1 collapses the cell), got {eps}")


def deformation_gradient(gamma, eps, dim=3):
    """Deformation gradient Λ(γ, ε) = S(γ) · U(ε), shape ``(dim, dim)``.

    Parameters
    ----------
    gamma : float
        Simple shear of x along the uniaxial axis.
    eps : float
        Uniaxial strain along the last axis (z in 3D, y in 2D); ε < 0
        compresses.
    dim : {2, 3}
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    check_strain(eps, gamma)
    lam = np.eye(dim)
    lam[dim - 1, dim - 1] = 1.0 + eps
    lam[0, dim - 1] = gamma * (1.0 + eps)
    return lam


def strained_cell(reference_cell, eps, gamma=0.0, dim=3):
    """The (3, 3) cell ``reference_cell @ Λ.T`` (in-plane part only in 2D)."""
    cell = np.array(reference_cell, dtype=float)
    lam = deformation_gradient(gamma, eps, dim)
    cell[:dim, :dim] = cell[:dim, :dim] @ lam.T
    return cell


def reference_cell_of(atoms, reference_cell=None, record=False):
    """The cell of zero strain, (3, 3) float: ``reference_cell``, else
    ``atoms.info['reference_cell']``, else the current cell, checked as a cell of
    ``atoms``' periodicity (:func:`system_dimension`). ``record=True`` stores the
    current cell under that key when it is missing, so that a sequence of strains
    measures from the cell the atoms had before the first. The one statement of this
    rule: :func:`apply_strain`, the rigid-body filter and the protocols use it."""
    if reference_cell is None:
        if record:
            reference_cell = atoms.info.setdefault("reference_cell", atoms.cell.array.copy())
        else:
            reference_cell = atoms.info.get("reference_cell", atoms.cell.array)
    reference_cell = np.array(reference_cell, dtype=float)
    system_dimension(reference_cell, atoms.pbc)
    return reference_cell


def apply_strain(atoms, eps, gamma=0.0, reference_cell=None):
    """Set the cell of ``atoms`` to Λ(γ, ε) applied to ``reference_cell``.

    The positions move by the affine *increment* from the current cell to the
    new one, so relaxed (nonaffine) displacements accumulated by earlier
    steps are kept: calling this with ε = −0.01, −0.02, … after each
    relaxation is the quasistatic protocol.

    Parameters
    ----------
    atoms : ase.Atoms
        A periodic asestiff system (see the module docstring).
    eps, gamma : float
        Total strains with respect to the reference cell.
    reference_cell : (3, 3) float, optional
        The undeformed cell. Default: ``atoms.info['reference_cell']``; on
        the first call that key is set to the current cell, so a sequence of
        calls measures strain from the cell the atoms had before the first.

    Returns
    -------
    cell : (3, 3) float
        The new cell.
    """
    dim = system_dimension(atoms.cell.array, atoms.pbc)
    reference_cell = reference_cell_of(atoms, reference_cell, record=True)
    cell = strained_cell(reference_cell, eps, gamma, dim)
    atoms.set_cell(cell, scale_atoms=True)
    return cell


def reduced_cell(cell, dim):
    """A reduced basis of the lattice spanned by ``cell[:dim, :dim]``.

    Strongly sheared Lees-Edwards cells (γ ~ 1) are thin in one direction,
    which would force a pair search to scan many images. The reduced basis
    spans the same lattice with nearly orthogonal vectors.

    Returns
    -------
    reduced : (dim, dim) float
        Rows are the reduced lattice vectors.
    transform : (dim, dim) int
        Unimodular integer matrix with ``reduced = transform @ cell[:dim, :dim]``;
        a shift ``n`` in the reduced basis is ``n @ transform`` in the
        original basis.
    """
    h = np.asarray(cell, dtype=float)[:dim, :dim]
    if dim == 2:
        reduced = _gauss_reduce(h)
    else:
        import spglib

        with warnings.catch_warnings():
            # spglib >= 2.5 warns on every call that it will raise instead of
            # returning None; we handle both, so the warning is noise here.
            warnings.filterwarnings("ignore", message="Set OLD_ERROR_HANDLING",
                                    category=DeprecationWarning)
            reduced = spglib.delaunay_reduce(h)
            if reduced is None:
                # spglib's tolerance is an absolute length (1e-5): a cell below ~0.015
                # is "degenerate" to it. Units are dimensionless, so reduce the cell
                # scaled to unit volume (only then: a working reduction stays as it was).
                scale = abs(float(np.linalg.det(h))) ** (1.0 / 3.0)
                if scale > 0 and np.isfinite(scale):
                    unit = spglib.delaunay_reduce(h / scale)
                    reduced = None if unit is None else np.asarray(unit, dtype=float) * scale
        if reduced is None:
            raise ValueError(f"cell: spglib could not reduce {h.tolist()}")
        reduced = np.asarray(reduced, dtype=float)
    transform = np.rint(reduced @ np.linalg.inv(h)).astype(np.int64)
    if abs(round(np.linalg.det(transform))) != 1:
        raise ValueError(f"cell: lattice reduction failed for {h.tolist()}")
    # Recompute from the exact integer transform so that reduced and original
    # shifts describe identical vectors to round-off.
    return transform @ h, transform


def _gauss_reduce(h):
    """Lagrange-Gauss reduction of a 2D basis (rows)."""
    a, b = h[0].copy(), h[1].copy()
    for _ in range(100):
        if a @ a > b @ b:
            a, b = b, a
        mu = round(float(a @ b) / float(a @ a))
        if mu == 0:
            break
        b = b - mu * a
    return np.array([a, b])


def strain_of_cell(cell, reference_cell, dim, tol=1e-10):
    """(ε, γ) with ``cell = reference_cell @ Λ(γ, ε).T``; ``ValueError`` if there is none.

    Parameters
    ----------
    cell, reference_cell : (3, 3) float
    dim : {2, 3}
    tol : float
        Largest entry of Λ − Λ(γ, ε) accepted (other strain components).
    """
    cell = np.asarray(cell, dtype=float)[:dim, :dim]
    ref = np.asarray(reference_cell, dtype=float)[:dim, :dim]
    lam = np.linalg.solve(ref, cell).T
    axis = dim - 1
    eps = lam[axis, axis] - 1.0
    gamma = lam[0, axis] / lam[axis, axis]
    err = np.abs(lam - deformation_gradient(gamma, eps, dim)).max()
    if not err <= tol:
        raise ValueError("atoms: the cell is not Λ(γ, ε) applied to the reference cell "
                         f"(other strain components up to {err:.3g}); pass reference_cell")
    return float(eps), float(gamma)
