"""Results do not depend on which periodic image ``atoms.positions`` holds.

Issue 11, item 2: ``atoms.wrap()`` changed the rope-model energy (9e-6 → 9e-4)
because rope and bond shifts were tied to the positions as stored. The
calculators now follow every particle's image by continuity from the reference
configuration (image flags, :mod:`asestiff.calculators.base`). Each test here
moves particles by lattice vectors *without* touching the topology and asks
for the same energy, parts, forces, stress, Hessian and Ξ, to round-off
(``ROUNDOFF_RTOL``, justified in ``conftest.py``).
"""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from conftest import ROUNDOFF_RTOL, assert_close_scaled, rope_system
from test_fiber_calculator import loaded_network

from asestiff import LBFGS, apply_strain

ROPE_PARTS = ("energy_rope", "energy_repulsion")
FIBER_PARTS = ("energy_stretch", "energy_bend", "energy_repulsion")

#: (ε, γ) of the strained cells: compressed, sheared, both.
STRAINS = {"compressed": (-0.3, 0.0), "sheared": (0.0, 0.4), "both": (-0.2, -0.7)}


def _results(atoms, parts):
    calc = atoms.calc
    e = atoms.get_potential_energy()
    out = {"energy": e, "forces": atoms.get_forces().copy(), "stress": atoms.get_stress().copy()}
    out.update({p: calc.results[p] for p in parts})
    return out


def _assert_same(after, before, parts):
    assert after["energy"] == pytest.approx(before["energy"], rel=ROUNDOFF_RTOL, abs=0)
    for p in parts:
        assert after[p] == pytest.approx(before[p], rel=ROUNDOFF_RTOL, abs=1e-300), p
    assert_close_scaled(after["forces"], before["forces"], ROUNDOFF_RTOL, "forces")
    assert_close_scaled(after["stress"], before["stress"], ROUNDOFF_RTOL, "stress")


def _strained_ropes(dim, strain, seed=6):
    eps, gamma = STRAINS[strain]
    atoms = rope_system(dim, n=40, seed=seed, eps=eps, gamma=gamma)
    # Half a box off, so that wrap() moves about half of the particles.
    atoms.positions[:, :dim] += 0.5 * atoms.cell.array[:dim, :dim].sum(axis=0)
    before = _results(atoms, ROPE_PARTS)
    # Both terms active, so that both lists are checked.
    assert before["energy_rope"] > 0 and before["energy_repulsion"] > 0
    return atoms, before


@pytest.mark.parametrize("strain", sorted(STRAINS))
def test_rope_wrap(dim, strain):
    atoms, before = _strained_ropes(dim, strain)
    x0 = atoms.positions.copy()
    atoms.wrap()
    moved = np.any(np.abs(atoms.positions - x0) > 1e-6, axis=1)
    assert moved.sum() >= len(atoms) // 4, "wrap() moved too few particles to test anything"
    _assert_same(_results(atoms, ROPE_PARTS), before, ROPE_PARTS)


@pytest.mark.parametrize("strain", sorted(STRAINS))
@pytest.mark.parametrize("k", [1, -1, 2, -2])
def test_rope_one_particle_by_lattice_vectors(dim, strain, k):
    atoms, before = _strained_ropes(dim, strain)
    calc = atoms.calc
    # A particle with a taut rope, moved along every lattice vector in turn.
    d = (atoms.positions[calc.ropes[:, 1], :dim] - atoms.positions[calc.ropes[:, 0], :dim]
         + calc.shifts[:, :dim] @ atoms.cell.array[:dim, :dim])
    taut = np.linalg.norm(d, axis=1) > calc.lambda_c * calc.rest_lengths
    p = int(calc.ropes[np.flatnonzero(taut)[0], 0])
    for axis in range(dim):
        atoms.positions[p] += k * atoms.cell.array[axis]
        _assert_same(_results(atoms, ROPE_PARTS), before, ROPE_PARTS)
    np.testing.assert_array_equal(calc.image_flags[p], np.full(dim, k))


def test_rope_many_particles_then_strain(dim):
    """Random lattice moves of half the particles, then a strain step: as without moves."""
    atoms, _ = _strained_ropes(dim, "sheared")
    ref = atoms.copy()
    ref.calc = atoms.calc.copy()
    rng = np.random.default_rng(4)
    m = np.zeros((len(atoms), 3), np.int64)
    half = rng.choice(len(atoms), len(atoms) // 2, replace=False)
    m[half, :dim] = rng.integers(-3, 4, (len(half), dim))
    atoms.positions += m @ atoms.cell.array
    for a in (atoms, ref):
        apply_strain(a, -0.25, 0.6)
    _assert_same(_results(atoms, ROPE_PARTS), _results(ref, ROPE_PARTS), ROPE_PARTS)


def test_rope_shifts_give_the_rope_vectors_after_a_wrap(dim):
    atoms, _ = _strained_ropes(dim, "sheared")
    calc = atoms.calc
    h = atoms.cell.array[:dim, :dim]

    def vectors():
        x = atoms.positions[:, :dim]
        return x[calc.ropes[:, 1]] - x[calc.ropes[:, 0]] + calc.rope_shifts(atoms) @ h

    before = vectors()
    np.testing.assert_array_equal(calc.rope_shifts(atoms), calc.shifts[:, :dim])
    atoms.wrap()
    assert np.any(calc.rope_shifts(atoms) != calc.shifts[:, :dim])
    np.testing.assert_allclose(vectors(), before, rtol=0, atol=1e-12 * np.abs(h).max())


def test_rope_hessian_and_xi_after_wrap(dim):
    atoms, _ = _strained_ropes(dim, "both")
    calc = atoms.calc
    hess0 = calc.get_hessian(atoms).toarray()
    xi0, born0 = calc.nonaffine_force(atoms)
    atoms.wrap()
    assert_close_scaled(calc.get_hessian(atoms).toarray(), hess0, ROUNDOFF_RTOL, "hessian")
    xi1, born1 = calc.nonaffine_force(atoms)
    assert_close_scaled(xi1, xi0, ROUNDOFF_RTOL, "Xi")
    assert born1 == pytest.approx(born0, rel=ROUNDOFF_RTOL)


def test_copy_keeps_the_reference(dim):
    atoms, before = _strained_ropes(dim, "compressed")
    atoms.wrap()
    wrapped = atoms.copy()
    wrapped.calc = atoms.calc.copy()  # evaluated first at wrapped positions
    _assert_same(_results(wrapped, ROPE_PARTS), before, ROPE_PARTS)


def test_reference_is_the_first_evaluation_or_set_reference(dim):
    """Wrapping before the first evaluation makes the wrapped positions the
    reference (documented); ``set_reference`` names the right one."""
    atoms = rope_system(dim, n=40, seed=6, eps=-0.3)
    unwrapped = atoms.copy()
    unwrapped.calc = atoms.calc.copy()
    e0 = unwrapped.get_potential_energy()
    atoms.wrap()
    # Shifts written for the unwrapped positions, taken literally at wrapped ones.
    assert abs(atoms.get_potential_energy() - e0) > 1e-3 * e0
    atoms.calc.set_reference(unwrapped)
    assert atoms.get_potential_energy() == pytest.approx(e0, rel=ROUNDOFF_RTOL)
    atoms.calc.set_reference(np.ascontiguousarray(unwrapped.positions[:, :dim]),
                             unwrapped.cell.array)
    assert atoms.get_potential_energy() == pytest.approx(e0, rel=ROUNDOFF_RTOL)
    with pytest.raises(ValueError, match="cell"):
        atoms.calc.set_reference(unwrapped.positions[:, :dim])


@pytest.mark.parametrize("model", ["rope", "fiber"])
def test_builders_give_their_reference(dim, model):
    """A sample wrapped before its first evaluation is the same sample: the
    builders declare the positions their shifts were written for (some lie
    outside the cell), so the first evaluation's are not taken instead."""
    from asestiff import fiber_network, rope_packing

    if model == "rope":
        atoms = rope_packing(dim, n=60 if dim == 3 else 80, phi0=0.5, seed=1)
        parts = ROPE_PARTS
    else:
        atoms = fiber_network(z=4.0, phi0=0.0, L=5 if dim == 3 else 10, dim=dim, seed=1)
        parts = FIBER_PARTS
    wrapped = atoms.copy()
    wrapped.calc = atoms.calc.copy()
    x0 = wrapped.positions.copy()
    wrapped.wrap()
    assert np.any(np.abs(wrapped.positions - x0) > 1e-6), "nothing was outside the cell"
    for a in (atoms, wrapped):
        apply_strain(a, -0.2, 0.3)  # an affine state with energy in every list
    before = _results(atoms, parts)
    assert before["energy"] > 0
    _assert_same(_results(wrapped, parts), before, parts)


def test_relaxation_after_a_wrap(dim):
    """asestiff.LBFGS (compiled loop) from wrapped positions reaches the same state."""
    atoms = rope_system(dim, n=30, seed=3, eps=-0.1, mu=0.05)
    other = atoms.copy()
    other.calc = atoms.calc.copy()
    atoms.get_potential_energy()  # reference: the unwrapped positions
    atoms.wrap()
    assert np.any(np.abs(atoms.positions - other.positions) > 1e-6)
    for a in (atoms, other):
        assert LBFGS(a, logfile=None).run(fmax=1e-10, steps=20_000)
    e_wrapped, e_plain = atoms.get_potential_energy(), other.get_potential_energy()
    assert e_plain > 0
    # The two runs see gradients equal to round-off, so they take the same steps
    # until round-off differences grow; both stop at fmax = 1e-10 in the same
    # minimum, whose energies then agree to ~fmax² / k ~ 1e-20 absolute.
    assert e_wrapped == pytest.approx(e_plain, rel=1e-8, abs=1e-16)
    delta = atoms.positions - other.positions
    frac = np.linalg.solve(atoms.cell.array.T, delta.T).T[:, :dim]
    assert np.allclose(frac, np.rint(frac), atol=1e-6)  # the same points, other images


# -- fiber networks: bonds and bends --------------------------------------------------------

def _loaded_fiber(dim, strain):
    eps, gamma = STRAINS[strain]
    atoms = loaded_network(dim, eps=eps, gamma=gamma)
    atoms.positions[:, :dim] += 0.5 * atoms.cell.array[:dim, :dim].sum(axis=0)
    before = _results(atoms, FIBER_PARTS)
    assert all(before[p] > 0 for p in FIBER_PARTS)
    return atoms, before


@pytest.mark.parametrize("strain", sorted(STRAINS))
def test_fiber_wrap(dim, strain):
    atoms, before = _loaded_fiber(dim, strain)
    calc = atoms.calc
    hess0 = calc.get_hessian(atoms).toarray()
    xi0, born0 = calc.nonaffine_force(atoms)
    len0, ten0 = calc.bond_tensions(atoms)
    x0 = atoms.positions.copy()
    atoms.wrap()
    assert np.sum(np.any(np.abs(atoms.positions - x0) > 1e-6, axis=1)) >= len(atoms) // 4
    _assert_same(_results(atoms, FIBER_PARTS), before, FIBER_PARTS)
    assert_close_scaled(calc.get_hessian(atoms).toarray(), hess0, ROUNDOFF_RTOL, "hessian")
    xi1, born1 = calc.nonaffine_force(atoms)
    assert_close_scaled(xi1, xi0, ROUNDOFF_RTOL, "Xi")
    assert born1 == pytest.approx(born0, rel=ROUNDOFF_RTOL)
    len1, ten1 = calc.bond_tensions(atoms)
    assert_close_scaled(len1, len0, ROUNDOFF_RTOL, "bond lengths")


@pytest.mark.parametrize("k", [1, -1, 2, -2])
def test_fiber_bend_centre_by_lattice_vectors(dim, k):
    """Moving the shared atom of bends (and an inclusion centre) by lattice vectors."""
    atoms, before = _loaded_fiber(dim, "both")
    calc = atoms.calc
    c = calc._triples[0]
    node = int(np.bincount(c).argmax())  # the atom with the most bends
    centre = int(calc.inclusions["centres"][0])
    for axis in range(dim):
        atoms.positions[node] += k * atoms.cell.array[axis]
        atoms.positions[centre] -= k * atoms.cell.array[axis]
        _assert_same(_results(atoms, FIBER_PARTS), before, FIBER_PARTS)


def test_rope_tensions_do_not_depend_on_wrapping(dim):
    """Derived records (max ℓ/ℓ_0, per-particle tension) follow the image flags too."""
    from asestiff.protocols import rope_tensions

    atoms = rope_system(dim, kick=0.2, eps=-0.1, gamma=0.2)
    atoms.get_potential_energy()  # fixes the reference images
    before = rope_tensions(atoms)
    atoms.wrap()
    after = rope_tensions(atoms)
    for a, b in zip(before, after):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-15)


def _rope_pair(z):
    """Two small particles tied by one rope (rest length 1) in a cell only 3 thick in z."""
    from ase import Atoms

    from asestiff import RopeCalculator

    atoms = Atoms("H2", positions=[[0, 0, 0], [1, 0, z]], cell=np.diag([10.0, 10.0, 3.0]),
                  pbc=True)
    atoms.calc = RopeCalculator([0.1, 0.1], [[0, 1]], [1.0], mu=1.0, lambda_c=1.0)
    return atoms


def test_rope_followed_past_half_a_thin_cell():
    """A particle pushed continuously by more than half the cell width (not a wrap) keeps
    its rope to the same image: the energy is the one of the unwrapped rope vector.

    Image flags counted from the reference, round(s − s_ref), took the move for a wrap
    once it passed half the width (asestiff 0.4.0: 3D rope samples at ε = −0.91 tied
    ropes to the wrong image, and their relaxations failed)."""
    atoms = _rope_pair(0.0)
    calc = atoms.calc
    for z in np.arange(0.0, 2.45, 0.05):  # steps below skin/2: the lists are rebuilt on the way
        atoms.positions[1, 2] = z
        expected = _rope_pair(z)  # a fresh calculator takes this vector as the reference
        assert atoms.get_potential_energy() == pytest.approx(
            expected.get_potential_energy(), rel=ROUNDOFF_RTOL, abs=0), z
    assert calc.verlet.n_builds > 5
    np.testing.assert_array_equal(calc.image_flags, 0)
    # A wrap of the far particle now (z = 2.4 → −0.6) is still a wrap.
    e = atoms.get_potential_energy()
    atoms.positions[1, 2] -= 3.0
    assert atoms.get_potential_energy() == pytest.approx(e, rel=ROUNDOFF_RTOL, abs=0)
    np.testing.assert_array_equal(calc.image_flags[1], [0, 0, -1])


def test_skin_must_stay_below_the_cell_width():
    atoms = _rope_pair(0.5)
    calc = atoms.calc
    assert calc.skin_limit(atoms.cell.array, 3) == pytest.approx(3.0)
    x = np.ascontiguousarray(atoms.positions)
    calc.verlet.rebuild(x, atoms.cell.array, skin=2.9)
    with pytest.raises(ValueError, match="not above the Verlet skin"):
        calc.verlet.rebuild(x, atoms.cell.array, skin=3.0)


def test_a_restored_state_keeps_its_images():
    """QuasistaticPath.restore brings the image tracking back with the positions: a state
    saved before a particle moved on by more than half a thin cell has its old energy."""
    from asestiff import QuasistaticPath

    atoms = _rope_pair(0.0)
    path = QuasistaticPath(atoms)
    e0 = atoms.get_potential_energy()
    state = path.save()
    for z in np.arange(0.0, 2.45, 0.05):
        atoms.positions[1, 2] = z
        atoms.get_potential_energy()
    path.restore(state)
    assert atoms.get_potential_energy() == pytest.approx(e0, rel=ROUNDOFF_RTOL, abs=0)
    np.testing.assert_array_equal(atoms.calc.image_flags, 0)


# -- changes of lattice basis ----------------------------------------------------------------

def _basis_changes(dim):
    """Integer unimodular R (rows of the new cell in the old ones): shears by whole rows,
    as a Lees-Edwards flip makes, and a product of two."""
    up = np.eye(dim, dtype=int)
    up[dim - 1, 0] = 1
    down = np.eye(dim, dtype=int)
    down[dim - 1, 0] = -2
    mixed = np.eye(dim, dtype=int)
    mixed[0, 1] = 1
    return {"up": up, "down": down, "mixed": mixed @ up}


def _same_lattice(atoms, turn):
    """The cell's rows replaced by ``turn @ rows``, the atoms left in place."""
    dim = turn.shape[0]
    cell = atoms.cell.array.copy()
    cell[:dim, :dim] = turn @ cell[:dim, :dim]
    atoms.set_cell(cell, scale_atoms=False)


@pytest.mark.parametrize("model", ["rope", "fiber"])
@pytest.mark.parametrize("turn", ["up", "down", "mixed"])
def test_a_change_of_lattice_basis_changes_nothing(dim, model, turn):
    """The same positions in the same lattice spanned by other rows: the same
    energy, parts, forces, stress, Hessian and Ξ; rope and bond shifts in the new
    rows give the same vectors; the basis is followed through wraps and back."""
    if model == "rope":
        atoms, before = _strained_ropes(dim, "both")
        parts, shifts_of = ROPE_PARTS, atoms.calc.rope_shifts
        pairs = atoms.calc.ropes
    else:
        atoms, before = _loaded_fiber(dim, "both")
        parts, shifts_of = FIBER_PARTS, atoms.calc.bond_shifts
        pairs = atoms.calc.bonds
    calc = atoms.calc
    hess0 = calc.get_hessian(atoms).toarray()
    xi0, born0 = calc.nonaffine_force(atoms)

    def vectors():
        x, h = atoms.positions[:, :dim], atoms.cell.array[:dim, :dim]
        return x[pairs[:, 1]] - x[pairs[:, 0]] + shifts_of(atoms) @ h

    vec0 = vectors()
    _same_lattice(atoms, _basis_changes(dim)[turn])
    _assert_same(_results(atoms, parts), before, parts)
    assert_close_scaled(calc.get_hessian(atoms).toarray(), hess0, ROUNDOFF_RTOL, "hessian")
    xi1, born1 = calc.nonaffine_force(atoms)
    assert_close_scaled(xi1, xi0, ROUNDOFF_RTOL, "Xi")
    assert born1 == pytest.approx(born0, rel=ROUNDOFF_RTOL)
    scale = np.abs(atoms.cell.array).max()
    np.testing.assert_allclose(vectors(), vec0, rtol=0, atol=1e-12 * scale)
    atoms.wrap()  # into the new cell: a move by lattice vectors of the new rows
    _assert_same(_results(atoms, parts), before, parts)
    np.testing.assert_allclose(vectors(), vec0, rtol=0, atol=1e-12 * scale)
    _same_lattice(atoms, np.rint(np.linalg.inv(_basis_changes(dim)[turn])).astype(int))
    _assert_same(_results(atoms, parts), before, parts)


def test_a_lees_edwards_flip_continues_the_path(dim):
    """Shear until the offset of the top row is one box length, flip the cell to the
    rows of no shear: the same state as without the flip, also through relaxations
    and copies."""
    atoms, _ = _strained_ropes(dim, "compressed")
    reference = atoms.cell.array.copy()
    assert np.allclose(reference, np.diag(np.diag(reference)))  # orthogonal: rows flip
    flipped = atoms.copy()
    flipped.calc = atoms.calc.copy()
    gamma = reference[0, 0] / reference[dim - 1, dim - 1]  # offset = one box length
    for a in (atoms, flipped):
        a.get_potential_energy()
        apply_strain(a, 0.0, gamma, reference_cell=reference)
        a.get_potential_energy()  # the flip is recognised against the last evaluation
    flip = np.eye(dim, dtype=int)
    flip[dim - 1, 0] = -1
    _same_lattice(flipped, flip)
    assert _results(flipped, ROPE_PARTS)["energy"] == pytest.approx(
        atoms.get_potential_energy(), rel=ROUNDOFF_RTOL)
    copy = flipped.copy()
    copy.calc = flipped.calc.copy()  # the copy follows the flipped basis too
    for a in (atoms, flipped, copy):
        assert LBFGS(a).run(fmax=1e-10, steps=20_000)
    e = atoms.get_potential_energy()
    assert e > 0
    for a in (flipped, copy):
        assert a.get_potential_energy() == pytest.approx(e, rel=1e-8, abs=1e-16)


@settings(max_examples=25, deadline=None)
@given(dim=st.sampled_from([2, 3]),
       shears=st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2), st.integers(-2, 2)),
                       min_size=1, max_size=4),
       wrap=st.booleans())
def test_any_unimodular_change_of_basis_changes_nothing(dim, shears, wrap):
    """Property: R a product of elementary integer shears (row a += k row b, any
    unimodular R is one) leaves every result as it was, wrapped or not."""
    turn = np.eye(dim, dtype=int)
    for a, b, k in shears:
        a, b = a % dim, b % dim
        if a != b:
            step = np.eye(dim, dtype=int)
            step[a, b] = k
            turn = step @ turn
    if np.array_equal(turn, np.eye(dim, dtype=int)):
        return
    atoms, before = _strained_ropes(dim, "both")
    _same_lattice(atoms, turn)
    if wrap:
        atoms.wrap()
    _assert_same(_results(atoms, ROPE_PARTS), before, ROPE_PARTS)
