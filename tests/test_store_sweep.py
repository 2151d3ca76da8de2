"""Results store (asestiff.store) and phase-diagram sweeps (asestiff.protocols.sweep).

The sweeps run :func:`fake_task`, a module-level stand-in for the compression
protocol: deterministic from its parameters, milliseconds per call, returning a
result of the same shape as ``run_sample`` (a tiny Atoms, scalars with ε_c
sometimes None and numpy scalar types, per-step arrays). It is picklable by
reference because pytest imports this module under its own name with tests/ on
sys.path (conftest.py), which forked pool workers inherit.
"""

import collections
import pickle
import sys

import warnings

import numpy as np
import pytest
from ase import Atoms

from asestiff import __version__
from asestiff.protocols.sweep import PhaseDiagram
from asestiff.store import (ROPE_SCHEMA, canonical_json, done_keys, open_store, read_atoms,
                            read_rows, summary, task_key, write_result, code_version)

#: Seeds for which fake_task raises, when run in this process (workers=1):
#: simulates samples that crash the first time and succeed on a rerun.
FAIL_SEEDS = set()


def fake_eps_c(phi0, lambda_c, seed):
    """ε_c of the fake task, or None (not reached) for every third seed."""
    return None if seed % 3 == 2 else -0.1 * lambda_c - 0.01 * seed + 0.05 * phi0


def fake_task(dim, n, phi0, lambda_c, seed, d_eps=-0.05, fail_seed=None):
    if seed in FAIL_SEEDS or seed == fail_seed:
        raise RuntimeError(f"fake failure at seed {seed}")
    rng = np.random.default_rng(seed)
    atoms = Atoms(f"X{n}", positions=np.c_[rng.random((n, 2)) * 5, np.zeros(n)],
                  cell=[5.0, 5.0, 1.0], pbc=(True, True, dim == 3))
    atoms.arrays["radii"] = np.where(np.arange(n) % 2, 1.4, 1.0)
    eps_c = fake_eps_c(phi0, lambda_c, seed)
    kvp = dict(eps_c=None if eps_c is None else np.float64(eps_c),
               eps_j=np.float64(-0.3 - 0.01 * seed),
               n_unconverged=np.int64(seed % 2), converged=np.bool_(seed % 2 == 0),
               label="fake", d_eps=d_eps)
    steps = np.arange(1, 6)
    data = dict(eps=d_eps * steps, energy_density=np.exp(-steps.astype(float)),
                converged=np.ones(5, bool), nit=steps * 10)
    return dict(atoms=atoms, key_value_pairs=kvp, data=data)


def bad_key_task(dim, n, phi0, lambda_c, seed):
    """A task whose result uses a name ase.db reserves ('fmax')."""
    result = fake_task(dim, n, phi0, lambda_c, seed)
    result["key_value_pairs"]["fmax"] = 1e-10
    return result


def params(seed=0, phi0=0.5, lambda_c=1.0, protocol=None):
    return dict(dim=2, n=4, phi0=phi0, lambda_c=lambda_c, seed=seed, protocol=protocol or {})


def task_counts(db):
    return collections.Counter(row["task"] for row in read_rows(db))


@pytest.fixture
def db_path(tmp_path):
    return str(tmp_path / "results.db")


# -- store ------------------------------------------------------------------------------

def test_roundtrip_types_and_data(db_path):
    p = params(seed=2, protocol={"d_eps": -0.05})
    result = fake_task(dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=2)
    assert result["key_value_pairs"]["eps_c"] is None
    db = open_store(db_path)
    write_result(db, result, p)

    (row,) = read_rows(db_path)
    assert "eps_c" not in row                      # None is omitted, not stored
    assert type(row["eps_j"]) is float and row["eps_j"] == pytest.approx(-0.32, abs=0)
    assert type(row["n_unconverged"]) is int and row["n_unconverged"] == 0
    assert type(row["converged"]) is bool and row["converged"] is True
    assert (row["dim"], row["n"], row["phi0"], row["lambda_c"], row["seed"]) == (2, 4, 0.5,
                                                                                 1.0, 2)
    assert row["protocol"] == canonical_json({"d_eps": -0.05}) == '{"d_eps":-0.05}'
    assert row["task"] == task_key(p)
    assert row["version"] == __version__
    for name, array in result["data"].items():
        assert row["data"][name].dtype == array.dtype
        np.testing.assert_array_equal(row["data"][name], array)

    (atoms,) = read_atoms(db_path, seed=2)
    np.testing.assert_array_equal(atoms.positions, result["atoms"].positions)
    np.testing.assert_array_equal(atoms.arrays["radii"], result["atoms"].arrays["radii"])
    assert atoms.info["task"] == task_key(p)


@pytest.mark.parametrize("suffix", [".db", ".json"])        # any ase.db backend
def test_selection_by_equality(tmp_path, suffix):
    db_path = str(tmp_path / f"results{suffix}")
    db = open_store(db_path)
    with db:                                         # one transaction; reads may nest in it
        for seed in range(3):
            for lambda_c in (1.0, 1.2):
                write_result(db, fake_task(2, 4, 0.5, lambda_c, seed),
                             params(seed, 0.5, lambda_c))
        assert len(done_keys(db)) == 6
    assert len(read_rows(db_path)) == 6
    assert {r["seed"] for r in read_rows(db_path, lambda_c=1.2)} == {0, 1, 2}
    assert len(read_rows(db, lambda_c=1.2, seed=1)) == 1
    assert done_keys(db_path) == {task_key(params(s, 0.5, lam)) for s in range(3)
                                  for lam in (1.0, 1.2)}


@pytest.mark.parametrize("key, value, match", [
    ("fmax", 1e-10, "reserved"),
    ("volume", 2.0, "reserved"),
    ("energy", 2.0, "reserved"),
    ("H", 1.0, "reserved"),                 # a chemical symbol
    ("HV", 1.0, "chemical formula"),
    ("bad-name", 1.0, "identifier"),
    ("task", "x", "written by the store"),
    ("steps", np.arange(3), "data"),
    ("text_number", "1.5", "text_number"),
])
def test_write_rejects_what_ase_db_cannot_store(db_path, key, value, match):
    result = fake_task(2, 4, 0.5, 1.0, 0)
    result["key_value_pairs"][key] = value
    db = open_store(db_path)
    with pytest.raises(ValueError, match=match):
        write_result(db, result, params())
    assert db.count() == 0


def test_task_key_is_canonical():
    base = task_key(dict(dim=2, n=100, phi0=0.6, lambda_c=1, seed=3, protocol={"d_eps": -0.01,
                                                                             "refine": 4}))
    same = task_key(dict(protocol={"refine": 4, "d_eps": -0.01}, seed=np.int64(3),
                         lambda_c=1.0, phi0=np.float64(0.6), n=100, dim=2))
    assert base == same and len(base) == 16
    assert task_key(params(phi0=0.1 + 0.2)) == task_key(params(phi0=0.3))  # 12 digits
    keys = {task_key(params(seed=0)), task_key(params(seed=1)), task_key(params(phi0=0.6)),
            task_key(params(lambda_c=1.1)), task_key(params(protocol={"d_eps": -0.01}))}
    assert len(keys) == 5
    # Pinned: a key must not change within a minor version, or resume would redo
    # everything; code=None is the key of asestiff <= 0.2.
    assert task_key(params(), code=None) == "d55d05b7788423ee"
    assert task_key(params(), code="0.3") == "6927006cbd46845e"
    # The rope model's keys carry its pinned code (0.6: asestiff 0.7 changed the
    # composite's results only), not the installed minor version.
    assert task_key(params()) == task_key(params(), code=ROPE_SCHEMA.code_version())
    assert ROPE_SCHEMA.code_version() == "0.6"
    assert task_key(params(), code="0.4") != task_key(params(), code="0.3")
    with pytest.raises(ValueError, match="unknown keys"):
        task_key(dict(params(), eps_c=-0.1))
    with pytest.raises(ValueError, match="lacks"):
        task_key(dict(dim=2, n=4, phi0=0.5, lambda_c=1.0))


def test_summary_groups_and_counts_not_reached():
    rows = [dict(dim=2, phi0=0.5, lambda_c=1.0, eps_c=-0.1, eps_j=-0.3),
            dict(dim=2, phi0=0.5, lambda_c=1.0, eps_c=-0.2, eps_j=-0.4),
            dict(dim=2, phi0=0.5, lambda_c=1.0, eps_j=-0.5),            # ε_c not reached
            dict(dim=2, phi0=0.6, lambda_c=1.0, eps_c=-0.05)]
    first, second = summary(rows)
    assert (first["phi0"], first["count"], first["eps_c_reached"], first["eps_j_reached"]) \
        == (0.5, 3, 2, 3)
    assert first["eps_c_mean"] == pytest.approx(-0.15)
    assert first["eps_c_sd"] == pytest.approx(np.std([-0.1, -0.2], ddof=1))
    assert first["eps_j_mean"] == pytest.approx(-0.4)
    assert (second["count"], second["eps_c_reached"], second["eps_j_reached"]) == (1, 1, 0)
    assert np.isnan(second["eps_c_sd"]) and np.isnan(second["eps_j_mean"])


def test_summary_warns_when_a_group_pools_other_sizes_protocols_or_versions():
    """Another N, protocol or minor version is another measurement: pooled only
    with a warning that names the key to group by."""
    base = dict(dim=2, phi0=0.5, lambda_c=1.0, eps_c=-0.1, protocol="{}", version="0.6.6")
    rows = [dict(base, n=100, seed=0), dict(base, n=100, seed=1)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert summary(rows)[0]["count"] == 2  # one size, protocol, version: no warning
        assert summary(rows + [dict(base, n=100, seed=2, version="0.6.2")])[0]["count"] == 3
    for other, key in ((dict(n=400), "'n'"), (dict(protocol='{"d_eps": -0.02}'), "'protocol'"),
                       (dict(version="0.5.0"), "'version'")):
        with pytest.warns(RuntimeWarning, match=f"add {key} to `by`"):
            (group,) = summary(rows + [{**base, "n": 100, "seed": 2, **other}])
        assert group["count"] == 3
    by_n = summary(rows + [dict(base, n=400, seed=0)], by=("dim", "n", "phi0"))
    assert [g["count"] for g in by_n] == [2, 1]


# -- sweeps ------------------------------------------------------------------------------

def sweep(db, **kwargs):
    options = dict(lambda_c=(1.0, 1.2), samples=3, db=db, task=fake_task, workers=1,
                   progress=False)
    options.update(kwargs)
    return PhaseDiagram(2, 4, options.pop("phi0", (0.5, 0.6)), **options)


def test_sweep_writes_one_row_per_task(db_path):
    run = sweep(db_path, protocol={"d_eps": -0.02}).run()
    assert (run.n_done, run.n_skipped, run.n_failed) == (12, 0, 0)
    assert run.seconds > 0
    rows = run.rows()
    assert len(rows) == 12 and set(task_counts(db_path).values()) == {1}
    for row in rows:
        assert row["d_eps"] == -0.02                 # the protocol reached the task
        assert row.get("eps_c") == pytest.approx(fake_eps_c(row["phi0"], row["lambda_c"],
                                                            row["seed"]))
    groups = run.summary()
    assert [(g["phi0"], g["lambda_c"], g["count"], g["eps_c_reached"]) for g in groups] == [
        (0.5, 1.0, 3, 2), (0.5, 1.2, 3, 2), (0.6, 1.0, 3, 2), (0.6, 1.2, 3, 2)]


def test_resume_after_failures_runs_every_task_once(db_path, capsys):
    FAIL_SEEDS.update({1, 2})
    try:
        first = sweep(db_path).run()
    finally:
        FAIL_SEEDS.clear()
    assert (first.n_done, first.n_skipped, first.n_failed) == (4, 0, 8)
    err = capsys.readouterr().err
    assert "phi0=0.6, lambda_c=1.2, seed=2" in err and "fake failure at seed 2" in err
    assert len(first.failures) == 8 and "RuntimeError" in first.failures[0]["traceback"]

    second = sweep(db_path).run()                     # retries the failed ones only
    assert (second.n_done, second.n_skipped, second.n_failed) == (8, 4, 0)
    third = sweep(db_path).run()
    assert (third.n_done, third.n_skipped, third.n_failed) == (0, 12, 0)
    counts = task_counts(db_path)
    assert len(counts) == 12 and set(counts.values()) == {1}


def test_resume_after_interruption_of_a_larger_sweep(db_path):
    sweep(db_path, samples=2).run()                  # as if killed after seeds 0 and 1
    full = sweep(db_path, samples=4).run()
    assert (full.n_done, full.n_skipped) == (8, 8)
    assert set(task_counts(db_path).values()) == {1} and len(full.rows()) == 16
    # Another protocol is another task, in the same database.
    other = sweep(db_path, samples=2, protocol={"d_eps": -0.01}).run()
    assert (other.n_done, other.n_skipped) == (8, 0)
    assert len(read_rows(db_path)) == 24 and len(other.rows()) == 8


def test_rows_of_another_minor_version_are_kept_not_reused(db_path, capsys, monkeypatch):
    import asestiff
    # A model whose code is not pinned: its keys follow the installed minor version.
    monkeypatch.setattr(ROPE_SCHEMA, "code", None)
    monkeypatch.setattr(asestiff._version, "__version__", "0.2.0")     # rows as 0.2 wrote them
    assert code_version() == "0.2"
    sweep(db_path, samples=2).run()
    monkeypatch.setattr(asestiff._version, "__version__", "0.3.1")
    assert code_version() == "0.3"
    again = sweep(db_path, samples=2, progress=True).run()
    assert (again.n_done, again.n_skipped) == (8, 0)
    assert "8 of the tasks to run have rows written by asestiff 0.2.0" in capsys.readouterr().err
    assert len(read_rows(db_path)) == 16
    assert {r["version"] for r in read_rows(db_path)} == {"0.2.0", "0.3.1"}
    monkeypatch.setattr(asestiff._version, "__version__", "0.3.2")      # a patch release reuses them
    assert sweep(db_path, samples=2).run().n_skipped == 8
    # A model pinned at 0.3 reuses its 0.3 rows under a later minor version.
    monkeypatch.setattr(ROPE_SCHEMA, "code", "0.3")
    monkeypatch.setattr(asestiff._version, "__version__", "0.4.0")
    assert sweep(db_path, samples=2).run().n_skipped == 8


def test_duplicate_parameters_are_one_task(db_path):
    run = sweep(db_path, phi0=(0.5, 0.5, 0.1 + 0.4), lambda_c=1.0, samples=2).run()
    assert run.n_done == 2 and len(read_rows(db_path)) == 2


def test_process_pool(db_path, capsys):
    pickle.dumps(fake_task)                          # by reference, see module docstring
    run = sweep(db_path, workers=2, protocol={"fail_seed": 1}).run()
    assert (run.n_done, run.n_skipped, run.n_failed) == (8, 0, 4)
    assert "fake failure at seed 1" in capsys.readouterr().err
    serial = sweep(str(db_path) + ".serial.db", protocol={"fail_seed": 1}).run()
    by_key = {row["task"]: row for row in serial.rows()}
    assert set(by_key) == {row["task"] for row in run.rows()}
    for row in run.rows():
        assert row.get("eps_c") == by_key[row["task"]].get("eps_c")
        np.testing.assert_array_equal(row["data"]["nit"], by_key[row["task"]]["data"]["nit"])


def test_unstorable_result_stops_the_sweep(db_path):
    with pytest.raises(ValueError, match="'fmax' is reserved"):
        sweep(db_path, task=bad_key_task).run()
    assert read_rows(db_path) == []


def test_unpicklable_task_needs_workers_1(db_path):
    with pytest.raises(ValueError, match="pickled"):
        sweep(db_path, workers=2, task=lambda **kw: fake_task(**kw))
    sweep(db_path, workers=1, task=lambda **kw: fake_task(**kw), samples=1).run()


def test_scheduler_without_dask(db_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask", None)            # import dask → ImportError
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(ImportError, match=r"pip install 'asestiff\[dask\]'"):
        sweep(db_path, workers=None, scheduler="tcp://127.0.0.1:8786")


def test_progress_lines_without_tqdm(db_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "tqdm", None)   # import tqdm → ImportError
    sweep(db_path, samples=1, progress=True).run()
    err = capsys.readouterr().err
    assert "1/4 done, 0 skipped, 0 failed" in err and "4/4 done" in err
    assert "4 written, 0 skipped, 0 failed" in err
    sweep(db_path, samples=1, progress=True).run()   # nothing to do: just the summary line
    assert "0 written, 4 skipped" in capsys.readouterr().err


def test_results_need_run_and_repr_echoes_parameters(db_path):
    pd = sweep(db_path, protocol={"d_eps": -0.01})
    with pytest.raises(RuntimeError, match="run"):
        _ = pd.n_done
    text = repr(pd)
    for part in ("dim=2", "n=4", "phi0=(0.5, 0.6)", "lambda_c=(1.0, 1.2)", "samples=3",
                 "'d_eps': -0.01", "task=fake_task", "workers=1"):
        assert part in text
    assert pd.run() is pd and pd.to_dict()["n_done"] == 12


@pytest.mark.parametrize("kwargs, name", [
    (dict(phi0=0.0), "phi0"), (dict(phi0=(0.5, 1.0)), "phi0"), (dict(phi0=()), "phi0"),
    (dict(phi0=float("nan")), "phi0"), (dict(phi0="0.5"), "phi0"),
    (dict(samples=0), "samples"), (dict(samples=2.5), "samples"),
    (dict(dim=1), "dim"), (dict(dim=True), "dim"),
    (dict(lambda_c=0.0), "lambda_c"), (dict(lambda_c=(1.0, -1.0)), "lambda_c"),
    (dict(n=0), "n"), (dict(seed0=-1), "seed0"), (dict(workers=0), "workers"),
    (dict(protocol={"seed": 1}), "protocol"), (dict(protocol=[1]), "protocol"),
    (dict(workers=2, scheduler="tcp://127.0.0.1:8786"), "scheduler"),
    (dict(task=3), "task"), (dict(db=None), "db"),
])
def test_bad_arguments(db_path, kwargs, name):
    options = dict(dim=2, n=4, phi0=0.5, db=db_path, task=fake_task, workers=1)
    options.update(kwargs)
    dim, n, phi0 = options.pop("dim"), options.pop("n"), options.pop("phi0")
    with pytest.raises(ValueError, match=name):
        PhaseDiagram(dim, n, phi0, **options)


def test_task_keys_that_read_as_numbers_are_stored(tmp_path, monkeypatch):
    """A digest like '81167963491e1222' parses as a float; ase.db rejects it as text."""
    import hashlib

    import ase
    from asestiff import store

    class FakeDigest:
        def __init__(self, digest):
            self.digest = digest

        def hexdigest(self):
            return self.digest

    for digest in ("81167963491e1222" + "0" * 24, "1234567890123456" + "0" * 24):
        monkeypatch.setattr(hashlib, "sha1", lambda data, d=digest: FakeDigest(d))
        params = dict(dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=0)
        key = store.task_key(params)
        assert key == "t" + digest[:16]
        db = store.open_store(str(tmp_path / f"k{digest[:3]}.db"))
        atoms = ase.Atoms("X", cell=[1, 1, 1], pbc=True)
        store.write_result(db, dict(atoms=atoms, key_value_pairs={}, data={}), params)
        assert store.done_keys(db) == {key}


def test_phi0_beyond_the_growth_limit_fails_once_up_front(db_path):
    with pytest.raises(ValueError, match=r"phi0 = \[0.85, 0.9\] above 0.82"):
        PhaseDiagram(2, 30, (0.5, 0.85, 0.9), samples=3, db=db_path, workers=1)
    with pytest.raises(ValueError, match="above 0.62"):
        PhaseDiagram(3, 30, 0.63, samples=3, db=db_path, workers=1)
    PhaseDiagram(2, 30, 0.85, samples=1, db=db_path, task=fake_task)  # its own task decides


def test_summary_counts_certain_transitions_seeds_and_time():
    rows = [dict(dim=3, phi0=0.5, lambda_c=1.0, seed=3, eps_c=-0.1, eps_c_certain=True,
                 converged=True,
                 eps_j=-0.2, eps_j_certain=False, seconds=10.0, seconds_packing=2.0),
            dict(dim=3, phi0=0.5, lambda_c=1.0, seed=0, eps_c=-0.1, eps_c_certain=np.False_,
                 eps_j=-0.2, eps_j_certain=False, seconds=5.0),
            dict(dim=3, phi0=0.5, lambda_c=1.0, seed=1, eps_j=-0.3, eps_c_certain=None,
                 eps_j_certain=True),                   # ε_c not reached; no time recorded
            dict(dim=3, phi0=0.6, lambda_c=1.0, eps_c=-0.1)]  # asestiff <= 0.3: no flags
    first, second = summary(rows)
    assert (first["eps_c_certain"], first["eps_c_uncertain"]) == (1, 1)
    assert (first["eps_j_certain"], first["eps_j_uncertain"]) == (1, 2)
    # `seconds` is the whole task (build included): its parts are not added again
    assert first["seeds"] == [0, 1, 3] and first["seconds"] == 15.0
    assert first["converged"] == 1 and second["converged"] == 0
    assert (second["eps_c_certain"], second["eps_c_uncertain"], second["seeds"]) == (0, 0, [])
    assert np.isnan(second["seconds"])
    (only_parts,) = summary([dict(dim=3, phi0=0.5, lambda_c=1.0, seconds_packing=2.0)])
    assert only_parts["seconds"] == 2.0


def test_compact_rows_keep_everything_but_the_positions(db_path, tmp_path):
    """keep_atoms=False (a store committed to a repository): the same key-value pairs
    and data, an empty Atoms with the final cell, and a sweep resumes from it."""
    full, compact = str(tmp_path / "full.db"), db_path
    sweep(full, protocol={"d_eps": -0.02}).run()
    run = sweep(compact, protocol={"d_eps": -0.02}, keep_atoms=False).run()
    assert run.n_done == 12
    rows_full = {r["task"]: r for r in read_rows(full)}
    rows_compact = {r["task"]: r for r in read_rows(compact)}
    assert rows_full.keys() == rows_compact.keys()
    for key, row in rows_compact.items():
        ref = rows_full[key]
        assert {k: v for k, v in row.items() if k not in ("data", "id")} == \
            {k: v for k, v in ref.items() if k not in ("data", "id")}
        assert set(row["data"]) == set(ref["data"]) - {"atoms_arrays"}
        for name, array in row["data"].items():
            np.testing.assert_array_equal(array, ref["data"][name])
    atoms = read_atoms(compact)
    assert all(len(a) == 0 for a in atoms)
    np.testing.assert_allclose(atoms[0].cell.array, read_atoms(full)[0].cell.array)
    again = sweep(compact, protocol={"d_eps": -0.02}, keep_atoms=False).run()
    assert (again.n_done, again.n_skipped) == (0, 12)
    with pytest.raises(ValueError, match="keep_atoms"):
        sweep(compact, keep_atoms=1)
