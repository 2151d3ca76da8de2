"""The rope model end to end at small sizes: samples, compression, critical strains.

Physics checked here (paper, "Rope model"): ε_j follows φ0/φ_j − 1; a dilute
3D sample is still floppy at ε = −0.3 while φ0 = 0.3 carries tension before
it jams; a larger slack λ_c delays ε_c but not ε_j.
"""

import ase.io
import numpy as np
import pytest

from asestiff import LBFGS, UniaxialCompression, rope_packing
from asestiff.structures.rope_packing import GROWTH_ENERGY_TOL, PHI_MAX
from asestiff.calculators import RopeCalculator
from asestiff.cell import cell_volume

PHI_J = {2: 0.84, 3: 0.64}
#: ε_j against φ0/φ_j − 1 for 2D N = 400 (dε = −0.02 refined 4×: a grid of 0.005).
#: Measured deviations ε_j − (φ0/0.84 − 1) over seeds 0–5 (this code, issue 11):
#: φ0 = 0.6: −0.004, −0.004, −0.009, +0.001, −0.004, −0.004; φ0 = 0.7: −0.003,
#: +0.002, −0.003, −0.003, −0.008, −0.008. The sample-to-sample scatter of φ_j at
#: N = 400 dominates; 0.015 is the largest |deviation| seen (0.009) plus one refined
#: step (0.005), rounded up. (It was 0.04, ten times the deviation of seed 0.)
EPS_J_TOL = 0.015
#: The same in 3D, N = 300, φ0 = 0.3, dε = −0.02 with the default coarsen = 4 (ε_j
#: refined back to the 0.02 grid): ε_j = −0.54 for seeds 0–4 against −0.531 (law
#: with φ_j = 0.64); one strain step (0.02) covers it.
EPS_J_TOL_3D = 0.02


@pytest.mark.parametrize("dim, n, phi0", [(2, 200, 0.75), (3, 200, 0.5)])
def test_growth_reaches_phi0_without_overlap(dim, n, phi0):
    atoms = rope_packing(dim, n, phi0, seed=3)
    radii = atoms.arrays["radii"]
    vol = np.sum(np.pi * radii**2) if dim == 2 else np.sum(4 / 3 * np.pi * radii**3)
    assert vol / cell_volume(atoms.cell.array, dim) == pytest.approx(phi0, rel=1e-12)
    record = atoms.info["packing"]
    assert record["energy_per_particle"] <= GROWTH_ENERGY_TOL
    assert record["max_overlap"] < 1e-10
    # A fresh calculator (fresh lists, not the one the growth relaxed with): the
    # energy is zero up to the documented tolerance and equals the attached one's.
    calc = atoms.calc
    fresh = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, calc.shifts,
                           mu=calc.mu, mu_p=calc.mu_p, lambda_c=calc.lambda_c)
    e_fresh = fresh.get_potential_energy(atoms)
    assert e_fresh <= n * GROWTH_ENERGY_TOL
    assert e_fresh == pytest.approx(atoms.get_potential_energy(), rel=1e-12, abs=1e-300)
    assert fresh.get_property("energy_rope", atoms) == 0.0  # ropes start at rest length
    # The ropes are the Delaunay edges at rest: every rope exactly at its rest length.
    x = atoms.positions[:, :dim]
    d = x[calc.ropes[:, 1]] - x[calc.ropes[:, 0]] + calc.shifts[:, :dim] @ atoms.cell.array[:dim, :dim]
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), calc.rest_lengths, rtol=1e-12)


def test_delaunay_topology_counts():
    atoms2 = rope_packing(2, 300, 0.7, seed=1)
    assert len(atoms2.calc.ropes) == 3 * 300  # periodic triangulation: exactly 3N edges
    atoms3 = rope_packing(3, 300, 0.2, seed=1)
    degree = 2 * len(atoms3.calc.ropes) / 300
    assert 14.5 < degree < 16.5  # random points: ≈ 15.5


def test_reproducible_by_seed():
    a = rope_packing(2, 60, 0.6, seed=7)
    b = rope_packing(2, 60, 0.6, seed=7)
    c = rope_packing(2, 60, 0.6, seed=8)
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.calc.ropes, b.calc.ropes)
    assert not np.allclose(a.positions, c.positions)


@pytest.mark.parametrize("dim, phi0", [(2, 0.0), (2, -0.1), (2, PHI_MAX[2] + 0.01),
                                       (3, PHI_MAX[3] + 0.01), (3, 1.2)])
def test_invalid_phi0_is_rejected(dim, phi0):
    with pytest.raises(ValueError, match="phi0"):
        rope_packing(dim, 50, phi0, seed=0)


@pytest.mark.parametrize("kwargs, name", [(dict(dim=4), "dim"), (dict(n=2), "n"),
                                          (dict(lambda_c=0.0), "lambda_c")])
def test_bad_sample_arguments(kwargs, name):
    args = dict(dim=2, n=50, phi0=0.5, seed=0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        rope_packing(**args)


@pytest.mark.parametrize("kwargs, name", [(dict(d_eps=0.01), "d_eps"), (dict(eps_max=-1.0), "eps_max"),
                                          (dict(fmax=0), "fmax"),
                                          (dict(repulsion_share=1.5), "repulsion_share"),
                                          (dict(floppy_fraction=1.5), "floppy_fraction"),
                                          (dict(floppy_fraction=0.0), "floppy_fraction"),
                                          (dict(trajectory="x.pdb"), "trajectory")])
def test_bad_protocol_arguments(kwargs, name, tmp_path):
    atoms = rope_packing(2, 30, 0.6, seed=0)
    if "trajectory" in kwargs:
        kwargs = dict(trajectory=str(tmp_path / kwargs["trajectory"]))
        with pytest.raises(ValueError, match=name):
            UniaxialCompression(atoms, **kwargs).run()
        return
    with pytest.raises(ValueError, match=name):
        UniaxialCompression(atoms, **kwargs)


@pytest.mark.parametrize("phi0", [0.6, 0.7])
def test_eps_j_follows_the_jamming_law_2d(phi0):
    atoms = rope_packing(2, 400, phi0, seed=0)
    comp = UniaxialCompression(atoms, d_eps=-0.02, refine=4, coarsen=1).run()
    assert comp.converged
    assert comp.eps_j is not None
    assert abs(comp.eps_j - (phi0 / PHI_J[2] - 1)) < EPS_J_TOL
    # Refinement lies within the coarse step that first showed jamming.
    assert comp.eps_j_coarse - 1e-12 <= comp.eps_j < comp.eps_j_coarse + 0.02
    # Stretching comes first: tension propagates before the sample jams.
    assert comp.eps_c is not None and comp.eps_c > comp.eps_j


@pytest.mark.parametrize("seed", [0, 1])
def test_dilute_3d_sample_is_floppy_at_eps_minus_0_3(seed):
    atoms = rope_packing(3, 300, 0.15, seed=seed)
    comp = UniaxialCompression(atoms, d_eps=-0.05, eps_max=-0.3).run()
    assert comp.converged
    assert comp.steps["eps"][-1] == pytest.approx(-0.3)
    assert np.all(comp.steps["energy_density"] <= comp.energy_threshold)
    assert comp.eps_c is None and comp.eps_j is None


def test_3d_tension_propagates_before_jamming_at_phi0_0_3():
    atoms = rope_packing(3, 300, 0.3, seed=0)
    comp = UniaxialCompression(atoms, d_eps=-0.02).run()
    assert comp.converged
    assert comp.eps_c is not None and comp.eps_j is not None
    assert abs(comp.eps_c) < abs(comp.eps_j)
    assert abs(comp.eps_j - (0.3 / PHI_J[3] - 1)) < EPS_J_TOL_3D
    first = int(np.argmax(comp.steps["energy_density"] > comp.energy_threshold))
    assert comp.steps["rope_fraction"][first] > 0.9  # onset is stretching dominated


def test_larger_slack_delays_eps_c_but_not_eps_j():
    results = {}
    for lambda_c in (1.0, 1.15):
        atoms = rope_packing(2, 150, 0.7, seed=2, lambda_c=lambda_c)
        results[lambda_c] = UniaxialCompression(atoms, d_eps=-0.01).run()
    lo, hi = results[1.0], results[1.15]
    assert lo.eps_c is not None and hi.eps_c is not None
    assert hi.eps_c < lo.eps_c  # more compression needed
    assert abs(hi.eps_j - lo.eps_j) <= 0.01 + 1e-12  # "unchanged": within one step


def test_refinement_leaves_the_coarse_run_unchanged():
    atoms_a = rope_packing(2, 80, 0.7, seed=4)
    atoms_b = atoms_a.copy()
    atoms_b.calc = RopeCalculator(atoms_a.calc.radii, atoms_a.calc.ropes,
                                  atoms_a.calc.rest_lengths, atoms_a.calc.shifts)
    plain = UniaxialCompression(atoms_a, d_eps=-0.03, coarsen=1).run()
    refined = UniaxialCompression(atoms_b, d_eps=-0.03, refine=3, coarsen=1).run()
    assert np.array_equal(plain.steps["energy_density"], refined.steps["energy_density"])
    assert plain.eps_j_coarse == refined.eps_j_coarse and plain.eps_c_coarse == refined.eps_c_coarse
    assert refined.eps_j_coarse - 1e-12 <= refined.eps_j < refined.eps_j_coarse + 0.03
    assert len(refined.refinements) >= 1


def test_bisection_and_scan_refine_within_the_coarse_step():
    """Bisection needs ⌈log2 K⌉ relaxations per transition, a scan up to K − 1."""
    runs = {}
    for search in ("bisect", "scan"):
        atoms = rope_packing(2, 80, 0.7, seed=4)
        runs[search] = UniaxialCompression(atoms, d_eps=-0.04, refine=8, coarsen=1,
                                           refine_search=search).run()
    bisect, scan = runs["bisect"], runs["scan"]
    assert bisect.eps_c_coarse == scan.eps_c_coarse and bisect.eps_j_coarse == scan.eps_j_coarse
    assert len(bisect.refinements) == 2 * 3                     # two transitions, log2(8)
    assert 2 <= len(scan.refinements) <= 2 * 7
    for run in runs.values():
        for fine, coarse in ((run.eps_c, run.eps_c_coarse), (run.eps_j, run.eps_j_coarse)):
            assert coarse - 1e-12 <= fine < coarse + 0.04
            assert abs(round((fine - coarse) / 0.005) - (fine - coarse) / 0.005) < 1e-6
    # The two searches agree within one sub-step (their relaxations start from
    # different states, so they need not find the same one).
    assert abs(bisect.eps_c - scan.eps_c) <= 0.005 + 1e-12
    with pytest.raises(ValueError, match="refine_search"):
        UniaxialCompression(rope_packing(2, 30, 0.6, seed=0), refine_search="golden")


def test_protocol_plot_and_record():
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from asestiff import plot

    atoms = rope_packing(2, 40, 0.75, seed=1)
    comp = UniaxialCompression(atoms, d_eps=-0.05).run()
    ax = plot.compression_plot(comp)  # the protocol gives the row, asestiff.plot draws it
    curves = [line for line in ax.lines if line.get_gid() == "curve"]
    assert len(curves) == 1
    assert len(curves[0].get_xdata()) == np.sum(comp.steps["energy_density"] > 0)
    # The protocol's plot(ax=None) (STYLE.md 7) draws the same curve into a given Axes.
    _, own = plt.subplots()
    assert comp.plot(ax=own) is own
    mine = [line for line in own.lines if line.get_gid() == "curve"]
    np.testing.assert_array_equal(mine[0].get_ydata(), curves[0].get_ydata())
    record = comp.to_dict()
    assert record["eps_j"] == comp.eps_j and len(record["steps"]["eps"]) == len(comp.steps["eps"])
    assert "UniaxialCompression(" in repr(comp)
    plt.close("all")


def test_unconverged_relaxations_are_reported():
    atoms = rope_packing(2, 80, 0.75, seed=1)
    comp = UniaxialCompression(atoms, d_eps=-0.05, max_iter=3, decide=False).run()
    assert not comp.converged
    assert comp.to_dict()["n_unconverged"] > 0
    assert not np.all(comp.steps["converged"])


def test_trajectories_for_ase_gui(tmp_path):
    atoms = rope_packing(2, 40, 0.7, seed=0)
    traj, xyz = tmp_path / "c.traj", tmp_path / "c.extxyz"
    comp = UniaxialCompression(atoms, d_eps=-0.05, eps_max=-0.15, coarsen=1,
                               trajectory=str(traj)).run()
    frames = ase.io.read(str(traj), ":")
    # frame 0 is the sample as built (ε = 0), then one frame per step
    assert len(frames) == 1 + len(comp.steps["eps"])
    assert frames[0].info["eps"] == 0.0 and frames[0].info["energy_density"] == 0.0
    assert [f.info["eps"] for f in frames[1:]] == list(comp.steps["eps"])
    assert frames[-1].get_potential_energy() == pytest.approx(
        comp.steps["energy_density"][-1] * cell_volume(frames[-1].cell.array, 2), rel=1e-9, abs=1e-300)
    assert frames[-1].get_stress().shape == (6,)
    atoms = rope_packing(2, 40, 0.7, seed=0)
    positions0 = atoms.positions.copy()
    UniaxialCompression(atoms, d_eps=-0.05, eps_max=-0.15, coarsen=1, trajectory=str(xyz)).run()
    frames = ase.io.read(str(xyz), ":")
    assert len(frames) == 4
    np.testing.assert_array_equal(frames[0].positions, positions0)  # ε = 0: as built
    assert np.array_equal(frames[0].arrays["radii"], atoms.calc.radii)
    assert "tension" in frames[-1].arrays and np.all(frames[-1].arrays["tension"] >= 0)


def test_compiled_and_python_paths_agree():
    """The compiled loop is the same algorithm: same minimum from a nearly relaxed state."""
    atoms = rope_packing(2, 100, 0.8, seed=5)
    from asestiff.cell import apply_strain
    apply_strain(atoms, -0.1)
    LBFGS(atoms).run(fmax=1e-6)
    twin = atoms.copy()
    calc = atoms.calc
    twin.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, calc.shifts)
    fast = LBFGS(atoms)
    assert fast._compiled_path_ok()
    slow = LBFGS(twin)
    slow._python_loop = True  # the Python loop, for the comparison
    assert not slow._compiled_path_ok()
    assert fast.run(fmax=1e-11) and slow.run(fmax=1e-11)
    e_fast, e_slow = atoms.get_potential_energy(), twin.get_potential_energy()
    # Measured: |Δe|/e = 1.2e-16, max |Δx| = 4.4e-7 (the two loops take 993 and
    # 1062 iterations, so they are not bit-identical). Both stop at fmax = 1e-11,
    # which leaves at most ~N fmax² / (2 k_min) ≈ 100 · 1e-22 / 7e-6 ≈ 1.4e-15
    # (2.5e-14 relative) above the common minimum (k_min = μ / max λ_c ℓ_0):
    # rel = 1e-12 keeps a margin of 40 over that bound (it was 1e-8).
    assert e_fast == pytest.approx(e_slow, rel=1e-12)
    assert np.abs(atoms.positions - twin.positions).max() < 1e-5


def test_compiled_path_rebuilds_lists_and_reports_true_energy():
    """Particles move many skins from a random start; the final energy is exact."""
    from asestiff.structures import random_packing
    atoms = random_packing(2, 200, 0.7, seed=2)
    radii = atoms.arrays["radii"]
    atoms.calc = RopeCalculator(radii, np.zeros((0, 2), np.int64), np.zeros(0))
    start = atoms.positions.copy()
    opt = LBFGS(atoms)
    opt.run(fmax=1e-10, steps=20000)
    assert np.abs(atoms.positions - start).max() > 0.3  # beyond the skin
    assert atoms.calc.n_list_builds > 1
    fresh = RopeCalculator(radii, np.zeros((0, 2), np.int64), np.zeros(0))
    assert fresh.get_potential_energy(atoms) == pytest.approx(opt.result.energy, rel=1e-12, abs=1e-300)


def test_stop_callback_on_the_compiled_path():
    atoms = rope_packing(2, 100, 0.8, seed=5)
    from asestiff.cell import apply_strain
    apply_strain(atoms, -0.15)
    calls = []

    def stop(energy, gradient, x):
        calls.append(energy)
        return "enough" if len(calls) == 3 else None
    opt = LBFGS(atoms)
    assert opt.run(fmax=1e-14, stop=stop)
    assert opt.result.message == "enough" and len(calls) == 3
    assert opt.result.nit == 30  # checked every 10 iterations


@pytest.mark.parametrize("stop_every", [1, 7])
def test_stop_every_is_the_same_on_both_paths(stop_every):
    """``stop`` sees the same iterations on the compiled and the Python loop."""
    from asestiff.cell import apply_strain
    seen = {}
    for path in ("compiled", "python"):
        atoms = rope_packing(2, 100, 0.8, seed=5)
        apply_strain(atoms, -0.15)
        opt = LBFGS(atoms)
        if path == "python":
            opt._python_loop = True  # the Python loop, for the comparison
        calls = []

        def stop(energy, gradient, x, calls=calls, opt=opt):
            calls.append(energy)
            return "enough" if len(calls) == 4 else None
        assert opt.run(fmax=1e-14, stop=stop, stop_every=stop_every)
        seen[path] = (opt.result.nit, len(calls))
    assert seen["compiled"] == seen["python"] == (4 * stop_every, 4)


def test_stop_every_must_be_a_positive_integer():
    atoms = rope_packing(2, 60, 0.8, seed=1)
    with pytest.raises(ValueError, match="stop_every"):
        LBFGS(atoms).run(fmax=1e-6, stop=lambda e, g, x: None, stop_every=0)


def test_coarsened_steps_between_eps_c_and_eps_j_keep_the_resolution():
    atoms = rope_packing(2, 120, 0.7, seed=3)
    twin = atoms.copy()
    calc = atoms.calc
    twin.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, calc.shifts)
    fine = UniaxialCompression(atoms, d_eps=-0.01, coarsen=1).run()
    coarse = UniaxialCompression(twin, d_eps=-0.01, coarsen=3).run()
    eps = coarse.steps["eps"]
    assert coarse.eps_c == fine.eps_c  # identical path up to eps_c
    stretched = (eps < coarse.eps_c) & (eps >= coarse.eps_j_coarse)
    assert np.allclose(np.diff(eps[(eps <= coarse.eps_c) & (eps >= coarse.eps_j_coarse)]), -0.03)
    assert stretched.any()
    # eps_j refined back to d_eps within the coarse step that first jammed.
    assert coarse.eps_j_coarse - 1e-12 <= coarse.eps_j < coarse.eps_j_coarse + 0.03
    assert np.isclose(coarse.eps_j / 0.01, round(coarse.eps_j / 0.01))
    assert abs(coarse.eps_j - fine.eps_j) <= 0.02


def test_no_decided_stops_before_eps_c():
    """Up to and including the ε_c step, decide=True relaxes exactly as decide=False.

    The decided-state estimate fails near the rigidity transition (module
    docstring), so it must not shorten any relaxation that can set ε_c.
    """
    atoms = rope_packing(2, 150, 0.5, seed=4)
    twin = atoms.copy()
    calc = atoms.calc
    twin.calc = RopeCalculator(calc.radii, calc.ropes, calc.rest_lengths, calc.shifts)
    fast = UniaxialCompression(atoms, d_eps=-0.02, decide=True).run()
    tight = UniaxialCompression(twin, d_eps=-0.02, decide=False).run()
    assert fast.eps_c is not None and fast.eps_c == tight.eps_c
    k = int(np.argmax(fast.steps["eps"] <= fast.eps_c + 1e-12)) + 1
    for key in ("energy_density", "nit", "n_taut"):
        assert np.array_equal(fast.steps[key][:k], tight.steps[key][:k]), key
    assert fast.steps["nit"][k:].sum() <= tight.steps["nit"][k:].sum()


def test_certain_transitions_match_full_relaxation():
    # 2D N = 100, lambda_c = 1.1: with 300 iterations per state the eps_c state is capped
    # at 1.3x the threshold (eps_c one step early) and the eps_j states are capped or ended
    # by the estimate; certain=True relaxes exactly those on and recovers the transitions
    # of relaxing every state fully.
    def run(**kwargs):
        atoms = rope_packing(2, 100, 0.6, 3, lambda_c=1.1)
        return UniaxialCompression(atoms, **kwargs).run()

    full = run(decide=False)
    capped = run(max_iter=300, certain=False)
    settled = run(max_iter=300, certain=True)
    assert full.eps_c_certain and full.eps_j_certain and not full.eps_c_reason
    assert capped.eps_c != full.eps_c
    assert not capped.eps_c_certain and "capped at 300 iterations" in capped.eps_c_reason
    assert not capped.eps_j_certain and capped.eps_j_reason
    assert settled.eps_c_certain and settled.eps_j_certain
    assert settled.eps_c == pytest.approx(full.eps_c)
    # Certain classifications on another path: the stretched states between eps_c and
    # eps_j end at the estimate and start the next step from there, and a jammed packing
    # depends on its path, so eps_j may differ by one step.
    assert abs(settled.eps_j - full.eps_j) <= 0.01 + 1e-9
    record = settled.to_dict()
    assert record["eps_c_certain"] and record["eps_j_reason"] == ""
    assert record["steps"]["certain"].dtype == bool


def test_decided_state_estimate_is_not_certain_for_eps_j():
    atoms = rope_packing(2, 100, 0.6, 3, lambda_c=1.1)
    comp = UniaxialCompression(atoms, certain=False).run()  # decide=True
    # States next to eps_j were ended by the estimate: the row says so instead of passing
    # the transition off as certain; certain=True relaxes them on.
    assert not comp.eps_j_certain
    assert "decided-state estimate" in comp.eps_j_reason
    settled = UniaxialCompression(rope_packing(2, 100, 0.6, 3, lambda_c=1.1), certain=True).run()
    assert settled.eps_j_certain and settled.eps_j_reason == ""
    assert abs(settled.eps_j - comp.eps_j) <= 0.01 + 1e-9


def test_bracket_settles_the_state_before_only_as_the_lower_bracket():
    """bracket=True (the default since 0.6): ε_j certain from its two bracketing states;
    the coarse state before the jamming step is relaxed on only where it is the lower end
    (no sub-steps, or every trial jammed), so without sub-steps the run is the same as
    bracket=False (0.5's order)."""
    def run(seed, **kwargs):
        atoms = rope_packing(2, 100, 0.6, seed, lambda_c=1.1)
        return UniaxialCompression(atoms, certain=True, **kwargs).run()

    for seed in (3, 4):
        before, bracket = run(seed, bracket=False), run(seed)
        assert bracket.eps_j_certain and bracket.eps_j_reason == ""
        assert bracket.eps_c == before.eps_c
        # the trials start from the state as the coarse run left it: another path to a
        # jammed packing, so ε_j may move by one sub-step (seed 3: -0.30 against -0.29)
        assert abs(bracket.eps_j - before.eps_j) <= 0.01 + 1e-9
        # 0.5's order settles the state before first (its record is the first refinement
        # record); with the bracket every record is a bisection trial past it
        lo = before.eps_j_coarse - 4 * before.d_eps
        assert before.refinements[0]["eps"] == pytest.approx(lo)
        assert all(r["eps"] < lo - 1e-9 for r in bracket.refinements)
        # coarsen=1: the state before is the only lower end and is settled in both
        one, one_bracket = run(seed, coarsen=1, bracket=False), run(seed, coarsen=1)
        assert one_bracket.eps_j == one.eps_j and one_bracket.eps_j_certain
        assert ([r["nit"] for r in one_bracket.refinements]
                == [r["nit"] for r in one.refinements])
    with pytest.raises(ValueError, match="bracket"):
        run(3, bracket="yes")


@pytest.mark.parametrize("kwargs, name", [(dict(settle_iter=10, max_iter=100), "settle_iter"),
                                          (dict(certain="yes"), "certain")])
def test_bad_certainty_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        UniaxialCompression(rope_packing(2, 30, 0.6, seed=0), **kwargs)
