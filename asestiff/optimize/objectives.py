"""What the optimizer minimises: the three objectives behind :class:`asestiff.LBFGS`.

An asestiff calculator on plain ``Atoms`` (:class:`_ArrayObjective`), on a
:class:`asestiff.RigidBodyFilter`'s atoms (:class:`_RigidArrayObjective`), both
with the compiled loop's view and the Hessian, and anything with ASE's Optimizable
interface (:class:`_ASEObjective`).
"""

import numpy as np
from ase.optimize.optimize import Optimizable

from ..kernels import blocks as _blocks
from ..kernels import relax as _relax
from ..kernels.rigid import rigid_positions
from ..rigid import rigid_jacobian

__all__ = []


class _ArrayObjective:
    """Fast path: an asestiff calculator driven on (N, dim) arrays directly.

    The contract it relies on (:class:`asestiff.calculators.base.StiffCalculator`):
    ``check_atoms``, ``evaluate``, ``hessian``, ``store_results`` and the
    Verlet list object ``verlet`` (``ensure``, ``rebuild``, ``terms``,
    ``x_ref``, ``skin``) whose term lists the compiled loop takes. It skips
    ASE's per-call state comparison and atoms copy; results are written back
    into the calculator whenever the driver synchronises.
    """

    has_hessian = True

    def __init__(self, atoms):
        self.atoms = atoms
        self.calc = atoms.calc
        self.dim = self.calc.check_atoms(atoms)
        self.cell = atoms.cell.array.copy()
        self.n = len(atoms)
        self.last = None

    def x0(self):
        return np.ascontiguousarray(self.atoms.positions[:, : self.dim]).ravel()

    def evaluate(self, x):
        out = self.calc.evaluate(x.reshape(self.n, self.dim), self.cell, forces=True)
        self.last = out
        return out["energy"], -out["forces"].ravel()

    def signature(self):
        return self.last["signature"]

    def hessian(self, x, psd=True, reach=0.0):
        return self.calc.hessian(x.reshape(self.n, self.dim), self.cell, psd=psd, reach=reach)

    def contact_rows(self, x, reach):
        """The contacts within ``reach``
        (:meth:`asestiff.calculators.base.StiffCalculator.contacts`: ``gap``, ``k``, ``d``)
        with ``a``, ``b`` the dof groups (:meth:`dof_groups`) of their two sides."""
        c = self.calc.contacts(x.reshape(self.n, self.dim), self.cell, reach)
        return dict(a=c["i"], b=c["j"], gap=c["gap"], k=c["k"], d=c["d"])

    def fmax(self, g):
        return float(np.sqrt(np.max(np.sum(g.reshape(self.n, self.dim) ** 2, axis=1)))) if self.n else 0.0

    def diagonal_blocks(self, x, psd=True):
        """``[(dofs (k, w) int, blocks (k, w, w))]``: the Hessian's diagonal blocks per particle."""
        blocks = self.calc.hessian_blocks(x.reshape(self.n, self.dim), self.cell, psd=psd)
        return [(np.arange(x.size).reshape(self.n, self.dim), blocks)]

    def block_traces(self, diag):
        return diag.reshape(self.n, self.dim).sum(axis=1)

    def dof_groups(self, ndof):
        """(ndof,) int: the particle of each dof."""
        return np.arange(ndof) // self.dim

    def length_scale(self):
        return (abs(np.linalg.det(self.cell[: self.dim, : self.dim])) / self.n) ** (1.0 / self.dim)

    def rows(self):
        """``(dim, head)`` of the row norms (:func:`asestiff.kernels.lbfgs.row_norm_max`)."""
        return self.dim, self.n * self.dim

    def sync(self, x, out=None):
        """Write positions (and the results of the last evaluation) to atoms."""
        atoms = self.atoms
        atoms.positions[:, : self.dim] = x.reshape(self.n, self.dim)
        out = self.last if out is None else out
        if out is not None and "forces" in out:
            self.calc.store_results(atoms, out)

    # -- the compiled loop's view: generalized coordinates = atom positions --

    def compiled_start(self):
        """``(q, atom positions (flat), rigid map, head, lipschitz)`` for the compiled loop."""
        x = np.ascontiguousarray(self.x0(), dtype=float).copy()
        return x, x.copy(), _relax.identity_map(self.dim), x.size, 1.0

    def compiled_finish(self, q, xa, out):
        self.last = out
        self.sync(q, out)


class _PositionsOptimizable(Optimizable):
    """ASE's :class:`~ase.optimize.optimize.Optimizable` over an object with only the older
    interface (``get_positions``, ``set_positions``, ``get_forces``,
    ``get_potential_energy``) and no ``__ase_optimizable__``."""

    def __init__(self, target):
        self.target = target
        self.shape = np.asarray(target.get_positions()).shape

    def ndofs(self):
        return int(np.prod(self.shape))

    def get_x(self):
        return np.asarray(self.target.get_positions(), dtype=float).ravel()

    def set_x(self, x):
        self.target.set_positions(np.reshape(x, self.shape))

    def get_gradient(self):
        return -np.asarray(self.target.get_forces(), dtype=float).ravel()

    def get_value(self):
        return float(self.target.get_potential_energy())

    def iterimages(self):
        yield self.target

    def gradient_norm(self, gradient):
        rows = gradient.reshape(self.shape[0], -1) if len(self.shape) == 2 else gradient[:, None]
        return float(np.sqrt(np.max(np.sum(rows**2, axis=1)))) if gradient.size else 0.0


def as_optimizable(target):
    """ASE's :class:`~ase.optimize.optimize.Optimizable` of ``target``: its own
    ``__ase_optimizable__()`` (Atoms, filters, any Optimizable), else an adapter of the
    older positions interface; ``TypeError`` naming what is missing otherwise."""
    if callable(getattr(target, "__ase_optimizable__", None)):
        return target.__ase_optimizable__()
    needed = ("get_positions", "set_positions", "get_forces", "get_potential_energy")
    missing = [name for name in needed if not callable(getattr(target, name, None))]
    if missing:
        raise TypeError(f"LBFGS needs ase.Atoms, an ASE filter or an ASE Optimizable "
                        f"(__ase_optimizable__, or {', '.join(needed)}); "
                        f"{type(target).__name__} lacks {', '.join(missing)}")
    return _PositionsOptimizable(target)


class _ASEObjective:
    """Generic path: anything with ASE's :class:`~ase.optimize.optimize.Optimizable`
    interface (Atoms, filters, an Optimizable of one's own): its flat coordinates
    (``get_x``/``set_x``), value (``get_value``: the force-consistent energy of atoms, as
    ASE's optimizers minimise), gradient and ``gradient_norm`` (fmax)."""

    has_hessian = False

    def __init__(self, target):
        self.optimizable = as_optimizable(target)
        self.width = 3 if self.optimizable.ndofs() % 3 == 0 else 1

    def x0(self):
        return np.array(self.optimizable.get_x(), dtype=float).ravel()

    def evaluate(self, x):
        self.optimizable.set_x(x)
        gradient = np.array(self.optimizable.get_gradient(), dtype=float).ravel()
        return float(self.optimizable.get_value()), gradient

    def signature(self):
        return None

    def fmax(self, g):
        return float(self.optimizable.gradient_norm(g)) if g.size else 0.0

    def length_scale(self):
        return None

    def rows(self):
        """``(width, ndofs)``: rows of 3 (atoms, cell filters) or single entries."""
        return self.width, self.optimizable.ndofs()

    def sync(self, x, out=None):
        self.optimizable.set_x(x)


class _RigidArrayObjective:
    """A :class:`asestiff.RigidBodyFilter` over an asestiff calculator.

    Both loops run on the filter's dof vector with the rigid map of
    :func:`asestiff.kernels.relax.objective`, in the frame of a
    :meth:`~asestiff.RigidBodyFilter.rebase` done when the objective is made
    (rotations start at zero). The preconditioner is Jᵀ H⁺ J with H⁺ the
    calculator's positive semidefinite Hessian approximation and J the
    small-rotation Jacobian of the rigid map (:func:`asestiff.rigid.rigid_jacobian`).
    """

    has_hessian = True

    def __init__(self, filt):
        self.filter = filt
        self.atoms = filt.atoms
        self.calc = self.atoms.calc
        self.dim = dim = self.calc.check_atoms(self.atoms)
        self.cell = self.atoms.cell.array.copy()
        self.n = len(self.atoms)
        filt.rebase()  # small rotations keep the preconditioner's Jacobian accurate
        self._frame()
        self.last = None

    def _frame(self):
        """The rigid map in the filter's current frame, and its state."""
        filt, dim = self.filter, self.dim
        offsets = np.ascontiguousarray(filt.body_offsets, dtype=float)  # Q_k b_a
        k = filt.n_bodies
        self.rigid = (np.ascontiguousarray(filt.free_indices, dtype=np.int64),
                      np.ascontiguousarray(filt.centres, dtype=np.int64),
                      np.ascontiguousarray(filt.anchors, dtype=np.int64),
                      np.ascontiguousarray(filt.anchor_body, dtype=np.int64), offsets,
                      np.ascontiguousarray(np.broadcast_to(np.eye(dim), (k, dim, dim))))
        self.head = (filt.n_free + k) * dim
        lever = float(np.sqrt(np.max(np.sum(offsets**2, axis=1)))) if len(offsets) else 0.0
        self.lipschitz = 1.0 + lever
        self.xa = np.ascontiguousarray(self.atoms.positions[:, :dim]).ravel().copy()
        return np.ascontiguousarray(filt.get_dofs(), dtype=float).copy()

    def _atoms_at(self, q):
        rigid_positions(q, self.dim, *self.rigid, self.xa)
        return self.xa.reshape(self.n, self.dim)

    def x0(self):
        return self._frame()

    def evaluate(self, q):
        xa_nc = self._atoms_at(q)
        terms = self.calc.verlet.ensure(xa_nc, self.cell)
        g = np.empty_like(q)
        e = _relax.objective(q, self.dim, self.rigid, *terms, self.xa, g)
        self.last = None
        return float(e), g

    def signature(self):
        return None  # refactorised by age only: the active set of a network barely changes

    def hessian(self, q, psd=True, reach=0.0):
        xa_nc = self._atoms_at(q).copy()
        h = self.calc.hessian(xa_nc, self.cell, psd=psd, reach=reach)
        free, centres, anchors, body, _, _ = self.rigid
        lever = xa_nc[anchors] - xa_nc[centres[body]]
        jac = rigid_jacobian(self.dim, self.n, free, centres, anchors, body, lever)
        return (jac.T @ h @ jac).tocsr()

    def fmax(self, g):
        return float(_relax.row_norm_max(g, self.dim, self.head))

    def contact_rows(self, q, reach):
        """The contacts within ``reach`` (``gap``, ``k``, ``d`` as in
        :meth:`asestiff.calculators.base.StiffCalculator.contacts`) with ``a``, ``b`` the
        dof groups (:meth:`dof_groups`) of their two sides: a free node's own, or its
        body's translation for a centre or an anchor. Contacts inside one body are left
        out."""
        c = self.calc.contacts(self._atoms_at(q).copy(), self.cell, reach)
        free, centres, anchors, body, _, _ = self.rigid
        row = np.empty(self.n, np.int64)
        row[free] = np.arange(len(free))
        row[centres] = len(free) + np.arange(len(centres))
        row[anchors] = len(free) + body
        a, b = row[c["i"]], row[c["j"]]
        keep = a != b
        return dict(a=a[keep], b=b[keep], gap=c["gap"][keep], k=c["k"][keep], d=c["d"][keep])

    def diagonal_blocks(self, q, psd=True):
        """``[(dofs (k, w) int, blocks (k, w, w))]``: the diagonal blocks of Jᵀ H J per free
        node, body translation and body rotation, from the atoms' diagonal blocks of H
        (the anchors' mutual blocks are left out: a preconditioner's approximation)."""
        dim = self.dim
        xa_nc = self._atoms_at(q).copy()
        atom = self.calc.hessian_blocks(xa_nc, self.cell, psd=psd)
        free, centres, anchors, body, _, _ = self.rigid
        nf, k = len(free), len(centres)
        trans = atom[centres].copy()
        np.add.at(trans, body, atom[anchors])
        lever = np.ascontiguousarray(xa_nc[anchors] - xa_nc[centres[body]])
        width = 3 if dim == 3 else 1
        rot = _blocks.rotation_blocks(atom, anchors, body, lever, np.zeros((k, width, width)))
        head = (nf + k) * dim
        return [(np.arange(nf * dim).reshape(nf, dim), atom[free]),
                (nf * dim + np.arange(k * dim).reshape(k, dim), trans),
                (head + np.arange(k * width).reshape(k, width), rot)]

    def rows(self):
        return self.dim, self.head

    def dof_groups(self, ndof):
        """(ndof,) int: the node or body of each dof (free nodes and centres dim each,
        each body's rotation 3 in 3D, 1 in 2D)."""
        dim, head = self.dim, self.head
        width = 3 if dim == 3 else 1
        tail = np.arange(ndof - head) // width + head // dim
        return np.concatenate([np.arange(head) // dim, tail])

    def block_traces(self, diag):
        dim, head = self.dim, self.head
        width = 3 if dim == 3 else 1
        return np.concatenate([diag[:head].reshape(-1, dim).sum(axis=1),
                               diag[head:].reshape(-1, width).sum(axis=1)])

    def length_scale(self):
        return (abs(np.linalg.det(self.cell[: self.dim, : self.dim])) / self.n) ** (1.0 / self.dim)

    def sync(self, q, out=None):
        self.filter.set_dofs(q)
        if out is None:
            out = self.calc.evaluate(self._atoms_at(q).copy(), self.cell, forces=True)
        self.calc.store_results(self.atoms, out)

    # -- the compiled loop's view ------------------------------------------------

    def compiled_start(self):
        q = self._frame()
        return q, self.xa.copy(), self.rigid, self.head, self.lipschitz

    def compiled_finish(self, q, xa, out):
        self.filter.set_dofs(q)
        self.calc.store_results(self.atoms, out)
