"""Mutation check of the test suite: do the tests catch deliberate bugs?

Each mutant replaces one snippet of the package by a plausible bug (a wrong
sign, a dropped term, a parameter that stops having an effect). For each, the
package and the tests are copied to a temporary directory, the mutant is
applied there (the working tree is never touched) and the named tests are run
against the copy. A mutant is *caught* when at least one of its tests fails.

    python benchmarks/mutations.py                 # all mutants, then the table
    python benchmarks/mutations.py --list          # names only
    python benchmarks/mutations.py --only bend_force_sign eps_c_threshold_10x
    python benchmarks/mutations.py --no-baseline   # skip the unmutated run
    python benchmarks/mutations.py --tests-from OLD --tests tests/test_rope_model.py ...
                                                   # every mutant against older tests

Before the mutants, the union of the named tests runs once unmutated (the
baseline): a test that already fails would "catch" everything. The numba
cache (``__pycache__``) is copied with the sources, modification times kept,
so only the kernels of a mutated module are recompiled. Not run by CI; the fast
tests/test_mutations_script.py checks that every snippet still matches its file
(a stale one stops the script at that mutant).

Last run (issue 29, the working tree after commit f23ce24, with other sessions'
uncommitted edits; 2-core machine under a nice-19 background run, ~4.5 min in
all): all 21 mutants caught, the 8 of issue 29 by tests/test_mutation_audit.py.
Issue 11's run (after commit ba9719a, ~3 min) caught the 13 then present.
Against the tests as they were before the item-14 tests (``--tests-from`` a
checkout of a241443, every mutant against test_rope_model, test_rope_calculator,
test_fiber_calculator, test_numerics and test_wrapping) six survived:
eps_c_threshold_10x, energy_threshold_ignored, floppy_fraction_ignored,
lambda_c_ignored_after_set, mu_ignored_after_set, verlet_full_skin.
"""

import argparse
import dataclasses
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@dataclasses.dataclass
class Mutant:
    name: str
    path: str          # file inside the repository
    original: str      # snippet that must occur exactly ``count`` times
    mutated: str
    tests: tuple       # pytest node ids (relative to the repository root)
    what: str = ""
    count: int = 1


# Protocol tests (tests/test_protocol_parameters.py) share one small 2D sample.
PROTOCOL = "tests/test_protocol_parameters.py"
FIBER = "tests/test_fiber_calculator.py"
ROPE = "tests/test_rope_calculator.py"
AUDIT = "tests/test_mutation_audit.py"

MUTANTS = [
    Mutant("eps_c_threshold_10x", "asestiff/calculators/rope.py",
           'return energy_density > threshold',
           'return energy_density > 10 * threshold',
           (f"{PROTOCOL}::test_critical_strain_pins", f"{PROTOCOL}::test_energy_threshold_moves_eps_c",
            "tests/test_rope_model.py::test_larger_slack_delays_eps_c_but_not_eps_j"),
           "ε_c criterion at 10× the threshold"),
    Mutant("energy_threshold_ignored", "asestiff/protocols/compression.py",
           'return stressed(rec["energy_density"], self.energy_threshold)',
           'return stressed(rec["energy_density"])',
           (f"{PROTOCOL}::test_critical_strain_pins", f"{PROTOCOL}::test_energy_threshold_moves_eps_c"),
           "the energy_threshold parameter has no effect on ε_c"),
    Mutant("floppy_fraction_ignored", "asestiff/protocols/compression.py",
           "target = self.floppy_fraction * self.energy_threshold * volume",
           "target = 0.5 * self.energy_threshold * volume",
           (f"{PROTOCOL}::test_floppy_fraction_changes_the_relaxations",
            "tests/test_rope_model.py::test_no_decided_stops_before_eps_c"),
           "floppy_fraction ignored (the default 0.5 always)"),
    Mutant("eps_j_without_share", "asestiff/protocols/compression.py",
           'return jammed(rec["energy_density"], rec["repulsion_fraction"], self.energy_threshold,\n'
           '                      self.repulsion_share)',
           "return self._stressed(rec)",
           (f"{PROTOCOL}::test_critical_strain_pins",
            "tests/test_rope_model.py::test_eps_j_follows_the_jamming_law_2d"),
           "ε_j without the H_rep/H > 1/2 criterion"),
    Mutant("decide_before_eps_c", "asestiff/protocols/compression.py",
           "decide = decide and self.decide and self._k_min > 0 and not self._seeking_eps_c",
           "decide = decide and self.decide and self._k_min > 0",
           ("tests/test_rope_model.py::test_no_decided_stops_before_eps_c",),
           "decided-state stops also before ε_c"),
    Mutant("bend_force_sign", "asestiff/kernels/bend.py",
           "        gs = -g / s\n", "        gs = g / s\n",
           (f"{FIBER}::test_forces_match_finite_differences",),
           "sign flip in the bend force (2D and 3D kernels)", count=2),
    Mutant("bend_virial_term_dropped", "asestiff/kernels/bend.py",
           "w02 += eux * uz + evx * vz", "w02 += eux * uz",
           (f"{FIBER}::test_stress_matches_finite_differences",),
           "one term of the 3D bend virial dropped (σ_xz)"),
    Mutant("lambda_c_ignored_after_set", "asestiff/calculators/base.py",
           "        self.verlet.invalidate()\n        return changed",
           "        if set(checked) - {'lambda_c'}:\n            self.verlet.invalidate()\n"
           "        return changed",
           (f"{ROPE}::test_set_then_evaluate_matches_a_fresh_calculator",),
           "calc.set(lambda_c=...) keeps the old term lists"),
    Mutant("mu_ignored_after_set", "asestiff/calculators/base.py",
           "        self.verlet.invalidate()\n        return changed",
           "        if set(checked) - {'mu'}:\n            self.verlet.invalidate()\n"
           "        return changed",
           (f"{ROPE}::test_set_then_evaluate_matches_a_fresh_calculator",
            f"{FIBER}::test_set_then_evaluate_matches_a_fresh_calculator"),
           "calc.set(mu=...) keeps the old term lists"),
    Mutant("image_flag_sign", "asestiff/calculators/base.py",
           "shift_mc[:, :dim] - flags_nc[j_m] + flags_nc[i_m]",
           "shift_mc[:, :dim] + flags_nc[j_m] - flags_nc[i_m]",
           ("tests/test_wrapping.py",),
           "image flags added with the wrong sign"),
    Mutant("self_image_double_count", "asestiff/kernels/neighbors.py",
           "positive = table_shift[b0, tr, k] > 0", "positive = True",
           (f"{ROPE}::test_matches_numpy_reference", f"{ROPE}::test_reference_cases_are_nontrivial"),
           "a particle's contacts with its own images counted twice"),
    Mutant("pair_search_reach_short", "asestiff/kernels/neighbors.py",
           "return np.ceil(rc / (width / nb)).astype(np.int64)",
           "return np.floor(rc / (width / nb)).astype(np.int64)",
           (f"{ROPE}::test_matches_numpy_reference", "tests/test_numerics.py"),
           "cell list scans one bin too few"),
    Mutant("verlet_full_skin", "asestiff/calculators/verlet.py",
           "<= (0.5 * self.skin) ** 2)", "<= (1.0 * self.skin) ** 2)",
           (f"{ROPE}::test_verlet_lists_follow_moves_of_half_a_skin",),
           "Verlet lists kept for moves up to a whole skin"),
    # Issue 29's hand mutants (tests/test_mutation_audit.py).
    Mutant("anchor_lever_arm_body_0", "asestiff/protocols/shear.py",
           "r = x[rigid.anchors] - x[rigid.centres[rigid.anchor_body]]",
           "r = x[rigid.anchors] - x[rigid.centres[0]]",
           (f"{AUDIT}::test_composite_stress_with_loaded_contacts_is_dH_dgamma",),
           "composite shear stress: anchor lever arms from body 0's centre"),
    Mutant("zero_pivot_unpermuted_diagonal", "asestiff/protocols/shear.py",
           "tiny = np.abs(d) < pivot_tol * diag_keep[col]",
           "tiny = np.abs(d) < pivot_tol * diag_keep",
           (f"{AUDIT}::test_no_zero_mode_in_a_hessian_whose_diagonal_spans_1e12",),
           "zero-pivot test against the unpermuted diagonal"),
    Mutant("shares_without_repulsion", "asestiff/protocols/rheology.py",
           "share = (lambda part: float(part / energy) if shared else float(\"nan\"))",
           "share = (lambda part: float(part / (out[\"energy_stretch\"]"
           " + out[\"energy_bend\"])) if shared else float(\"nan\"))",
           (f"{AUDIT}::test_energy_shares_sum_to_one_with_contacts",),
           "energy shares divided by H_S + H_B instead of H"),
    Mutant("nonaffinity_by_d_eps", "asestiff/protocols/rheology.py",
           "nonaffinity(x, x0_centres @ lam.T, float(radius.mean()), eps)",
           "nonaffinity(x, x0_centres @ lam.T, float(radius.mean()), self.d_eps)",
           (f"{AUDIT}::test_nonaffinity_record_is_gamma_of_the_centres",),
           "Γ normalised by dε² instead of ε²"),
    Mutant("jam_stop_in_extension", "asestiff/protocols/rheology.py",
           'return sign < 0 and rec["repulsion_fraction"] > self.jam_fraction',
           'return rec["repulsion_fraction"] > self.jam_fraction',
           (f"{AUDIT}::test_jamming_stops_compression_only",),
           "the jamming stop also ends the extension branch"),
    Mutant("max_slope_per_step", "asestiff/analysis.py",
           "slope = np.diff(values) / np.diff(e)", "slope = np.diff(values)",
           (f"{AUDIT}::test_max_slope_is_dlogG_deps",),
           "ε_c,ext: slope of log G not divided by the strain step"),
    Mutant("dilution_keeps_farther", "asestiff/structures/network.py",
           "if stop and abs(history[stop - 1] - z) < abs(history[stop] - z):",
           "if stop and abs(history[stop - 1] - z) > abs(history[stop] - z):",
           (f"{AUDIT}::test_dilution_returns_the_candidate_nearer_to_the_target",),
           "dilution keeps the candidate farther from the target z"),
    Mutant("write_unique_no_locked_recheck", "asestiff/store/backends.py",
           "            if db.count(task=key):\n                return None\n"
           "            return db.write(atoms, key_value_pairs=kvp, data=data)",
           "            return db.write(atoms, key_value_pairs=kvp, data=data)",
           (f"{AUDIT}::test_write_is_rechecked_inside_the_lock",),
           "the duplicate check under the write lock removed"),
    Mutant("reach_stiffness_dropped", "asestiff/calculators/base.py",
           "        if reach:\n            parts.append(_anticipated_contacts(",
           "        if False:\n            parts.append(_anticipated_contacts(",
           ("tests/test_contact_reach.py::test_hessian_with_reach_adds_the_contact_stiffness_of_the_near_pairs_only",
            "tests/test_contact_reach.py::test_clustered_block_matrix_is_its_definition"),
           "the Hessian with a reach leaves out the contacts not yet touching"),
    Mutant("clusters_ignore_contacts", "asestiff/optimize/lbfgs.py",
           "        add(-knn, dofs_a, dofs_b)\n        add(-knn, dofs_b, dofs_a)\n",
           "",
           ("tests/test_contact_reach.py::test_clustered_block_matrix_is_its_definition",),
           "the cluster blocks without the contacts' coupling (block-Jacobi again)"),
]


def _copy_tree(dest, tests_from=None):
    """The package (with its numba cache) and the tests (of ``tests_from``, default ours)."""
    for name, base in (("asestiff", ROOT), ("tests", tests_from or ROOT)):
        shutil.copytree(os.path.join(base, name), os.path.join(dest, name),
                        ignore=shutil.ignore_patterns(".pytest_cache"))  # copy2: mtimes kept


def _apply(mutant, dest):
    path = os.path.join(dest, mutant.path)
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    found = text.count(mutant.original)
    if found != mutant.count:
        raise SystemExit(f"mutant {mutant.name}: snippet found {found} times in {mutant.path}, "
                         f"expected {mutant.count}; update benchmarks/mutations.py")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text.replace(mutant.original, mutant.mutated))


def _run_tests(dest, tests, timeout):
    env = dict(os.environ, PYTHONPATH=dest, PYTHONDONTWRITEBYTECODE="1")
    env.pop("NUMBA_CACHE_DIR", None)  # in-tree caches, copied with the sources
    check = subprocess.run([sys.executable, "-c", "import asestiff; print(asestiff.__file__)"],
                           cwd=dest, env=env, capture_output=True, text=True)
    if not check.stdout.strip().startswith(dest):
        raise SystemExit(f"the copy is not the package imported: {check.stdout}{check.stderr}")
    cmd = [sys.executable, "-m", "pytest", "-q", "--tb=no", "-rfE", "-p", "no:cacheprovider",
           *tests]
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=dest, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", [], time.perf_counter() - start
    failed = sorted({m.group(1) for m in re.finditer(r"^(?:FAILED|ERROR) (\S+)", proc.stdout,
                                                        re.M)})
    status = {0: "passed", 1: "failed"}.get(proc.returncode, f"rc {proc.returncode}")
    if proc.returncode not in (0, 1):
        failed.append(proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "?")
    return status, failed, time.perf_counter() - start


def _short(node):
    node = node.replace("tests/", "")
    return re.sub(r"\[.*\]$", "[...]", node)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="NAME", help="run these mutants only")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--no-baseline", action="store_true", help="skip the unmutated run")
    parser.add_argument("--timeout", type=float, default=900, help="seconds per mutant")
    parser.add_argument("--tests-from", metavar="DIR",
                        help="take tests/ from DIR (e.g. an older checkout: `git archive REV "
                             "tests | tar -x -C DIR`) instead of this repository")
    parser.add_argument("--tests", nargs="+", metavar="NODE",
                        help="run these tests against every mutant instead of each one's own "
                             "(e.g. the test files as they were, to see what survives them)")
    args = parser.parse_args(argv)
    mutants = MUTANTS
    if args.only:
        unknown = set(args.only) - {m.name for m in MUTANTS}
        if unknown:
            parser.error(f"unknown mutants {sorted(unknown)}")
        mutants = [m for m in MUTANTS if m.name in args.only]
    if args.tests:
        mutants = [dataclasses.replace(m, tests=tuple(args.tests)) for m in mutants]
    if args.list:
        width = max(len(m.name) for m in mutants)
        for m in mutants:
            print(f"{m.name.ljust(width)} {m.path}: {m.what}")
        return 0
    if not args.no_baseline:
        tests = sorted({t for m in mutants for t in m.tests})
        with tempfile.TemporaryDirectory(prefix="asestiff-base-") as dest:
            _copy_tree(dest, args.tests_from)
            status, failed, seconds = _run_tests(dest, tests, args.timeout)
        print(f"baseline (unmutated, {len(tests)} test selections): {status} in {seconds:.0f} s")
        if failed:
            print("  failing without a mutant: " + ", ".join(failed))
            return 1
    rows = []
    for m in mutants:
        with tempfile.TemporaryDirectory(prefix=f"asestiff-{m.name}-") as dest:
            _copy_tree(dest, args.tests_from)
            _apply(m, dest)
            status, failed, seconds = _run_tests(dest, m.tests, args.timeout)
        names = sorted({_short(f) for f in failed})
        caught = "SURVIVED" if status == "passed" else (
            ", ".join(names[:3]) + (f" (+{len(names) - 3} more)" if len(names) > 3 else "")
            if names else status)
        rows.append((m.name, caught, seconds))
        print(f"{m.name}: {caught} ({seconds:.0f} s)", flush=True)
    width = max(len(r[0]) for r in rows)
    print()
    print(f"| {'mutant'.ljust(width)} | caught by | s |")
    print(f"|{'-' * (width + 2)}|---|---|")
    for name, caught, seconds in rows:
        print(f"| {name.ljust(width)} | {caught} | {seconds:.0f} |")
    survived = [r[0] for r in rows if r[1] == "SURVIVED"]
    print(f"\n{len(rows) - len(survived)} of {len(rows)} mutants caught"
          + (f"; survived: {', '.join(survived)}" if survived else ""))
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
