"""The factorised preconditioner: fill-reducing orderings and single-precision solves."""

import numpy as np
import scipy.sparse as sp

__all__ = ["PRECON_ORDERS", "lu_arrays"]


#: Fill-reducing orderings of the preconditioner (:class:`LBFGS` ``precon_order``).
PRECON_ORDERS = ("auto", "mmd", "metis")


def _has_pymetis():
    try:
        _import_pymetis()
    except ImportError:
        return False
    return True


def _import_pymetis():
    try:
        import pymetis
    except ImportError as exc:
        raise ImportError("precon_order='metis' needs the pymetis package: "
                          "pip install 'asestiff[fast]' (or pymetis)") from exc
    return pymetis


def _nested_dissection(h, groups):
    """A fill-reducing dof order of the sparse symmetric ``h``: METIS nested dissection
    of the graph whose vertices are the dof groups (``groups[i]``: the particle or body
    of dof i), each group's dofs kept together in their order."""
    pymetis = _import_pymetis()
    n = h.shape[0]
    n_groups = int(groups.max()) + 1
    gather = sp.csr_matrix((np.ones(n), (groups, np.arange(n))), shape=(n_groups, n))
    pattern = sp.csr_matrix(h, copy=True)
    pattern.data = np.ones_like(pattern.data)
    graph = (gather @ pattern @ gather.T).tocsr()
    graph.setdiag(0)
    graph.eliminate_zeros()
    adjacency = pymetis.CSRAdjacency(graph.indptr.astype(np.int64), graph.indices.astype(np.int64))
    perm, _ = pymetis.nested_dissection(adjacency)
    rank = np.empty(n_groups, np.int64)
    rank[np.asarray(perm)] = np.arange(n_groups)
    return np.lexsort((np.arange(n), rank[groups]))


class _FactorSolve:
    """``solve(q)`` of a factorisation of ``A[order][:, order]`` (or of A) in the precision
    ``dtype``: double precision in and out."""

    def __init__(self, lu, dtype, order=None):
        self._lu, self._dtype, self._order = lu, dtype, order

    def solve(self, q):
        if self._order is not None:
            q = q[self._order]
        x = self._lu.solve(q.astype(self._dtype, copy=False)).astype(np.float64, copy=False)
        if self._order is None:
            return x
        out = np.empty_like(x)
        out[self._order] = x
        return out


def lu_arrays(lu, order=None):
    """The arrays of :func:`asestiff.kernels.relax.lu_solve` for a SciPy ``SuperLU``
    factorisation ``lu`` of A' = A[order][:, order] (``order`` None: A' = A): the triangles
    L and U (CSC, int32 indices, the factor's precision), the folded permutations and a
    work array. The compiled loop then applies A⁻¹ itself.

    SciPy's convention: P_r A' P_c = L U, so A' x = b is L U z = P_r b, (P_r b)[perm_r] = b,
    and x = z[perm_c].
    """
    n = lu.shape[0]
    order = np.arange(n, dtype=np.int64) if order is None else np.asarray(order, np.int64)
    arrays = []
    for tri, first in ((lu.L, True), (lu.U, False)):
        tri = sp.csc_matrix(tri)
        tri.sort_indices()
        ends = tri.indptr[:-1] if first else tri.indptr[1:] - 1
        if np.any(np.diff(tri.indptr) < 1) or np.any(tri.indices[ends] != np.arange(n)):
            raise ValueError("lu: a triangle without its diagonal where SuperLU keeps it")
        arrays += [np.ascontiguousarray(tri.indptr, dtype=np.int32),
                   np.ascontiguousarray(tri.indices, dtype=np.int32),
                   np.ascontiguousarray(tri.data)]
    src = np.empty(n, np.int64)
    src[np.asarray(lu.perm_r, np.int64)] = order        # c[perm_r[i]] = q[order[i]]
    out_from = np.empty(n, np.int64)
    out_from[order] = np.asarray(lu.perm_c, np.int64)   # out[order[i]] = z[perm_c[i]]
    return tuple(arrays) + (src, out_from, np.empty(n, lu.L.dtype))
