"""Tests that catch the hand mutants of issue 29 (the "Test strength" part).

Each test states the physics or the invariant that the mutant breaks, on a state
chosen so that the mutant is visible there (loaded contacts, a Hessian diagonal
that spans 10¹², several strain steps, contacts under extension, a forced race).
``benchmarks/mutations.py`` applies each mutant and runs the test named for it.
"""

import collections
import math
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

import sweep_tasks
from asestiff import Rheology, fiber_network, nonaffinity, store
from asestiff import analysis
from asestiff.structures.network import dilute
from asestiff.cell import cell_volume, deformation_gradient
from asestiff.protocols import QuasistaticPath
from asestiff.protocols.shear import linear_shear_modulus, shear_stress

#: Relaxation tolerance of the strained states (the filter's generalized forces).
FMAX = 1e-12

#: Composites with loaded contacts at ε = −0.2 (measured, one relaxation from the
#: built state: H_R/H = 2.6e-5 in 2D, 0.55 in 3D), where the contacts hold the
#: inclusions against their anchors' net force (2D at z = 3.2 as in test_shear_modulus).
LOADED = {2: dict(z=3.2, phi0=0.3, L=10, dim=2, seed=1),
          3: dict(z=4.0, phi0=0.4, L=6, dim=3, seed=0)}


def _relaxed(dim, eps):
    path = QuasistaticPath(fiber_network(**LOADED[dim]))
    path.strain(eps)
    res = path.relax(FMAX, 100000)
    assert res.converged
    return path


# -- shear stress with loaded contacts (shear.py: lever arms from each anchor's body) --

#: σ against the central difference of H along the filter's affine path at h = 1e-7.
#: Measured here: 1.6e-9 (2D) and 1.0e-8 (3D) relative. Round-off is ulp(E)/(h V) ~
#: 1e-9 of σ; a contact at touching would make H only C¹ (test_shear_modulus says
#: why), none is here. 1e-6 leaves two orders; lever arms from body 0's centre are
#: 175 % (2D) and 57 % (3D) off.
STRESS_FD_RTOL = 1e-6


@pytest.mark.parametrize("dim", (2, 3))
def test_composite_stress_with_loaded_contacts_is_dH_dgamma(dim):
    """σ = (1/V) ∂H/∂γ at fixed filter dofs (anchors rigid with their own centre), at a
    state whose inclusions are pushed by contacts: each body's anchors then carry a net
    force, so the anchors' lever arms must be measured from their own body's centre."""
    eps = -0.2
    path = _relaxed(dim, eps)
    atoms, filt, state = path.atoms, path.rigid, path.save()
    sigma = shear_stress(atoms, filt)

    def energy(g):
        path.restore(state)
        path.strain(eps, g)  # Lees-Edwards shear of the cell, filter dofs carried affinely
        return path.atoms.get_potential_energy()

    h = 1e-7
    want = (energy(h) - energy(-h)) / (2 * h * path.volume)
    path.restore(state)
    assert sigma == pytest.approx(want, rel=STRESS_FD_RTOL)
    # The premise: the contacts are loaded, so the anchors' net force per body is not
    # zero, and its moment about the centres (what a single reference centre gets wrong)
    # is a sizeable part of σ.
    assert path.evaluate()["energy_repulsion"] > 0
    x = atoms.positions[:, :dim]
    f = atoms.get_forces()[filt.anchors, :dim]
    net = np.zeros((len(filt.centres), dim))
    np.add.at(net, filt.anchor_body, f)
    c = x[filt.centres]
    moment = float(net[:, 0] @ (c[:, dim - 1] - c[0, dim - 1]))
    assert abs(moment) / cell_volume(atoms.cell.array, dim) > 0.1 * abs(want)


# -- zero-pivot test against each pivot's own diagonal (shear.py: _tiny_pivots) --------

#: G of a well-conditioned (after scaling) Hessian against the dense solve in scaled
#: form: both are direct, the elimination is invariant to the diagonal scaling, A's
#: condition number is 4; measured ≤ 9e-16 over the seeds (the residual ≤ 4e-16).
SCALED_RTOL = 1e-10


@pytest.mark.parametrize("seed", range(12))  # the unpermuted test pins dofs in 5 of 0-7
def test_no_zero_mode_in_a_hessian_whose_diagonal_spans_1e12(seed):
    """H = D^½ A D^½, A tridiagonal (1, −0.3) (eigenvalues in [0.4, 1.6]), D = 10^U(−6, 6):
    H is positive definite, and every pivot of a symmetric elimination is its own
    diagonal entry times a pivot of A (≥ 0.4). Against another dof's diagonal (up to
    10¹² larger) a pivot looks like a zero mode. One decoupled dof (index n) is the
    translation row that linear_shear_modulus always pins; Ξ does not load it."""
    n = 60
    rng = np.random.default_rng(seed)
    d = 10.0 ** rng.uniform(-6, 6, n)
    a = sp.diags([np.full(n - 1, -0.3), np.ones(n), np.full(n - 1, -0.3)], [-1, 0, 1]).toarray()
    root = np.sqrt(d)
    h = np.zeros((n + 1, n + 1))
    h[:n, :n] = root[:, None] * a * root[None, :]
    h[n, n] = 1.0
    w = rng.normal(size=n)
    xi = np.r_[root * w, 0.0]  # Ξ = D^½ w: Ξᵀ H⁻¹ Ξ = wᵀ A⁻¹ w, every term O(1)
    born, volume = 100.0, 2.0
    g, info = linear_shear_modulus(sp.csr_matrix(h), xi, born, volume, np.array([[n]]))
    assert info["zero_modes"] == dict(translations=1, empty_rows=0, pivots=0, marginal=0)
    assert info["pinned"].tolist() == [n]
    assert info["n_negative_pivots"] == 0 and info["residual"] < 1e-12
    want = (born - w @ np.linalg.solve(a, w)) / volume
    assert g == pytest.approx(want, rel=SCALED_RTOL)


# -- Rheology records on a composite with contacts in both branches --------------------

#: Radius of the inclusions of the LOADED samples (the builder's default; no growth
#: at these φ0).
RADIUS = 2.0
#: A jamming fraction below the first contact's share (2D: H_R/H = 6e-8 at ε = −0.1).
TINY_JAM = 1e-9


@pytest.fixture(scope="module", params=(2, 3))
def contact_curve(request):
    """Both branches of a LOADED sample with d_eps = 0.1 to ±0.3 and a tiny jamming
    fraction: compression stops at its first step with contacts (ε = −0.1), extension
    runs to +0.3 through states with contacts (ε = 0.2, 0.3); the inclusion centres are
    recorded at every step."""
    dim = request.param
    atoms = fiber_network(radius=RADIUS, **LOADED[dim])
    seen = {}

    def record(branch, rec, path):
        centres = path.atoms.positions[path.rigid.centres, :dim]
        seen[(branch, round(rec["eps"], 9))] = centres.copy()

    rheo = Rheology(atoms, d_eps=0.1, eps_min=-0.3, eps_max=0.3, jam_fraction=TINY_JAM,
                    method="hessian", callback=record)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        rheo.run()
    return dim, rheo, seen


def test_energy_shares_sum_to_one_with_contacts(contact_curve):
    """H = H_S + H_B + H_R: the three shares of every strained step add up to 1."""
    _, rheo, _ = contact_curve
    a = rheo.arrays()
    strained = a["eps"] != 0
    assert np.all(a["converged"])
    # The premise: steps with contacts holding energy.
    assert np.sum(a["repulsion_fraction"][strained] > TINY_JAM) >= 2
    total = a["stretch_fraction"] + a["bend_fraction"] + a["repulsion_fraction"]
    np.testing.assert_allclose(total[strained], 1.0, rtol=0, atol=1e-12)
    assert np.all(a["repulsion_fraction"][strained] >= 0)


def test_nonaffinity_record_is_gamma_of_the_centres(contact_curve):
    """Γ(ε) = ⟨|u − u_aff|²⟩ / (r² ε²) with the centres of the relaxed ε = 0 state mapped
    affinely by Λ(ε): at every step, and at the last one (ε = 0.3 = 3 dε) from the final
    state's centres."""
    dim, rheo, seen = contact_curve
    x0 = seen[("zero", 0.0)]
    steps = [s for s in rheo.steps if s["eps"] != 0]
    assert len(steps) >= 3
    for s in steps:
        branch = "compression" if s["eps"] < 0 else "extension"
        lam = deformation_gradient(0.0, s["eps"], dim)
        want = nonaffinity(seen[(branch, round(s["eps"], 9))], x0 @ lam.T, RADIUS, s["eps"])
        assert s["nonaffinity"] == pytest.approx(want, rel=1e-12)
    last = rheo.steps[-1]
    assert last["eps"] == pytest.approx(0.3)
    final = rheo.final_path
    x = final.atoms.positions[final.rigid.centres, :dim]
    lam = deformation_gradient(0.0, last["eps"], dim)
    assert last["nonaffinity"] == pytest.approx(nonaffinity(x, x0 @ lam.T, RADIUS, 0.3),
                                                rel=1e-12)


def test_jamming_stops_compression_only(contact_curve):
    """Extension runs to eps_max whatever H_R/H is; compression stops at the first step
    above jam_fraction."""
    _, rheo, _ = contact_curve
    a = rheo.arrays()
    extension = a["eps"] > 0
    np.testing.assert_allclose(a["eps"][extension], [0.1, 0.2, 0.3], atol=1e-12)
    # The premise: an extension step before the last is "jammed" by the tiny fraction.
    assert np.any(a["repulsion_fraction"][extension][:-1] > TINY_JAM)
    assert rheo.final_path.eps == pytest.approx(0.3)
    assert rheo.eps_jam == pytest.approx(-0.1) and a["eps"].min() == pytest.approx(-0.1)


# -- ε_c,ext: the slope of log G per unit strain (analysis.critical_extension_strain) --

def test_max_slope_is_dlogG_deps():
    """log G = a + b tanh((ε − ε*)/w) rises fastest at ε*, with d log G/dε = b/w. On a grid
    of step h with ε* at a midpoint the largest secant slope is 2 b tanh(h/2w)/h, which
    tends to b/w as (1 − (h/2w)²/3)."""
    b, w = 3.0, 0.08
    for h in (0.02, 0.01, 0.005):
        center = 0.2 + h / 2  # the midpoint of a grid interval
        eps = np.arange(0.0, 0.6 + h / 2, h)
        g = np.exp(-8 + b * np.tanh((eps - center) / w))
        out = analysis.critical_extension_strain(eps, g)
        assert out["max_slope"] == pytest.approx(2 * b * math.tanh(h / (2 * w)) / h, rel=1e-9)
        assert out["max_slope"] == pytest.approx(b / w, rel=(h / (2 * w)) ** 2 / 3 * 1.01)
        assert out["inflection"] == pytest.approx(center, abs=1e-3)
    # A non-uniform grid (steps 0.01 near ε*, 0.05 elsewhere): the same limit.
    center = 0.21
    eps = np.r_[np.arange(0.0, 0.15, 0.05), np.arange(0.15, 0.2701, 0.01), 0.3, 0.35, 0.4]
    g = np.exp(-8 + b * np.tanh((eps - center) / w))
    assert analysis.critical_extension_strain(eps, g)["max_slope"] == pytest.approx(
        b / w, rel=0.01)


# -- dilution keeps the nearer of the two candidate states (build.network.dilute) -------

def _square_lattice(n):
    idx = np.arange(n * n).reshape(n, n)
    return np.concatenate([np.stack([idx.ravel(), np.roll(idx, -1, 0).ravel()], 1),
                           np.stack([idx.ravel(), np.roll(idx, -1, 1).ravel()], 1)])


def _two_core(n, bonds, alive):
    """Reference pruning: drop nodes of degree < 2 (and their bonds) until none is left."""
    alive = alive.copy()
    while True:
        deg = np.bincount(bonds[alive].ravel(), minlength=n)
        dead = deg < 2
        weak = alive & (dead[bonds[:, 0]] | dead[bonds[:, 1]])
        if not weak.any():
            nodes = deg >= 2
            return alive, 2.0 * alive.sum() / nodes.sum() if nodes.any() else 0.0
        alive &= ~weak


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("target", (3.47, 3.03, 2.61))  # no tie of two candidates
def test_dilution_returns_the_candidate_nearer_to_the_target(seed, target):
    """Removal stops at the first state with z ≤ target; of it and the state before it,
    the one nearer the target is returned (its bonds, and its z)."""
    n = 10
    bonds = _square_lattice(n)
    order = np.random.default_rng(seed).permutation(len(bonds))  # dilute's removal order
    alive = np.ones(len(bonds), bool)
    states = [_two_core(n * n, bonds, alive)]
    for b in order:
        alive[b] = False
        states.append(_two_core(n * n, bonds, alive))
        if states[-1][1] <= target:
            break
    (bonds_before, z_before), (bonds_after, z_after) = states[-2:]
    assert z_before > target >= z_after and abs(z_before - target) != abs(z_after - target)
    want_bonds, want_z = ((bonds_before, z_before) if abs(z_before - target) < abs(z_after - target)
                          else (bonds_after, z_after))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a 100-node lattice: steps ~0.05
        nodes, kept, z = dilute(n * n, bonds, target, np.random.default_rng(seed))
    assert z == pytest.approx(want_z, rel=1e-15)
    np.testing.assert_array_equal(kept, want_bonds)
    assert abs(z - target) == min(abs(z_before - target), abs(z_after - target))


# -- one row per task when another writer wins the race (store._write_unique) -----------

def test_write_is_rechecked_inside_the_lock(tmp_path):
    """Another writer inserts the task's row after the first (unlocked) check: the check
    under SQLite's write lock sees it, and nothing is written. The interleaving is forced
    by a count that lets the other writer in after its first answer."""
    path = str(tmp_path / "race.db")
    params = dict(dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=0, protocol={})
    result = sweep_tasks.rope_result(2, 4, 0.5, 1.0, 0)
    db = store.open_store(path)
    real_count = db.count
    answers = []

    def count(*args, **kwargs):
        answers.append(real_count(*args, **kwargs))
        if len(answers) == 1:
            # The other writer: its own connection, committed before ours locks.
            assert store.write_result(path, result, params) is not None
        return answers[-1]

    db.count = count
    assert store.write_result(db, result, params) is None
    assert answers == [0, 1]  # unlocked: not stored yet; locked: stored by the other
    counts = collections.Counter(row["task"] for row in store.read_rows(path))
    assert list(counts.values()) == [1]
