"""Task specs per (model, protocol) (issue 28, item 4): the keys of the existing tasks are
unchanged (against the committed data and literal keys of the code before specs), a
spec's parameters and defaults come from its function's signature, a second protocol of a
model gets its own keys and rows, and the sweeps over the one generic product build the
same tasks as before."""

import glob
import inspect
import json
import shutil
from pathlib import Path

import ase.db
import numpy as np
import pytest
from ase import Atoms

import sweep_tasks
from asestiff import PhaseDiagram, RheologySweep, analysis, store
from asestiff.protocols import tasks
from asestiff.protocols.compression import ROPE_COMPRESSION, run_sample
from asestiff.protocols.rheology import FIBER_RHEOLOGY, run_rheology
from asestiff.protocols.sweep import ProductSweep, SweepRunner

DATA = Path(__file__).resolve().parents[1] / "data"

#: Committed composite stores (read from a copy, so one that a sweep is writing is fine).
COMMITTED = sorted({*glob.glob(str(DATA / "basin" / "*.db")),
                    *glob.glob(str(DATA / "collapse" / "*.db")),
                    *glob.glob(str(DATA / "eps_c_ext" / "*.db")),
                    *glob.glob(str(DATA / "fig4" / "*.db"))})


def _stored_rows(path, tmp_path):
    """The key-value pairs of every row of a committed store, read from a copy (the
    committed file is never opened, not even for reading, by ase.db)."""
    copy = tmp_path / Path(path).name
    shutil.copyfile(path, copy)
    return [row.key_value_pairs for row in ase.db.connect(str(copy)).select(include_data=False)]


# -- (a) the keys of today's tasks do not change ------------------------------------------

@pytest.mark.skipif(not COMMITTED, reason="no committed composite store in data/")
@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: Path(p).name)
def test_committed_composite_rows_keep_their_task_keys(path, tmp_path):
    rows = [r for r in _stored_rows(path, tmp_path) if "task" in r]
    if not rows:  # a store a sweep has only just created: nothing to check yet
        pytest.skip(f"{Path(path).name} has no rows yet")
    for row in rows:
        assert FIBER_RHEOLOGY.matches(row)
        params = FIBER_RHEOLOGY.row_params(row)
        assert FIBER_RHEOLOGY.key(params) == row["task"], row
        assert store.task_key(params, schema=store.FIBER_SCHEMA) == row["task"]


# Produced by asestiff 0.9.0.dev0 at commit c69570d (before task specs), from
# PhaseDiagram(2, 4, (0.5, 0.6), lambda_c=(1.0, 1.2), samples=3, protocol={"d_eps": -0.02})
# (tests/test_store_sweep.py's sweep() fixture), seed-major, then phi0, then lambda_c.
FIXTURE_KEYS = ["60cd5551c2211f3c", "ec121a18f6476bb6", "d07438824d5cf6eb", "beacb108be36db9a",
                "b83c47822f3e2063", "a1d6cb240d408c5d", "8b9a500c5d2aca5e", "ec516c2dc95338ed",
                "8940d856081c173f", "78ff046b45f422be", "263857f84dfa23bc", "2289d89b9618a218"]

# Produced by asestiff 0.9.0.dev0 at commit c69570d: PhaseDiagram(2, 4, (0.5, 0.6),
# lambda_c=(1.0, 1.2), samples=2, protocol={"d_eps": -0.01}).tasks() keys.
PD_KEYS = ["2eccb10baeb20a25", "633658b9f7571838", "c6d38ef977abb957", "f174907bda67856b",
           "7f44a75614ea191d", "fdc091299c31ef98", "2cc07428f142771a", "6c27b893c33c7dd6"]

# Produced by asestiff 0.9.0.dev0 at commit c69570d: RheologySweep([0.0, 0.3], L=6,
# z=(3.5, 4.0), kappa=(1e-4, 1e-3), samples=2, seed0=1,
# protocol={"d_eps": 0.05, "eps_min": -0.1}).tasks() keys.
RS_KEYS = ["b67b8aba806c9f4b", "81c453f4bd5c74c8", "7aa6f73824a92252", "dd766130cf6febce",
           "c8700fe723980d10", "20f7a2825ce3b894", "236d91287eeb784b", "203933b8dc950995",
           "00bcdb50b70b6db2", "fbbd300ffcfa2815", "d31ca00a83c3aa74", "6220bd818ee42858",
           "47e901227209a28a", "a30bd268caa77567", "858fb7d7652d256f", "f098e28dd30c4a4e",
           "ebeffebc40086cac", "31e127b81818bf05", "d1700d1588aa617a", "f4ac637cdd512464",
           "ce66484511aa83fb", "f2bdc28c7da53200", "b36dde92da24d874", "1e84fca939bbcc79",
           "d509da33fca19f19", "4b33c564e364951e", "8d0aebc3764edaf6", "49ed8d4f6316cc48",
           "08a4dc2dcde4236c", "45f0c711a71c41fe", "96af4c9fa966393e", "671dbb036e77d417"]

# Produced by asestiff 0.9.0.dev0 at commit c69570d: the key-value pairs (in order) of
# the rows that store.write_result wrote for these two tasks, less pid and version.
ROPE_ROW = [("eps_c", -0.125), ("eps_j", -0.32999999999999996), ("converged", True),
            ("dim", 2), ("n", 4), ("phi0", 0.5), ("lambda_c", 1.2), ("seed", 3),
            ("model", "rope"), ("protocol", '{"d_eps":-0.01}'), ("task", "6a8ed44c4e390887")]
FIBER_ROW = [("G0", 0.0015), ("n_atoms", 2), ("dim", 3), ("L", 6), ("z", 4.0), ("phi0", 0.3),
             ("kappa", 0.0001), ("attached", True), ("branch", "extension"), ("seed", 1),
             ("model", "fiber"), ("protocol", '{"d_eps":0.05}'), ("task", "ba59abe957ea3b58")]


def test_rope_fixture_sweep_keeps_its_keys(tmp_path):
    sweep = PhaseDiagram(2, 4, (0.5, 0.6), lambda_c=(1.0, 1.2), samples=3,
                         protocol={"d_eps": -0.02}, db=str(tmp_path / "x.db"),
                         task=sweep_tasks.rope_result, workers=1, progress=False)
    assert [key for key, _ in sweep.tasks()] == FIXTURE_KEYS
    # the spec rebuilds each key from the parameters alone, and so does the store
    for key, params in sweep.tasks():
        rebuilt = ROPE_COMPRESSION.params(protocol={"d_eps": -0.02},
                                          **{k: params[k] for k in ROPE_COMPRESSION.names})
        assert ROPE_COMPRESSION.key(rebuilt) == store.task_key(rebuilt) == key
    # and the rows written carry them: the stored key equals the recomputed one
    sweep.run()
    rows = store.read_rows(str(tmp_path / "x.db"))
    assert sorted(r["task"] for r in rows) == sorted(FIXTURE_KEYS)
    for row in rows:
        assert ROPE_COMPRESSION.matches(row)
        assert ROPE_COMPRESSION.key(ROPE_COMPRESSION.row_params(row)) == row["task"]


def test_rows_are_written_as_before():
    rope = dict(dim=2, n=4, phi0=0.5, lambda_c=1.2, seed=3, protocol={"d_eps": -0.01})
    _, kvp, _ = store._row_content(sweep_tasks.rope_result(2, 4, 0.5, 1.2, 3), rope,
                                   ROPE_COMPRESSION.schema)
    assert [(k, v) for k, v in kvp.items() if k not in ("pid", "version")] == ROPE_ROW
    fiber = dict(dim=3, L=6, z=4.0, phi0=0.3, kappa=1e-4, attached=True, branch="extension",
                 seed=1, protocol={"d_eps": 0.05})
    result = dict(atoms=Atoms("X2", positions=[[0, 0, 0], [1, 1, 1]], cell=[6, 6, 6], pbc=True),
                  key_value_pairs=dict(G0=1.5e-3, n_atoms=2), data={})
    _, kvp, _ = store._row_content(result, fiber, FIBER_RHEOLOGY.schema)
    assert [(k, v) for k, v in kvp.items() if k != "version"] == FIBER_ROW


def test_store_names_no_model_and_keeps_its_compatibility_names():
    source = "".join(p.read_text() for p in Path(store.__file__).parent.glob("*.py"))
    assert "TaskSchema(\"rope\"" not in source and "TaskSchema(\"fiber\"" not in source
    assert store.ROPE_SCHEMA is ROPE_COMPRESSION.schema
    assert store.FIBER_SCHEMA is FIBER_RHEOLOGY.schema
    assert store.default_schema() is ROPE_COMPRESSION.schema
    assert store.PARAMETER_KEYS == ("dim", "n", "phi0", "lambda_c", "seed")
    assert SweepRunner(sweep_tasks.rope_result, [], "x.db", workers=1).schema is store.ROPE_SCHEMA
    assert tasks.get("rope", "compression") is ROPE_COMPRESSION
    assert tasks.get("fiber", "rheology") is FIBER_RHEOLOGY
    assert {(s.model, s.protocol) for s in tasks.registered()} >= {("rope", "compression"),
                                                                  ("fiber", "rheology")}
    with pytest.raises(KeyError, match="no task spec"):
        tasks.get("fiber", "creep")
    with pytest.raises(AttributeError):
        store.NO_SUCH_SCHEMA  # noqa: B018


# -- (b) parameters and defaults come from the signature ------------------------------------

def _signature_defaults(function, names):
    parameters = inspect.signature(function).parameters
    return {n: parameters[n].default for n in names
            if parameters[n].default is not inspect.Parameter.empty}


def test_defaults_come_from_the_signature():
    assert ROPE_COMPRESSION.defaults == _signature_defaults(run_sample, ROPE_COMPRESSION.names)
    assert ROPE_COMPRESSION.defaults == {"lambda_c": 1.0, "seed": 0}
    assert FIBER_RHEOLOGY.defaults == _signature_defaults(run_rheology, FIBER_RHEOLOGY.names)
    assert FIBER_RHEOLOGY.defaults == {"branch": "both"}
    # the other named parameters with defaults are the protocol options
    assert FIBER_RHEOLOGY.options == {"mu": 1.0, "mu_R": 100.0, "radius": 2.0,
                                      "placement": "auto"}
    assert "certain" in ROPE_COMPRESSION.options and "checkpoint" not in FIBER_RHEOLOGY.options
    # types from annotations (run_rheology) or from the default (lambda_c = 1.0)
    assert dict(FIBER_RHEOLOGY.schema.parameters)["attached"] is bool
    assert dict(ROPE_COMPRESSION.schema.parameters)["lambda_c"] is float
    # a task's params fill in the defaults
    assert ROPE_COMPRESSION.params(dim=2, n=4, phi0=0.5) == dict(
        dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=0, protocol={})


def toy_task(L: int, z: float, seed: int = 3, scale=2.5, progress=False, **protocol):
    return sweep_tasks.toy_task(L, z, seed, scale=scale)


def test_a_spec_reads_its_function():
    spec = tasks.TaskSpec("toy", "stretch", toy_task, ["L", "z", "seed"])
    assert spec.names == ("L", "z", "seed")
    assert spec.schema.parameters == (("L", int), ("z", float), ("seed", int))
    assert spec.defaults == {"seed": 3} and spec.options == {"scale": 2.5}
    assert spec.function is toy_task
    with pytest.raises(ValueError, match="not a keyword parameter"):
        tasks.TaskSpec("toy", "stretch", toy_task, ["L", "z", "nope"])
    with pytest.raises(ValueError, match="requires"):
        tasks.TaskSpec("toy", "stretch", toy_task, ["L", "seed"])
    with pytest.raises(ValueError, match="give its type"):
        tasks.TaskSpec("toy", "stretch", lambda a, b: None, ["a", "b"])
    with pytest.raises(ValueError, match="not parameters"):
        spec.params(L=4, z=3.0, scale=1.0)


def test_the_sweep_runs_the_function_bound_now(monkeypatch, tmp_path):
    """PhaseDiagram's default task is run_sample as its module binds it when it runs (the
    CLI tests replace it there)."""
    from asestiff.protocols import compression

    monkeypatch.setattr(compression, "run_sample", sweep_tasks.rope_result)
    sweep = PhaseDiagram(2, 4, 0.5, samples=1, db=str(tmp_path / "x.db"), workers=1,
                         progress=False)
    assert sweep.runner().task is sweep_tasks.rope_result
    assert sweep.run().n_done == 1


# -- (c) a second protocol of the fiber model ---------------------------------------------

def run_creep(dim: int, L: int, z: float, phi0: float, kappa: float, attached: bool,
              seed: int, branch: str = "both", **protocol):
    """A stand-in for a second fiber protocol (same parameters as the rheology task)."""
    atoms = Atoms("X2", positions=[[0, 0, 0], [1, 1, 1]], cell=[L, L, L], pbc=True)
    return dict(atoms=atoms, key_value_pairs=dict(G0=1e-3 * (1 + seed), n_atoms=2),
                data=dict(steps=dict(eps=np.array([0.0, 0.05]), G=np.array([1e-3, 2e-3]),
                                     G_converged=np.array([True, True]))))


@pytest.fixture
def registry(monkeypatch):
    """A copy of the registry, so that a spec registered by a test leaves with it."""
    monkeypatch.setattr(tasks, "_REGISTRY", dict(tasks._REGISTRY))
    return tasks


def test_a_second_fiber_protocol_has_its_own_keys_and_rows(registry, tmp_path):
    creep = registry.register(tasks.TaskSpec("fiber", "creep", run_creep,
                                             FIBER_RHEOLOGY.names, code="0.7"))
    assert registry.get("fiber", "creep") is creep
    assert creep.schema.protocol_name == "creep" and FIBER_RHEOLOGY.schema.protocol_name is None
    with pytest.raises(ValueError, match="registered already"):
        registry.register(tasks.TaskSpec("fiber", "rheology", run_creep, FIBER_RHEOLOGY.names))
    params = FIBER_RHEOLOGY.params(dim=3, L=6, z=4.0, phi0=0.3, kappa=1e-4, attached=True,
                                   branch="extension", seed=1, protocol={"d_eps": 0.05})
    assert creep.params(**{k: params[k] for k in creep.names},
                        protocol={"d_eps": 0.05}) == params
    assert creep.key(params) != FIBER_RHEOLOGY.key(params)
    assert FIBER_RHEOLOGY.key(params) == "ba59abe957ea3b58"     # FIBER_ROW, unchanged

    db = str(tmp_path / "fiber.db")
    axes = dict(phi0=(0.0, 0.3), z=(4.0,), kappa=(1e-4,), branch=("extension",))
    fixed = dict(dim=3, L=6, attached=True)
    creep_sweep = ProductSweep(creep, fixed, axes, samples=2, db=db, workers=1,
                               progress=False, selection=("dim", "L"))
    rheo_sweep = RheologySweep([0.0, 0.3], L=6, branches=("extension",), samples=2, db=db,
                               task=run_creep, workers=1, progress=False)
    creep_keys = {k for k, _ in creep_sweep.tasks()}
    rheo_keys = {k for k, _ in rheo_sweep.tasks()}
    assert [p for _, p in creep_sweep.tasks()] == [p for _, p in rheo_sweep.tasks()]
    assert len(creep_keys) == len(rheo_keys) == 4 and not creep_keys & rheo_keys
    assert creep_sweep.run().n_done == 4
    assert rheo_sweep.run().n_done == 4          # not taken for the creep rows
    assert {r["task"] for r in rheo_sweep.rows()} == rheo_keys
    assert {r["task"] for r in creep_sweep.rows()} == creep_keys
    rows = store.read_rows(db)
    assert sum(r.get("protocol_name") == "creep" for r in rows) == 4
    assert [creep.matches(r) for r in rows].count(True) == 4
    assert [FIBER_RHEOLOGY.matches(r) for r in rows].count(True) == 4
    # the rheology readers leave the other protocol's rows out
    from asestiff.cli import _fiber_rows

    assert {r["task"] for r in _fiber_rows(rows)} == rheo_keys
    curves = analysis.rheology_curves(rows)
    assert len(curves) == 4 and sum(c["n_rows"] for c in curves) == 4


# -- (d) the two sweeps build the same tasks as before ---------------------------------------

def test_phase_diagram_tasks_as_before(tmp_path):
    sweep = PhaseDiagram(2, 4, (0.5, 0.6), lambda_c=(1.0, 1.2), samples=2,
                         db=str(tmp_path / "x.db"), protocol={"d_eps": -0.01}, workers=1,
                         task=sweep_tasks.rope_result)
    expected = [dict(dim=2, n=4, phi0=phi0, lambda_c=lam, seed=seed,
                     protocol={"d_eps": -0.01})
                for seed in range(2) for phi0 in (0.5, 0.6) for lam in (1.0, 1.2)]
    assert [p for _, p in sweep.tasks()] == expected
    assert [list(p) for _, p in sweep.tasks()] == [list(e) for e in expected]   # key order
    assert [k for k, _ in sweep.tasks()] == PD_KEYS
    assert repr(sweep) == (f"PhaseDiagram(dim=2, n=4, phi0=(0.5, 0.6), lambda_c=(1.0, 1.2), "
                           f"samples=2, seed0=0, db={str(tmp_path / 'x.db')!r}, "
                           "protocol={'d_eps': -0.01}, workers=1, scheduler=None, "
                           "task=rope_result, progress=True)")
    assert sweep.to_dict() == dict(dim=2, n=4, phi0=[0.5, 0.6], lambda_c=[1.0, 1.2], samples=2,
                                   seed0=0, db=str(tmp_path / "x.db"),
                                   protocol={"d_eps": -0.01})
    assert (sweep.dim, sweep.n, sweep.phi0, sweep.lambda_c) == (2, 4, (0.5, 0.6), (1.0, 1.2))
    assert list(sweep.seeds) == [0, 1]
    # repeated values give one task
    again = PhaseDiagram(2, 4, (0.5, 0.5), samples=1, db=str(tmp_path / "x.db"), workers=1,
                         task=sweep_tasks.rope_result)
    assert len(again.tasks()) == 1


def test_rheology_sweep_tasks_as_before(tmp_path):
    db = str(tmp_path / "y.db")
    protocol = {"d_eps": 0.05, "eps_min": -0.1}
    sweep = RheologySweep([0.0, 0.3], L=6, z=(3.5, 4.0), kappa=(1e-4, 1e-3), samples=2,
                          seed0=1, db=db, protocol=protocol, workers=1)
    expected = [dict(dim=3, L=6, z=z, phi0=phi0, kappa=kappa, attached=True, branch=branch,
                     seed=seed, protocol=protocol)
                for seed in (1, 2) for phi0 in (0.0, 0.3) for z in (3.5, 4.0)
                for kappa in (1e-4, 1e-3) for branch in ("compression", "extension")]
    assert [p for _, p in sweep.tasks()] == expected
    assert [list(p) for _, p in sweep.tasks()] == [list(e) for e in expected]   # key order
    assert [k for k, _ in sweep.tasks()] == RS_KEYS
    assert repr(sweep) == (f"RheologySweep(phi0=(0.0, 0.3), dim=3, L=6, z=(3.5, 4.0), "
                           f"kappa=(0.0001, 0.001), attached=True, "
                           f"branches=('compression', 'extension'), samples=2, seed0=1, "
                           f"db={db!r}, protocol={protocol!r}, workers=1, scheduler=None)")
    assert (sweep.dim, sweep.L, sweep.attached, sweep.branches) == (
        3, 6, True, ("compression", "extension"))
    other = RheologySweep(0.4, dim=2, L=8, attached=False, branches=("both",), db=db,
                          workers=1)
    assert other.tasks() == [("a07cfa83909a2a51", dict(
        dim=2, L=8, z=4.0, phi0=0.4, kappa=1e-4, attached=False, branch="both", seed=0,
        protocol={}))]
    assert other.runner().task is run_rheology
    assert other.runner().schema is store.FIBER_SCHEMA


def test_analysis_curve_keys_agree_with_the_spec():
    """analysis.py imports nothing of ours and writes the rheology parameters out."""
    assert set(analysis.CURVE_KEYS) == (set(FIBER_RHEOLOGY.names) - {"branch"}
                                        | {"protocol", "version"})


def test_row_params_read_the_protocol_json():
    row = dict(dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=0, protocol=json.dumps({"d_eps": -0.01}),
               task="x", model="rope")
    assert ROPE_COMPRESSION.row_params(row) == dict(dim=2, n=4, phi0=0.5, lambda_c=1.0, seed=0,
                                                    protocol={"d_eps": -0.01})
    assert ROPE_COMPRESSION.matches({k: v for k, v in row.items() if k != "model"})
    assert not ROPE_COMPRESSION.matches(dict(row, protocol_name="other"))
    assert not FIBER_RHEOLOGY.matches(row)
