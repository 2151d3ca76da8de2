"""ShearStiffening: σ(γ), K(γ) and γ_c of small networks under quasistatic simple shear.

Samples: a 2D z = 3.2 network (L = 12, 130 nodes), a 3D z = 4 network (L = 6) and a 3D
composite (L = 6, φ0 = 0.3: the rigid-body path of σ), κ = 1e-4. Tolerances are named
and justified where they are defined; the measured values are quoted next to them.
"""

import json

import numpy as np
import pytest

from asestiff import ShearModulus, ShearStiffening, fiber_network
from asestiff.cli import main
from asestiff.protocols import QuasistaticPath
from asestiff.protocols.stiffening import critical_shear_strain

#: Spacing of the close steps where K is checked against dσ/dγ (absolute in γ).
CLOSE = 1e-3
#: The grid: the default 10 steps per decade from 1e-3 to 1, plus two close steps after
#: its γ = 0.01 (bending plateau) and γ = 10^-0.3 ≈ 0.5 (stretching regime).
CENTRES = (0.01, 10**-0.3)
#: K (linear response) against the central difference of σ over ±CLOSE: the truncation
#: error CLOSE² K''/(6K) is < 1e-6 here, the noise of σ from fmax = 1e-10 below
#: ~1e-4 of K·CLOSE. Measured: 7e-7 to 7e-5.
FD_RTOL = 1e-3
#: σ(γ1)/γ1 against G0 at γ1 = 1e-3 for bare networks: K itself rises by O(γ²) on the
#: plateau. Measured: 3e-4 (2D), 5e-4 (3D).
SLOPE_RTOL = 2e-3
#: σ(γ1) − σ(0) against the trapezoid γ1 (K(0) + K(γ1))/2, second order in γ1.
#: Measured: 4e-6, 2e-6, 3e-5 (composite, whose K rises 2 % by γ = 1e-3).
TRAPEZOID_RTOL = 2e-4


def _grid():
    extra = [c + k * CLOSE for c in CENTRES for k in (1, 2)]
    return np.unique(np.round(np.r_[np.logspace(-3, 0, 31), extra], 12))


SAMPLES = {
    "2d": dict(z=3.2, phi0=0.0, L=12, dim=2, seed=1),
    "3d": dict(z=4.0, phi0=0.0, L=6, dim=3, seed=0),
    "3d-composite": dict(z=4.0, phi0=0.3, L=6, dim=3, seed=1),
}


@pytest.fixture(scope="module", params=sorted(SAMPLES))
def curve(request):
    atoms = fiber_network(**SAMPLES[request.param])
    run = ShearStiffening(atoms, _grid()).run()
    return request.param, atoms, run, run.arrays()


def test_small_strain_stress_is_linear_with_slope_G0(curve):
    name, atoms, run, a = curve
    assert run.converged
    # G0 is the linear-response modulus of the unstrained sample (the relaxed built state).
    assert run.G0 == pytest.approx(ShearModulus(atoms, method="hessian").run().G, rel=1e-9)
    g, s, k = a["gamma"], a["sigma"], a["K"]
    assert g[0] == 0 and np.all(s[1:] > 0)          # σ > 0: the network resists γ > 0
    assert s[1] - s[0] == pytest.approx(g[1] * 0.5 * (k[0] + k[1]), rel=TRAPEZOID_RTOL)
    if name != "3d-composite":  # composites sit at the onset of stiffening already
        assert s[1] / g[1] == pytest.approx(run.G0, rel=SLOPE_RTOL)


def test_linear_response_K_is_the_finite_difference_of_sigma(curve):
    _, _, _, a = curve
    for c in CENTRES:
        j = int(np.argmin(np.abs(a["gamma"] - (c + CLOSE))))
        assert a["gamma"][j + 1] - a["gamma"][j - 1] == pytest.approx(2 * CLOSE)
        assert a["K_fd"][j] == pytest.approx(a["K"][j], rel=FD_RTOL), c


def test_subisostatic_network_stiffens_from_bending_to_stretching(curve):
    name, _, run, a = curve
    # Measured K(1)/G0: 438 (2D), 766 (3D), 418 (composite); γ_c 0.28, 0.36, 0.076.
    assert a["K"][-1] / run.G0 > 100
    assert a["gamma"][1] < run.gamma_c < a["gamma"][-1]
    # The threshold onset (K = 2 G0) comes before the steepest rise (0.16 against 0.28 in 2D).
    assert run.onset_strain(2.0) < run.gamma_c
    if name != "3d-composite":
        # Below γ_c bending carries the energy, at γ = 1 stretching (measured: H_S/H
        # ≤ 0.005 below γ_c/3, ≥ 0.989 at γ = 1).
        shares = a["stretch_fraction"]
        assert shares[(a["gamma"] > 0) & (a["gamma"] < run.gamma_c / 3)].max() < 0.05
        assert shares[-1] > 0.9


def test_bending_modulus_sets_the_plateau_not_the_stiffened_modulus():
    """κ × 100 raises G0 ~κ (bending-dominated: measured ×76 from κ = 1e-4 to 1e-2, ×99.6
    from 1e-6 to 1e-4) but not K at γ = 1, where stretching dominates (measured ×1.04).

    The upper bound is exact: the relaxed modulus is a minimum over nonaffine fields of
    energies linear in κ, so G0(κ) is concave with G0(0) ≥ 0 and G0(100 κ) ≤ 100 G0(κ).
    """
    runs = [ShearStiffening(fiber_network(**SAMPLES["2d"], kappa=kappa)).run()
            for kappa in (1e-4, 1e-2)]
    ratio = runs[1].G0 / runs[0].G0
    assert 50 < ratio <= 100 * (1 + 1e-9)
    k1 = [r.arrays()["K"][-1] for r in runs]
    assert k1[1] / k1[0] == pytest.approx(1.0, abs=0.25)


def test_uniaxial_strain_is_held_during_the_shear():
    """Compression softens the network's G0 and extension stiffens it (measured 2.95e-4,
    3.52e-4, 4.50e-4 at ε = −0.05, 0, 0.05); σ(0) ≠ 0 under ε, so K is dσ/dγ, not σ/γ."""
    g0 = {}
    for eps in (-0.05, 0.0, 0.05):
        run = ShearStiffening(fiber_network(**SAMPLES["2d"]), [1e-3], eps=eps).run()
        assert run.converged and (run.final_path.eps, run.final_path.gamma) == (eps, 1e-3)
        s, k = run.arrays()["sigma"], run.arrays()["K"]
        assert (s[1] - s[0]) / 1e-3 == pytest.approx(0.5 * (k[0] + k[1]), rel=TRAPEZOID_RTOL)
        g0[eps] = run.G0
    assert g0[-0.05] < g0[0.0] < g0[0.05]


def test_critical_strain_of_a_known_curve():
    """log K = 3 tanh(log(γ/γc)/0.3): the inflection of log K(log γ) is γc exactly."""
    g = np.logspace(-3, 0, 31)
    k = np.exp(3 * np.tanh(np.log(g / 0.2) / 0.3))
    assert critical_shear_strain(g, k)["gamma_c"] == pytest.approx(0.2, rel=0.02)
    assert np.isnan(critical_shear_strain(g, np.ones_like(g))["gamma_c"])  # no stiffening
    assert np.isnan(critical_shear_strain(g, np.exp(g**2 * 20))["gamma_c"])  # rises at the end
    assert np.isnan(critical_shear_strain(g[:2], k[:2])["gamma_c"])


def test_sweep_steps_relaxes_and_stops():
    path = QuasistaticPath(fiber_network(**SAMPLES["2d"]))
    seen = path.sweep([(0.0, 0.01), (0.0, 0.02), (0.0, 0.03)],
                      lambda p, res: (p.gamma, res.converged), 1e-10, 10_000,
                      stop=lambda rec: rec[0] >= 0.02)
    assert seen == [(0.01, True), (0.02, True)] and path.gamma == 0.02


@pytest.mark.parametrize("kwargs, name", [
    (dict(gammas=[0.1, 0.05]), "gammas"), (dict(gammas=[0.0, 0.1]), "gammas"),
    (dict(gammas=[[0.1]]), "gammas"), (dict(gammas=[np.nan]), "gammas"),
    (dict(gammas=["a"]), "gammas"),
    (dict(gamma_min=0.0), "gamma_min"), (dict(gamma_min=1.0, gamma_max=0.5), "gamma_max"),
    (dict(n_gamma=1), "n_gamma"), (dict(eps=-1.0), "eps"), (dict(eps="x"), "eps"),
    (dict(d_eps=0.0), "d_eps"), (dict(fmax=0.0), "fmax"), (dict(steps=0), "steps"),
    (dict(relax=dict(nope=1)), "relax"), (dict(callback=3), "callback"),
])
def test_bad_input(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ShearStiffening(fiber_network(z=4.0, phi0=0.0, L=5, seed=0), **kwargs)


def test_results_before_run_raise_and_input_is_left_unchanged():
    atoms = fiber_network(z=4.0, phi0=0.0, L=5, seed=0)
    x0 = atoms.positions.copy()
    run = ShearStiffening(atoms, [1e-3, 1e-2])
    with pytest.raises(RuntimeError, match="run"):
        run.gamma_c
    run.run()
    assert np.array_equal(atoms.positions, x0) and "reference_cell" not in atoms.info
    with pytest.raises(ValueError, match="factor"):
        run.onset_strain(1.0)


def test_cli_prints_the_table_and_writes_json_and_figure(tmp_path, capsys):
    out, figs = tmp_path / "ss.json", tmp_path / "figs"
    argv = ["shear-stiffening", "--dim", "2", "--L", "12", "--z", "3.2", "--seed", "1",
            "--n-gamma", "7", "--out", str(out), "--outdir", str(figs)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "gamma_c = " in text and "K(gamma = 1) / G0 = " in text
    data = json.loads(out.read_text())
    assert data["parameters"]["z"] == 3.2 and len(data["steps"]["gamma"]) == 8
    assert data["steps"]["K"][-1] / data["G0"] > 100
    assert [p.suffix for p in figs.iterdir()] == [".png"]


@pytest.mark.parametrize("argv, flag", [
    (["--gamma-min", "0.5", "--gamma-max", "0.1"], "--gamma-max"),
    (["--z", "6"], "--z"),
    (["--out", "x.txt"], "--out"),
])
def test_cli_bad_arguments(argv, flag, capsys):
    assert main(["shear-stiffening", "--dim", "2", "--L", "5"] + argv) == 2
    err = capsys.readouterr().err
    assert flag in err and "Traceback" not in err


def test_plot_draws_K_against_sigma_and_gamma(curve):
    """plot() (STYLE.md 7): two panels, K/G0 against σ/G0 and K against γ, from the run's
    own arrays, γ_c marked where it is resolved."""
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    _, _, run, arrays = curve
    axes = run.plot()
    assert len(axes) == 2
    xs = [np.asarray(line.get_xdata(), float) for line in axes[1].lines]
    assert any(np.array_equal(x, arrays["gamma"][arrays["gamma"] > 0]) or
               np.array_equal(x, arrays["gamma"]) for x in xs)
    plt.close("all")
