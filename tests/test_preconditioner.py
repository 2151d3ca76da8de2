"""The preconditioned stage's factorisation: orderings, precision, and what they must not change."""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings, strategies as st

import asestiff.optimize as optimize
from asestiff import LBFGS, QuasistaticPath, Rheology, fiber_network
from asestiff.optimize import _FactorSolve, _nested_dissection


def _strained(dim, phi0=0.3):
    atoms = (fiber_network(z=4.0, phi0=phi0, L=6, dim=3, seed=1) if dim == 3
             else fiber_network(z=3.2, phi0=phi0, L=12, dim=2, seed=1))
    path = QuasistaticPath(atoms)
    path.strain(-0.02)
    return atoms, path


@settings(max_examples=25, deadline=None)
@given(n_groups=st.integers(2, 40), width=st.integers(1, 3), seed=st.integers(0, 10**6))
def test_nested_dissection_is_a_permutation_keeping_groups_together(n_groups, width, seed):
    rng = np.random.default_rng(seed)
    n = n_groups * width
    a = sp.random(n, n, density=min(1.0, 4.0 / n), random_state=rng.integers(2**31))
    h = (a + a.T + sp.identity(n)).tocsr()
    groups = np.arange(n) // width
    order = _nested_dissection(h, groups)
    assert sorted(order) == list(range(n))
    # each group's dofs consecutive and in their order
    g = groups[order].reshape(n_groups, width)
    assert np.all(g == g[:, :1])
    np.testing.assert_array_equal(order.reshape(n_groups, width),
                                  g[:, :1] * width + np.arange(width))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_ordered_single_and_double_precision_solves_invert_the_matrix(dtype):
    import scipy.sparse.linalg as spla

    rng = np.random.default_rng(3)
    n = 90
    a = sp.random(n, n, density=0.05, random_state=4)
    h = (a @ a.T + sp.identity(n)).tocsr()
    order = _nested_dissection(h, np.arange(n) // 3)
    lu = spla.splu(h[order][:, order].tocsc().astype(dtype), permc_spec="NATURAL",
                   diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    b = rng.standard_normal(n)
    x = _FactorSolve(lu, np.dtype(dtype), order).solve(b)
    assert x.dtype == np.float64
    tol = 1e-12 if dtype == np.float64 else 1e-5
    assert np.linalg.norm(h @ x - b) <= tol * np.linalg.norm(b)


@pytest.mark.parametrize("dim", [2, 3])
def test_orderings_and_precisions_reach_the_same_minimum(dim):
    """METIS or minimum degree, single or double precision: one preconditioner to
    round-off, so from one strained state the same relaxed energy (the same minimum)."""
    atoms, path = _strained(dim)
    state = path.save()
    energies = {}
    for order in ("mmd", "metis"):
        for dtype in ("float64", "float32"):
            a = atoms.copy()
            a.calc = atoms.calc.copy()
            p = QuasistaticPath(a, precon_order=order, precon_dtype=dtype)
            p.restore(state)
            res = p.relax(1e-10, 100_000)
            assert res.converged, (order, dtype, res.message)
            assert res.n_factorizations >= 1 and res.precon_nit >= 1
            energies[order, dtype] = res.energy
    values = np.array(list(energies.values()))
    np.testing.assert_allclose(values, values[0], rtol=1e-9)


def test_auto_order_falls_back_to_minimum_degree_without_pymetis(monkeypatch):
    atoms, path = _strained(3)

    def missing():
        raise ImportError("no pymetis")

    monkeypatch.setattr(optimize.factor, "_import_pymetis", missing)
    assert path.optimizer(precon="exact", precon_order="auto").precon_order == "mmd"
    with pytest.raises(ImportError):
        path.optimizer(precon="exact", precon_order="metis")
    monkeypatch.undo()
    pytest.importorskip("pymetis")
    assert path.optimizer(precon="exact", precon_order="auto").precon_order == "metis"


@pytest.mark.parametrize("kwargs, name", [(dict(precon_dtype="float16"), "precon_dtype"),
                                          (dict(precon_order="amd"), "precon_order")])
def test_bad_preconditioner_options_are_named(kwargs, name):
    atoms, path = _strained(2)
    with pytest.raises(ValueError, match=name):
        LBFGS(atoms, precon="exact", **kwargs)
    with pytest.raises(ValueError, match=name):
        QuasistaticPath(atoms, **kwargs)


def test_rheology_passes_relax_options_and_refuses_unknown_ones():
    atoms = fiber_network(z=3.2, phi0=0.3, L=12, dim=2, seed=1)
    rheo = Rheology(atoms, relax=dict(precon_order="mmd", precon_dtype="float64",
                                      warmup_fmax=3e-5))
    assert (rheo.path.precon_order, rheo.path.precon_dtype, rheo.path.warmup_fmax) == \
        ("mmd", "float64", 3e-5)
    with pytest.raises(ValueError, match="relax"):
        Rheology(atoms, relax=dict(precon_shift=1.0))
    with pytest.raises(ValueError, match="relax"):
        Rheology(atoms, relax=["warmup_fmax"])


# -- the factorised preconditioner on the compiled loop (one algorithm, issue 28 item 2) --

@settings(max_examples=20, deadline=None)
@given(n=st.integers(3, 60), seed=st.integers(0, 10**6),
       dtype=st.sampled_from([np.float64, np.float32]), metis=st.booleans())
def test_the_compiled_lu_solve_is_superlus(n, seed, dtype, metis):
    """lu_solve with the arrays of lu_arrays gives SuperLU's solve (with the dof order
    folded in), to the factor's precision."""
    import scipy.sparse.linalg as spla

    from asestiff.kernels.relax import apply_h0, lu_preconditioner
    from asestiff.optimize.factor import lu_arrays

    rng = np.random.default_rng(seed)
    a = sp.random(n, n, density=min(1.0, 3.0 / n), random_state=rng.integers(2**31))
    h = (a @ a.T + sp.identity(n)).tocsr()
    order = rng.permutation(n) if metis else None
    hp = h if order is None else h[order][:, order]
    lu = spla.splu(hp.tocsc().astype(dtype), permc_spec="NATURAL" if metis else "MMD_AT_PLUS_A",
                   diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    b = rng.standard_normal(n)
    expected = _FactorSolve(lu, np.dtype(dtype), order).solve(b)
    got = apply_h0(lu_preconditioner(lu_arrays(lu, order)), b, np.empty(n))
    tol = 1e-12 if dtype == np.float64 else 1e-5
    assert np.linalg.norm(got - expected) <= tol * np.linalg.norm(expected)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_exact_stage_runs_compiled_like_the_python_loop(dim):
    """precon='exact' on a composite's rigid bodies: the compiled loop (the one L-BFGS) and
    the Python loop reach one minimum with about the same iterations and the same
    factorisation schedule (every precon_max_age iterations)."""
    from asestiff import RigidBodyFilter

    atoms, path = _strained(dim)
    path.relax(1e-4, 20_000)  # the warm-up's state, as in QuasistaticPath
    results = []
    for python in (False, True):
        a = atoms.copy()
        a.calc = atoms.calc.copy()
        opt = LBFGS(RigidBodyFilter(a), precon="exact", memory=10, precon_shift=1e-4,
                    precon_max_age=20)
        opt._python_loop = python
        assert opt.run(fmax=1e-10, steps=20_000), opt.result.message
        results.append(opt.result)
    compiled, python = results
    assert compiled.energy == pytest.approx(python.energy, rel=1e-10)
    assert abs(compiled.nit - python.nit) <= max(5, 0.2 * python.nit)
    for res in results:
        assert res.n_factorizations >= -(-res.nit // 20)  # one at the start, one per 20


def test_the_hessian_precon_with_changing_contacts_runs_compiled_like_the_python_loop():
    """precon='hessian' on plain atoms (a rope sample): the factor is also renewed when the
    set of contacts and taut ropes changes (looked at every precon_refresh iterations
    on the compiled loop, every iteration on the Python loop): one minimum either way."""
    from asestiff import RopeCalculator, apply_strain
    from asestiff.structures import delaunay_ropes, random_packing

    # Random centres (overlapping) stretched by 10 %: contacts open and ropes turn taut
    # on the way, to one minimum (compressed, such starts reach several: 0.8, −0.3).
    atoms = random_packing(2, 60, 0.6, 5)
    ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, 2)
    atoms.calc = RopeCalculator(atoms.arrays["radii"], ropes, rest, shifts, mu=1e-2)
    apply_strain(atoms, 0.1, 0.0)
    results = []
    for python in (False, True):
        a = atoms.copy()
        a.calc = atoms.calc.copy()
        opt = LBFGS(a, precon="hessian", precon_refresh=5)
        opt._python_loop = python
        assert opt.run(fmax=1e-10, steps=20_000), opt.result.message
        results.append(opt.result)
    compiled, python = results
    assert compiled.energy == pytest.approx(python.energy, rel=1e-12)
    assert abs(compiled.nit - python.nit) <= max(5, 0.2 * python.nit)
    # renewed as the active set changes, not only at the start
    assert compiled.n_factorizations >= 5 and python.n_factorizations >= 5
