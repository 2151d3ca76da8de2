"""Anticipated contacts (``precon_reach``, ``contact_reach``): the pairs, the Hessian with
them, the clusters, the clustered block preconditioner, and what they must not change."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings, strategies as st
from scipy.sparse.csgraph import connected_components

from asestiff import LBFGS, QuasistaticPath, Rheology, fiber_network
from asestiff.cell import apply_strain
from asestiff.kernels.blocks import (block_eigh, contact_clusters, floored_blocks,
                                     floored_inverse_blocks)
from asestiff.structures import rope_packing


def _detached(seed=1, L=6):
    return fiber_network(z=4.0, phi0=0.4, L=L, dim=3, seed=seed, attached=False)


def _compressed_packing(seed):
    atoms = rope_packing(3, 60, 0.6, seed=seed)
    apply_strain(atoms, -0.15)
    return atoms, np.ascontiguousarray(atoms.positions), atoms.cell.array


def _brute_force_pairs(atoms, x, cell):
    """ℓ/σ − 1 (N, N) and the minimum-image separations x_j − x_i (N, N, 3) of every pair
    (σ = r_i + r_j)."""
    radii = np.asarray(atoms.calc.radii, float)
    inv = np.linalg.inv(cell)
    d = x[None, :, :] - x[:, None, :]
    d -= np.round(d @ inv) @ cell
    ell = np.linalg.norm(d, axis=2)
    return ell / (radii[:, None] + radii[None, :]) - 1.0, d


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 50), reach=st.sampled_from([0.0, 1e-4, 3e-3, 2e-2]))
def test_contacts_are_the_pairs_within_reach(seed, reach):
    """``contacts(reach)`` finds exactly the pairs closer than σ (1 + reach), each once, with
    its gap, its stiffness μ_p/σ² and its separation vector."""
    atoms, x, cell = _compressed_packing(seed)
    c = atoms.calc.contacts(x, cell, reach)
    gaps, d = _brute_force_pairs(atoms, x, cell)
    iu = np.triu_indices(len(x), 1)
    want = {(int(i), int(j)) for i, j in zip(*iu) if gaps[i, j] < reach}
    got = {(int(min(i, j)), int(max(i, j))) for i, j in zip(c["i"], c["j"])}
    assert got == want and len(got) == len(c["i"])
    assert len(want) > 0  # a compressed packing has contacts
    np.testing.assert_allclose(c["gap"], gaps[c["i"], c["j"]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(c["d"], d[c["i"], c["j"]], rtol=0, atol=1e-12)
    sigma = np.asarray(atoms.calc.radii)[c["i"]] + np.asarray(atoms.calc.radii)[c["j"]]
    np.testing.assert_allclose(c["k"], atoms.calc.parameters["mu_p"] / sigma**2, rtol=1e-12)


def test_hessian_with_reach_adds_the_contact_stiffness_of_the_near_pairs_only():
    """H(reach) − H(0) is Σ k n nᵀ over the pairs within reach that do not touch (on
    (i,i), (j,j), and −k n nᵀ on (i,j), (j,i)); touching pairs are in H(0) already, and
    reach = 0 is the exact Hessian."""
    atoms, x, cell = _compressed_packing(3)
    calc, dim = atoms.calc, 3
    reach = 2e-2
    base = calc.hessian(x, cell, psd=True)
    assert (calc.hessian(x, cell, psd=True, reach=0.0) != base).nnz == 0
    diff = (calc.hessian(x, cell, psd=True, reach=reach) - base).toarray()
    c = calc.contacts(x, cell, reach)
    near = c["gap"] >= 0
    assert near.any() and (~near).any()
    want = np.zeros_like(diff)
    for i, j, k, d in zip(c["i"][near], c["j"][near], c["k"][near], c["d"][near]):
        n = d / np.linalg.norm(d)
        blk = k * np.outer(n, n)
        si, sj = slice(dim * i, dim * i + dim), slice(dim * j, dim * j + dim)
        want[si, si] += blk
        want[sj, sj] += blk
        want[si, sj] -= blk
        want[sj, si] -= blk
    np.testing.assert_allclose(diff, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    # still positive semidefinite (a preconditioner's matrix)
    full = calc.hessian(x, cell, psd=True, reach=reach).toarray()
    assert np.linalg.eigvalsh(full).min() > -1e-10 * np.abs(full).max()


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 30), data=st.data())
def test_contact_clusters_are_the_connected_components(n, data):
    pairs = data.draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)),
                               max_size=40))
    a = np.array([p[0] for p in pairs], np.int64)
    b = np.array([p[1] for p in pairs], np.int64)
    label = contact_clusters(n, a, b)
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    for i in range(n):
        same = comp == comp[i]
        assert np.all((label == label[i]) == same)
        assert label[i] == np.flatnonzero(same).min()  # labelled by its smallest item
    # independent of the pairs' order
    perm = np.random.default_rng(n).permutation(len(a))
    assert np.array_equal(contact_clusters(n, a[perm], b[perm]), label)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6), floor=st.sampled_from([0.03, 0.1, 1.0]),
       width=st.sampled_from([1, 2, 3]))
def test_floored_blocks_are_the_inverses_of_the_floored_inverse(seed, floor, width):
    rng = np.random.default_rng(seed)
    m = rng.standard_normal((5, width, width))
    blocks = np.einsum("kij,klj->kil", m, m)
    blocks[0] = np.outer(m[0, 0], m[0, 0])  # rank one
    blocks[1] = 0.0                          # no stiffness: floored by `typical`
    w, v = block_eigh(blocks)
    fl = floored_blocks(w, v, floor, 2.0, np.empty_like(blocks))
    inv = floored_inverse_blocks(w, v, floor, 2.0, np.empty_like(blocks))
    for f, i in zip(fl, inv):
        np.testing.assert_allclose(f @ i, np.eye(width), atol=1e-9)
    np.testing.assert_allclose(fl[1], 2.0 * floor * np.eye(width), rtol=1e-12)


def _strained_detached(seed=1, eps=-0.05, dim=3):
    atoms = (_detached(seed) if dim == 3 else
             fiber_network(z=3.2, phi0=0.4, L=12, dim=2, seed=seed, attached=False))
    path = QuasistaticPath(atoms)
    path.strain(eps)
    path.relax(1e-6, 10**5)
    return path


@pytest.mark.parametrize("dim", [2, 3])
def test_clustered_block_matrix_is_its_definition(dim):
    """The block stage's matrix at a detached composite with contacts, recovered from its
    LU: the floored diagonal blocks of the single groups; on each cluster its groups'
    diagonal blocks, every contact's k n nᵀ (on both groups if not yet touching, −k n nᵀ
    between them) and one shift s I; nothing else (no coupling of two clusters)."""
    path = _strained_detached(dim=dim, eps=-0.05 if dim == 3 else -0.1)
    opt = path.optimizer(precon="block", precon_reach=3e-4, precon_dtype="float64")
    obj = opt._obj
    q = obj.x0()
    lu = opt.clustered_blocks(q)
    assert lu is not None
    m = np.linalg.inv(lu.solve(np.eye(q.size)))
    group = obj.dof_groups(q.size)
    c = obj.contact_rows(q, 3e-4)
    label = contact_clusters(int(group.max()) + 1, c["a"], c["b"])
    size = np.bincount(label)
    cluster = np.where(size[label] > 1, label, -1)[group]
    assert (cluster >= 0).sum() > 0 and (cluster < 0).sum() > 0
    want = np.zeros_like(m)
    parts, evals, typical = opt._diagonal_parts(q)
    for (dofs, blk), (w, v) in zip(parts, evals):
        floored = floored_blocks(w, v, opt.precon_floor, typical, np.empty_like(blk))
        for idx, raw, fl in zip(dofs, blk, floored):
            want[np.ix_(idx, idx)] += raw if cluster[idx[0]] >= 0 else fl
    for a, b, gap, k, d in zip(c["a"], c["b"], c["gap"], c["k"], c["d"]):
        n = d / np.linalg.norm(d)
        knn = k * np.outer(n, n)
        ia, ib = np.flatnonzero(group == a)[:dim], np.flatnonzero(group == b)[:dim]
        if gap >= 0:
            want[np.ix_(ia, ia)] += knn
            want[np.ix_(ib, ib)] += knn
        want[np.ix_(ia, ib)] -= knn
        want[np.ix_(ib, ia)] -= knn
    shift = (m - want)[cluster >= 0, cluster >= 0]
    assert shift.min() > 0 and np.ptp(shift) < 1e-9 * shift.max()
    want[cluster >= 0, cluster >= 0] += shift[0]
    np.testing.assert_allclose(m, want, atol=1e-9 * np.abs(want).max())
    assert np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0


def test_clustered_blocks_without_contacts_is_the_plain_block_stage():
    """No inclusion, no contact: reach changes nothing, iteration for iteration."""
    runs = []
    for reach in (0.0, 3e-4):
        atoms = fiber_network(z=4.0, phi0=0.0, L=6, dim=3, seed=2)
        path = QuasistaticPath(atoms, contact_reach=reach)
        path.strain(-0.03)
        runs.append(path.relax(1e-10, 10**5))
    assert runs[0].converged and runs[1].converged
    assert (runs[0].nit, runs[0].nfev, runs[0].block_nit) == (runs[1].nit, runs[1].nfev,
                                                             runs[1].block_nit)
    assert runs[0].energy == runs[1].energy


@pytest.mark.parametrize("seed", [1, 2])
def test_reach_returns_to_the_minimum_it_is_moved_from(seed):
    """A detached composite relaxed to fmax 1e-10, its nodes moved by 1e-4: with and without
    anticipated contacts the relaxation returns to the same minimum (the preconditioner
    changes the path, not the energy landscape)."""
    path = _strained_detached(seed)
    e0 = path.relax(1e-10, 10**6).energy
    # Two states within fmax of one minimum differ in energy by at most ~ n fmax² / λ_min,
    # λ_min the softest mode but the zero ones (translations, the spheres' rotations):
    # ~1e-12 here, while the nearest other minima found differ by ~4e-3 relative.
    obj = path.optimizer()._obj
    w = np.linalg.eigvalsh(obj.hessian(obj.x0(), psd=False).toarray())
    assert w.min() > -1e-12 * w.max()  # a minimum
    bound = 2 * obj.x0().size * 1e-20 / w[w > 1e-12 * w.max()].min()
    rng = np.random.default_rng(seed)
    jiggled = path.save()
    positions = jiggled[0] + 1e-4 * rng.standard_normal(jiggled[0].shape)
    for reach in (0.0, 3e-4):
        twin = path.copy()
        twin.contact_reach = reach
        twin.restore((positions,) + tuple(jiggled[1:]))
        res = twin.relax(1e-10, 10**6)
        assert res.converged and res.fmax <= 1e-10
        assert abs(res.energy - e0) <= bound < 1e-3 * e0


def test_reach_relaxes_detached_inclusions_in_fewer_evaluations():
    """The reason for the option, on the smallest case that shows it (3D L = 6, φ0 = 0.4,
    detached, ε = −0.05 from the affine state): fewer evaluations to fmax 1e-10. Counts,
    not times (benchmarks/detached_relax.py has the L = 10 and 15 numbers)."""
    counts = {}
    for reach in (0.0, 3e-4):
        path = QuasistaticPath(_detached(1), contact_reach=reach)
        path.strain(-0.05)
        res = path.relax(1e-10, 10**6)
        assert res.converged
        counts[reach] = res.nfev
    assert counts[3e-4] < counts[0.0]


@pytest.mark.parametrize("value", [-1e-3, float("nan"), float("inf"), "0.1", True])
def test_bad_reach_is_named(value):
    with pytest.raises(ValueError, match="precon_reach"):
        LBFGS(_detached(), precon="block", precon_reach=value)
    with pytest.raises(ValueError, match="contact_reach"):
        QuasistaticPath(_detached(), contact_reach=value)


def test_calculator_contacts_names_a_bad_reach():
    atoms, x, cell = _compressed_packing(0)
    with pytest.raises(ValueError, match="reach"):
        atoms.calc.contacts(x, cell, -0.1)


def test_contact_reach_is_a_path_option_and_a_rheology_relax_option():
    path = QuasistaticPath(_detached(), contact_reach=3e-4)
    assert path.options["contact_reach"] == 3e-4
    assert path.copy().contact_reach == 3e-4
    rh = Rheology(_detached(), branch="compression", d_eps=0.02, eps_min=-0.02,
                  relax=dict(contact_reach=3e-4))
    assert rh.path.contact_reach == 3e-4


def test_reach_without_a_preconditioner_is_refused():
    """A reach that nothing would use is an error, not a silent no-op."""
    with pytest.raises(ValueError, match="precon_reach"):
        LBFGS(_detached(), precon_reach=3e-4)
    atoms, _, _ = _compressed_packing(0)  # the rope model: plain L-BFGS
    with pytest.raises(ValueError, match="contact_reach"):
        QuasistaticPath(atoms, contact_reach=3e-4)
    assert QuasistaticPath(atoms, strategy="preconditioned", contact_reach=3e-4).contact_reach
