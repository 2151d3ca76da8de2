"""Rheology of the composite: Γ, the strain sweep with G per step, its sweep rows, analysis.

Physics checks at small L (the paper's trends, not its numbers): an empty z = 4
network softens under compression and stiffens under extension while H_S/H
rises from ≪ 1 to ≈ 1; with inclusions at φ0 = 0.4, G has a minimum under
compression and rises after it, and Γ falls, then rises with G.
"""

import math
import warnings

import numpy as np
import pytest

from asestiff import Rheology, RheologySweep, fiber_network, nonaffinity, store
from asestiff import analysis
from asestiff.cell import deformation_gradient
from asestiff.protocols.rheology import bridging_bonds


# -- Γ ---------------------------------------------------------------------------------

def test_nonaffinity_of_an_affine_field_is_zero():
    rng = np.random.default_rng(0)
    x0 = rng.uniform(0, 10, (20, 3))
    lam = deformation_gradient(0.0, -0.2, 3)
    assert nonaffinity(x0 @ lam.T, x0 @ lam.T, 2.0, -0.2) == 0.0
    # A uniform translation is not a rearrangement (each set is centred).
    assert nonaffinity(x0 @ lam.T + [1.0, -2.0, 0.5], x0 @ lam.T, 2.0, -0.2) == pytest.approx(
        0.0, abs=1e-28)


def test_nonaffinity_of_one_displaced_particle():
    # Particle 0 moved by δ: after centring, ⟨|du|²⟩ = |δ|² (K − 1)/K².
    rng = np.random.default_rng(1)
    k, r, eps = 10, 2.0, -0.1
    xa = rng.uniform(0, 10, (k, 2))
    delta = np.array([0.3, -0.4])
    x = xa.copy()
    x[0] += delta
    expected = (delta @ delta) * (k - 1) / k**2 / (r * r * eps * eps)
    assert nonaffinity(x, xa, r, eps) == pytest.approx(expected, rel=1e-13)
    assert math.isnan(nonaffinity(np.zeros((0, 3)), np.zeros((0, 3)), r, eps))


@pytest.mark.parametrize("args, name", [
    ((np.zeros((3, 3)), np.zeros((4, 3)), 2.0, 0.1), "positions"),
    ((np.zeros((3, 3)), np.zeros((3, 3)), 0.0, 0.1), "r"),
    ((np.zeros((3, 3)), np.zeros((3, 3)), 2.0, 0.0), "eps"),
    ((np.zeros((3, 3)), np.zeros((3, 3)), 2.0, float("nan")), "eps"),
])
def test_nonaffinity_bad_input(args, name):
    with pytest.raises(ValueError, match=name):
        nonaffinity(*args)


# -- the sweep of one sample ----------------------------------------------------------

@pytest.fixture(scope="module")
def empty_network_curve():
    atoms = fiber_network(z=4.0, phi0=0.0, L=6, seed=0)
    return Rheology(atoms, d_eps=0.1, eps_min=-0.3, eps_max=0.4, dgamma=0.003,
                    method=("finite-difference", "hessian")).run()


def test_empty_network_softens_in_compression_and_stiffens_in_extension(empty_network_curve):
    rheo = empty_network_curve
    a = rheo.arrays()
    np.testing.assert_allclose(a["eps"], [-0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.4],
                               atol=1e-12)
    assert rheo.converged
    g0 = rheo.G0
    assert g0 == a["G"][3] and g0 > 0
    # Compression softens: G falls below G0 (to a plateau ~G0/4 here at ε ≤ −0.2).
    assert a["G"][0] < a["G"][2] < 0.6 * g0 and a["G"][1] < a["G"][2]
    # Extension stiffens, by orders of magnitude (bending → stretching).
    assert np.all(np.diff(a["G"][3:]) > 0)
    assert a["G"][-1] > 100 * g0
    # H_S/H: ≪ 1 at small extension, ≈ 1 once stretched; no share at ε = 0 (no energy).
    hs = a["stretch_fraction"]
    assert math.isnan(hs[3])
    assert hs[4] < 0.1 and hs[-1] > 0.9
    np.testing.assert_allclose(a["stretch_fraction"][[0, 1, 2, 4, 5, 6, 7]]
                               + a["bend_fraction"][[0, 1, 2, 4, 5, 6, 7]]
                               + a["repulsion_fraction"][[0, 1, 2, 4, 5, 6, 7]], 1.0,
                               rtol=1e-12)
    # No inclusions: no Γ; the largest stretch grows under extension.
    assert np.all(np.isnan(a["nonaffinity"]))
    assert a["max_stretch"][-1] > a["max_stretch"][4] > 1.0
    assert rheo.eps_jam is None


def test_both_moduli_are_recorded_and_agree_where_smooth(empty_network_curve):
    a = empty_network_curve.arrays()
    np.testing.assert_array_equal(a["G"], a["G_fd"])
    assert np.all(a["G_hessian_negative_pivots"] == 0)
    assert np.all(a["G_hessian_residual"] < 1e-8)
    # No contacts in an empty network: the secant differs from the linear modulus
    # only by the O(dγ²) curvature of σ(γ), at dγ = 0.003 below 2 % (at the paper's
    # 0.01 up to 10 % at the onset of stiffening, ε = 0.2, of this sample).
    np.testing.assert_allclose(a["G_fd"], a["G_hessian"], rtol=0.02)


def test_inclusions_give_a_minimum_and_nonaffinity_rises_with_stiffening():
    # φ0 = 0.3 at L = 8 (seed 1 of asestiff 0.4's builder): softening, a minimum, then
    # stiffening (paper, Fig. 4a); 0.3's sample was φ0 = 0.4, seed 0, whose 0.4
    # counterpart stiffens from the first step. Γ's fall and rise (the inset of 4b) is
    # not tested at this size: one sample's Γ stays within 0.34-0.40 along the branch,
    # and where its minimum falls depends on the CPU the kernels are compiled for (the
    # Xeon of asestiff 0.4-0.6: interior; AMD EPYC znver3: at ε = −0.05, the last step;
    # NUMBA_CPU_NAME=generic: at −0.2). It is shown at L = 15 over seeds in
    # docs/figures (fig4_stats/fig4b_HS.png, 15 seeds).
    atoms = fiber_network(z=4.0, phi0=0.3, L=8, seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        rheo = Rheology(atoms, branch="compression", d_eps=0.05, eps_min=-0.3,
                        method="hessian").run()
    a = rheo.arrays()
    eps, g, gamma = a["eps"], a["G"], a["nonaffinity"]
    assert np.all(a["converged"])
    e_min, g_min, interior = analysis.softening_minimum(eps, g)
    assert interior and -0.15 < e_min < 0 and g_min < rheo.G0
    assert g[0] > 3 * rheo.G0  # stiffened well beyond G0 at ε = −0.3
    strained = eps != 0
    assert np.all(np.isfinite(gamma[strained]) & (gamma[strained] > 0))
    assert np.isnan(gamma[~strained]).all()  # no nonaffinity without a strain
    assert np.all(a["n_contacts"][:-1] >= 1)
    # max ℓ/ℓ0 without the segments between two inclusions, at the last step, from the
    # final state's bonds (a loop over them: both ends in bodies, different ones).
    final = rheo.final_path.atoms
    body = final.arrays["body"]
    length, _ = final.calc.bond_tensions(final)
    stretch = length / final.calc.rest_lengths
    fibers = [k for k, (i, j) in enumerate(final.calc.bonds)
              if not (body[i] >= 0 and body[j] >= 0 and body[i] != body[j])]
    assert a["max_stretch_fibers"][0] == pytest.approx(stretch[fibers].max(), rel=1e-12)
    assert np.all(a["max_stretch_fibers"] <= a["max_stretch"])
    np.testing.assert_array_equal(bridging_bonds(final), np.isin(np.arange(len(stretch)),
                                                                 fibers, invert=True))


def test_callback_and_jamming_stop():
    # L = 8: at L = 6 the cell is too thin for an inclusion of radius 2 below ε = −0.28.
    atoms = fiber_network(z=4.0, phi0=0.3, L=8, seed=0)
    seen = []
    rheo = Rheology(atoms, branch="compression", d_eps=0.1, eps_min=-0.4, jam_fraction=0.1,
                    method="hessian", callback=lambda b, r, p: seen.append((b, r["eps"])))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        rheo.run()
    steps = rheo.steps
    assert seen[0] == ("zero", 0.0)
    # Stopped after the first step with H_R/H above the (low) jamming fraction.
    jammed = [s for s in steps if s["repulsion_fraction"] > 0.1]
    assert rheo.eps_jam == pytest.approx(max(s["eps"] for s in jammed))
    assert len(jammed) == 1
    assert min(s["eps"] for s in steps) == rheo.eps_jam
    assert rheo.final_path.eps == pytest.approx(rheo.eps_jam)


def test_input_atoms_are_left_unchanged():
    atoms = fiber_network(z=4.0, phi0=0.0, L=5, seed=0)
    x, cell = atoms.positions.copy(), atoms.cell.array.copy()
    Rheology(atoms, branch="extension", d_eps=0.1, eps_max=0.1, method="hessian").run()
    np.testing.assert_array_equal(atoms.positions, x)
    np.testing.assert_array_equal(atoms.cell.array, cell)


@pytest.mark.parametrize("kwargs, name", [
    (dict(branch="shear"), "branch"),
    (dict(d_eps=0.0), "d_eps"),
    (dict(d_eps=-0.01), "d_eps"),
    (dict(eps_min=0.1), "eps_min"),
    (dict(eps_max=-0.1), "eps_max"),
    (dict(jam_fraction=0.0), "jam_fraction"),
    (dict(method="secant"), "method"),
    (dict(method=("hessian", "hessian")), "method"),
    (dict(dgamma=0.0), "dgamma"),
    (dict(fmax=float("nan")), "fmax"),
    (dict(steps=0), "steps"),
    (dict(callback=3), "callback"),
    (dict(d_eps=0.2, eps_min=-0.1, branch="compression"), "d_eps"),
    (dict(d_eps=0.6, eps_max=0.5), "d_eps"),
])
def test_bad_input(kwargs, name):
    atoms = fiber_network(z=4.0, phi0=0.0, L=5, seed=0)
    with pytest.raises(ValueError, match=name):
        Rheology(atoms, **kwargs)


def test_a_strained_start_is_read_off_the_cell_and_refused():
    """A composite strained by RigidBodyFilter.apply_strain (which records the
    reference cell): its path knows the strain, and Rheology, which starts at
    ε = 0, refuses it instead of labelling it ε = 0."""
    from asestiff import QuasistaticPath, RigidBodyFilter

    atoms = fiber_network(z=4.0, phi0=0.3, L=6, seed=0)
    RigidBodyFilter(atoms).apply_strain(-0.1, 0.05)
    path = QuasistaticPath(atoms)
    assert (path.eps, path.gamma) == (pytest.approx(-0.1, abs=1e-12),
                                      pytest.approx(0.05, abs=1e-12))
    with pytest.raises(ValueError, match="strained"):
        Rheology(atoms)
    del atoms.info["reference_cell"]  # this cell as zero strain
    assert QuasistaticPath(atoms).eps == 0.0
    Rheology(atoms)


def test_results_before_run_raise():
    rheo = Rheology(fiber_network(z=4.0, phi0=0.0, L=5, seed=0))
    with pytest.raises(RuntimeError, match="run"):
        rheo.G0


# -- sweeps and rows ------------------------------------------------------------------

PROTOCOL = dict(d_eps=0.1, eps_min=-0.2, eps_max=0.2, method=["finite-difference", "hessian"])


def test_sweep_rows_resume_and_curves(tmp_path):
    db = str(tmp_path / "fiber.db")
    sweep = RheologySweep([0.0], L=5, samples=2, db=db, protocol=PROTOCOL, workers=1,
                          progress=False)
    keys = [key for key, _ in sweep.tasks()]
    assert len(keys) == len(set(keys)) == 4  # 2 seeds × 2 branches
    sweep.run()
    assert (sweep.n_done, sweep.n_failed) == (4, 0)
    again = RheologySweep([0.0], L=5, samples=2, db=db, protocol=PROTOCOL, workers=1,
                          progress=False).run()
    assert (again.n_done, again.n_skipped) == (0, 4)
    rows = sweep.rows()
    assert len(rows) == 4
    row = rows[0]
    assert row["model"] == "fiber" and row["L"] == 5 and row["attached"] is True
    assert row["force_tol"] == 1e-10 and row["method"] == "finite-difference,hessian"
    for name in ("eps", "G", "G_fd", "G_hessian", "stretch_fraction", "nonaffinity"):
        assert name in row["data"]["steps"]
    curves = analysis.rheology_curves(rows)
    assert len(curves) == 2 and [c["seed"] for c in curves] == [0, 1]
    for curve in curves:
        np.testing.assert_allclose(curve["eps"], [-0.2, -0.1, 0.0, 0.1, 0.2], atol=1e-12)
        assert curve["branches"] == "compression,extension"
        assert curve["G0"] == curve["G"][2]
    # Another protocol is another task; the rows of the first stay.
    other = RheologySweep([0.0], L=5, samples=1, db=db, branches=("extension",),
                          protocol=dict(PROTOCOL, d_eps=0.2), workers=1, progress=False)
    assert not set(k for k, _ in other.tasks()) & set(keys)


@pytest.mark.parametrize("kwargs, name", [
    (dict(phi0=[0.8]), "phi0"),
    (dict(phi0=[0.1], dim=1), "dim"),
    (dict(phi0=[0.1], L=2), "L"),
    (dict(phi0=[0.1], z=[1.5]), "z"),
    (dict(phi0=[0.1], kappa=[-1.0]), "kappa"),
    (dict(phi0=[0.1], attached="yes"), "attached"),
    (dict(phi0=[0.1], branches=("up",)), "branches"),
    (dict(phi0=[0.1], samples=0), "samples"),
    (dict(phi0=[0.1], protocol=dict(seed=3)), "protocol"),
    (dict(phi0=[0.1], protocol=[1]), "protocol"),
])
def test_sweep_bad_input(kwargs, name, tmp_path):
    with pytest.raises(ValueError, match=name):
        RheologySweep(db=str(tmp_path / "x.db"), workers=1, **kwargs)


def test_fiber_schema_keys_differ_from_rope_keys():
    params = dict(dim=3, L=15, z=4.0, phi0=0.4, kappa=1e-4, attached=True,
                  branch="compression", seed=0)
    k1 = store.task_key(params, schema=store.FIBER_SCHEMA)
    k2 = store.task_key(dict(params, branch="extension"), schema=store.FIBER_SCHEMA)
    k3 = store.task_key(dict(params, attached=False), schema=store.FIBER_SCHEMA)
    assert len({k1, k2, k3}) == 3


# -- analysis -------------------------------------------------------------------------

def test_critical_extension_strain_of_a_known_curve():
    # log G = a + b tanh((ε − ε*)/w): the inflection of log G is at ε*.
    eps = np.arange(0.0, 0.61, 0.02)
    for center in (0.2, 0.31):
        log_g = -8 + 3 * np.tanh((eps - center) / 0.08)
        hs = 1 / (1 + np.exp(-(eps - 0.25) / 0.03))
        out = analysis.critical_extension_strain(eps, np.exp(log_g), hs)
        assert out["inflection"] == pytest.approx(center, abs=0.003)
        assert out["half_stretch"] == pytest.approx(0.25, abs=0.002)
    # Compression points and non-positive G are ignored; never ½ gives NaN.
    out = analysis.critical_extension_strain(np.r_[-0.1, eps], np.r_[5.0, np.exp(log_g)],
                                             np.r_[0.9, 0.1 + 0 * eps])
    assert out["inflection"] == pytest.approx(0.31, abs=0.003)
    assert math.isnan(out["half_stretch"])


def test_linear_and_log_inflections_of_a_sigmoid_rise():
    """G = G_κ + A / (1 + exp(−(ε − ε1)/w)): on a linear axis the steepest rise is at ε1;
    log G rises fastest earlier, where the μ branch first outgrows G_κ (for G_κ ≪ A,
    ε1 − w ln(A/G_κ)/2 to leading order). A rise cut off by the range gives its last
    interval and says so."""
    eps = np.arange(0.0, 0.601, 0.01)
    g_kappa, amp, w, eps1 = 1e-4, 1.0, 0.03, 0.3
    g = g_kappa + amp / (1 + np.exp(-(eps - eps1) / w))
    out = analysis.critical_extension_strain(eps, g)
    assert out["inflection_linear"] == pytest.approx(eps1, abs=0.002)
    assert out["inflection_linear_interior"]
    # d²log G/dε² = 0 solved on a fine grid: where the log reading must land
    fine = np.linspace(0, 0.6, 60001)
    log_g = np.log(g_kappa + amp / (1 + np.exp(-(fine - eps1) / w)))
    expected = fine[np.argmax(np.gradient(log_g, fine))]
    assert expected < eps1 - 0.1
    assert out["inflection"] == pytest.approx(expected, abs=0.005)
    cut = analysis.critical_extension_strain(eps[eps <= 0.2], g[eps <= 0.2])
    assert not cut["inflection_linear_interior"]
    assert cut["inflection_linear"] == pytest.approx(0.195, abs=1e-9)


def test_softening_minimum():
    eps = np.linspace(-0.4, 0.0, 17)
    g = np.exp(30 * (eps + 0.13) ** 2)
    e_min, g_min, interior = analysis.softening_minimum(eps, g)
    assert interior and e_min == pytest.approx(-0.13, abs=1e-9) and g_min == pytest.approx(1)
    assert analysis.softening_minimum(eps, np.exp(-eps))[2] is False


def test_rope_critical_strain_interpolates_in_lambda_c():
    rows = [dict(model="rope", dim=3, n=1000, phi0=0.3, lambda_c=lc, seed=s, eps_c=e)
            for lc, values in ((1.2, (-0.20, -0.22)), (1.3, (-0.26, -0.28)))
            for s, e in enumerate(values)]
    rows.append(dict(model="rope", dim=3, n=1000, phi0=0.3, lambda_c=1.2, seed=9))  # no ε_c
    at = analysis.rope_critical_strain(rows, 0.3, 1.2)
    assert at["mean"] == pytest.approx(-0.21) and at["n_samples"] == 2
    mid = analysis.rope_critical_strain(rows, 0.3, 1.25)
    assert mid["mean"] == pytest.approx(-0.24) and mid["lambda_c_values"] == [1.2, 1.3]
    with pytest.raises(ValueError, match="lambda_c"):
        analysis.rope_critical_strain(rows, 0.3, 1.4)
    with pytest.raises(ValueError, match="phi0"):
        analysis.rope_critical_strain(rows, 0.5, 1.2)


def test_rope_critical_strain_uses_the_newest_version():
    """Rows of an older minor version are not averaged in, nor used where the newer
    sweep lacks a lambda_c (its samples are other packings, maybe with old bugs)."""
    def row(version, lc, e):
        return dict(model="rope", dim=3, n=1000, phi0=0.3, lambda_c=lc, eps_c=e,
                    version=version)
    rows = [row("0.3.1", 1.2, -0.50), row("0.3.1", 1.3, -0.60), row("0.5.0", 1.2, -0.20),
            row("0.5.2", 1.2, -0.22), row("0.10.0", 1.3, -0.9)]
    # 0.10 > 0.5 (numerically, not as text): only its λ_c = 1.3 is there
    assert analysis.rope_critical_strain(rows, 0.3, 1.3)["mean"] == pytest.approx(-0.9)
    with pytest.raises(ValueError, match="of asestiff 0.10"):
        analysis.rope_critical_strain(rows, 0.3, 1.2)
    newest = analysis.rope_critical_strain(rows[:4], 0.3, 1.2)
    assert newest["mean"] == pytest.approx(-0.21) and newest["version"] == "0.5"
    with pytest.raises(ValueError, match="lambda_c"):
        analysis.rope_critical_strain(rows[:4], 0.3, 1.25)  # 0.5 has no 1.3
    pooled = analysis.rope_critical_strain(rows[:4], 0.3, 1.25, versions="all")
    assert pooled["version"] is None and pooled["n_samples"] == 4
    with pytest.raises(ValueError, match="versions"):
        analysis.rope_critical_strain(rows, 0.3, 1.2, versions="newest")


def test_collapse_spread():
    eps_c = np.array([-0.1, -0.2, -0.3])
    perfect = analysis.collapse_spread(0.5 * eps_c, eps_c)
    assert perfect["spread_scaled"] == pytest.approx(0.0, abs=1e-15)
    assert perfect["spread_eps"] == pytest.approx(0.5)
    assert perfect["ratio"] == pytest.approx(0.0, abs=1e-15)
    assert math.isnan(analysis.collapse_spread([-0.1], [-0.2])["ratio"])


def test_curves_merge_reruns_that_differ_in_chosen_protocol_keys():
    def row(branch, eps, protocol, eps_jam=None):
        steps = dict(eps=np.array(eps), G=np.array(eps) + 1.0)
        r = dict(model="fiber", dim=3, L=15, z=4.0, phi0=0.5, kappa=1e-4, attached=True,
                 seed=0, version="0.3.1", branch=branch, protocol=protocol,
                 data=dict(steps=steps))
        if eps_jam is not None:
            r["eps_jam"] = eps_jam
        return r
    a, b = '{"d_eps":0.025}', '{"d_eps":0.025,"jam_fraction":0.95}'
    rows = [row("compression", [-0.05, -0.025, 0.0], a, eps_jam=-0.05),
            row("extension", [0.0, 0.025], a),
            row("compression", [-0.1, -0.075, -0.05, -0.025, 0.0], b)]
    assert len(analysis.rheology_curves(rows, merge=())) == 2
    # the default merges the branch-only keys: one sample, as `asestiff plot` counts it
    assert analysis.BRANCH_KEYS == ("eps_min", "eps_max", "jam_fraction")
    assert len(analysis.rheology_curves(rows)) == 1
    (curve,) = analysis.rheology_curves(rows, merge=("jam_fraction",))
    np.testing.assert_allclose(curve["eps"], [-0.1, -0.075, -0.05, -0.025, 0.0, 0.025])
    assert curve["eps_jam"] is None  # the rerun that went further did not jam
    assert curve["branches"] == "compression,extension" and curve["n_rows"] == 3


def test_curves_join_rows_that_lack_a_newer_field():
    """A branch row written before a per-step field existed joins its sample's curve: the
    field is NaN at its steps (asestiff 0.5 added max_stretch_fibers between two rows)."""
    def row(branch, eps, **extra):
        steps = dict(eps=np.array(eps), G=np.array(eps) + 1.0, **extra)
        return dict(model="fiber", dim=3, L=15, z=4.0, phi0=0.4, kappa=1e-4, attached=True,
                    seed=1, version="0.5.0", branch=branch, protocol='{"d_eps":0.025}',
                    data=dict(steps=steps))
    rows = [row("compression", [-0.05, -0.025, 0.0]),
            row("extension", [0.0, 0.025, 0.05], max_stretch_fibers=np.array([1.0, 1.1, 1.2]))]
    (curve,) = analysis.rheology_curves(rows)
    np.testing.assert_allclose(curve["eps"], [-0.05, -0.025, 0.0, 0.025, 0.05])
    np.testing.assert_allclose(curve["G"], curve["eps"] + 1.0)
    # ε = 0 comes from the compression row (sorted first), which lacks the field.
    np.testing.assert_array_equal(curve["max_stretch_fibers"],
                                  [np.nan, np.nan, np.nan, 1.1, 1.2])


def test_curves_mask_moduli_that_did_not_converge():
    """A G whose step says it failed (a negative pivot: the state is a saddle) is NaN in the
    curve, per method, so it enters no mean or minimum; 'keep' gives the stored values."""
    eps = np.array([-0.05, -0.025, 0.0, 0.025])
    steps = dict(eps=eps, G=np.array([0.5, 9.0, 1.0, 2.0]),
                 G_converged=np.array([True, False, True, True]),
                 G_fd=np.array([0.5, 9.0, 1.0, 2.0]),
                 G_fd_converged=np.array([True, False, True, True]),
                 G_hessian=np.array([0.4, 0.3, 0.9, 7.0]),
                 G_hessian_converged=np.array([True, True, True, False]))
    row = dict(model="fiber", dim=3, L=15, z=4.0, phi0=0.4, kappa=1e-4, attached=True,
               seed=0, version="0.5.0", branch="both", protocol='{"d_eps":0.025}',
               data=dict(steps=steps))
    (curve,) = analysis.rheology_curves([row])
    np.testing.assert_array_equal(curve["G"], [0.5, np.nan, 1.0, 2.0])
    np.testing.assert_array_equal(curve["G_fd"], [0.5, np.nan, 1.0, 2.0])
    np.testing.assert_array_equal(curve["G_hessian"], [0.4, 0.3, 0.9, np.nan])
    assert curve["n_masked"] == 1 and curve["G0"] == 1.0
    # the spurious 9.0 would have been a maximum between two lower values
    e_min, _, _ = analysis.softening_minimum(curve["eps"], curve["G"])
    assert e_min == pytest.approx(-0.05)
    (kept,) = analysis.rheology_curves([row], unconverged="keep")
    np.testing.assert_array_equal(kept["G"], steps["G"])
    with pytest.raises(ValueError, match="unconverged"):
        analysis.rheology_curves([row], unconverged="drop")


def test_curves_keep_the_newest_version_of_a_sample():
    """A sample recomputed by a later minor version counts once (its newest curve), unless
    ``versions='all'``; other seeds of the older version stay."""
    def row(seed, version, g):
        steps = dict(eps=np.array([0.0, 0.025]), G=np.array([g, 2 * g]))
        return dict(model="fiber", dim=3, L=15, z=4.0, phi0=0.4, kappa=1e-4, attached=True,
                    seed=seed, version=version, branch="extension",
                    protocol='{"d_eps":0.025}', data=dict(steps=steps))
    rows = [row(1, "0.4.0", 1.0), row(1, "0.5.0", 1.5), row(0, "0.3.1", 3.0)]
    curves = analysis.rheology_curves(rows)
    assert [(c["seed"], c["version"], c["G0"]) for c in curves] == [(0, "0.3", 3.0),
                                                                    (1, "0.5", 1.5)]
    assert len(analysis.rheology_curves(rows, versions="all")) == 3
    # Seed 0 built as another network by a later version (another n_atoms): two samples.
    rows[2]["n_atoms"] = 3094
    rows.append(dict(row(0, "0.5.0", 2.0), n_atoms=3124))
    assert [(c["seed"], c["version"]) for c in analysis.rheology_curves(rows)] == [
        (0, "0.3"), (0, "0.5"), (1, "0.5")]
    with pytest.raises(ValueError, match="versions"):
        analysis.rheology_curves(rows, versions="newest")


def test_a_sample_takes_each_branch_from_the_newest_version_that_has_it():
    """The Fig. 4 store's case: a seed's compression recomputed by 0.9, its extension
    only by 0.7 (both at or after the pin): one curve with both branches, each from one
    version (never mixed within a branch), ε = 0 from the newest."""
    def row(version, branch, eps, g, converged=None):
        steps = dict(eps=np.array(eps), G=np.array(g))
        if converged is not None:
            steps["G_converged"] = np.array(converged)
        return dict(model="fiber", dim=3, L=15, z=4.0, phi0=0.2, kappa=1e-4, attached=True,
                    seed=0, version=version, branch=branch, protocol='{"d_eps":0.025}',
                    data=dict(steps=steps))
    rows = [row("0.9.0", "compression", [0.0, -0.025, -0.05], [1.0, 0.8, 0.7]),
            row("0.7.0", "compression", [0.0, -0.025, -0.05, -0.075], [1.1, 0.9, 0.6, 0.5]),
            row("0.7.0", "extension", [0.0, 0.025, 0.05], [1.1, 2.0, 4.0],
                converged=[True, True, False])]
    (curve,) = analysis.rheology_curves(rows)
    np.testing.assert_array_equal(curve["eps"], [-0.05, -0.025, 0.0, 0.025, 0.05])
    # compression from 0.9 alone (0.7's deeper -0.075 is not mixed in), extension from 0.7
    np.testing.assert_array_equal(curve["G"], [0.7, 0.8, 1.0, 2.0, np.nan])
    assert curve["G0"] == 1.0 and curve["versions"] == ("0.9", "0.7")
    assert curve["n_masked"] == 1 and curve["branches"] == "compression,extension"
    assert len(analysis.rheology_curves(rows, versions="all")) == 2


def test_empty_network_extension_and_predicted_strains_from_rows():
    """The Python API of what `asestiff plot` and tutorial 3 print: ε_c,ext of the φ0 = 0
    extension curves (each reading, mean ± sd over samples, the networks they come from)
    and the rope model's ε_c(φ0, λ_c = 1 + ε_c,ext), interpolated between stored λ_c."""
    eps = np.arange(0.0, 0.61, 0.02)

    def curve(seed, center, phi0=0.0, branches="extension"):
        log_g = -8 + 3 * np.tanh((eps - center) / 0.08)
        return dict(phi0=phi0, seed=seed, version="0.8", branches=branches, dim=3, L=10,
                    z=4.0, kappa=1e-4, attached=True, eps=eps, G=np.exp(log_g),
                    stretch_fraction=1 / (1 + np.exp(-(eps - center) / 0.03)))

    curves = [curve(0, 0.2), curve(1, 0.24), curve(2, 0.3, phi0=0.3),
              curve(3, 0.5, branches="compression")]
    out = analysis.empty_network_extension(curves)
    assert out["n"] == 2 and out["networks"] == {(3, 10, 4.0, 1e-4, True)}
    assert out["inflection"] == pytest.approx(0.22, abs=0.003)
    assert out["inflection_sd"] == pytest.approx(np.std([0.2, 0.24], ddof=1), abs=0.003)
    assert out["half_stretch"] == pytest.approx(0.22, abs=0.003)
    assert analysis.empty_network_extension(curves[2:]) is None

    rope = [dict(model="rope", dim=3, n=30, phi0=0.3, lambda_c=lam, seed=s, eps_c=e + 0.01 * s,
                 version="0.6.0") for lam, e in ((1.2, -0.4), (1.3, -0.5)) for s in range(3)]
    found, notes = analysis.predicted_critical_strains(rope, [0.0, 0.3, 0.4], 0.25)
    assert set(found) == {0.3} and found[0.3]["mean"] == pytest.approx(-0.44)
    assert len(notes) == 1 and "0.4" in notes[0]
    assert analysis.predicted_critical_strains(rope, [0.3], float("nan")) == ({}, ["no eps_c,ext"])


def test_a_finer_first_segment_of_strain():
    """fine_d_eps / fine_until: steps of 0.0025 below |ε| = 0.025, then the coarse grid,
    all of whose strains are kept; without them the grid is k·d_eps bit for bit; a run
    measures every strain of the schedule in each branch."""
    from asestiff import Rheology, fiber_network

    atoms = fiber_network(z=4.0, phi0=0.0, L=6, seed=0)
    plain = Rheology(atoms, d_eps=0.025, eps_min=-0.05, eps_max=0.05, method="hessian")
    assert plain.strains(-0.1).tolist() == [k * 0.025 for k in range(1, 5)]
    fine = Rheology(atoms, d_eps=0.025, eps_min=-0.05, eps_max=0.05, method="hessian",
                    fine_d_eps=0.0025, fine_until=0.01)
    np.testing.assert_allclose(fine.strains(0.05), [0.0025, 0.005, 0.0075, 0.025, 0.05],
                               rtol=1e-12)
    assert "fine_d_eps=0.0025, fine_until=0.01" in repr(fine)
    assert "fine" not in repr(plain)
    fine.run()
    eps = fine.arrays()["eps"]
    np.testing.assert_allclose(eps, [-0.05, -0.025, -0.0075, -0.005, -0.0025, 0.0, 0.0025,
                                     0.005, 0.0075, 0.025, 0.05], atol=1e-12)
    assert fine.to_dict()["fine_d_eps"] == 0.0025 and fine.to_dict()["fine_until"] == 0.01
    assert "fine_d_eps" not in plain.run().to_dict()  # rows without it are as before


@pytest.mark.parametrize("kwargs, name", [
    (dict(fine_d_eps=0.0025), "fine_d_eps and fine_until"),
    (dict(fine_until=0.01), "fine_d_eps and fine_until"),
    (dict(fine_d_eps=0.05, fine_until=0.1), "fine_d_eps must be in"),
    (dict(fine_d_eps=0.005, fine_until=0.005), "fine_until must be larger"),
    (dict(fine_d_eps=float("nan"), fine_until=0.01), "fine_d_eps"),
])
def test_a_finer_first_segment_is_checked(kwargs, name):
    from asestiff import Rheology, fiber_network

    atoms = fiber_network(z=4.0, phi0=0.0, L=6, seed=0)
    with pytest.raises(ValueError, match=name):
        Rheology(atoms, d_eps=0.025, eps_min=-0.05, eps_max=0.05, **kwargs)
