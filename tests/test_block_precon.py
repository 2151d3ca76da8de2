"""The compiled block-Jacobi stage: its blocks, its inverse, and what it must not change."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings, strategies as st

import asestiff.protocols.quasistatic as quasistatic
from asestiff import LBFGS, QuasistaticPath, Rheology, fiber_network
from asestiff.structures import rope_packing
from asestiff.rigid import rigid_jacobian


def _network(dim, phi0=0.3, seed=1):
    return (fiber_network(z=4.0, phi0=phi0, L=6, dim=3, seed=seed) if dim == 3
            else fiber_network(z=3.2, phi0=phi0, L=12, dim=2, seed=seed))


def _diagonal_blocks_of(h, width):
    n = h.shape[0] // width
    dense = h.toarray()
    return np.stack([dense[width * k: width * (k + 1), width * k: width * (k + 1)]
                     for k in range(n)])


@settings(max_examples=12, deadline=None)
@given(dim=st.sampled_from([2, 3]), psd=st.booleans(), seed=st.integers(0, 10**6),
       amplitude=st.floats(0.0, 0.05))
def test_hessian_blocks_are_the_hessians_diagonal_blocks(dim, psd, seed, amplitude):
    """Bonds, bends and contacts (a network with inclusions, its positions jiggled so that
    contacts overlap and bends leave their rest angle): the compiled blocks are exactly
    the (n, n) blocks of the assembled Hessian, with either ``psd`` rule."""
    atoms = _network(dim, seed=1)
    calc = atoms.calc
    rng = np.random.default_rng(seed)
    x = np.ascontiguousarray(atoms.positions[:, :dim]
                             + amplitude * rng.standard_normal((len(atoms), dim)))
    cell = atoms.cell.array
    blocks = calc.hessian_blocks(x, cell, psd=psd)
    want = _diagonal_blocks_of(calc.hessian(x, cell, psd=psd), dim)
    assert blocks.shape == (len(atoms), dim, dim)
    np.testing.assert_allclose(blocks, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_hessian_blocks_of_ropes_and_repulsion():
    """The rope model's terms (one-sided ropes, repulsion) follow the same rule."""
    atoms = rope_packing(3, 60, 0.6, seed=2)
    from asestiff.cell import apply_strain
    apply_strain(atoms, -0.2)
    x, cell = np.ascontiguousarray(atoms.positions), atoms.cell.array
    blocks = atoms.calc.hessian_blocks(x, cell)
    want = _diagonal_blocks_of(atoms.calc.hessian(x, cell, psd=True), 3)
    assert np.abs(want).max() > 0
    np.testing.assert_allclose(blocks, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


@pytest.mark.parametrize("dim", [2, 3])
def test_rigid_blocks_are_the_jacobian_transform_of_the_atom_blocks(dim):
    """Free nodes, body translations and rotations: each block is the diagonal block of
    Jᵀ D J, with D the atoms' block-diagonal Hessian and J the rigid map's Jacobian."""
    atoms = _network(dim)
    path = QuasistaticPath(atoms)
    path.strain(-0.03)
    opt = path.optimizer(precon="block")
    obj = opt._obj
    q = obj.x0()
    parts = obj.diagonal_blocks(q)
    xa = np.ascontiguousarray(atoms.positions[:, :dim])
    atom = atoms.calc.hessian_blocks(xa, atoms.cell.array)
    n = len(atoms)
    d = sp.block_diag(list(atom), format="csr")
    free, centres, anchors, body = (path.rigid.free_indices, path.rigid.centres,
                                    path.rigid.anchors, path.rigid.anchor_body)
    lever = xa[anchors] - xa[centres[body]]
    jac = rigid_jacobian(dim, n, free, centres, anchors, body, lever)
    full = (jac.T @ d @ jac).toarray()
    seen = np.zeros(q.size, bool)
    for dofs, blocks in parts:
        for idx, b in zip(dofs, blocks):
            np.testing.assert_allclose(b, full[np.ix_(idx, idx)], rtol=1e-10,
                                       atol=1e-12 * np.abs(full).max())
            seen[idx] = True
    assert seen.all()  # every dof has its block


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10**6), floor=st.floats(1e-3, 1.0))
def test_block_inverse_is_the_floored_inverse(seed, floor):
    """The CSR preconditioner is block diagonal, symmetric, positive definite, and on each
    block the inverse with eigenvalues raised to ``floor`` × the block's largest."""
    rng = np.random.default_rng(seed)
    k, w = 7, 3
    a = rng.standard_normal((k, w, w))
    blocks = np.einsum("kij,klj->kil", a, a)
    blocks[0] = np.outer(a[0, 0], a[0, 0])  # rank one: a node held by one bond
    blocks[1] = 0.0  # no stiffness at all

    class Objective:
        def diagonal_blocks(self, x, psd=True):
            return [(np.arange(k * w).reshape(k, w), blocks)]

    opt = LBFGS(_network(3), precon="block", precon_floor=floor)
    opt._obj = Objective()
    indptr, indices, data = opt.block_inverse(np.zeros(k * w))
    m = sp.csr_matrix((data, indices, indptr), shape=(k * w, k * w)).toarray()
    np.testing.assert_allclose(m, m.T, atol=1e-12 * np.abs(m).max())
    assert np.linalg.eigvalsh(m).min() > 0
    tops = [np.linalg.eigvalsh(b).max() for b in blocks]
    typical = np.median([t for t in tops if t > 0])
    for j, b in enumerate(blocks):
        lam, vec = np.linalg.eigh(b)
        top = tops[j] if tops[j] > 0 else typical
        want = (vec / np.maximum(np.abs(lam), floor * top)) @ vec.T
        np.testing.assert_allclose(m[w * j: w * j + w, w * j: w * j + w], want, rtol=1e-10,
                                   atol=1e-12 * np.abs(want).max())
    assert np.count_nonzero(m) <= k * w * w  # nothing off the blocks


@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_and_python_block_stages_agree(dim):
    """The compiled loop with the block-Jacobi H0 is the Python loop's algorithm: the
    same minimum, to the tolerance's bound, from one strained composite."""
    atoms = _network(dim)
    path = QuasistaticPath(atoms)
    path.strain(-0.02)
    path.optimizer().run(fmax=1e-4, steps=20000)
    state = path.save()
    twin = path.copy()
    twin.restore(state)
    fast = path.optimizer(precon="block", memory=20)
    slow = twin.optimizer(precon="block", memory=20)
    slow._python_loop = True  # the Python loop, for the comparison
    assert fast._compiled_path_ok() and not slow._compiled_path_ok()
    assert fast.run(fmax=1e-10, steps=50000) and slow.run(fmax=1e-10, steps=50000)
    rf, rs = fast.result, slow.result
    assert rf.n_factorizations == 0 and rf.nit > 0 and rs.nit > 0  # no factorisation
    # Both within fmax = 1e-10 of the same minimum: the energies agree far below the
    # round-off of one step's energy change (1e-10 relative is the round-off test).
    assert rf.energy == pytest.approx(rs.energy, rel=1e-12)
    # Up to a rigid translation of the whole network, which costs no energy (measured in
    # 2D: 2.7e-4 along y, every particle alike).
    shift = path.atoms.positions - twin.atoms.positions
    assert np.abs(shift - shift.mean(axis=0)).max() < 1e-6


@pytest.mark.parametrize("dim", [2, 3])
def test_block_and_exact_stages_reach_the_same_minimum(dim):
    """From one strained state, QuasistaticPath(precon='block') relaxes to fmax 1e-10 at
    the minimum that the exact-Hessian stage reaches, mostly in the compiled stage."""
    atoms = _network(dim, phi0=0.4)
    path = QuasistaticPath(atoms)
    path.strain(-0.03)
    state = path.save()
    results = {}
    for precon in ("exact", "block"):
        a = path.atoms.copy()
        a.calc = path.atoms.calc.copy()
        p = QuasistaticPath(a, precon=precon)
        p.restore(state)
        results[precon] = res = p.relax(1e-10, 10**6)
        assert res.converged and res.fmax <= 1e-10
    block, exact = results["block"], results["exact"]
    assert block.energy == pytest.approx(exact.energy, rel=1e-10)
    assert block.block_nit > 0 and exact.block_nit == 0
    assert block.precon_nit < exact.precon_nit  # the exact stage only finishes the tail


def test_exact_stage_takes_over_when_the_block_stage_runs_out(monkeypatch):
    """A block stage that ends early (its budget spent) is not a failed relaxation: the
    exact-Hessian stage continues from its state and converges."""
    monkeypatch.setattr(quasistatic, "_BLOCK_STEPS", 5)
    path = QuasistaticPath(_network(3), precon="block")
    path.strain(-0.03)
    res = path.relax(1e-10, 10**6)
    assert res.converged and res.fmax <= 1e-10
    assert res.block_nit == 5 and res.precon_nit > 0


@pytest.mark.parametrize("kwargs, name", [
    (dict(precon_floor=0.0), "precon_floor"), (dict(precon_floor=2.0), "precon_floor"),
    (dict(precon_floor=float("nan")), "precon_floor"),
    (dict(precon="block", precon_max_age=0), "precon_max_age"),
])
def test_bad_block_options_are_named(kwargs, name):
    with pytest.raises(ValueError, match=name):
        LBFGS(_network(3), **kwargs)


def test_quasistatic_path_names_a_bad_precon():
    with pytest.raises(ValueError, match="precon"):
        QuasistaticPath(_network(3), precon="jacobi")


def test_rheology_takes_the_block_stage_as_a_relax_option():
    rh = Rheology(_network(3), branch="compression", d_eps=0.02, eps_min=-0.02,
                  relax=dict(precon="block"))
    assert rh.path.precon == "block"
    assert rh.relax == dict(precon="block")


def test_the_compiled_block_stage_refreshes_every_precon_max_age_iterations():
    """The kernel returns REFRESH after every ``precon_max_age`` iterations and the driver
    rebuilds the blocks there (once at the start, then at iterations age, 2 age, ...)."""
    path = QuasistaticPath(_network(3))
    path.strain(-0.03)
    opt = path.optimizer(precon="block", memory=20, precon_max_age=7)
    assert opt._compiled_path_ok()
    calls = []
    build = opt.block_inverse
    opt.block_inverse = lambda x: calls.append(x.copy()) or build(x)
    assert opt.run(fmax=1e-8, steps=10**5)
    nit = opt.result.nit
    assert nit > 30
    assert len(calls) == 1 + (nit - 1) // 7
    assert not np.array_equal(calls[0], calls[-1])  # rebuilt at the moving state


@settings(max_examples=60, deadline=None)
@given(width=st.integers(1, 4), seed=st.integers(0, 10**6),
       kind=st.sampled_from(["random", "degenerate", "rank one", "zero", "diagonal"]))
def test_jacobi_eigh_matches_lapack(width, seed, kind):
    """The compiled cyclic-Jacobi eigen-solver of the blocks, against LAPACK's: the same
    spectrum, orthonormal vectors, and V diag(λ) Vᵀ = A (degenerate and singular too)."""
    from asestiff.kernels.blocks import block_eigh

    rng = np.random.default_rng(seed)
    a = rng.standard_normal((5, width, width))
    if kind == "random":
        a = a + np.swapaxes(a, 1, 2)
    elif kind == "degenerate":
        q, _ = np.linalg.qr(a)
        a = np.einsum("kij,j,klj->kil", q, np.full(width, 2.5), q)
    elif kind == "rank one":
        a = np.einsum("ki,kj->kij", a[:, 0], a[:, 0])
    elif kind == "zero":
        a = np.zeros_like(a)
    else:
        a = np.stack([np.diag(rng.standard_normal(width)) for _ in range(5)])
    a = np.ascontiguousarray(a)
    w, v = block_eigh(a.copy())
    scale = max(np.abs(a).max(), 1e-300)
    np.testing.assert_allclose(np.sort(w, axis=1), np.linalg.eigvalsh(a), atol=1e-13 * scale)
    eye = np.broadcast_to(np.eye(width), v.shape)
    np.testing.assert_allclose(np.einsum("kji,kjl->kil", v, v), eye, atol=1e-13)
    np.testing.assert_allclose(np.einsum("kij,kj,klj->kil", v, w, v), a, atol=1e-13 * scale)


def test_finite_difference_modulus_relaxes_as_its_path_does(monkeypatch):
    """ShearModulus on a path builds its ±dγ paths with the path's options, the block
    stage included (QuasistaticPath.options), and copy() keeps them too."""
    from asestiff import ShearModulus

    path = QuasistaticPath(_network(3), precon="block", warmup_fmax=3e-5, precon_max_age=40)
    assert path.copy().options == path.options
    made = []
    original = QuasistaticPath.__init__

    def spy(self, atoms, reference_cell=None, **kwargs):
        made.append(kwargs)
        original(self, atoms, reference_cell, **kwargs)

    monkeypatch.setattr(QuasistaticPath, "__init__", spy)
    shear = ShearModulus(path, method="finite-difference", dgamma=1e-3, fmax=1e-8)
    shear.run()
    assert made and all(k == path.options for k in made)
    assert shear.converged
