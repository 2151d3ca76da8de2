"""Relaxing fiber composites: the preconditioned strategy, rigid bodies, peers agree.

Small packing-derived composites (3D L = 6, 2D L = 12): a strain step, then
relaxations to fmax = 1e-10 through RigidBodyFilter.
"""

import numpy as np
import pytest
from ase.optimize import FIRE

from asestiff import LBFGS, QuasistaticPath, RigidBodyFilter, fiber_network

FMAX = 1e-10


def composite(dim):
    if dim == 3:
        return fiber_network(z=4.0, phi0=0.3, L=6, dim=3, seed=1)
    return fiber_network(z=3.2, phi0=0.3, L=12, dim=2, seed=1)


def body_distances(atoms):
    body = atoms.arrays["body"]
    out = []
    for k in range(body.max() + 1):
        x = atoms.positions[body == k]
        out.append(np.linalg.norm(x[:, None] - x[None], axis=-1))
    return out


def test_auto_strategy_is_preconditioned_for_networks(dim):
    atoms = composite(dim)
    path = QuasistaticPath(atoms)
    assert path.strategy == "preconditioned"
    assert path.rigid is not None


def test_compression_step_converges_and_keeps_bodies_rigid(dim):
    atoms = composite(dim)
    before = body_distances(atoms)
    path = QuasistaticPath(atoms, warmup=100)
    path.strain(-0.03)
    res = path.relax(FMAX, 20_000)
    assert res.converged, res.message
    assert res.fmax <= FMAX
    # The reported energy is the atoms' energy, and the state is a minimum of
    # the generalized forces, not of the atom forces (anchors carry forces).
    assert atoms.get_potential_energy() == pytest.approx(res.energy, rel=1e-12)
    assert np.abs(RigidBodyFilter(atoms).get_forces()).max() <= FMAX * 1.0000001
    for d0, d1 in zip(before, body_distances(atoms)):
        assert np.abs(d1 - d0).max() < 1e-10


def test_preconditioned_and_plain_lbfgs_and_fire_reach_one_minimum(dim):
    """From a state already near its minimum the three methods must agree."""
    atoms = composite(dim)
    path = QuasistaticPath(atoms, warmup=100)
    path.strain(-0.02)
    path.relax(1e-7, 20_000)  # into the basin: at 1e-5 the block stage leaves the soft
    # modes farther from the minimum than FIRE's 1e-4 energy test allows (it did not with 0.8)
    energies = {}
    for name in ("exact", "plain", "fire"):
        a = atoms.copy()
        a.calc = atoms.calc.copy()
        filt = RigidBodyFilter(a)
        if name == "fire":
            assert FIRE(filt, logfile=None).run(fmax=1e-6, steps=30_000)
            for d0, d1 in zip(body_distances(atoms), body_distances(a)):
                assert np.abs(d1 - d0).max() < 1e-10
        else:
            opt = LBFGS(filt, precon="exact" if name == "exact" else None, memory=10,
                        precon_max_age=50)
            assert opt.run(fmax=FMAX, steps=200_000), opt.result.message
        energies[name] = a.get_potential_energy()
    assert energies["plain"] == pytest.approx(energies["exact"], rel=1e-10)
    # ASE's FIRE crawls along the soft bending modes (3D: fmax 1e-7 not reached
    # in 3e4 steps), so it stops at 1e-6, where it leaves E − E_min ~ n fmax² /
    # (2 k_soft): measured 1.3e-5 (2D) and 3e-6 (3D) relative. It must lie
    # above the minimum and within 1e-4 of it.
    assert energies["fire"] >= energies["exact"] * (1 - 1e-12)
    assert energies["fire"] == pytest.approx(energies["exact"], rel=1e-4)


def test_adaptive_skin_stays_within_the_inclusions_reach():
    # L = 6 compressed to eps = -0.25: the narrowest width (4.5) leaves an inclusion of
    # radius 2 a skin below 0.5; the compiled loop's adaptive skin (which grows to 2
    # maxstep and beyond while lists expire fast) must stay below it.
    atoms = fiber_network(z=4.0, phi0=0.4, L=6, dim=3, seed=0)
    path = QuasistaticPath(atoms, strategy="lbfgs")  # the compiled loop
    path.strain(-0.25)
    calc = path.atoms.calc
    width = float(calc.geometry(path.atoms.cell.array, 3).widths.min())
    limit = calc.skin_limit(path.atoms.cell.array, 3)
    assert limit == pytest.approx(width - 2.0 * calc.inclusions["radii"].max())
    before = path.evaluate()["energy"]
    res = path.relax(fmax=1e-8, steps=3000)  # raised ValueError (skin 0.54) before the limit
    assert res.energy < before and res.nit > 0
    assert calc.verlet.skin < limit


def test_a_cell_thinner_than_contact_plus_default_skin_is_evaluated_with_less_skin():
    """Width 4.2 > 2 r = 4 but < 2 r + 0.3: the lists are built with 0.9 of the
    largest skin the cell allows (as exact, rebuilt more often), not refused; a
    cell below 2 r still is (an inclusion would meet its own image)."""
    from asestiff import QuasistaticPath, fiber_network

    atoms = fiber_network(z=4.0, phi0=0.3, L=6, seed=0)
    path = QuasistaticPath(atoms)
    path.strain(-0.3)
    width = atoms.cell.array[2, 2]
    assert 4.0 < width < 4.3
    result = path.relax(1e-10, 100_000)
    assert result.converged
    assert atoms.calc.verlet.skin < width - 4.0
    e, f = atoms.get_potential_energy(), atoms.get_forces()
    probe = atoms.copy()
    probe.calc = atoms.calc.copy()
    probe.calc.set(skin=0.05)
    assert probe.get_potential_energy() == pytest.approx(e, rel=1e-12)
    np.testing.assert_allclose(probe.get_forces(), f, rtol=0, atol=1e-12 * np.abs(f).max())
    path.strain(-0.35)  # width 3.9 < 2 r
    with pytest.raises(ValueError, match="own image"):
        atoms.get_potential_energy()
