"""Rigid spherical inclusions as an ASE filter.

The fiber-composite ``Atoms`` hold free network nodes (``body = −1``) and, per
inclusion k, one centre atom and anchor atoms on its surface (``body = k``),
in the per-atom int array ``atoms.arrays['body']``. The calculator treats all
of them as point particles; :class:`RigidBodyFilter` makes each inclusion a
rigid body by exposing only free nodes, centres and rotations to the
optimizer and placing the anchors by the rigid map.
"""

import numpy as np
import scipy.sparse as sp
from ase.calculators.calculator import PropertyNotImplementedError
from ase.utils.abc import Optimizable

from .cell import reference_cell_of, strained_cell, system_dimension
from .kernels.rigid import body_matrices, dof_count, generalized_forces, rigid_positions

__all__ = ["RigidBodyFilter", "rigid_jacobian"]


class RigidBodyFilter:
    r"""Free nodes, rigid-body centres and rotations as the optimizer's coordinates.

    **Coordinates.** Like any ASE filter, :meth:`get_positions` returns rows
    of three (also in 2D), ``len(filter) = n_free + 2 K`` of them, in this
    order:

    - ``n_free`` rows: the free nodes (``body == −1``) in atom order
      (atom indices :attr:`free_indices`);
    - ``K`` rows: the centre c_k of body k = 0 … K − 1 (atoms :attr:`centres`);
    - ``K`` rows: the rotation of body k; 3D the rotation vector ω_k relative
      to the orientation at the last :meth:`rebase`, 2D ``(0, 0, θ_k)``, the
      angle about z.

    In 2D the z component of the in-plane rows and the x, y components of the
    rotation rows are not coordinates: :meth:`set_positions` ignores them
    (and writes z = 0 to the atoms) and their forces are exactly zero, so the
    energy does not depend on them and optimizers never move them.

    **Rigid map.** Anchors are never integrated. Anchor a of body k sits at

    .. math:: x_a = c_k + R(ω_k)\, Q_k\, b_a ,

    with b_a = x_a − c_k taken from the atoms at construction and never
    changed, and Q_k the orientation absorbed by :meth:`rebase` (identity at
    first), so bodies keep their shape to round-off however far they turn.
    Positions are used as they are (unwrapped): an anchor must be stored as
    the image next to its centre, since bonds carry image shifts and the
    filter never wraps.

    **Forces.** :meth:`get_forces` returns −∂E/∂q exactly: free-node forces,
    the total force Σ_{a ∈ k} F_a on each body (centre included), and for each
    rotation J_l(ω)ᵀ τ with τ = Σ_a (x_a − c_k) × F_a and J_l the left Jacobian
    of SO(3) (see :mod:`asestiff.kernels.rigid`); at ω = 0 it is the torque.
    In 2D it is τ_z. Rotation rows carry energy (not force) units: an
    optimizer's fmax test on them is a test on torques.

    **Dof vector.** The Hessian and the kernels use a flat vector without the
    unused 2D components: ``[free (n_free·dim), centres (K·dim), rotations
    (K·n_rot)]``, ``n_rot = 3`` (3D) or 1 (2D), length :attr:`ndof`. In 3D it
    is ``positions.ravel()``; in 2D the x, y of every translation row followed
    by the θ of every rotation row. :meth:`to_dofs` and :meth:`from_dofs`
    convert; :attr:`dof_index` are the positions of the dofs in the flattened
    rows.

    Parameters
    ----------
    atoms : ase.Atoms
        A periodic asestiff system with a per-atom int array ``body`` (N,)
        (``atoms.arrays['body']``, else ``atoms.calc.inclusions['body']``),
        and no constraints.
    centres : (K,) int, optional
        Atom index of the centre of each body k, ``body[centres[k]] == k``.
        Default: ``atoms.calc.inclusions['centres']``.

    Notes
    -----
    The filter keeps the rotations; the free-node and centre positions live in
    ``atoms``. Moving atoms behind the filter's back (``atoms.set_cell(...,
    scale_atoms=True)``, :func:`asestiff.apply_strain`) deforms the bodies;
    the filter notices and raises on its next read. Strain through
    :meth:`apply_strain` instead.

    3D rotation vectors are local coordinates: J_l is singular at |ω| = 2π.
    Call :meth:`rebase` between relaxations (never during one: it changes the
    coordinates under the optimizer) to keep |ω| small.
    """

    def __init__(self, atoms, centres=None):
        dim = system_dimension(atoms.cell.array, atoms.pbc)
        if atoms.constraints:
            raise ValueError("atoms: constraints are not supported by RigidBodyFilter "
                             "(the rigid map places the anchors)")
        n = len(atoms)
        body = _body_array(atoms, n)
        centres = _centre_array(atoms, centres, body)
        self.atoms = atoms
        self.dim = dim
        self.n_rot = 3 if dim == 3 else 1
        #: (n_free,) int64: atom index of each free node, in row order.
        self.free_indices = np.flatnonzero(body == -1).astype(np.int64)
        #: (K,) int64: atom index of each body's centre.
        self.centres = centres
        is_centre = np.zeros(n, bool)
        is_centre[centres] = True
        #: (A,) int64: atom index of each anchor (body atoms other than centres).
        self.anchors = np.flatnonzero((body >= 0) & ~is_centre).astype(np.int64)
        #: (A,) int64: body of each anchor.
        self.anchor_body = np.ascontiguousarray(body[self.anchors], dtype=np.int64)
        self.body = body
        x = atoms.positions[:, :dim]
        self._b = np.ascontiguousarray(x[self.anchors] - x[centres[self.anchor_body]])
        _check_extent(self._b, atoms.cell.array, dim, self.anchors)
        k = len(centres)
        self._orient = np.ascontiguousarray(np.broadcast_to(np.eye(dim), (k, dim, dim)))
        self._rot = np.zeros((k, self.n_rot))
        self.n_free = len(self.free_indices)
        self.n_bodies = k
        self.ndof = int(dof_count(self.n_free, k, dim))
        self._n_rows = self.n_free + 2 * k
        if dim == 3:
            self.dof_index = np.arange(3 * self._n_rows, dtype=np.int64)
        else:
            trans = 3 * np.arange(self.n_free + k)[:, None] + np.arange(2)
            rot = 3 * np.arange(self.n_free + k, self._n_rows) + 2
            self.dof_index = np.concatenate([trans.ravel(), rot]).astype(np.int64)

    def __repr__(self):
        return (f"RigidBodyFilter({self.atoms.get_chemical_formula()!r}, dim={self.dim}, "
                f"n_free={self.n_free}, bodies={self.n_bodies}, anchors={len(self.anchors)})")

    # -- layout ---------------------------------------------------------------------

    def __len__(self):
        """Number of coordinate rows: free nodes + 2 K."""
        return self._n_rows

    @property
    def body_offsets(self):
        """(A, dim) offsets Q_k b_a of the anchors in the frame of the last rebase."""
        return np.einsum("aij,aj->ai", self._orient[self.anchor_body], self._b)

    def to_dofs(self, rows):
        """The dof vector (ndof,) of filter rows (n_rows, 3) or their flat form."""
        rows = np.asarray(rows, dtype=float)
        if rows.size != 3 * self._n_rows:
            raise ValueError(f"rows must have shape ({self._n_rows}, 3), got {rows.shape}")
        return rows.reshape(-1)[self.dof_index]

    def from_dofs(self, dofs):
        """Filter rows (n_rows, 3) of a dof vector (ndof,); unused 2D entries are zero."""
        dofs = np.asarray(dofs, dtype=float)
        if dofs.shape != (self.ndof,):
            raise ValueError(f"dofs must have shape ({self.ndof},), got {dofs.shape}")
        rows = np.zeros(3 * self._n_rows)
        rows[self.dof_index] = dofs
        return rows.reshape(self._n_rows, 3)

    def get_dofs(self):
        """The current dof vector (ndof,)."""
        self._check_rigid()
        return self._dofs()

    def set_dofs(self, q):
        """Set the state from a dof vector (ndof,)."""
        q = np.ascontiguousarray(q, dtype=float)
        if q.shape != (self.ndof,):
            raise ValueError(f"q must have shape ({self.ndof},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q contains NaN or inf")
        self._set_dofs(q)

    def _dofs(self):
        x = self.atoms.positions[:, : self.dim]
        return np.concatenate([x[self.free_indices].ravel(), x[self.centres].ravel(),
                               self._rot.ravel()])

    def _map(self, q, x_flat):
        rigid_positions(q, self.dim, self.free_indices, self.centres, self.anchors,
                        self.anchor_body, self._b, self._orient, x_flat)

    def _set_dofs(self, q):
        dim = self.dim
        x = np.ascontiguousarray(self.atoms.positions[:, :dim]).ravel()
        self._map(q, x)
        pos = np.zeros((len(self.atoms), 3))
        pos[:, :dim] = x.reshape(-1, dim)
        self._rot = q[(self.n_free + self.n_bodies) * dim:].reshape(self.n_bodies, self.n_rot).copy()
        # apply_constraint=False: there are none (checked), and the rigid map
        # must reach the atoms unchanged.
        self.atoms.set_positions(pos, apply_constraint=False)

    def _check_rigid(self):
        """Raise if the anchors are no longer where the rigid map puts them."""
        if not len(self.anchors):
            return
        dim = self.dim
        x_atoms = self.atoms.positions[:, :dim]
        x = np.ascontiguousarray(x_atoms).ravel().copy()
        self._map(self._dofs(), x)
        dev = np.abs(x.reshape(-1, dim)[self.anchors] - x_atoms[self.anchors]).max()
        # The filter writes anchors with the same kernel, so an untouched state
        # reproduces them bitwise; the tolerance only admits round-off.
        scale = 1.0 + np.abs(x_atoms).max()
        if dev > 1e-12 * scale:
            raise RuntimeError(
                f"atoms: anchors are {dev:.3e} away from their rigid positions; the atoms "
                "were moved outside the filter (use RigidBodyFilter.apply_strain and "
                "set_positions, or build a new filter to take the current shapes)")

    # -- ASE filter interface --------------------------------------------------------

    def get_positions(self):
        """Coordinate rows (n_rows, 3): free nodes, centres, rotations."""
        return self.from_dofs(self.get_dofs())

    def set_positions(self, positions, **kwargs):
        """Set coordinate rows (n_rows, 3) and place every atom by the rigid map.

        Keyword arguments (``apply_constraint``) are accepted for ASE
        compatibility and ignored.
        """
        positions = np.asarray(positions, dtype=float)
        if positions.size != 3 * self._n_rows:
            raise ValueError(f"positions must have shape ({self._n_rows}, 3), "
                             f"got {positions.shape}")
        if not np.all(np.isfinite(positions)):
            raise ValueError("positions contain NaN or inf")
        self._set_dofs(np.ascontiguousarray(self.to_dofs(positions)))

    positions = property(get_positions, set_positions, doc="Coordinate rows (n_rows, 3)")

    def get_generalized_forces(self):
        """−∂E/∂q as a dof vector (ndof,)."""
        self._check_rigid()
        dim = self.dim
        f = np.ascontiguousarray(self.atoms.get_forces()[:, :dim]).ravel()
        x = np.ascontiguousarray(self.atoms.positions[:, :dim]).ravel()
        out = np.empty(self.ndof)
        generalized_forces(self._dofs(), x, f, dim, self.free_indices, self.centres,
                           self.anchors, self.anchor_body, out)
        return out

    def get_forces(self, **kwargs):
        """Generalized forces −∂E/∂q as rows (n_rows, 3) (see the class docstring).

        Keyword arguments (``apply_constraint``, ``md``) are accepted for ASE
        compatibility and ignored.
        """
        return self.from_dofs(self.get_generalized_forces())

    def get_potential_energy(self, force_consistent=False, **kwargs):
        """Energy of the underlying atoms (``free_energy`` if ``force_consistent``)."""
        return self.atoms.get_potential_energy(force_consistent=force_consistent, **kwargs)

    def get_cell(self, complete=False):
        return self.atoms.get_cell(complete)

    def get_pbc(self):
        return self.atoms.get_pbc()

    def iterimages(self):
        # Trajectories record the real atoms, as for ASE's filters.
        return self.atoms.iterimages()

    def __ase_optimizable__(self):
        return _OptimizableRigid(self)

    # -- state changes ------------------------------------------------------------------

    def rebase(self):
        """Absorb the current rotations into the body frames; ω becomes 0.

        Same physical state (to round-off): Q_k ← R(ω_k) Q_k, re-orthonormalized
        (polar factor), so the orientation never drifts from SO(dim) however
        often this is called. Returns self.
        """
        self._check_rigid()
        dim, k = self.dim, self.n_bodies
        if k == 0:
            return self
        q = self._dofs()
        m = np.empty((k, dim, dim))
        body_matrices(q, dim, self.n_free, self._orient, m)
        u, _, vt = np.linalg.svd(m)
        self._orient = np.ascontiguousarray(u @ vt)
        q[(self.n_free + k) * dim:] = 0.0
        self._set_dofs(q)
        return self

    def apply_strain(self, eps, gamma=0.0, reference_cell=None):
        """Strain the cell; free nodes and centres move affinely, anchors rigidly.

        Like :func:`asestiff.cell.apply_strain` (the same reference-cell rule:
        default ``atoms.info['reference_cell']``, set to the current cell on
        the first call), but of the *increment* T from the current cell to
        the new one only free nodes and centres are mapped, x → x T (rows);
        the anchors follow their centre with unchanged offsets and rotation,
        so the bodies are not sheared.

        Parameters
        ----------
        eps, gamma : float
            Total strains with respect to the reference cell.
        reference_cell : (3, 3) float, optional

        Returns
        -------
        cell : (3, 3) float
            The new cell.
        """
        self._check_rigid()
        atoms, dim = self.atoms, self.dim
        old = atoms.cell.array.copy()
        reference_cell = reference_cell_of(atoms, reference_cell, record=True)
        cell = strained_cell(reference_cell, eps, gamma, dim)
        t = np.linalg.solve(old, cell)[:dim, :dim]
        q = self._dofs()
        ntr = (self.n_free + self.n_bodies) * dim
        q[:ntr] = (q[:ntr].reshape(-1, dim) @ t).ravel()
        atoms.set_cell(cell, scale_atoms=False)
        self._set_dofs(q)
        return cell

    # -- second derivatives ----------------------------------------------------------------

    def _at_zero(self, rebase):
        if rebase:
            self.rebase()
        elif np.any(self._rot != 0.0):
            raise ValueError("rebase: the second-derivative methods need ω = 0; call "
                             "rebase() first or pass rebase=True")
        self._check_rigid()

    def _lever_arms(self):
        x = self.atoms.positions[:, : self.dim]
        return x[self.anchors] - x[self.centres[self.anchor_body]]

    def jacobian(self, rebase=True):
        """∂x/∂q at ω = 0, sparse CSR ``(dim N, ndof)``.

        Rows are atom dofs ``dim * n + c``; columns the dof vector. Free
        nodes: identity; body atoms: identity on their centre's translation;
        anchors on their rotation: −[r_a]× (3D, δx = δω × r_a) or
        (−r_y, r_x) (2D), r_a = x_a − c_k. ``rebase`` as in :meth:`get_hessian`.
        """
        self._at_zero(rebase)
        return self._jacobian()

    def _jacobian(self):
        return rigid_jacobian(self.dim, len(self.atoms), self.free_indices, self.centres,
                              self.anchors, self.anchor_body, self._lever_arms())

    def _geometric_term(self):
        """Σ_a ∇E · ∂²x_a/∂ω∂ω at ω = 0: sparse (ndof, ndof), rotation blocks only.

        3D: ∂²(R b)/∂ω_k∂ω_l = ½(E_k E_l + E_l E_k) b with E_k = [e_k]×, so with
        ∇E = −F the block of body k is Σ_a [(F_a · r_a) I − ½(F_a r_aᵀ + r_a F_aᵀ)].
        2D: ∂²(R b)/∂θ² = −b, so it is Σ_a F_a · r_a.
        """
        dim, k = self.dim, self.n_bodies
        orot = (self.n_free + k) * dim
        f = self.atoms.get_forces()[self.anchors, :dim]
        r = self._lever_arms()
        fr = np.einsum("ai,ai->a", f, r)
        if dim == 2:
            diag = np.bincount(self.anchor_body, weights=fr, minlength=k)
            idx = orot + np.arange(k)
            return sp.coo_matrix((diag, (idx, idx)), shape=(self.ndof, self.ndof))
        blocks = (fr[:, None, None] * np.eye(3)
                  - 0.5 * (f[:, :, None] * r[:, None, :] + r[:, :, None] * f[:, None, :]))
        g = np.zeros((k, 3, 3))
        np.add.at(g, self.anchor_body, blocks)
        base = orot + 3 * np.arange(k)[:, None, None]
        rows = np.broadcast_to(base + np.arange(3)[None, :, None], (k, 3, 3)).ravel()
        cols = np.broadcast_to(base + np.arange(3)[None, None, :], (k, 3, 3)).ravel()
        return sp.coo_matrix((g.ravel(), (rows, cols)), shape=(self.ndof, self.ndof))

    def get_hessian(self, rebase=True):
        """Exact Hessian ∂²E/∂q∂q at ω = 0, sparse CSR ``(ndof, ndof)``, dof order.

        H_q = Jᵀ H_x J + G, with H_x = ``atoms.calc.get_hessian(atoms)``
        (``(dim N, dim N)``, dof ``dim * n + c``), J = :meth:`jacobian`, and G
        the geometric term of the rigid map's curvature against the atom
        forces (nonzero away from force balance on the anchors, which is the
        rule for a body in equilibrium: only its total force and torque
        vanish).

        Parameters
        ----------
        rebase : bool
            The expression holds at ω = 0. True (default): call :meth:`rebase`
            first (same physical state; the rotation coordinates become 0).
            False: raise ``ValueError`` unless ω = 0 already.
        """
        self._at_zero(rebase)
        h_x = sp.csr_matrix(self.atoms.calc.get_hessian(self.atoms))
        j = self._jacobian()
        return (j.T @ h_x @ j + self._geometric_term()).tocsr()

    def _shear_displacement(self):
        """(N, dim): −(G r_a) on anchors, 0 elsewhere (filter path minus all-atom path)."""
        dim = self.dim
        u = np.zeros((len(self.atoms), dim))
        u[self.anchors, 0] = -self._lever_arms()[:, dim - 1]
        return u

    def _xi(self, xi_atoms):
        xi = np.asarray(xi_atoms, dtype=float)
        n = len(self.atoms)
        if xi.ndim != 2 or xi.shape[0] != n or xi.shape[1] not in (self.dim, 3):
            raise ValueError(f"xi_atoms must have shape ({n}, {self.dim}), got {xi.shape}")
        if not np.all(np.isfinite(xi)):
            raise ValueError("xi_atoms contains NaN or inf")
        return xi[:, : self.dim].ravel()

    def nonaffine_force(self, xi_atoms, rebase=True):
        r"""Mixed derivative Ξ̃ = ∂²E/∂q∂γ along the filter's affine shear path, (ndof,).

        The filter's affine path under a shear increment dγ (cell
        h → h S(dγ)ᵀ, S = I + dγ G, G = e_x ⊗ e_axis, axis z in 3D, y in 2D)
        moves free nodes by G x dγ and centres by G c dγ, leaves the rotations
        unchanged, so anchors move rigidly by G c dγ — not by the all-atom
        affine G x_a dγ. With r_a = x_a − c_k the difference is a displacement
        u = −G r_a dγ of every anchor (x-component −r_a,axis dγ). Since J does
        not depend on γ,

        .. math:: Ξ̃ = Jᵀ (Ξ − H_x\, G r),

        where ``xi_atoms`` is assumed to be Ξ = d/dγ [∂E/∂x] along the
        *all-atom* affine path (cell and every atom by S(dγ); the derivative
        of the Cartesian gradient, not of the gradient with respect to
        reference positions, which would add Gᵀ ∂E/∂x = e_axis ∂E/∂x_x), at
        the current state (γ measured from here), in the calculator's sign:
        a gradient, not a force. Rows ``dim * n + c`` in ``(N, dim)`` (or
        ``(N, 3)``, of which the first ``dim`` columns are used).

        With the Hessian :meth:`get_hessian` H_q and the affine term
        B̃ = B + :meth:`born_correction`, the relaxed shear modulus of the
        composite is G V = B̃ − Ξ̃ᵀ H_q⁺ Ξ̃ at a relaxed state (generalized
        forces zero), H_q⁺ the pseudo-inverse on the complement of the null
        space of H_q. That null space holds at least the dim uniform
        translations, to which Ξ̃ is orthogonal by translation invariance
        (Σ_n ∂E/∂x_n = 0 along any path, and H_x annihilates translations).

        Parameters
        ----------
        xi_atoms : (N, dim) float
        rebase : bool
            As in :meth:`get_hessian`.
        """
        self._at_zero(rebase)
        xi = self._xi(xi_atoms)
        h_x = sp.csr_matrix(self.atoms.calc.get_hessian(self.atoms))
        gr = -self._shear_displacement().ravel()
        return self._jacobian().T @ (xi - h_x @ gr)

    def born_correction(self, xi_atoms, rebase=True):
        r"""d²E/dγ² along the filter's affine path minus that along the all-atom path.

        With u = −G r dγ the anchors' departure from the all-atom affine path
        (see :meth:`nonaffine_force`), exactly

        .. math:: ΔB = −2\, Ξ · (G r) + (G r)ᵀ H_x (G r),

        Ξ as in :meth:`nonaffine_force` (the same assumptions). Add it to the
        calculator's affine ∂²E/∂γ² (cell and all atoms mapped by S(γ)).
        """
        self._at_zero(rebase)
        xi = self._xi(xi_atoms)
        h_x = sp.csr_matrix(self.atoms.calc.get_hessian(self.atoms))
        gr = -self._shear_displacement().ravel()
        return float(-2.0 * xi @ gr + gr @ (h_x @ gr))


class _OptimizableRigid(Optimizable):
    """ASE's ``Optimizable`` protocol for :class:`RigidBodyFilter` (rows of 3).

    Written out rather than reusing ``ase.filters.OptimizableFilter``, which
    is not public API; this is what ``ase.optimize`` calls.
    """

    def __init__(self, filt):
        self.filt = filt

    def ndofs(self):
        return 3 * len(self.filt)

    def get_x(self):
        return self.filt.get_positions().ravel()

    def set_x(self, x):
        self.filt.set_positions(np.asarray(x).reshape(-1, 3))

    def get_gradient(self):
        return -self.filt.get_forces().ravel()

    def get_value(self):
        # As ase.optimize does for Atoms: the force-consistent energy when the
        # calculator has one.
        try:
            return self.filt.get_potential_energy(force_consistent=True)
        except PropertyNotImplementedError:
            return self.filt.get_potential_energy()

    def iterimages(self):
        return self.filt.iterimages()



def _body_array(atoms, n):
    if "body" in atoms.arrays:
        body = atoms.arrays["body"]
    else:
        inclusions = getattr(atoms.calc, "inclusions", None)
        if not inclusions or "body" not in inclusions:
            raise ValueError("body: atoms has no per-atom 'body' array (atoms.arrays['body'] "
                             "or atoms.calc.inclusions['body'])")
        body = inclusions["body"]
    body = np.asarray(body)
    if body.shape != (n,):
        raise ValueError(f"body must have shape ({n},) (one entry per atom), got {body.shape}")
    if not np.issubdtype(body.dtype, np.integer):
        raise ValueError(f"body must be integer (-1 free, k >= 0 body k), got dtype {body.dtype}")
    if n and body.min() < -1:
        raise ValueError(f"body entries must be >= -1, got {body.min()}")
    return np.ascontiguousarray(body, dtype=np.int64)


def _centre_array(atoms, centres, body):
    if centres is None:
        inclusions = getattr(atoms.calc, "inclusions", None)
        if not inclusions or "centres" not in inclusions:
            raise ValueError("centres: not given and atoms.calc has no inclusions['centres']")
        centres = inclusions["centres"]
    centres = np.asarray(centres)
    if centres.size == 0:
        centres = centres.reshape(0).astype(np.int64)
    if centres.ndim != 1 or not np.issubdtype(centres.dtype, np.integer):
        raise ValueError(f"centres must be a 1D int array of atom indices, got {centres!r}")
    n = len(body)
    if len(centres) and (centres.min() < 0 or centres.max() >= n):
        raise ValueError(f"centres index atoms outside 0..{n - 1}")
    k = len(centres)
    wrong = np.flatnonzero(body[centres] != np.arange(k))
    if len(wrong):
        j = wrong[0]
        raise ValueError(f"centres: body[centres[{j}]] = {body[centres[j]]}, expected {j}")
    if n and body.max() >= k:
        raise ValueError(f"body: atoms carry body index {body.max()} but centres names only "
                         f"{k} bodies (0..{k - 1}); every body needs its centre")
    return np.ascontiguousarray(centres, dtype=np.int64)


def _check_extent(b_ac, cell, dim, anchors):
    """Anchors must be the image next to their centre (the filter never wraps)."""
    if not len(b_ac):
        return
    h = np.asarray(cell, float)[:dim, :dim]
    inv = np.linalg.inv(h)
    width = 1.0 / np.linalg.norm(inv, axis=0)  # distance between opposite faces
    far = np.linalg.norm(b_ac, axis=1) >= 0.5 * width.min()
    if np.any(far):
        a = int(anchors[np.flatnonzero(far)[0]])
        raise ValueError(f"atoms.positions: anchor {a} is more than half a cell width from "
                         "its centre; store anchors as the image next to their centre "
                         "(bonds carry image shifts, so the filter cannot wrap them)")


def rigid_jacobian(dim, n_atoms, free_indices, centres, anchors, anchor_body, lever_ac):
    """∂x/∂q of the rigid map at ω = 0, sparse CSR ``(dim N, ndof)``.

    Free nodes: identity; body atoms: identity on their centre's translation;
    anchors on their rotation: −[r_a]× (3D, δx = δω × r_a) or (−r_y, r_x)
    (2D), with ``lever_ac`` (A, dim) the lever arms r_a = x_a − c_k. At ω ≠ 0
    the exact Jacobian has an extra factor J_l(ω) on the rotation columns;
    this one is then the small-rotation approximation (what a preconditioner
    needs).
    """
    nf, k = len(free_indices), len(centres)
    oc, orot = nf * dim, (nf + k) * dim
    comp = np.arange(dim)
    body_atoms = np.concatenate([centres, anchors])
    body_of = np.concatenate([np.arange(k), anchor_body])
    rows = [(dim * free_indices[:, None] + comp).ravel(),
            (dim * body_atoms[:, None] + comp).ravel()]
    cols = [(dim * np.arange(nf)[:, None] + comp).ravel(),
            (oc + dim * body_of[:, None] + comp).ravel()]
    vals = [np.ones(rows[0].size), np.ones(rows[1].size)]
    r = lever_ac
    na = len(anchors)
    if dim == 3:
        z = np.zeros(na)
        block = np.stack([np.stack([z, r[:, 2], -r[:, 1]], 1),
                          np.stack([-r[:, 2], z, r[:, 0]], 1),
                          np.stack([r[:, 1], -r[:, 0], z], 1)], 1)  # −[r]×, (A, 3, 3)
        rows.append(np.broadcast_to(3 * anchors[:, None, None] + comp[None, :, None],
                                    (na, 3, 3)).ravel())
        cols.append(np.broadcast_to(orot + 3 * anchor_body[:, None, None]
                                    + comp[None, None, :], (na, 3, 3)).ravel())
        vals.append(block.ravel())
    else:
        rows.append((2 * anchors[:, None] + comp).ravel())
        cols.append(np.repeat(orot + anchor_body, 2))
        vals.append(np.stack([-r[:, 1], r[:, 0]], 1).ravel())
    n_atom_dofs = dim * n_atoms
    return sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(n_atom_dofs, int(dof_count(nf, k, dim)))).tocsr()
