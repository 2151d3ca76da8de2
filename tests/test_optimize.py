"""asestiff.LBFGS: convergence on packings and rope networks, reporting, the
generic ASE path (constraints, filters), observers and trajectories."""

import numpy as np
import pytest
from ase.constraints import FixAtoms
from ase.filters import Filter
from ase.io import Trajectory, read

from asestiff import LBFGS, OptimizeResult, RopeCalculator
from asestiff.structures import delaunay_ropes, random_packing

NO_ROPES = np.zeros((0, 2), np.int64)

#: The line search accepts a step whose energy change is below round-off,
#: |E_new - E_old| ≤ 1e-10 |E_old| (documented in LBFGS): energies along a run
#: never rise by more than that.
ROUNDOFF_ACCEPT = 1e-10


def _fmax(forces):
    return float(np.sqrt(np.max(np.sum(forces**2, axis=1))))


def _packing(dim, n, phi, seed):
    atoms = random_packing(dim, n, phi, seed)
    atoms.calc = RopeCalculator(atoms.arrays["radii"], NO_ROPES, np.zeros(0))
    return atoms


def _fresh_results(atoms):
    """Energy and forces from a new calculator (no cached state)."""
    calc = atoms.calc
    probe = atoms.copy()
    probe.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, calc.shifts,
                                mu=calc.mu, mu_p=calc.mu_p, lambda_c=calc.lambda_c)
    return probe.get_potential_energy(), probe.get_forces()


@pytest.mark.parametrize("phi, jammed", [(0.6, False), (0.7, True)])
def test_relax_3d_packing_to_1e_minus_10(phi, jammed):
    n = 1000
    atoms = _packing(3, n, phi, seed=1)
    opt = LBFGS(atoms)
    assert opt.run(fmax=1e-10, steps=20_000) is True
    res = opt.result
    assert isinstance(res, OptimizeResult)
    assert res.converged and res.fmax <= 1e-10 and res.message == "converged"
    assert res.nfev >= res.nit > 0
    # The atoms hold the relaxed state, and their cached results are right.
    e, f = _fresh_results(atoms)
    assert atoms.get_potential_energy() == res.energy  # the optimizer's own last evaluation
    # A fresh list holds the same terms in another order: its sum agrees to a few ulp,
    # bitwise only where the host's vector reductions happen to pair them alike (not
    # on AVX-512 znver5: 1 ulp apart).
    assert e == pytest.approx(res.energy, rel=4 * np.finfo(float).eps, abs=0)
    assert _fmax(f) <= 1e-10
    # The cached forces come from the optimizer's Verlet list (built at an earlier
    # point), the fresh ones from a new list: the same contact terms (each
    # ≲ μ_p δ/σ ~ 1e-2) summed in another order, so they agree to a few ulp of
    # a term, ~1e-18, not bitwise; 1e-16 is ~50 ulp(1e-2).
    np.testing.assert_allclose(atoms.get_forces(), f, rtol=0, atol=1e-16)
    if jammed:
        assert np.isfinite(e) and e / n > 1e-6
        assert atoms.calc.get_property("energy_repulsion", atoms) == res.energy
    else:
        # Unjammed: the residual energy is what fmax = 1e-10 leaves, ~f²/k ≪ 1e-16.
        assert e / n < 1e-16


def test_relax_2d_jammed_packing():
    atoms = _packing(2, 200, 0.9, seed=1)
    opt = LBFGS(atoms)
    assert opt.run(fmax=1e-10, steps=20_000)
    e, f = _fresh_results(atoms)
    assert e / len(atoms) > 1e-6 and _fmax(f) <= 1e-10
    assert np.all(atoms.positions[:, 2] == 0)


def _rope_network(dim, n=64, seed=1, lambda_c=0.9):
    """Delaunay ropes, pre-stretched (λ_c < 1) and kicked; tiny radii: no contacts."""
    atoms = random_packing(dim, n, 0.3, seed)
    ropes, shifts, rest = delaunay_ropes(atoms.positions, atoms.cell.array, dim)
    rng = np.random.default_rng(seed)
    atoms.positions[:, :dim] += 0.3 * rng.standard_normal((n, dim))
    atoms.calc = RopeCalculator(np.full(n, 0.01), ropes, rest, shifts, mu=1e-5,
                                lambda_c=lambda_c)
    return atoms


def test_relax_ropes_only(dim):
    atoms = _rope_network(dim)
    e0 = atoms.get_potential_energy()
    assert atoms.calc.results["energy_repulsion"] == 0 and e0 > 0
    opt = LBFGS(atoms)
    assert opt.run(fmax=1e-10, steps=5000)
    e, f = _fresh_results(atoms)
    assert 0 < e < e0
    assert atoms.calc.get_property("energy_repulsion", atoms) == 0
    assert _fmax(f) <= 1e-10
    # Forces of order μ = 1e-5 were reduced by five orders of magnitude.
    assert opt.result.converged


def test_non_convergence_is_reported():
    atoms = _packing(3, 200, 0.7, seed=2)
    opt = LBFGS(atoms)
    assert opt.run(fmax=1e-10, steps=3) is False
    res = opt.result
    assert res.converged is False
    assert res.nit == 3 and res.fmax > 1e-10
    assert "not converged" in res.message
    # Still a consistent state: the atoms carry the last iterate.
    e, _ = _fresh_results(atoms)
    assert e == pytest.approx(res.energy, rel=1e-14)


def test_zero_steps_evaluates_once():
    atoms = _packing(2, 50, 0.8, seed=3)
    x0 = atoms.positions.copy()
    opt = LBFGS(atoms)
    assert opt.run(fmax=1e-10, steps=0) is False
    assert opt.result.nit == 0 and not opt.result.converged
    np.testing.assert_array_equal(atoms.positions, x0)


def test_already_converged_returns_true_immediately():
    atoms = _packing(3, 20, 0.01, seed=4)  # dilute enough that nothing overlaps
    assert atoms.get_potential_energy() == 0
    opt = LBFGS(atoms)
    assert opt.run(fmax=1e-10) is True
    assert opt.result.nit == 0


def test_fix_atoms_constraint_generic_path(dim):
    atoms = _packing(dim, 60, 0.8, seed=5)
    fixed = np.arange(10)
    atoms.set_constraint(FixAtoms(indices=fixed))
    x0 = atoms.positions.copy()
    opt = LBFGS(atoms)
    assert opt.run(fmax=1e-8, steps=20_000)
    np.testing.assert_array_equal(atoms.positions[fixed], x0[fixed])
    assert not np.allclose(atoms.positions[10:], x0[10:])
    free_forces = atoms.get_forces()  # ASE zeroes the forces on fixed atoms
    assert _fmax(free_forces) <= 1e-8
    assert np.all(free_forces[fixed] == 0)


def test_through_an_ase_filter(dim):
    atoms = _packing(dim, 60, 0.8, seed=6)
    mask = np.zeros(len(atoms), bool)
    mask[::2] = True
    x0 = atoms.positions.copy()
    filt = Filter(atoms, mask=mask)
    opt = LBFGS(filt)
    assert opt.run(fmax=1e-8, steps=20_000)
    np.testing.assert_array_equal(atoms.positions[~mask], x0[~mask])
    assert _fmax(atoms.get_forces()[mask]) <= 1e-8


def test_observers_called(dim):
    atoms = _packing(dim, 50, 0.8, seed=7)
    calls, every_third, energies = [], [], []
    opt = LBFGS(atoms)
    opt.attach(lambda: calls.append(opt.nsteps))
    opt.attach(lambda tag: every_third.append(tag), 3, "x")
    opt.attach(lambda: energies.append(atoms.get_potential_energy()))
    assert opt.run(fmax=1e-9, steps=5000)
    nit = opt.result.nit
    # Once before the first step and after every iteration.
    assert calls == list(range(nit + 1))
    assert len(every_third) == nit // 3 + 1
    # Observers see the current state: energies never rise beyond round-off.
    e = np.array(energies)
    assert np.all(np.diff(e) <= ROUNDOFF_ACCEPT * np.abs(e[:-1]))
    assert e[-1] == opt.result.energy


@pytest.mark.parametrize("how", ["path", "object"])
def test_trajectory_written_and_readable(tmp_path, dim, how):
    atoms = _packing(dim, 50, 0.8, seed=8)
    path = tmp_path / "relax.traj"
    if how == "path":
        opt = LBFGS(atoms, trajectory=str(path))
        assert opt.run(fmax=1e-9, steps=5000)
    else:
        with Trajectory(str(path), "w") as traj:
            opt = LBFGS(atoms, trajectory=traj)
            assert opt.run(fmax=1e-9, steps=5000)
    frames = read(str(path), ":")
    assert len(frames) == opt.result.nit + 1
    energies = np.array([f.get_potential_energy() for f in frames])
    assert np.all(np.isfinite(energies))
    assert energies[-1] == pytest.approx(opt.result.energy, rel=1e-14)
    assert np.all(np.diff(energies) <= ROUNDOFF_ACCEPT * np.abs(energies[:-1]))
    np.testing.assert_array_equal(frames[-1].positions, atoms.positions)
    assert frames[0].get_forces().shape == (len(atoms), 3)


def test_logfile(tmp_path):
    atoms = _packing(2, 30, 0.8, seed=9)
    log = tmp_path / "opt.log"
    opt = LBFGS(atoms, logfile=str(log))
    opt.run(fmax=1e-9, steps=5000)
    lines = log.read_text().splitlines()
    assert len(lines) == opt.result.nit + 1 and lines[0].startswith("LBFGS:")


def test_deterministic_relaxation(dim):
    runs = []
    for _ in range(2):
        atoms = _packing(dim, 100, 0.8, seed=10)
        opt = LBFGS(atoms)
        opt.run(fmax=1e-10, steps=5000)
        runs.append((atoms.positions.copy(), opt.result.nit, opt.result.energy))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1:] == runs[1][1:]


@pytest.mark.parametrize("kwargs", [dict(precon="magic"), dict(memory=0), dict(c1=0.6),
                                    dict(maxstep=-1.0)])
def test_bad_optimizer_arguments(kwargs):
    atoms = _packing(2, 10, 0.5, seed=0)
    with pytest.raises(ValueError):
        LBFGS(atoms, **kwargs)


@pytest.mark.parametrize("kwargs, name", [(dict(memory=2.7), "memory"),
                                          (dict(steps=2.5), "steps"),
                                          (dict(steps=float("inf")), "steps"),
                                          (dict(steps=float("nan")), "steps")])
def test_iteration_counts_must_be_integers(kwargs, name):
    """Not truncated (2.5 ran 2 iterations, memory 2.7 kept 2 pairs) and not an
    OverflowError: a ValueError naming the argument; 2e5 is an integer."""
    atoms = _packing(2, 10, 0.5, seed=0)
    run = {k: v for k, v in kwargs.items() if k == "steps"}
    with pytest.raises(ValueError, match=name):
        LBFGS(atoms, **{k: v for k, v in kwargs.items() if k != "steps"}).run(fmax=1e-8, **run)
    assert LBFGS(atoms, memory=5.0).run(fmax=1e-8, steps=2e5)


def test_nan_positions_rejected_by_optimizer():
    atoms = _packing(2, 10, 0.5, seed=0)
    atoms.positions[3, 1] = np.nan
    with pytest.raises(ValueError, match="positions"):
        LBFGS(atoms).run(fmax=1e-8)


def test_hessian_preconditioner(dim):
    atoms = _packing(dim, 100, 0.9 if dim == 2 else 0.7, seed=11)
    opt = LBFGS(atoms, precon="hessian")
    assert opt.run(fmax=1e-10, steps=20_000)
    assert opt.result.n_factorizations > 0
    e, f = _fresh_results(atoms)
    assert e / len(atoms) > 1e-6 and _fmax(f) <= 1e-10


def test_hessian_preconditioner_needs_the_fast_path():
    atoms = _packing(2, 20, 0.8, seed=12)
    atoms.set_constraint(FixAtoms(indices=[0]))
    with pytest.raises(ValueError, match="precon"):
        LBFGS(atoms, precon="hessian")


@pytest.mark.parametrize("filter_name", ["UnitCellFilter", "FrechetCellFilter"])
def test_lbfgs_takes_ase_cell_filters(dim, filter_name):
    """Issue 11.5: ASE's cell filters raised AttributeError in 0.3."""
    import ase.filters

    from asestiff import rope_packing

    atoms = rope_packing(dim, 30, 0.55, 0)
    atoms.positions[:, :dim] += 0.05 * np.random.default_rng(0).standard_normal((30, dim))
    cls = getattr(ase.filters, filter_name)
    # 2D: only the in-plane cell components may relax (cell[2] stays (0, 0, 1)).
    filt = cls(atoms) if dim == 3 else cls(atoms, mask=[1, 1, 0, 0, 0, 1])
    opt = LBFGS(filt)
    assert opt.run(fmax=1e-6, steps=2000), opt.result.message
    assert np.abs(filt.get_forces()).max() <= 1e-6


def test_lbfgs_refuses_what_it_cannot_drive():
    with pytest.raises(TypeError, match="Optimizable"):
        LBFGS(object())


def test_observers_log_and_trajectory_stay_on_the_compiled_loop(tmp_path, dim):
    """Side options do not switch algorithms: with a log, a trajectory and an observer the
    run is the compiled loop's, with the same iterates as a plain run."""
    atoms = _packing(dim, 50, 0.8, seed=7)
    twin = atoms.copy()
    twin.calc = atoms.calc.copy()
    plain = LBFGS(twin)
    assert plain.run(fmax=1e-9, steps=5000)
    seen = []
    with LBFGS(atoms, logfile=str(tmp_path / "log"), trajectory=str(tmp_path / "t.traj")) as opt:
        opt.attach(lambda: seen.append(atoms.get_potential_energy()))
        assert opt._compiled_path_ok()
        assert opt.run(fmax=1e-9, steps=5000)
    assert opt.result.nit == plain.result.nit and opt.result.energy == plain.result.energy
    np.testing.assert_array_equal(atoms.positions, twin.positions)
    assert len(seen) == opt.result.nit + 1 and seen[-1] == opt.result.energy


def test_close_closes_the_files_it_opened_and_no_others(tmp_path):
    atoms = _packing(2, 30, 0.8, seed=9)
    given = open(tmp_path / "given.log", "w")
    opt = LBFGS(atoms, logfile=given, trajectory=str(tmp_path / "t.traj"))
    opt.run(fmax=1e-6, steps=200)
    handle = opt._trajectory.backend.fd  # the file under ASE's trajectory writer
    assert not handle.closed
    opt.close()
    assert handle.closed  # opened from a path: the optimizer's to close
    assert not given.closed  # passed open: the caller's to close
    given.close()
    with LBFGS(atoms, logfile=str(tmp_path / "own.log")) as opt2:
        opt2.run(fmax=1e-6, steps=200)
        log = opt2._logfile
        assert not log.closed
    assert log.closed


@pytest.mark.parametrize("precon", ["exact", "hessian", "block"])
def test_a_preconditioner_without_a_hessian_is_refused(precon):
    """precon on an object that offers no Hessian (here a constrained system, which runs
    through ASE's interface) fails loudly instead of being dropped."""
    from ase.constraints import FixAtoms

    atoms = _packing(2, 30, 0.8, seed=9)
    atoms.set_constraint(FixAtoms(indices=[0]))
    with pytest.raises(ValueError, match="precon"):
        LBFGS(atoms, precon=precon)


def test_pinned_lists_are_kept_wherever_the_caller_evaluates():
    """VerletList.pinned(): ensure() keeps the current lists inside the block (the caller
    vouches for them), and rebuilds as usual after it."""
    atoms = _packing(2, 30, 0.8, seed=9)
    calc, v = atoms.calc, atoms.calc.verlet
    x = np.ascontiguousarray(atoms.positions[:, :2])
    cell = atoms.cell.array
    terms = v.ensure(x, cell)
    far = x + v.skin  # every particle beyond half a skin: the lists are not exact here
    builds = v.n_builds
    with v.pinned():
        assert v.ensure(far, cell) is terms and v.n_builds == builds
    assert v.ensure(far, cell) is not terms and v.n_builds == builds + 1


def test_lists_pickled_by_an_older_version_are_rebuilt_on_use():
    """A path checkpointed by asestiff < 0.9 holds a VerletList without ``_pinned`` and
    with (pairs, bonds, bends) lists (the Fig. 4 run's resume failed on the first):
    unpickled, it has the defaults and no lists, and the next evaluation rebuilds them
    and gives the same energy as the calculator it came from."""
    import pickle

    atoms = _packing(2, 30, 0.8, seed=9)
    calc = atoms.calc
    x = np.ascontiguousarray(atoms.positions[:, :2])
    cell = atoms.cell.array
    energy = calc.evaluate(x, cell)["energy"]
    old = pickle.loads(pickle.dumps(calc))
    lists = old.verlet.terms
    del old.verlet.__dict__["_pinned"]
    old.verlet.terms = (lists.by_name["energy_repulsion"], lists.by_name["energy_rope"],
                        (np.zeros(0, np.int64),) * 3 + (np.zeros((0, 2)),) * 2
                        + (np.zeros(0),) * 2)
    restored = pickle.loads(pickle.dumps(old))
    assert restored.verlet.terms is None and restored.verlet._pinned is False
    assert restored.evaluate(x, cell)["energy"] == energy
    assert hasattr(restored.verlet.terms, "by_name")


def test_any_ase_optimizable_is_minimised():
    """Objectives follow ASE's Optimizable interface: an Optimizable of one's own (an
    anisotropic quadratic, minimum at c), and an object with only the older positions
    interface, both reach the minimum on the generic path."""
    from ase.optimize.optimize import Optimizable

    c = np.array([1.0, -2.0, 0.5, 3.0, 0.0, -1.0])
    k = np.array([1.0, 10.0, 100.0, 1.0, 5.0, 50.0])

    class Quadratic(Optimizable):
        def __init__(self):
            self.x = np.zeros(6)

        def ndofs(self):
            return 6

        def get_x(self):
            return self.x.copy()

        def set_x(self, x):
            self.x = np.array(x, dtype=float)

        def get_gradient(self):
            return k * (self.x - c)

        def get_value(self):
            return float(0.5 * np.sum(k * (self.x - c) ** 2))

        def iterimages(self):
            yield self

    quad = Quadratic()
    opt = LBFGS(quad, maxstep=1.0)
    assert opt.run(fmax=1e-10, steps=1000), opt.result.message
    np.testing.assert_allclose(quad.x, c, atol=1e-10)

    class Positions:  # no __ase_optimizable__
        def __init__(self):
            self.q = Quadratic()

        def get_positions(self):
            return self.q.get_x().reshape(2, 3)

        def set_positions(self, p):
            self.q.set_x(np.ravel(p))

        def get_forces(self):
            return -self.q.get_gradient().reshape(2, 3)

        def get_potential_energy(self):
            return self.q.get_value()

    old = Positions()
    opt = LBFGS(old, maxstep=1.0)
    assert opt.run(fmax=1e-10, steps=1000), opt.result.message
    np.testing.assert_allclose(old.q.x, c, atol=1e-10)


def test_a_generic_ase_calculator_is_minimised_like_ases_own_lbfgs():
    """Atoms with another calculator (EMT, a small Cu cluster) on the generic path: the
    same minimum as ASE's LBFGS."""
    from ase.calculators.emt import EMT
    from ase.cluster import Icosahedron
    from ase.optimize import LBFGS as ASELBFGS

    atoms = Icosahedron("Cu", 2)
    atoms.rattle(0.05, seed=1)
    ours, theirs = atoms.copy(), atoms.copy()
    ours.calc, theirs.calc = EMT(), EMT()
    assert LBFGS(ours).run(fmax=1e-6, steps=2000)
    assert ASELBFGS(theirs, logfile=None).run(fmax=1e-6, steps=2000)
    assert ours.get_potential_energy() == pytest.approx(theirs.get_potential_energy(), abs=1e-8)
