"""Each parameter of UniaxialCompression has its effect; regression pins of ε_c, ε_j.

Issue 11, item 14: mutants that ignore a protocol parameter (``floppy_fraction``,
``energy_threshold``) or move the ε_c criterion (10× the threshold) passed the
suite. These tests run the protocol on one small 2D sample (N = 80, φ0 = 0.6,
dε = −0.02, no coarsening: ~0.6 s per run) and check that changing a
parameter changes what it should. ``benchmarks/mutations.py`` lists the
mutants they catch.
"""

import functools

import numpy as np
import pytest

from asestiff import UniaxialCompression, rope_packing

BASE = dict(d_eps=-0.02, coarsen=1)

#: Regression pins, NOT physical references: ε_c and ε_j of
#: ``rope_packing(2, 80, 0.6, seed)`` under ``UniaxialCompression(d_eps=-0.02,
#: coarsen=1)`` with all other parameters at their defaults, as computed by this
#: code (asestiff 0.4.0, 2026-12-15) on the 2-core development machine. The values
#: lie on the strain grid (multiples of 0.02), so they are compared exactly (to
#: 1e-12). A change means the protocol, the relaxation or the sample builder now
#: gives other critical strains: find out why before updating them. (0.3 → 0.4:
#: the compiled L-BFGS's adaptive skin and vectorized reductions grow other packings
#: from the same seeds; their sample digests differ; seed 1's ε_j moved from −0.30
#: to −0.28.) The paper's physics is checked elsewhere (tests/test_rope_model.py:
#: jamming law, slack).
PINS = {0: (-0.06, -0.30), 1: (-0.04, -0.28), 2: (-0.04, -0.30)}

#: ε_j of seeds 0 and 1 depends on the CPU the kernels are compiled for: numba
#: vectorizes the reassociated reductions for the host, so the last bits of every
#: relaxation differ between instruction sets, and the jamming of these 80 disks
#: comes out one step apart. Measured (asestiff 0.6.4, 2026-12-18): the Xeon of the
#: pins above −0.30, −0.28; AMD EPYC (znver3) and NUMBA_CPU_NAME=haswell or skylake
#: (AVX2) −0.28, −0.30; NUMBA_CPU_NAME=generic (SSE2) −0.30, −0.30. ε_c and seed 2's
#: ε_j are the same on all of them, so those stay exact; for seeds 0 and 1 ε_j must
#: be one of the two values.
CPU_DEPENDENT_EPS_J = {0: (-0.28, -0.30), 1: (-0.28, -0.30)}


@functools.lru_cache(maxsize=None)
def _run(seed=0, **kwargs):
    atoms = rope_packing(2, 80, 0.6, seed=seed)
    comp = UniaxialCompression(atoms, **dict(BASE, **kwargs)).run()
    assert comp.converged
    return comp


def _floppy(comp):
    return comp.steps["energy_density"] <= comp.energy_threshold


@pytest.mark.parametrize("seed", sorted(PINS))
def test_critical_strain_pins(seed):
    comp = _run(seed)
    eps_c, eps_j = PINS[seed]
    assert comp.eps_c == pytest.approx(eps_c, abs=1e-12)
    allowed = CPU_DEPENDENT_EPS_J.get(seed, (eps_j,))
    assert any(comp.eps_j == pytest.approx(e, abs=1e-12) for e in allowed), comp.eps_j


def test_energy_threshold_moves_eps_c():
    """A 100× higher threshold is crossed later (H/V grows with compression past ε_c)."""
    low, high = _run(), _run(energy_threshold=1e-9)
    assert high.eps_c < low.eps_c - 0.02 - 1e-12  # by more than one step
    # Every state before ε_c is below the threshold that defines it, and the
    # ε_c state above it.
    for comp in (low, high):
        before = comp.steps["eps"] > comp.eps_c + 1e-12
        assert np.all(comp.steps["energy_density"][before] <= comp.energy_threshold)
        at = np.isclose(comp.steps["eps"], comp.eps_c)
        assert np.all(comp.steps["energy_density"][at] > comp.energy_threshold)


def test_floppy_fraction_changes_the_relaxations():
    """A floppy relaxation stops at H/V ≤ fraction × threshold: the smaller the
    fraction, the more iterations the floppy steps take; ε_c (decided by the
    threshold, not the fraction) is the same."""
    runs = {f: _run(floppy_fraction=f) for f in (1.0, 0.5, 1e-3)}
    nit = {f: int(c.steps["nit"][_floppy(c)].sum()) for f, c in runs.items()}
    assert nit[1.0] < nit[0.5] < nit[1e-3], nit
    for f in (1.0, 0.5):  # these targets are reached before fmax: the stop is the target
        comp = runs[f]
        assert np.all(comp.steps["energy_density"][_floppy(comp)] <= f * comp.energy_threshold)
    assert len({c.eps_c for c in runs.values()}) == 1


def test_repulsion_share_moves_eps_j():
    """H_rep/H rises from ~0.002 to ~0.97 within one step at jamming in these samples: a
    share of 0.001 puts ε_j at most one step earlier, never later, and ε_c is unchanged.
    Which seeds move depends on the CPU (``CPU_DEPENDENT_EPS_J``: on the pins' Xeon
    seed 0, on AVX2 seeds 1 and 2), so all three are run and one must move. (The
    decided-state stop settles H_rep/H against the same share, issue 29, so past ε_c
    the run at 0.001 relaxes on other states than the default's and takes its own
    path: its first jammed state may have any share above 0.001; seed 1: 0.73.)"""
    moved = 0
    for seed in sorted(PINS):
        default, low = _run(seed), _run(seed, repulsion_share=0.001)
        assert low.eps_c == default.eps_c
        steps = round((low.eps_j - default.eps_j) / BASE["d_eps"])
        assert steps in (0, -1) and low.eps_j == pytest.approx(
            default.eps_j + steps * BASE["d_eps"], abs=1e-12)
        if steps:
            moved += 1
            k = int(np.argmax(np.isclose(low.steps["eps"], low.eps_j)))
            assert low.steps["repulsion_fraction"][k] > 0.001
    assert moved >= 1


@pytest.mark.parametrize("after", [0, 3])
def test_steps_after_jamming_and_eps_max(after):
    comp = _run(steps_after_jamming=after)
    assert comp.steps["eps"][-1] == pytest.approx(comp.eps_j_coarse + after * BASE["d_eps"])
    stopped = _run(eps_max=-0.2)
    assert stopped.steps["eps"][-1] == pytest.approx(-0.2) and stopped.eps_j is None
    np.testing.assert_allclose(np.diff(stopped.steps["eps"]), BASE["d_eps"])


def test_logfile_takes_what_ase_optimizers_take(tmp_path, capsys):
    """A path (appended to), '-' (stdout) or a file object; anything else is refused
    at construction, naming the argument."""
    path = tmp_path / "compress.log"
    comp = UniaxialCompression(rope_packing(2, 80, 0.6, seed=0), logfile=str(path),
                               **BASE).run()
    lines = path.read_text().splitlines()
    assert len(lines) == len(comp.steps["eps"]) and lines[0].startswith("eps")
    UniaxialCompression(rope_packing(2, 80, 0.6, seed=0), logfile="-", **BASE).run()
    assert capsys.readouterr().out.splitlines() == lines  # the same run, the same lines
    atoms = rope_packing(2, 80, 0.6, seed=0)
    with pytest.raises(ValueError, match="logfile"):
        UniaxialCompression(atoms, logfile=3)
    with pytest.raises(ValueError, match="logfile"):
        UniaxialCompression(atoms, logfile=tmp_path / "missing" / "x.log")


def test_bad_trajectory_is_refused_before_any_work(tmp_path):
    atoms = rope_packing(2, 80, 0.6, seed=0)
    for bad in (3, str(tmp_path / "c.pdb"), str(tmp_path / "missing" / "c.extxyz")):
        with pytest.raises(ValueError, match="trajectory"):
            UniaxialCompression(atoms, trajectory=bad)


def test_run_is_once_per_instance():
    """The atoms end past jamming and the attributes are that run's: a second
    run() would start from there with the first run's transitions left set."""
    comp = _run()
    eps_c, eps_j = comp.eps_c, comp.eps_j
    with pytest.raises(RuntimeError, match="already called"):
        comp.run()
    assert (comp.eps_c, comp.eps_j) == (eps_c, eps_j)


def test_a_strained_sample_is_refused():
    """UniaxialCompression starts at ε = 0: a sample strained before (its reference
    cell recorded by apply_strain) is refused, not compressed from a jump."""
    from asestiff import apply_strain

    atoms = rope_packing(2, 80, 0.6, seed=0)
    apply_strain(atoms, -0.05)
    with pytest.raises(ValueError, match="strained"):
        UniaxialCompression(atoms)
