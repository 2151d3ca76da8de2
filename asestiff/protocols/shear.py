r"""The shear modulus G at a relaxed state, by finite differences or by linear response.

Both methods measure G = ∂σ/∂γ about the current state at strain (ε, γ0),
with the strain of :mod:`asestiff.cell` (Λ(γ, ε) = S(γ) U(ε), measured from
the reference cell) and σ the protocol's shear stress (1/V) ∂H/∂γ.

**Finite differences** (the paper's protocol, Methods "Rheology
simulation"): the state is copied twice, strained to γ0 + dγ and γ0 − dγ
(relative to the reference cell, as an increment of the current positions,
:class:`~asestiff.protocols.QuasistaticPath`), each copy is relaxed, and

.. math:: G = \frac{σ(γ_0 + dγ) − σ(γ_0 − dγ)}{2\, dγ} .

This is a secant: with the paper's dγ = 0.01 it includes the O(dγ²)
curvature of σ(γ) (0.2-0.8 % of G on small z = 4 networks and composites,
κ = 1e-4) and any contact that opens or closes within ±dγ. The repulsion is
one-sided, so H is only C¹ in γ where a contact is at touching: there the
two one-sided moduli differ, the Hessian G is the modulus of the contact set
of the current state, and the finite differences converge to their mean.

**Linear response** (``method='hessian'``): with x = S(γ) x_0 + u (the
affine map plus a Cartesian displacement), minimising H over u at each γ
gives, at a relaxed state (∂H/∂u = 0),

.. math:: G V = \frac{∂^2 H}{∂γ^2}\Big|_{\rm affine} − Ξ^T H^{+} Ξ ,
          \qquad Ξ = \frac{∂}{∂γ}\frac{∂H}{∂x}\Big|_{\rm affine},

H the Hessian ∂²H/∂x∂x and H⁺ its pseudo-inverse (the relaxation
u = −H⁺ Ξ dγ). With rigid inclusions the coordinates are the filter's dofs q
(free nodes, centres, rotations; :class:`~asestiff.RigidBodyFilter`): H_q
from :meth:`RigidBodyFilter.get_hessian`, Ξ̃ from
:meth:`RigidBodyFilter.nonaffine_force` and the affine term corrected by
:meth:`RigidBodyFilter.born_correction` for the rigid rule of the anchors.
Simple shear keeps V, so no −σ dV/dγ term appears.

**Shear stress with rigid bodies.** The calculator's virial stress
(``atoms.get_stress()``) is the derivative along the *all-atom* affine path,
which shears the inclusions; along the filter's path the anchors move
rigidly, by G c dγ instead of G x_a dγ (G = e_x ⊗ e_axis), and

.. math:: \frac{1}{V}\frac{∂H}{∂γ}\Big|_{\rm filter} = σ_{x,\rm axis}^{\rm virial}
          + \frac{1}{V} \sum_a F_{a,x}\, r_{a,\rm axis},
          \qquad r_a = x_a − c_{k(a)},

F_a the calculator's force on anchor a. The second term (the inclusions'
internal stress) is not zero at equilibrium: only each body's total force and
torque vanish. :func:`shear_stress` returns this σ; the finite-difference G
uses it, so that both methods differentiate the same energy.

**Zero modes.** H is singular: uniform translations (always), atoms without
any term (rattlers), floppy mechanisms. They are removed exactly, not
regularised: the dim translation dofs of one well-connected node are pinned,
dofs with empty Hessian rows are dropped, and the rest is factorised by a
sparse LU with a symmetric fill-reducing permutation and diagonal pivots
(SuperLU, ``diag_pivot_thresh=0``, an LDLᵀ in effect); pivots below
``pivot_tol · H_kk`` (the dof's own diagonal) mark further zero modes, whose dofs are pinned
and the matrix refactorised. Pinning dofs along a null vector v leaves G
unchanged when Ξ · v = 0: any solution u of H u = Ξ gives Ξ · u = Ξᵀ H⁺ Ξ.
This is checked, not assumed: the residual ‖H u − Ξ‖ / ‖Ξ‖ on *all* dofs,
pinned ones included, is reported (``details['residual']``) and must be at
round-off; a larger one (Ξ loads a zero mode, or a soft mode was mistaken for
one) is a failure (``converged = False`` and a warning). Negative pivots
(an unstable state) are counted and warned about.
"""

import time
import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from ..cell import cell_volume, strain_of_cell, system_dimension
from ..calculators.base import finite_float
from .quasistatic import QuasistaticPath, reference_cell_of

__all__ = ["ShearModulus", "shear_stress", "strain_of_cell", "linear_shear_modulus"]

METHODS = ("finite-difference", "hessian")

#: Largest relative residual ‖H u − Ξ‖∞ / ‖Ξ‖∞ accepted for the linear-response
#: solve (measured: 1e-16 to 1e-14 on networks and composites).
RESIDUAL_TOL = 1e-8
#: Force level above which the linear-response formula is warned about.
RELAXED_FMAX = 1e-8


def shear_stress(atoms, rigid=None):
    """The protocol's shear stress (1/V) ∂H/∂γ of ``atoms`` (σ_xz in 3D, σ_xy in 2D).

    Without rigid bodies it is ``atoms.get_stress()[4]`` (3D) or ``[5]`` (2D).
    With a :class:`~asestiff.RigidBodyFilter` it is the derivative along the
    filter's affine path (anchors rigid), the virial plus
    (1/V) Σ_a F_a,x r_a,axis (see the module docstring).
    """
    dim = system_dimension(atoms.cell.array, atoms.pbc)
    sigma = float(atoms.get_stress()[4 if dim == 3 else 5])
    if rigid is None or len(rigid.anchors) == 0:
        return sigma
    f = atoms.get_forces()[rigid.anchors, :dim]
    x = atoms.positions[:, :dim]
    r = x[rigid.anchors] - x[rigid.centres[rigid.anchor_body]]
    volume = cell_volume(atoms.cell.array, dim)
    return sigma + float(f[:, 0] @ r[:, dim - 1]) / volume


def _fmax(atoms, rigid):
    f = rigid.get_forces() if rigid is not None else atoms.get_forces()
    return float(np.sqrt((f**2).sum(axis=1)).max()) if len(f) else 0.0


def _translation_dofs(n_rows, dim):
    """(n_rows, dim) dof indices of the translation rows (rows first in both dof layouts)."""
    return dim * np.arange(n_rows)[:, None] + np.arange(dim)


def _splu_symmetric(a):
    """SuperLU of the symmetric ``a`` (csc) asked for diagonal pivots, which the
    zero-mode detection and the inertia count need (callers check perm_r == perm_c)."""
    return sla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                    options=dict(SymmetricMode=True))


def _factor(h, keep, shift=0.0):
    a = sp.csc_matrix(h[keep][:, keep])
    for _ in range(4):
        shifted = (a + sp.diags(shift * a.diagonal())).tocsc() if shift else a
        try:
            return _splu_symmetric(shifted)
        except RuntimeError as exc:  # "Factor is exactly singular": the shift cancelled a
            if "singular" not in str(exc) or not shift:  # negative curvature exactly
                raise
            shift *= 10.0
    raise RuntimeError("linear_shear_modulus: the shifted Hessian stays exactly singular")


def _tiny_pivots(lu, diag_keep, pivot_tol, marginal_tol=0.0):
    """Positions (into ``keep``) of pivots below ``pivot_tol`` times their own diagonal,
    and of negative ones above −``marginal_tol`` times it; the pivots; the column of each
    pivot; the number of those marginal negative ones."""
    d = lu.U.diagonal()
    col = np.argsort(lu.perm_c)  # pivot k eliminates column col[k]
    tiny = np.abs(d) < pivot_tol * diag_keep[col]
    marginal = (d < 0) & ~tiny & (-d < marginal_tol * diag_keep[col])
    return col[tiny | marginal], d, col, int(marginal.sum())


def _eigenvalues_below(h, tau):
    """How many eigenvalues of the symmetric ``h`` lie below −``tau`` (≥ 0): the
    negative pivots of h + tau I in a symmetric elimination (Sylvester's law of
    inertia), and that factorisation; (None, None) where SuperLU leaves the
    diagonal pivots or finds h + tau I exactly singular (no count then)."""
    a = sp.csc_matrix(h) + tau * sp.identity(h.shape[0], format="csc")
    try:
        lu = _splu_symmetric(a.tocsc())
    except RuntimeError:
        return None, None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None, None
    return int((lu.U.diagonal() < 0).sum()), lu


def linear_shear_modulus(h, xi, born, volume, translations, pivot_tol=1e-10, max_passes=8,
                         marginal_tol=1e-6):
    r"""G = (born − Ξᵀ H⁺ Ξ) / V with the zero modes of H removed exactly.

    Parameters
    ----------
    h : (n, n) sparse float
        The Hessian (symmetric).
    xi : (n,) float
        The mixed derivative Ξ.
    born : float
        ∂²H/∂γ² along the affine path.
    volume : float
    translations : (m, dim) int
        Dof indices of the translation rows (atoms, or free nodes and
        centres): one of them is pinned, and Ξ must have zero total over them.
    pivot_tol : float
        Pivots below ``pivot_tol · H_kk`` (the dof's own diagonal) are zero modes.
    max_passes : int
        Factorisations at most (each pins the dofs of the zero pivots found).
    marginal_tol : float
        Negative pivots above ``−marginal_tol · H_kk`` are *marginal* modes, pinned
        like zero modes: a node between two collinear bonds under a compression of
        round-off size has a transverse curvature of −1e-11 relative, held by
        bending at quartic order (measured: energy ∝ s⁴ along it), and a
        relaxation to fmax = 1e-10 stops at that quadratic saddle. Pinning a
        marginal mode's dof leaves a residual and an error in G of the order of
        its curvature (below ``marginal_tol`` of its diagonal; exact for a zero
        mode that Ξ does not load); the all-dof residual reports it. Negative pivots
        that remain are counted as eigenvalues below −``marginal_tol`` times the
        median diagonal of H (the negative pivots of H + that shift, by Sylvester's
        law of inertia): a pivot is not an eigenvalue, and next to a zero mode it
        can be orders of magnitude larger. Measured: a node between two bonds under
        tension whose bend (rest angle ≠ π) is nearly straight can turn its kink
        about the line through its neighbours at no cost (lengths and angle stay);
        its curvature came out −3.4e-8 against a median diagonal of 1.4, its pivot
        −1.2e-5 (3D L = 15, φ0 = 0.3, seed 1, ε = +0.2).

    Returns
    -------
    G : float
    info : dict
        ``n_zero_modes`` (translations + empty rows + zero pivots + marginal
        modes, and each of them in ``zero_modes``), ``n_negative_pivots`` (the
        eigenvalues below −τ = −``marginal_tol`` × the median diagonal, or all
        negative pivots where the response runs along a marginal one: the state
        is not a minimum), ``n_marginal_negative`` (negative pivots above −τ that
        the response does not load), ``G_shifted`` (G from H + τ I, which must
        agree to 1e-3 for that; NaN where there is none),
        ``min_pivot`` (relative to its diagonal), ``residual``
        (‖H u − Ξ‖∞ / ‖Ξ‖∞ on all dofs), ``xi_total`` (relative), ``passes``,
        ``symmetric_pivoting``, ``pinned`` (dof indices), ``u`` (the solution of
        H u = Ξ: the relaxation under a shear dγ is −u dγ).
    """
    h = sp.csr_matrix(h, dtype=float)
    h.eliminate_zeros()
    xi = np.asarray(xi, dtype=float)
    n = h.shape[0]
    dim = translations.shape[1]
    diag = np.abs(h.diagonal())
    scale = float(diag.max()) if n else 1.0
    typical = float(np.median(diag[diag > 0])) if np.any(diag > 0) else 1.0
    xi_scale = float(np.abs(xi).max()) if n else 0.0
    xi_total = float(np.abs(xi[translations].sum(axis=0)).max()) / max(xi_scale, 1e-300)

    empty = np.diff(h.indptr) == 0
    pinned = np.zeros(n, bool)
    pinned[empty] = True
    # Pin the translation row with the stiffest diagonal: it belongs to the rigid backbone.
    row = int(np.argmax(diag[translations].sum(axis=1)))
    pinned[translations[row]] = True
    n_pivot_zero = n_marginal = 0
    for passes in range(1, max_passes + 1):
        keep = np.flatnonzero(~pinned)
        # Detection on H + s diag(H), s = pivot_tol / 1000: no pivot is then exactly
        # zero, so SuperLU keeps to diagonal (symmetric) pivots, and a zero mode's pivot
        # is ~s H_kk, far below pivot_tol H_kk, while a soft mode's is unchanged.
        lu = _factor(h, keep, shift=1e-3 * pivot_tol)
        found, _, _, marginal = _tiny_pivots(lu, diag[keep], pivot_tol, marginal_tol)
        n_marginal += marginal
        if not np.array_equal(lu.perm_r, lu.perm_c):
            raise RuntimeError("linear_shear_modulus: SuperLU left the diagonal pivots; "
                               "the zero-mode detection needs a symmetric elimination")
        if not len(found):
            # Nothing to pin: the shifted factors serve the solve (the iterative
            # refinement below is against H itself, so the 1e-13 shift leaves no trace).
            _, d, _, _ = _tiny_pivots(lu, diag[keep], pivot_tol, marginal_tol)
            break
        pinned[keep[found]] = True
        n_pivot_zero += len(found) - marginal
        keep = np.flatnonzero(~pinned)
        # Shifted as well: after pinning, an exactly singular rest (a zero mode whose
        # last dof is eliminated exactly to 0, as in small exact lattices) is found as a
        # tiny pivot, not raised by SuperLU; the refinement below removes the shift.
        lu = _factor(h, keep, shift=1e-3 * pivot_tol)
        again, d, _, marginal = _tiny_pivots(lu, diag[keep], pivot_tol, marginal_tol)
        if not len(again):
            break
        # A zero mode's tiny pivot lands on whichever of its dofs is eliminated last,
        # which depends on the ordering: pin what this factorisation found as well.
        pinned[keep[again]] = True
        n_pivot_zero += len(again) - marginal
        n_marginal += marginal
    else:
        raise RuntimeError(f"linear_shear_modulus: zero pivots remain after {max_passes} "
                           "factorisations")
    symmetric = bool(np.array_equal(lu.perm_r, lu.perm_c))
    n_pivots_negative = int((d < 0).sum())
    n_negative = n_pivots_negative
    lu_shifted = None
    if n_negative:
        below, lu_shifted = _eigenvalues_below(h[keep][:, keep], marginal_tol * typical)
        n_negative = n_pivots_negative if below is None else min(below, n_pivots_negative)
    min_pivot = float(np.min(np.abs(d) / diag[keep][np.argsort(lu.perm_c)])) if len(d) else np.inf

    u = np.zeros(n)
    u[keep] = lu.solve(xi[keep])
    # One step of iterative refinement: the residual below is then at round-off.
    u[keep] += lu.solve(xi[keep] - h[keep] @ u)
    # Relative to ‖Ξ‖∞, floored at 1e-6 of the stiffest term's natural scale
    # (max |H_ii| × the spacing (V/n)^(1/dim)): in a centrosymmetric lattice Ξ is
    # round-off, and so is the residual.
    spacing = (volume / max(len(translations), 1)) ** (1.0 / dim)
    residual = float(np.abs(h @ u - xi).max()) / max(xi_scale, 1e-6 * scale * spacing, 1e-300)
    g = (born - float(xi @ u)) / volume
    g_shifted = np.nan
    if n_negative < n_pivots_negative:
        # Marginal negative modes are no instability only if the response does not
        # run along them: then G from H + τ I agrees (to O(τ)); a loaded mode of
        # curvature −|λ| > −τ would contribute (Ξ·v)²/|λ| to one and not the other.
        g_shifted = (born - float(xi[keep] @ lu_shifted.solve(xi[keep]))) / volume
        if not abs(g - g_shifted) <= 1e-3 * max(abs(g), abs(g_shifted)):
            n_negative = n_pivots_negative
    info = dict(
        n_zero_modes=int(dim + empty.sum() + n_pivot_zero + n_marginal),
        zero_modes=dict(translations=dim, empty_rows=int(empty.sum()), pivots=n_pivot_zero,
                        marginal=n_marginal),
        n_negative_pivots=n_negative,
        n_marginal_negative=n_pivots_negative - n_negative,
        G_shifted=g_shifted,
        min_pivot=min_pivot,
        residual=residual,
        xi_total=xi_total,
        passes=passes,
        symmetric_pivoting=symmetric,
        pinned=np.flatnonzero(pinned),
        born=float(born),
        nonaffine=float(xi @ u),
        u=u,
    )
    return g, info


class ShearModulus:
    """Shear modulus G = ∂σ_xz/∂γ (σ_xy in 2D) at the current relaxed state.

    See the module docstring for both methods, the rigid-body stress and the
    zero modes. The input is never modified: every computation runs on a copy
    of the atoms with a copy of the calculator.

    Parameters
    ----------
    atoms : ase.Atoms or QuasistaticPath
        A relaxed asestiff system with its calculator (atoms with a ``body``
        array naming inclusions go through :class:`~asestiff.RigidBodyFilter`),
        or a path, whose atoms, reference cell, strain and relaxation
        strategy are used.
    method : {'finite-difference', 'hessian'}
    dgamma : float
        Shear step of the finite differences (> 0; the paper's 0.01).
    fmax : float
        Force tolerance of the ±dγ relaxations (the filter's generalized
        forces, torques included, with rigid bodies).
    steps : int
        Iteration limit of each relaxation.
    reference_cell : (3, 3) float, optional
        The cell of zero strain. Default ``atoms.info['reference_cell']`` or
        the current cell (the rule of :class:`QuasistaticPath`). The current
        cell must be Λ(γ0, ε) applied to it; γ0 ± dγ are applied from it.
    strategy, memory : optional
        Passed to :class:`QuasistaticPath` (relaxations).
    pivot_tol : float
        Relative pivot below which the Hessian has a zero mode (``'hessian'``).
    predictor : bool
        Finite differences: start each ±dγ relaxation from the linear response
        (affine state minus u dγ, u = H⁺Ξ from one sparse factorisation) instead
        of the affine state. It pays only where the response is linear within
        ±dγ: 3D L = 8, φ0 = 0.4, at dγ = 0.001 it cuts the iterations 300 → 40; at
        the paper's dγ = 0.01 it saves nothing (contacts open and close and the
        nonaffine field is far from linear: ±10-150 % iterations) and can end in
        another of several nearby minima (ε = −0.1: G 0.02112 instead of 0.02125),
        hence off by default. Falls back to the affine start
        (``details['predictor'] = False``) when the exact solve fails.

    Attributes (after :meth:`run`)
    ----------
    G : float
    converged : bool
        Both relaxations converged (finite differences), or the solve's
        residual is at round-off and the state has no negative pivot
        (Hessian).
    details : dict
        Finite differences: ``sigma_plus``, ``sigma_minus``, ``sigma0``,
        ``fmax0``, ``converged_plus/minus``, ``nit_plus/minus``,
        ``fmax_plus/minus``, ``seconds_plus/minus``, ``seconds``.
        Hessian: see :func:`linear_shear_modulus`, plus ``fmax0``,
        ``volume``, ``seconds``.
    eps, gamma : float
        The strain of the state (from the cell and the reference cell).
    """

    def __init__(self, atoms, method="finite-difference", dgamma=0.01, fmax=1e-10, steps=100000,
                 reference_cell=None, strategy=None, memory=None, pivot_tol=1e-10,
                 predictor=False):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        dgamma = finite_float(dgamma, "dgamma")
        if dgamma <= 0:
            raise ValueError(f"dgamma must be > 0, got {dgamma}")
        fmax = finite_float(fmax, "fmax")
        if fmax <= 0:
            raise ValueError(f"fmax must be > 0, got {fmax}")
        pivot_tol = finite_float(pivot_tol, "pivot_tol")
        if not 0 < pivot_tol < 1:
            raise ValueError(f"pivot_tol must be in (0, 1), got {pivot_tol}")
        if int(steps) != steps or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        options = {}
        if isinstance(atoms, QuasistaticPath):
            path = atoms
            atoms = path.atoms
            if reference_cell is None:
                reference_cell = path.reference_cell
            options = path.options  # the ±dγ relaxations relax as the path does
        if strategy is not None:
            options["strategy"] = strategy
        if memory is not None:
            options["memory"] = memory
        if atoms.calc is None:
            raise ValueError("atoms: no calculator attached")
        self.atoms = atoms
        self.dim = system_dimension(atoms.cell.array, atoms.pbc)
        self.reference_cell = reference_cell_of(atoms, reference_cell)
        self.eps, self.gamma = strain_of_cell(atoms.cell.array, self.reference_cell, self.dim)
        self.method = method
        self.dgamma = dgamma
        self.fmax = fmax
        self.steps = int(steps)
        self.pivot_tol = pivot_tol
        if not isinstance(predictor, bool):
            raise ValueError(f"predictor must be True or False, got {predictor!r}")
        self.predictor = predictor
        self._options = options
        self._G = None
        self._converged = None
        self._details = None

    def __repr__(self):
        g = "not run" if self._G is None else f"G={self._G:.6g}"
        return (f"ShearModulus({self.atoms.get_chemical_formula()!r}, method={self.method!r}, "
                f"dgamma={self.dgamma:g}, fmax={self.fmax:g}, eps={self.eps:g}, "
                f"gamma={self.gamma:g}; {g})")

    # -- results ---------------------------------------------------------------------------

    def _result(self, value):
        if self._G is None:
            raise RuntimeError("ShearModulus: call run() first")
        return value

    @property
    def G(self):
        """The shear modulus (float)."""
        return self._result(self._G)

    @property
    def converged(self):
        return self._result(self._converged)

    @property
    def details(self):
        return self._result(dict(self._details))

    def to_dict(self):
        """Parameters and results as plain Python values (for a results store)."""
        out = dict(method=self.method, dgamma=self.dgamma, fmax=self.fmax, steps=self.steps,
                   pivot_tol=self.pivot_tol, eps=self.eps, gamma=self.gamma, dim=self.dim,
                   G=self.G, converged=self.converged)
        for key, value in self._details.items():
            if isinstance(value, np.ndarray):
                continue
            out[key] = value.copy() if isinstance(value, dict) else value
        return out

    # -- computation -----------------------------------------------------------------------

    def _path(self):
        atoms = self.atoms.copy()
        atoms.calc = self.atoms.calc.copy()
        path = QuasistaticPath(atoms, self.reference_cell, **self._options)
        path.eps, path.gamma = self.eps, self.gamma
        return path

    def run(self):
        """Compute G; returns self."""
        t0 = time.perf_counter()
        if self.method == "finite-difference":
            self._run_fd()
        else:
            self._run_hessian()
        self._details["seconds"] = time.perf_counter() - t0
        return self

    def _run_fd(self):
        base = self._path()
        details = dict(fmax0=_fmax(base.atoms, base.rigid),
                       sigma0=shear_stress(base.atoms, base.rigid))
        u = None
        if self.predictor:
            try:
                _, info = self._linear_response(base)
                u = info["u"]
            except RuntimeError:  # no exact solve: start from the affine state
                u = None
        details["predictor"] = u is not None
        sigma = {}
        for sign, name in ((1.0, "plus"), (-1.0, "minus")):
            # One step of the strain path: to γ ± dγ, relaxed from the linear response's
            # prediction, the stress measured.
            def relax(branch, sign=sign):
                if u is not None:
                    # Start from the linear response, −u dγ beyond the affine state: the
                    # relaxation then only removes the O(dγ²) rest (and the effect of
                    # contacts that open or close) instead of the whole nonaffine field.
                    _displace(branch, -sign * self.dgamma * u)
                return branch.relax(self.fmax, self.steps)

            def measure(branch, res, name=name):
                sigma[name] = shear_stress(branch.atoms, branch.rigid)
                details.update({f"sigma_{name}": sigma[name],
                                f"converged_{name}": bool(res.converged),
                                f"nit_{name}": int(res.nit), f"fmax_{name}": float(res.fmax),
                                f"seconds_{name}": float(res.seconds),
                                f"message_{name}": str(res.message)})

            base.copy().sweep([(self.eps, self.gamma + sign * self.dgamma)], measure,
                              relax=relax)
        self._G = (sigma["plus"] - sigma["minus"]) / (2.0 * self.dgamma)
        self._converged = details["converged_plus"] and details["converged_minus"]
        self._details = details
        if not self._converged:
            failed = [n for n in ("plus", "minus") if not details[f"converged_{n}"]]
            which = " and ".join(("+" if n == "plus" else "−") + "dγ" for n in failed)
            reached = ", ".join(f"{details['fmax_' + n]:.3g}" for n in failed)
            warnings.warn(f"ShearModulus: the relaxation at γ0 {which} did not converge to "
                          f"fmax={self.fmax:g} in {self.steps} steps (fmax reached: {reached}); "
                          "G is unreliable", RuntimeWarning, stacklevel=3)

    def _run_hessian(self):
        path = self._path()
        fmax0 = _fmax(path.atoms, path.rigid)
        if fmax0 > RELAXED_FMAX:
            warnings.warn(f"ShearModulus: the state is not relaxed (fmax = {fmax0:.3g} > "
                          f"{RELAXED_FMAX:g}); the linear-response G assumes force balance",
                          RuntimeWarning, stacklevel=3)
        g, info = self._linear_response(path)
        info.update(fmax0=fmax0)
        info.pop("pinned")
        info.pop("u")
        self._G = float(g)
        self._converged = bool(info["residual"] <= RESIDUAL_TOL and info["n_negative_pivots"] == 0)
        self._details = info
        if info["residual"] > RESIDUAL_TOL:
            warnings.warn(f"ShearModulus: H u = Ξ is not solved (relative residual "
                          f"{info['residual']:.3g}): Ξ loads a zero mode or a soft mode was "
                          "taken for one (pivot_tol); G is unreliable", RuntimeWarning,
                          stacklevel=3)
        if info["n_negative_pivots"]:
            warnings.warn(f"ShearModulus: the Hessian has {info['n_negative_pivots']} negative "
                          "eigenvalues beyond the marginal ones: the state is not a minimum",
                          RuntimeWarning, stacklevel=3)

    def _linear_response(self, path):
        """(G, info) of :func:`linear_shear_modulus` at the path's state, in its dofs."""
        atoms, rigid, dim = path.atoms, path.rigid, path.dim
        xi_atoms, born = atoms.calc.nonaffine_force(atoms)
        if rigid is None:
            h = atoms.calc.get_hessian(atoms)
            xi = np.asarray(xi_atoms, dtype=float).ravel()
            translations = _translation_dofs(len(atoms), dim)
        else:
            h = rigid.get_hessian()
            xi = rigid.nonaffine_force(xi_atoms, rebase=False)
            born = born + rigid.born_correction(xi_atoms, rebase=False)
            translations = _translation_dofs(rigid.n_free + rigid.n_bodies, dim)
        volume = cell_volume(atoms.cell.array, dim)
        g, info = linear_shear_modulus(h, xi, born, volume, translations, self.pivot_tol)
        info.update(volume=volume)
        return g, info


def _displace(path, du):
    """Move the path's state by ``du`` in its dofs (the filter's, or the atoms' dim N)."""
    if path.rigid is not None:
        path.rigid.set_dofs(path.rigid.get_dofs() + du)
    else:
        dim = path.dim
        x = path.atoms.positions.copy()
        x[:, :dim] += du.reshape(-1, dim)
        path.atoms.set_positions(x, apply_constraint=False)
