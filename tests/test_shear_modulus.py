"""ShearModulus: analytic lattices, both methods against each other, zero modes, rigid bodies.

Tolerances are named and justified where they are defined.
"""

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp
from ase import Atoms
from ase.build import bulk
from ase.neighborlist import neighbor_list

from asestiff import FiberCalculator, fiber_network
from asestiff.structures import packing_network
from asestiff.protocols import QuasistaticPath
from asestiff.protocols.shear import ShearModulus, shear_stress, strain_of_cell

#: Hessian G of a lattice against its closed form: the solve is direct and
#: refined once; round-off of sums of O(N) terms of O(1).
LATTICE_RTOL = 1e-12
#: Finite-difference G of a lattice at dγ = 1e-3: the secant error of
#: nonlinear springs is ~dγ² G''/6 ~ 3e-5 relative at dγ = 1e-2 (measured),
#: so ~3e-7 at 1e-3.
LATTICE_FD_RTOL = 2e-6
#: The issue's agreement of the two methods at dγ = 1e-4. Measured on these
#: samples: 1e-6 to 9e-5 (relaxation noise ~ fmax / dγ dominates there).
AGREE_RTOL = 1e-3
#: Relaxation tolerance of the states and of the ±dγ relaxations in the
#: comparisons (noise in σ(±) then ~1e-12 / dγ in G units).
FMAX = 1e-12


def _springs(atoms, l0, mu=1.0):
    """Nearest-neighbour springs (rest length = distance) of ``atoms`` as a FiberCalculator."""
    i, j, s = neighbor_list("ijS", atoms, 1.01 * l0)
    keep = i < j
    i, j, s = i[keep], j[keep], s[keep]
    d = atoms.positions[j] - atoms.positions[i] + s @ atoms.cell.array
    atoms.calc = FiberCalculator(np.stack([i, j], 1), np.linalg.norm(d, axis=1), s, mu=mu)
    return atoms


def triangular(nx, ny, a, mu=1.0):
    """2D triangular lattice of spacing ``a``, nx × ny nodes (ny even), rectangular cell."""
    pos = [((i + 0.5 * (j % 2)) * a, j * np.sqrt(3) / 2 * a, 0.0)
           for j in range(ny) for i in range(nx)]
    cell = [[nx * a, 0, 0], [0, ny * np.sqrt(3) / 2 * a, 0], [0, 0, 1]]
    atoms = Atoms(f"H{len(pos)}", positions=pos, cell=cell, pbc=(True, True, False))
    return _springs(atoms, a, mu)


def fcc(n, l0, mu=1.0):
    """3D fcc lattice of nearest-neighbour distance ``l0``, n³ cubic cells (4 atoms each)."""
    return _springs(bulk("Cu", "fcc", a=np.sqrt(2) * l0, cubic=True).repeat(n), l0, mu)


def _lattice_G(dim, l0, mu=1.0):
    """Closed forms (derivation in :func:`test_analytic_lattices`)."""
    if dim == 2:
        return np.sqrt(3) / 4 * mu / l0
    return mu / (np.sqrt(2) * l0**2)


@pytest.mark.parametrize("dim", (2, 3))
@pytest.mark.parametrize("l0", (1.0, 1.3))
def test_analytic_lattices(dim, l0):
    """Both methods give the closed-form G of a Bravais spring lattice.

    A spring of energy (μ/2)(ℓ − ℓ0)²/ℓ0 has stiffness k = μ/ℓ0. A Bravais
    lattice is centrosymmetric, so Ξ = 0 and G is the affine (Born) term of
    the unstressed lattice, C_xaxa = (1/V) Σ_bonds k ℓ0² n_x² n_a².

    2D triangular (spacing ℓ0, cell area √3 ℓ0²/2, bonds at 0°, 60°, 120°):
    Σ n_x² n_y² = 0 + 2 · (1/4)(3/4) = 3/8 per cell, so
    G = (2 / (√3 ℓ0²)) · (μ/ℓ0) ℓ0² · 3/8 = √3 μ / (4 ℓ0)  (√3/4 at μ = ℓ0 = 1).

    3D fcc (nearest-neighbour distance ℓ0, cubic cell a = √2 ℓ0 with 4 atoms
    and 24 bonds): only the 8 bonds along (±1, 0, ±1)/√2 have n_x² n_z² = 1/4,
    Σ = 2 per cubic cell, so G = C44 = (μ/ℓ0) ℓ0² · 2 / (2√2 ℓ0³) = μ / (√2 ℓ0²)
    (1/√2 at μ = ℓ0 = 1). G scales as 1/ℓ0 in 2D and 1/ℓ0² in 3D at fixed μ.
    """
    atoms = triangular(6, 6, l0) if dim == 2 else fcc(2, l0)
    want = _lattice_G(dim, l0)
    hess = ShearModulus(atoms, method="hessian").run()
    assert hess.G == pytest.approx(want, rel=LATTICE_RTOL)
    assert hess.converged and hess.details["n_zero_modes"] == dim
    fd = ShearModulus(atoms, dgamma=1e-3).run()
    assert fd.converged
    assert fd.G == pytest.approx(want, rel=LATTICE_FD_RTOL)
    # The paper's secant step dγ = 0.01 on a lattice:
    assert ShearModulus(atoms).run().G == pytest.approx(want, rel=1e-4)  # 3e-5 measured


def test_zero_modes_are_removed_exactly():
    """A rattler (no terms) and a dangling node (one spring: one floppy rotation in 2D)
    leave G unchanged; each is counted, and the residual certifies the solve."""
    base = triangular(6, 6, 1.0)
    calc = base.calc
    extra = np.array([[0.3, 0.4, 0.0],  # rattler: no bond
                      [0.5 * np.cos(0.5), 0.5 * np.sin(0.5), 0.0]])  # dangling off atom 0
    atoms = base.copy()
    atoms.extend(Atoms("H2", positions=extra))
    bonds = np.vstack([calc.bonds, [[0, len(base) + 1]]])
    shifts = np.vstack([calc.shifts, [[0, 0, 0]]])
    atoms.calc = FiberCalculator(bonds, np.append(calc.rest_lengths, 0.5), shifts, mu=1.0)
    res = ShearModulus(atoms, method="hessian").run()
    assert res.G == pytest.approx(np.sqrt(3) / 4, rel=LATTICE_RTOL)
    assert res.details["zero_modes"] == dict(translations=2, empty_rows=2, pivots=1, marginal=0)
    assert res.details["n_zero_modes"] == 5
    assert res.details["residual"] < 1e-12 and res.converged
    fd = ShearModulus(atoms, dgamma=1e-3).run()
    assert fd.G == pytest.approx(np.sqrt(3) / 4, rel=LATTICE_FD_RTOL)


# -- random networks ---------------------------------------------------------------------

def _relaxed(atoms, eps, gamma=0.0):
    path = QuasistaticPath(atoms)
    path.strain(eps, gamma)
    res = path.relax(FMAX, 100000)
    assert res.converged
    return path


@pytest.fixture(scope="module", params=(2, 3))
def network(request):
    """A diluted packing network with bending (κ = 1e-4), relaxed at ε = 0.1, γ0 = 0.03."""
    dim = request.param
    atoms = (packing_network(dim=3, L=5, z=4.0, seed=0) if dim == 3
             else packing_network(dim=2, L=8, z=3.2, seed=0))
    return _relaxed(atoms, 0.1, 0.03)


def test_network_methods_agree(network):
    """Hessian G = finite-difference G at dγ = 1e-4 to 1e-3, and the secant's error
    shrinks as dγ² (symmetric difference of a smooth σ(γ): no contact changes)."""
    hess = ShearModulus(network, method="hessian").run()
    assert hess.converged and hess.details["residual"] < 1e-10
    assert hess.details["n_negative_pivots"] == 0
    assert (hess.eps, hess.gamma) == pytest.approx((0.1, 0.03), abs=1e-14)
    fd = ShearModulus(network, dgamma=1e-4, fmax=FMAX).run()
    assert fd.converged
    assert fd.G == pytest.approx(hess.G, rel=AGREE_RTOL)
    # Below dγ ~ 3e-3 the error is the dγ² term (measured ratios 0.085-0.12 per
    # factor 3.33, against 0.09); at 1e-2 higher orders still matter (the error can
    # change sign there at γ0 = 0.03 in 3D).
    err = [abs(ShearModulus(network, dgamma=dg, fmax=FMAX).run().G - hess.G)
           for dg in (3e-3, 1e-3, 3e-4)]
    assert err[1] < 0.2 * err[0] and err[2] < 0.2 * err[1]


def test_network_hessian_against_dense_pseudo_inverse(network):
    """The sparse solve with pinned zero modes equals the dense pseudo-inverse formula."""
    atoms = network.atoms
    xi, born = atoms.calc.nonaffine_force(atoms)
    h = atoms.calc.get_hessian(atoms).toarray()
    w, v = la.eigh(h)
    nonzero = w > 1e-10 * w.max()
    assert (~nonzero).sum() == network.dim  # translations only
    proj = v[:, nonzero].T @ xi.ravel()
    want = (born - np.sum(proj**2 / w[nonzero])) / network.volume
    got = ShearModulus(network, method="hessian").run().G
    assert got == pytest.approx(want, rel=1e-8)


def test_input_is_left_unchanged(network):
    atoms = network.atoms
    x, cell = atoms.positions.copy(), atoms.cell.array.copy()
    for method in ("hessian", "finite-difference"):
        ShearModulus(atoms, method=method, reference_cell=network.reference_cell).run()
        assert np.array_equal(atoms.positions, x) and np.array_equal(atoms.cell.array, cell)


def test_failed_relaxation_is_reported(network):
    with pytest.warns(RuntimeWarning, match="did not converge"):
        res = ShearModulus(network, steps=2).run()
    assert not res.converged
    assert not res.details["converged_plus"] and not res.details["converged_minus"]


def test_unrelaxed_state_is_warned_about():
    atoms = triangular(6, 6, 1.0)
    atoms.positions[:, :2] += np.random.default_rng(0).normal(0, 1e-3, (len(atoms), 2))
    with pytest.warns(RuntimeWarning, match="not relaxed"):
        ShearModulus(atoms, method="hessian").run()


# -- rigid inclusions -------------------------------------------------------------------------

@pytest.fixture(scope="module", params=(2, 3))
def composite(request):
    """A composite with attached inclusions, relaxed at ε = −0.05."""
    dim = request.param
    atoms = (fiber_network(z=4.0, phi0=0.3, L=6, dim=3, seed=1) if dim == 3
             else fiber_network(z=3.2, phi0=0.3, L=10, dim=2, seed=1))
    return _relaxed(atoms, -0.05)


def test_composite_stress_is_the_filter_path_derivative(composite):
    """σ of :func:`shear_stress` = (1/V) dH/dγ along the filter's affine path (anchors
    rigid), by central differences; the virial alone is not."""
    path = composite.copy()
    filt, state = path.rigid, path.save()
    sigma = shear_stress(path.atoms, filt)
    virial = path.atoms.get_stress()[4 if path.dim == 3 else 5]

    def energy(g):
        path.restore(state)
        path.strain(-0.05, g)
        return path.atoms.get_potential_energy()

    # h = 1e-7: both samples have a centre-node contact within ~1e-5 of touching,
    # where the one-sided repulsion makes the energy only C¹, so the quotient
    # converges slowly (measured, 2D: the repulsion part 4.8e-6, 5.3e-7, 1.1e-7,
    # 1.035e-7, 1.035e-7 at h = 1e-4 ... 1e-8; 3D total 5e-1, 3e-2, 8e-5 relative
    # at 1e-4, 1e-5, 1e-6); round-off at 1e-7 is ulp(E) / (h V) ~ 1e-9 of σ.
    h = 1e-7
    want = (energy(h) - energy(-h)) / (2 * h * composite.volume)
    assert sigma == pytest.approx(want, rel=1e-4)
    # The inclusions' stress is not small: the virial misses it by > 10 %.
    assert abs(virial - want) > 0.1 * abs(want)


def test_composite_methods_agree(composite):
    hess = ShearModulus(composite, method="hessian").run()
    assert hess.converged and hess.details["residual"] < 1e-10
    fd = ShearModulus(composite, dgamma=1e-4, fmax=FMAX).run()
    assert fd.converged
    assert fd.G == pytest.approx(hess.G, rel=AGREE_RTOL)


def test_linear_response_predictor_reaches_the_same_state_sooner(composite):
    # The ±dγ relaxations started from −u dγ (u = H⁺Ξ) end where the affine starts end.
    plain = ShearModulus(composite, dgamma=1e-3, fmax=FMAX).run()
    pred = ShearModulus(composite, dgamma=1e-3, fmax=FMAX, predictor=True).run()
    assert pred.converged and pred.details["predictor"] and not plain.details["predictor"]
    assert pred.G == pytest.approx(plain.G, rel=1e-6)
    nit = lambda sm: sm.details["nit_plus"] + sm.details["nit_minus"]
    assert nit(pred) < nit(plain)


def test_composite_hessian_against_dense_pseudo_inverse():
    """3D composite with floppy modes besides the translations (measured: 2 with 0.3's
    sample, 1 with 0.4's): the pinned sparse solve equals the dense pseudo-inverse in the
    filter's coordinates."""
    atoms = fiber_network(z=4.0, phi0=0.3, L=6, dim=3, seed=1)
    res = ShearModulus(atoms, method="hessian").run()
    floppy = res.details["zero_modes"]["pivots"]
    assert floppy >= 1 and res.converged
    copy = atoms.copy()
    copy.calc = atoms.calc.copy()
    path = QuasistaticPath(copy)
    filt = path.rigid
    xi_atoms, born = path.atoms.calc.nonaffine_force(path.atoms)
    h = filt.get_hessian().toarray()
    xi = filt.nonaffine_force(xi_atoms, rebase=False)
    born += filt.born_correction(xi_atoms, rebase=False)
    w, v = la.eigh(h)
    nonzero = w > 1e-10 * w.max()
    assert (~nonzero).sum() == 3 + floppy  # the translations and the floppy modes
    proj = v[:, nonzero].T @ xi
    assert np.abs(v[:, ~nonzero].T @ xi).max() < 1e-12 * np.abs(xi).max()
    want = (born - np.sum(proj**2 / w[nonzero])) / path.volume
    assert res.G == pytest.approx(want, rel=1e-8)


# -- API --------------------------------------------------------------------------------------

def test_results_api():
    atoms = triangular(4, 4, 1.0)
    sm = ShearModulus(atoms, method="hessian")
    assert "not run" in repr(sm)
    with pytest.raises(RuntimeError, match="run"):
        sm.G
    assert sm.run() is sm
    d = sm.to_dict()
    assert d["G"] == sm.G and d["method"] == "hessian" and d["n_zero_modes"] == 2
    assert "G=0.433013" in repr(sm)


@pytest.mark.parametrize("kwargs, name", [
    (dict(method="secant"), "method"),
    (dict(dgamma=0.0), "dgamma"),
    (dict(dgamma=-0.01), "dgamma"),
    (dict(dgamma=np.nan), "dgamma"),
    (dict(dgamma=np.inf), "dgamma"),
    (dict(dgamma="x"), "dgamma"),
    (dict(fmax=np.nan), "fmax"),
    (dict(fmax=0.0), "fmax"),
    (dict(steps=0), "steps"),
    (dict(pivot_tol=2.0), "pivot_tol"),
    (dict(predictor="yes"), "predictor"),
])
def test_bad_input(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ShearModulus(triangular(4, 4, 1.0), **kwargs)


def test_cell_must_be_a_protocol_strain():
    atoms = triangular(4, 4, 1.0)
    ref = atoms.cell.array.copy()
    cell = ref.copy()
    cell[0, 1] += 0.1  # shear of y along x: not Λ(γ, ε)
    atoms.set_cell(cell, scale_atoms=True)
    with pytest.raises(ValueError, match="reference_cell"):
        ShearModulus(atoms, reference_cell=ref)
    assert strain_of_cell(ref, ref, 2) == (0.0, 0.0)


def _triangle_with_a_collinear_node(delta):
    """2D Hessian (8 dofs) of springs k = 1 at zero tension: a rigid triangle A, B, C and a
    node M halfway on A-B, whose transverse direction t is a zero mode; −δ t tᵀ added."""
    x = np.array([[0.0, 0.0], [2.0, 2.0], [2.0, -1.0], [1.0, 1.0]])  # A, B, C, M
    bonds = [(0, 2), (1, 2), (0, 3), (3, 1)]
    h = np.zeros((8, 8))
    for i, j in bonds:
        n = (x[j] - x[i]) / np.linalg.norm(x[j] - x[i])
        block = np.outer(n, n)
        for a, b, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            h[2 * a:2 * a + 2, 2 * b:2 * b + 2] += sign * block
    t = np.zeros(8)
    t[6:8] = np.array([1.0, -1.0]) / np.sqrt(2)
    return h, h - delta * np.outer(t, t)


@pytest.mark.parametrize("delta, marginal, negative", [
    (1e-15, 0, 0),   # a zero pivot
    (1e-13, 0, 0),   # cancelled exactly by the detection shift: still a zero pivot
    (1e-8, 1, 0),    # a marginal mode: pinned, counted
    (1e-3, 0, 1),    # a real negative curvature: the state is not a minimum
])
def test_marginal_modes_are_pinned_and_real_negative_ones_reported(delta, marginal, negative):
    from asestiff.protocols.shear import linear_shear_modulus
    h0, h = _triangle_with_a_collinear_node(delta)
    w = np.random.default_rng(3).normal(size=8)
    xi = h0 @ w                                   # orthogonal to every zero mode of h0
    translations = np.arange(8).reshape(4, 2)
    g, info = linear_shear_modulus(sp.csr_matrix(h), xi, 10.0, 1.0, translations)
    assert info["zero_modes"]["marginal"] == marginal
    assert info["n_negative_pivots"] == negative
    if not negative:
        # Pinning a dof of a zero mode is exact; of a marginal mode (curvature −δ) it
        # leaves a residual and an error in G of order δ (here 1e-8 of the diagonal).
        assert info["residual"] < max(1e-12, 10 * delta)
        assert g == pytest.approx(10.0 - w @ h0 @ w, rel=max(1e-12, 10 * delta))


@pytest.mark.parametrize("det, unstable", [(-1e-9, 0), (-1e-3, 1)])
def test_a_negative_pivot_is_judged_by_its_eigenvalue(det, unstable):
    # Two rows (2D): row 0 stiff (the pinned translation row), row 1 the block
    # [[a, b], [b, c]], a = 1e-4, c = 1, of determinant det: its negative eigenvalue is
    # ≈ det / (a + c), but the pivot of the dof eliminated second is det / a or det / c,
    # 1e-5 of that dof's own diagonal either way at det = −1e-9. As in a composite whose
    # kinked node can turn about its fiber at no cost (curvature −3.4e-8, pivot −1.2e-5),
    # that is a marginal mode, not an instability; det = −1e-3 is one.
    from asestiff.protocols.shear import linear_shear_modulus
    a, c = 1e-4, 1.0
    h = np.diag([10.0, 10.0, 0.0, 0.0])
    h[2:, 2:] = [[a, np.sqrt(a * c - det)], [np.sqrt(a * c - det), c]]
    w = np.array([0.0, 0.0, 0.3, -0.2])
    g, info = linear_shear_modulus(sp.csr_matrix(h), h @ w, 10.0, 1.0,
                                   np.arange(4).reshape(2, 2))
    assert info["n_negative_pivots"] == unstable
    assert info["n_marginal_negative"] == 1 - unstable
    assert info["zero_modes"]["marginal"] == 0           # not pinned: the solve is exact
    assert g == pytest.approx(10.0 - w @ h @ w, rel=1e-9)
    # A response along the marginal mode (Ξ its eigenvector: u = Ξ / λ) is not trusted.
    lam, vec = np.linalg.eigh(h)
    _, loaded = linear_shear_modulus(sp.csr_matrix(h), vec[:, 0], 10.0, 1.0,
                                     np.arange(4).reshape(2, 2))
    assert lam[0] < 0 and loaded["n_negative_pivots"] == 1


def test_marginal_mode_is_pinned_not_called_unstable():
    # L = 6, φ0 = 0.3 at ε = 0.1: one node between two collinear bonds has a transverse
    # curvature of −2e-9 (quartic energy along it): a marginal mode, pinned; G unchanged.
    atoms = fiber_network(z=4.0, phi0=0.3, L=6, seed=0)
    path = QuasistaticPath(atoms)
    path.relax(1e-10, 100000)
    path.strain(0.1)
    assert path.relax(1e-10, 100000).converged
    hess = ShearModulus(path, method="hessian").run()
    # Whether the mode comes out marginal or a zero pivot depends on round-off (other
    # BLAS builds relax to another last digit); neither is an instability.
    assert hess.converged and hess.details["n_negative_pivots"] == 0
    assert hess.details["residual"] < 1e-8
    fd = ShearModulus(path, dgamma=1e-4, fmax=FMAX).run()
    assert fd.G == pytest.approx(hess.G, rel=1e-3)
