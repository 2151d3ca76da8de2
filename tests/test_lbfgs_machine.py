"""The one L-BFGS algorithm (asestiff.kernels.lbfgs.lbfgs_advance) and its two drivers.

The compiled loop (kernels.relax.lbfgs_iterations) and the Python driver (LBFGS.irun)
are the same state machine with their evaluations made in different places: driven by
hand from Python with the compiled evaluation, the machine must reproduce the compiled
loop bit for bit; on quadratics it must reach the minimiser; its memory keeps only pairs
of positive curvature.
"""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from asestiff import RopeCalculator, apply_strain
from asestiff.kernels import lbfgs as kl
from asestiff.kernels.relax import energy_gradient, identity_map, lbfgs_iterations
from asestiff.optimize import LBFGS, LBFGSMemory
from asestiff.structures import delaunay_ropes, random_packing


def _rope_sample(dim=2, n=60, seed=5):
    atoms = random_packing(dim, n, 0.6, seed)
    ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, dim)
    atoms.calc = RopeCalculator(atoms.arrays["radii"], ropes, rest, shifts, mu=1e-2)
    apply_strain(atoms, 0.1, 0.0)
    return atoms


@pytest.mark.parametrize("dim", [2, 3])
def test_the_machine_driven_from_python_is_the_compiled_loop_bit_for_bit(dim):
    """Reverse communication loses nothing: the same iterates, energies, counts."""
    atoms = _rope_sample(dim)
    calc = atoms.calc
    x0 = np.ascontiguousarray(atoms.positions[:, :dim]).ravel().copy()
    terms = calc.verlet.ensure(x0.reshape(-1, dim), atoms.cell.array)
    g0 = np.empty_like(x0)
    e0 = energy_gradient(x0, dim, *terms, g0)
    half_skin = 0.5 * calc.verlet.skin
    geometry = kl.geometry(dim, x0.size, 1.0, calc.verlet.x_ref, half_skin)
    limits = kl.settings(1e-10, maxstep=0.002, max_iter=400)
    h0, refresh = kl.no_preconditioner(), kl.refresh()

    # the compiled loop, one call (it stops at REBUILD, MAX_ITER or CONVERGED)
    x, g = x0.copy(), g0.copy()
    memory_c = LBFGSMemory(8).start(x0.size)
    out_c, counters_c = np.zeros(2), np.zeros(3, np.int64)
    status_c = lbfgs_iterations(x, g, e0, x.copy(), (identity_map(dim), *terms), memory_c,
                                geometry, limits, h0, refresh, out_c, counters_c)

    # the machine, driven by hand with the same compiled evaluation
    wi, wr, xs, gs = kl.new_workspace(x0, g0, e0)
    state = (wi, wr, xs, gs, xs, np.empty(x0.size), np.empty(8, np.int64))
    memory_p = LBFGSMemory(8).start(x0.size)
    out_p, counters_p = np.zeros(2), np.zeros(3, np.int64)
    while True:
        status = kl.lbfgs_advance(state, memory_p, geometry, limits, h0, refresh, out_p,
                                  counters_p)
        if status != kl.EVALUATE:
            break
        t = wi[kl.TRIAL]
        wr[kl.F_TRIAL] = energy_gradient(xs[t], dim, *terms, gs[t])
    assert status == status_c and counters_c[0] > 5
    np.testing.assert_array_equal(counters_p, counters_c)
    np.testing.assert_array_equal(xs[wi[kl.CUR]], x)
    np.testing.assert_array_equal(gs[wi[kl.CUR]], g)
    np.testing.assert_array_equal(out_p, out_c)
    for mine, theirs in zip(memory_p, memory_c):
        np.testing.assert_array_equal(mine, theirs)


def _drive(fun, x0, m=8, maxstep=10.0, fmax=1e-10, max_iter=10_000, h0=None):
    """Minimise fun(x) -> (f, g) with the machine; returns (status, x, counters)."""
    f0, g0 = fun(x0)
    wi, wr, xs, gs = kl.new_workspace(x0, g0, f0)
    state = (wi, wr, xs, gs, xs, np.empty(x0.size), np.empty(m, np.int64))
    memory = LBFGSMemory(m).start(x0.size)
    out, counters = np.zeros(2), np.zeros(3, np.int64)
    h0 = kl.no_preconditioner() if h0 is None else h0
    geometry = kl.geometry(1, x0.size)
    limits = kl.settings(fmax, maxstep=maxstep, max_iter=max_iter)
    while True:
        status = kl.lbfgs_advance(state, memory, geometry, limits, h0, kl.refresh(), out,
                                  counters)
        if status != kl.EVALUATE:
            return status, xs[wi[kl.CUR]].copy(), counters
        t = wi[kl.TRIAL]
        wr[kl.F_TRIAL], gs[t] = fun(xs[t])


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 12), seed=st.integers(0, 2**31 - 1), log_cond=st.floats(0, 4))
def test_the_machine_minimises_convex_quadratics(n, seed, log_cond):
    """f = ½ xᵀ A x − bᵀ x with A SPD of condition number up to 1e4: to x* = A⁻¹ b."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    lam = np.logspace(0, log_cond, n)
    a = (q * lam) @ q.T
    b = rng.standard_normal(n)
    star = np.linalg.solve(a, b)
    status, x, counters = _drive(lambda x: (0.5 * x @ a @ x - b @ x, a @ x - b), np.zeros(n))
    assert status == kl.CONVERGED
    assert np.max(np.abs(a @ x - b)) <= 1e-10
    np.testing.assert_allclose(x, star, atol=1e-10 / lam[0] * 10 + 1e-12)
    assert counters[1] >= counters[0] >= 1  # every iteration costs at least one evaluation


def test_the_machine_with_the_exact_inverse_hessian_takes_one_step():
    """H0 = A⁻¹ (as a CSR matrix): the first direction is Newton's, α = 1 is accepted."""
    rng = np.random.default_rng(0)
    n = 6
    m = rng.standard_normal((n, n))
    a = m @ m.T + n * np.eye(n)
    b = rng.standard_normal(n)
    inv = np.linalg.inv(a)
    indptr = np.arange(0, n * n + 1, n)
    indices = np.tile(np.arange(n), n)
    h0 = kl.csr_preconditioner(indptr, indices, inv.ravel())
    status, x, counters = _drive(lambda x: (0.5 * x @ a @ x - b @ x, a @ x - b), np.zeros(n),
                                 fmax=1e-9, h0=h0)
    assert status == kl.CONVERGED and counters[0] == 1 and counters[1] == 1
    np.testing.assert_allclose(x, np.linalg.solve(a, b), atol=1e-12)


def test_the_machine_reaches_the_rosenbrock_minimum():
    def rosen(x):
        f = 100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2
        g = np.array([-400 * x[0] * (x[1] - x[0] ** 2) - 2 * (1 - x[0]), 200 * (x[1] - x[0] ** 2)])
        return f, g

    status, x, counters = _drive(rosen, np.array([-1.2, 1.0]), maxstep=0.5, fmax=1e-9)
    assert status == kl.CONVERGED
    np.testing.assert_allclose(x, [1.0, 1.0], atol=1e-8)
    assert counters[0] < 200


def test_a_non_finite_energy_is_reported_not_hidden():
    """f = +inf past x = 1: the machine backtracks from there; an energy that is NaN
    everywhere but the start ends as NONFINITE."""
    status, x, _ = _drive(lambda x: (np.inf, x) if x[0] > 1 else (0.5 * (x[0] - 3) ** 2,
                                                                    x - 3.0),
                          np.array([0.0]), fmax=1e-12, max_iter=200)
    assert 0 < x[0] <= 1  # every accepted point has a finite energy
    status, _, _ = _drive(lambda x: (0.0, -np.ones(1)) if x[0] == 0 else (np.nan, x),
                          np.array([0.0]))
    assert status == kl.NONFINITE


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 8), sign=st.sampled_from([1.0, -1.0]))
def test_the_memory_keeps_only_pairs_of_positive_curvature(seed, n, sign):
    rng = np.random.default_rng(seed)
    s = rng.standard_normal(n)
    y = sign * (s + 0.1 * rng.standard_normal(n))
    mem = LBFGSMemory(3)
    stored = mem.update(s, y)
    assert stored == bool(s @ y > 1e-14 * np.linalg.norm(s) * np.linalg.norm(y))
    assert len(mem) == int(stored)


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 8))
def test_one_pair_direction_is_the_bfgs_update_of_the_scaled_identity(seed, n):
    """With one pair, H = (I − ρ s yᵀ) H0 (I − ρ y sᵀ) + ρ s sᵀ, H0 = (s·y / y·y) I."""
    rng = np.random.default_rng(seed)
    s = rng.standard_normal(n)
    y = s + 0.3 * rng.standard_normal(n)
    if s @ y <= 1e-3:
        y = s.copy()
    g = rng.standard_normal(n)
    mem = LBFGSMemory(2)
    assert mem.update(s, y)
    rho = 1.0 / (s @ y)
    v = np.eye(n) - rho * np.outer(y, s)
    h = (s @ y) / (y @ y) * v.T @ v + rho * np.outer(s, s)
    p = mem.direction(g)
    if g @ h @ g > 1e-8 * np.linalg.norm(g) ** 2:
        np.testing.assert_allclose(p, -h @ g, rtol=1e-10, atol=1e-12 * np.linalg.norm(g))


def test_irun_on_asestiff_atoms_is_the_compiled_algorithm():
    """The Python driver (calculator evaluations, its own lists) and the compiled one
    reach one minimum in about the same iterations, and irun yields once per step."""
    atoms = _rope_sample(2)
    fast, slow = atoms.copy(), atoms.copy()
    fast.calc, slow.calc = atoms.calc.copy(), atoms.calc.copy()
    opt = LBFGS(fast)
    assert opt.run(fmax=1e-10, steps=5000)
    gen = LBFGS(slow)
    flags = list(gen.irun(fmax=1e-10, steps=5000))
    assert flags[-1] and not any(flags[:-1])
    assert len(flags) == gen.result.nit + 1  # the start, then one per iteration
    assert gen.result.energy == pytest.approx(opt.result.energy, rel=1e-12)
    assert abs(gen.result.nit - opt.result.nit) <= max(5, 0.2 * opt.result.nit)
    # the atoms carry the results of the final point
    np.testing.assert_allclose(slow.get_forces(), slow.calc.get_forces(slow), atol=0)
    assert np.sqrt((slow.get_forces() ** 2).sum(axis=1)).max() <= 1e-10
