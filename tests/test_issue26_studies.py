"""The issue-26 study scripts' physics: the gap-set rope slack (benchmarks/rope_gap_slack.py),
the per-step nonaffinity (benchmarks/gamma_increment.py), and the pairing of composite
transitions across stores."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from asestiff import RopeCalculator, rope_packing
from asestiff.cell import deformation_gradient

ROOT = Path(__file__).resolve().parents[1]


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def gap():
    return _script("rope_gap_slack")


@pytest.fixture(scope="module")
def gamma():
    return _script("gamma_increment")


def test_gap_slack_is_the_network_strain_between_the_surfaces(gap):
    atoms, g, lam = gap.gap_slack_sample(0.3, 0, eps_c_ext=0.2, n=64)
    ref = rope_packing(3, 64, 0.3, 0, lambda_c=1.0).calc
    l0 = ref.rest_lengths
    i, j = ref.ropes.T
    surface_gap = l0 - ref.radii[i] - ref.radii[j]
    assert np.all(surface_gap > -1e-12)          # an overlap-free packing
    # A rope turns taut when the network between the surfaces is extended by eps_c,ext.
    np.testing.assert_allclose(atoms.calc.rest_lengths, l0 + 0.2 * np.maximum(surface_gap, 0))
    np.testing.assert_allclose(lam, atoms.calc.rest_lengths / l0)
    assert atoms.calc.lambda_c == 1.0
    assert np.all((lam >= 1.0) & (lam < 1.2))     # below the paper's uniform 1 + eps_c,ext
    np.testing.assert_allclose(g, surface_gap / l0)


def test_gap_slack_energy_is_the_papers_with_a_slack_per_rope(gap):
    atoms, _, lam = gap.gap_slack_sample(0.3, 1, eps_c_ext=0.3, n=64)
    calc = atoms.calc
    l0 = calc.rest_lengths / lam
    stretched = atoms.copy()
    stretched.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, calc.shifts,
                                    mu=calc.mu, mu_p=calc.mu_p, lambda_c=1.0)
    # Dilate by 25 %: every contact opens, and the ropes longer than their slack pull.
    stretched.set_cell(atoms.cell * 1.25, scale_atoms=True)
    d = stretched.positions[calc.ropes[:, 1]] - stretched.positions[calc.ropes[:, 0]]
    d += calc.shifts @ stretched.cell.array
    ell = np.linalg.norm(d, axis=1)
    slack = lam * l0
    expected = 0.5 * calc.mu * np.sum(np.where(ell > slack, (ell - slack) ** 2 / slack, 0.0))
    assert expected > 0
    assert stretched.calc.get_property("energy_repulsion", stretched) == 0.0
    assert stretched.get_potential_energy() == pytest.approx(expected, rel=1e-10)


def test_step_nonaffinity_vanishes_for_an_affine_path_and_starts_as_gamma(gamma):
    rng = np.random.default_rng(3)
    x0 = rng.uniform(0, 10, (30, 3))
    lam = deformation_gradient(0.0, -0.05, 3)
    # An affine step has no nonaffine part (the formula the script applies step by step).
    assert gamma.nonaffinity(x0 @ lam.T, x0 @ lam.T, 2.0, -0.05) == 0.0
    c, n_inc = gamma.curve(2, 12, 3.0, 0.3, seed=0, eps_min=-0.075)
    assert n_inc > 0 and len(c["eps"]) == 3
    # The first step is taken from eps = 0, so both readings agree there.
    assert c["Gamma_step"][0] == pytest.approx(c["Gamma"][0], rel=1e-12)
    np.testing.assert_allclose(c["Gamma"], c["Gamma_paper"], rtol=1e-10)
    assert np.all(np.isfinite(c["Gamma_step"])) and np.all(c["Gamma_step"] > 0)


def test_composite_transitions_take_each_value_from_the_last_store_that_resolves_it(
        gap, monkeypatch):
    eps = np.array([0.0, -0.025, -0.05, -0.075, -0.1])
    coarse = dict(phi0=0.4, seed=0, eps=eps, G=np.array([1.0, 0.5, 0.8, 1.5, 3.0]),
                  stretch_fraction=np.array([np.nan, 0.1, 0.3, 0.6, 0.8]))
    fine_eps = np.array([0.0, -0.01, -0.02, -0.03])
    fine = dict(phi0=0.4, seed=0, eps=fine_eps, G=np.array([1.0, 0.6, 0.4, 0.7]),
                stretch_fraction=np.array([np.nan, 0.1, 0.2, 0.3]))
    stores = {"coarse": [coarse], "fine": [fine]}
    monkeypatch.setattr(gap.store, "read_rows", lambda db, **kw: db)
    monkeypatch.setattr(gap.analysis, "rheology_curves", lambda db: stores[db])
    (mins, halves), = gap.composite_transitions(["coarse", "fine"]).values()
    assert len(mins) == len(halves) == 1
    # The minimum from the finer store (near -0.02), H_S/H = 1/2 from the coarse one, which
    # alone reaches it (-0.075).
    assert -0.03 < mins[0] < -0.01
    assert halves[0] == -0.075
    (mins, _), = gap.composite_transitions(["fine", "coarse"]).values()
    assert -0.05 < mins[0] < -0.01 and not math.isnan(mins[0])


def test_gap_slack_prediction_file_round_trip(gap, tmp_path, capsys):
    out = tmp_path / "eps_c.json"
    gap.main(["--phi0", "0.45", "--seeds", "0", "1", "--n", "64", "--write", str(out)])
    doc = json.loads(out.read_text())
    assert doc["eps_c_ext"] == 0.189 and "slack 1 + 0.189 g0/l0" in doc["what"]
    (entry,) = doc["eps_c"].values()
    assert list(doc["eps_c"]) == ["0.45"] and entry["samples"] == 1 and entry["mean"] < 0
    capsys.readouterr()
    gap.main(["--from", str(out)])
    assert f"0.45: {entry['mean']:+.3f}" in capsys.readouterr().out


def test_energy_fractions_in_compression_order_and_network_fraction():
    """benchmarks/energy_fractions.py: the fractions come in the order the sample was
    compressed (ε = −dε first, ε ≥ 0 left out), and H_S/(H_S + H_B) is the network's own
    stretching fraction, 1 when bending is gone whatever the repulsion's share."""
    module = _script("energy_fractions")
    curve = {"eps": np.array([-0.2, -0.1, 0.0, 0.1]),
             "stretch_fraction": np.array([0.5, 0.8, np.nan, 0.3]),
             "bend_fraction": np.array([0.0, 0.1, np.nan, 0.7]),
             "repulsion_fraction": np.array([0.5, 0.1, np.nan, 0.0])}
    eps, s, b, r, network = module.fractions(curve)
    assert eps.tolist() == [-0.1, -0.2]
    assert s.tolist() == [0.8, 0.5] and r.tolist() == [0.1, 0.5]
    assert network == pytest.approx([0.8 / 0.9, 1.0])
    np.testing.assert_allclose(s + b + r, 1.0)


def test_uniform_slack_is_the_papers_lambda_c_on_the_same_sample(gap):
    atoms, g, lam = gap.gap_slack_sample(0.3, 2, eps_c_ext=0.2, n=64, slack="uniform")
    ref = rope_packing(3, 64, 0.3, 2, lambda_c=1.2)
    np.testing.assert_allclose(lam, 1.2)
    np.testing.assert_allclose(atoms.calc.rest_lengths, 1.2 * ref.calc.rest_lengths)
    # The per-rope rest lengths at lambda_c = 1 give the paper's energy at lambda_c = 1.2.
    for a in (atoms, ref):
        a.set_cell(a.cell * 1.3, scale_atoms=True)
    assert atoms.get_potential_energy() > 0
    assert atoms.get_potential_energy() == pytest.approx(ref.get_potential_energy(), rel=1e-10)
    np.testing.assert_allclose(atoms.get_forces(), ref.get_forces(), rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="slack"):
        gap.gap_slack_sample(0.3, 2, eps_c_ext=0.2, n=64, slack="centre")


def test_uniform_column_reads_only_a_uniform_file(gap, tmp_path):
    lam, column = gap.uniform_column(None, 0.189)
    assert lam == 1.19 and column is gap.UNIFORM[1.19]
    good, bad = tmp_path / "u.json", tmp_path / "g.json"
    good.write_text(json.dumps(dict(slack="uniform", eps_c_ext=0.3,
                                    eps_c={"0.4": dict(mean=-0.3, sd=0.01, samples=5)})))
    bad.write_text(json.dumps(dict(eps_c_ext=0.189, eps_c={})))
    assert gap.uniform_column(str(good), 0.189) == (1.3, {0.4: -0.3})
    with pytest.raises(ValueError, match="--uniform"):
        gap.uniform_column(str(bad), 0.189)
