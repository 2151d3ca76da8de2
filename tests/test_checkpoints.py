"""Checkpoints and per-step progress of the rheology branches (issue 29, item 7).

A branch interrupted after some steps and resumed from its checkpoint gives the
records of an uninterrupted branch: the checkpoint keeps the whole path (positions,
cell, image tracking, rigid-body frames, neighbour lists), so the relaxations of the
resumed steps are the same computations. Equality is exact on one machine; only the
timing columns differ.
"""

import io
import os
import pickle

import numpy as np
import pytest

from asestiff import Rheology, RheologySweep, fiber_network, store
from asestiff.protocols import rheology
from asestiff.protocols.sweep import SweepRunner

import sweep_tasks

#: Small branches with contacts (φ0 = 0.3), three steps each way: 0.2 s in 2D, 1.4 s in 3D.
SYSTEMS = {2: dict(L=10, z=3.0), 3: dict(L=6, z=4.0)}
PROTOCOL = dict(d_eps=0.1, eps_min=-0.3, eps_max=0.3, method="hessian")

#: Per-step columns that are wall times, not results.
TIMES = ("seconds", "seconds_G")


class Interrupt(KeyboardInterrupt):
    """What the test's callback raises: Ctrl-C after a given number of steps."""


def interrupt_after(n):
    calls = []

    def callback(branch, record, path):
        calls.append(branch)
        if len(calls) == n:
            raise Interrupt(f"after {n} steps")

    return callback


def assert_same_records(a, b):
    assert [s["eps"] for s in a] == [s["eps"] for s in b]
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for key in x:
            if key not in TIMES:
                assert x[key] == y[key] or (x[key] != x[key] and y[key] != y[key]), key


@pytest.fixture(scope="module", params=sorted(SYSTEMS))
def system(request):
    dim = request.param
    atoms = fiber_network(phi0=0.3, dim=dim, seed=0, **SYSTEMS[dim])
    full = Rheology(atoms, **PROTOCOL).run()
    return dim, atoms, full


# 1 callback: only ε = 0 done; 3: in compression; 5: in extension; 7: all steps done.
@pytest.mark.parametrize("after", [1, 3, 5, 7])
def test_a_resumed_run_gives_the_records_of_an_uninterrupted_one(system, after, tmp_path):
    dim, atoms, full = system
    checkpoint = tmp_path / "branch.pkl"
    with pytest.raises(Interrupt):
        Rheology(atoms, checkpoint=checkpoint, callback=interrupt_after(after), **PROTOCOL).run()
    assert checkpoint.exists() and not list(tmp_path.glob("*.tmp"))
    resumed_steps = []
    resumed = Rheology(atoms, checkpoint=checkpoint,
                       callback=lambda b, rec, path: resumed_steps.append(rec["eps"]),
                       **PROTOCOL).run()
    # The callback sees only the steps computed after the resume.
    assert len(resumed_steps) == len(full.steps) - after
    assert_same_records(full.steps, resumed.steps)
    assert (resumed.G0, resumed.eps_jam, resumed.converged) == (full.G0, full.eps_jam,
                                                               full.converged)
    np.testing.assert_array_equal(resumed.final_path.atoms.positions,
                                  full.final_path.atoms.positions)
    assert resumed.seconds > 0


def test_the_checkpointed_path_relaxes_the_next_step_as_the_uninterrupted_run(system,
                                                                                tmp_path):
    """The checkpoint pickles the whole path, not only QuasistaticPath.save() (positions,
    cell, strain, image tracking): a path rebuilt from that has new rigid-body frames and
    neighbour lists, and relaxes the next step along a path that differs by round-off,
    which at a step with contacts can end in another minimum (2D L = 10, φ0 = 0.3,
    ε = −0.3: 1.5 % lower energy, 3781 iterations instead of 3066)."""
    dim, atoms, full = system
    checkpoint = tmp_path / "branch.pkl"
    with pytest.raises(Interrupt):
        Rheology(atoms, checkpoint=checkpoint, callback=interrupt_after(2), **PROTOCOL).run()
    with open(checkpoint, "rb") as f:
        pickle.load(f)  # the header: identity and code
        state = pickle.load(f)
    path = state["branches"]["compression"]["path"]
    assert path.eps == pytest.approx(-0.1)
    path.strain(-0.2)
    res = path.relax(1e-10, 100_000)
    assert res.nit == full.steps[1]["nit"]      # steps are ordered by eps: −0.3, −0.2, ...


def test_a_checkpoint_of_another_run_is_refused(tmp_path):
    atoms = fiber_network(phi0=0.3, dim=2, seed=0, **SYSTEMS[2])
    checkpoint = tmp_path / "branch.pkl"
    with pytest.raises(Interrupt):
        Rheology(atoms, checkpoint=checkpoint, callback=interrupt_after(2), **PROTOCOL).run()
    with pytest.raises(ValueError, match="checkpoint .* another system or other"):
        Rheology(atoms, checkpoint=checkpoint, **dict(PROTOCOL, d_eps=0.05)).run()
    other = fiber_network(phi0=0.3, dim=2, seed=1, **SYSTEMS[2])
    with pytest.raises(ValueError, match="checkpoint .* another system"):
        Rheology(other, checkpoint=checkpoint, **PROTOCOL).run()
    checkpoint.write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match="checkpoint .* cannot be read.*delete it"):
        Rheology(atoms, checkpoint=checkpoint, **PROTOCOL).run()


def test_a_checkpoint_of_other_code_restarts_its_branch(system, tmp_path, monkeypatch):
    """A checkpoint written by other code (another commit: its pickled paths are that code's
    objects; the Fig. 4 run's 0.8 checkpoints failed on a 0.9 path's missing attributes)
    is not resumed: the branch starts afresh, with a warning, and gives the records of an
    uninterrupted run. A checkpoint from before the header is other code too."""
    dim, atoms, full = system
    checkpoint = tmp_path / "branch.pkl"
    with pytest.raises(Interrupt):
        Rheology(atoms, checkpoint=checkpoint, callback=interrupt_after(3), **PROTOCOL).run()
    monkeypatch.setattr(rheology, "code_digest", lambda: "another-commit")
    computed = []
    with pytest.warns(RuntimeWarning, match="other asestiff code.*starts afresh"):
        resumed = Rheology(atoms, checkpoint=checkpoint,
                           callback=lambda b, rec, path: computed.append(rec["eps"]),
                           **PROTOCOL).run()
    assert len(computed) == len(full.steps)  # every step again: nothing resumed
    assert_same_records(full.steps, resumed.steps)
    monkeypatch.undo()
    with open(checkpoint, "rb") as f:
        head, state = pickle.load(f), pickle.load(f)
    assert head["code"] == "another-commit"
    with open(checkpoint, "wb") as f:  # the single pickle of asestiff < 0.9
        pickle.dump(dict(state, identity=head["identity"]), f)
    with pytest.warns(RuntimeWarning, match="code before 0.9"):
        Rheology(atoms, checkpoint=checkpoint, **PROTOCOL).run()


@pytest.mark.parametrize("bad", [3, "", b"x.pkl"])
def test_bad_checkpoint_argument(bad):
    atoms = fiber_network(phi0=0.0, dim=2, seed=0, L=5, z=3.0)
    with pytest.raises(ValueError, match="checkpoint must be a file path"):
        Rheology(atoms, checkpoint=bad)


def test_step_logger_writes_one_line_per_step():
    atoms = fiber_network(phi0=0.3, dim=2, seed=0, **SYSTEMS[2])
    out = io.StringIO()
    Rheology(atoms, callback=rheology.step_logger("task 7", file=out), **PROTOCOL).run()
    lines = out.getvalue().splitlines()
    assert len(lines) == 7
    assert lines[0].startswith("task 7: eps = +0.0000, G = ")
    assert lines[1].startswith("task 7: eps = -0.1000, G = ") and lines[1].endswith(" s")


# -- through the sweep ---------------------------------------------------------------------

SWEEP = dict(dim=2, L=10, z=3.0, branches=("compression",), protocol=PROTOCOL, workers=1)


def _steps(row):
    return {k: v for k, v in row["data"]["steps"].items() if k not in TIMES}


def test_an_interrupted_sweep_resumes_its_branch_from_the_last_step(tmp_path, monkeypatch,
                                                                    capsys):
    reference = RheologySweep([0.3], db=str(tmp_path / "ref.db"), progress=False, **SWEEP).run()
    db = str(tmp_path / "fiber.db")
    key = RheologySweep([0.3], db=db, **SWEEP).tasks()[0][0]
    checkpoint = os.path.join(db + ".checkpoints", key + ".pkl")
    # Ctrl-C after ε = 0 and the first compression step.
    monkeypatch.setattr(rheology, "step_logger", lambda label: interrupt_after(2))
    with pytest.raises(Interrupt):
        RheologySweep([0.3], db=db, **SWEEP).run()
    assert os.path.exists(checkpoint) and not store.read_rows(db)
    monkeypatch.undo()
    sweep = RheologySweep([0.3], db=db, **SWEEP).run()
    err = capsys.readouterr().err
    assert f"compression: resuming from {checkpoint}" in err
    # Only the two steps after the checkpoint ran again, each with a line.
    assert err.count("compression: eps = ") == 2 and "eps = -0.2000" in err
    assert sweep.n_done == 1 and not os.path.exists(db + ".checkpoints")
    (row,), (ref,) = sweep.rows(), reference.rows()
    a, b = _steps(row), _steps(ref)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert row["task"] == ref["task"] == key
    skip = {"seconds", "seconds_build", "id", "unique_id", "ctime", "mtime", "user", "data"}
    assert ({k: v for k, v in row.items() if k not in skip}
            == {k: v for k, v in ref.items() if k not in skip})


def test_a_stale_checkpoint_of_a_stored_task_is_deleted(tmp_path):
    db = str(tmp_path / "fiber.db")
    sweep = RheologySweep([0.3], db=db, progress=False, **SWEEP).run()
    key = sweep.tasks()[0][0]
    os.makedirs(db + ".checkpoints")
    for name in (f"{key}.pkl", f"{key}.pkl.123.tmp"):   # killed between row and clean-up
        open(os.path.join(db + ".checkpoints", name), "wb").close()
    again = RheologySweep([0.3], db=db, progress=False, **SWEEP).run()
    assert again.n_skipped == 1 and not os.path.exists(db + ".checkpoints")


def checkpoint_task(L, z, seed, checkpoint=None, progress=None):
    """A toy task that records the checkpoint path and progress flag it was given."""
    result = sweep_tasks.toy_task(L, z, seed)
    with open(checkpoint, "w") as f:       # as a task writes its checkpoint
        f.write("partial")
    result["key_value_pairs"].update(checkpoint=os.path.basename(checkpoint),
                                     progress=progress)
    return result


def kwargs_task(L, z, seed, **protocol):
    """A toy task that would take any keyword: it gets no checkpoint."""
    assert "checkpoint" not in protocol and "progress" not in protocol
    return sweep_tasks.toy_task(L, z, seed)


TOY = store.TaskSchema("toy", sweep_tasks.TOY_PARAMETERS)


@pytest.mark.parametrize("workers", [1, 2])
def test_the_runner_passes_checkpoints_only_to_tasks_that_take_them(tmp_path, workers):
    tasks = [dict(L=4, z=3.5, seed=s) for s in range(3)]
    db = str(tmp_path / "toy.db")
    runner = SweepRunner(checkpoint_task, tasks, db, TOY, workers=workers, progress=False)
    assert runner.checkpoints == db + ".checkpoints"
    runner.run()
    assert runner.n_done == 3 and not os.path.exists(runner.checkpoints)
    rows = store.read_rows(db)
    assert sorted(r["checkpoint"] for r in rows) == sorted(f"{k}.pkl" for k, _ in runner.tasks)
    assert {r["progress"] for r in rows} == {False}
    # The checkpoint is not part of the key: the same tasks are stored.
    assert {r["task"] for r in rows} == {k for k, _ in runner.tasks}
    other = SweepRunner(kwargs_task, tasks, str(tmp_path / "k.db"), TOY, workers=workers,
                        progress=False)
    assert other.checkpoints is None and other.run().n_done == 3
    assert SweepRunner(sweep_tasks.toy_task, tasks, db, TOY, workers=1).checkpoints is None
    # Not for a database server (its workers need not share a folder with this process).
    assert SweepRunner(checkpoint_task, tasks, "postgresql://h/db", TOY,
                       workers=1).checkpoints is None


def test_a_failed_task_keeps_its_checkpoint(tmp_path):
    db = str(tmp_path / "toy.db")
    runner = SweepRunner(failing_checkpoint_task, [dict(L=4, z=3.5, seed=0)], db, TOY,
                         workers=1, progress=False).run()
    assert runner.n_failed == 1
    assert os.listdir(runner.checkpoints) == [f"{runner.tasks[0][0]}.pkl"]


def failing_checkpoint_task(L, z, seed, checkpoint=None):
    with open(checkpoint, "w") as f:
        f.write("partial")
    raise RuntimeError("stopped after a step")


def test_sigterm_of_a_pool_sweep_keeps_the_branches_in_flight(tmp_path, capsys):
    """`asestiff rheology --workers 2` terminated mid-branch (the workers are killed
    inside a step): the rerun resumes both branches from their checkpoints, and the
    rows equal those of an uninterrupted run. The steps are slowed down (a sleep per
    measurement, which changes no result) so that the signal lands mid-branch."""
    import subprocess
    import sys
    import textwrap
    import time

    from asestiff.cli import main

    tests = os.path.dirname(os.path.abspath(__file__))
    db = str(tmp_path / "fiber.db")
    argv = ["rheology", "--dim", "2", "--L", "10", "--phi0", "0.3", "--samples", "2",
            "--branches", "compression", "--d-eps", "0.05", "--eps-min", "-0.3",
            "--method", "hessian"]
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {tests!r})
        from asestiff import cli
        from asestiff.protocols import rheology

        measure = rheology.Rheology._measure

        def slow(self, *args):
            time.sleep(0.3)
            return measure(self, *args)

        rheology.Rheology._measure = slow
        sys.exit(cli.main({argv + ["--workers", "2", "--db", db]!r}))
    """)
    folder = db + ".checkpoints"

    def steps_done():
        out = []
        for name in os.listdir(folder) if os.path.isdir(folder) else ():
            if name.endswith(".pkl"):
                with open(os.path.join(folder, name), "rb") as f:
                    pickle.load(f)  # the header
                    out.append(len(pickle.load(f)["branches"].get("compression",
                                                                 {}).get("records", ())))
        return out

    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            done = steps_done()
            if len(done) == 2 and min(done) >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()[1]
    finally:
        err = sweep_tasks.sigterm(proc)
    assert proc.returncode == 143, err
    assert "eps = -0.1000" in err and "Traceback" not in err
    assert not store.read_rows(db)
    interrupted = steps_done()
    assert len(interrupted) == 2 and min(interrupted) >= 2 and max(interrupted) < 6
    capsys.readouterr()
    assert main(argv + ["--workers", "1", "--db", db]) == 0
    err = capsys.readouterr().err
    assert err.count("compression: resuming from ") == 2
    assert err.count("compression: eps = ") == 12 - sum(interrupted)
    ref = str(tmp_path / "ref.db")
    assert main(argv + ["--workers", "1", "--db", ref]) == 0
    assert not os.path.exists(folder)
    rows = {r["seed"]: r for r in store.read_rows(db)}
    refs = {r["seed"]: r for r in store.read_rows(ref)}
    assert sorted(rows) == sorted(refs) == [0, 1]
    for seed in rows:
        a, b = _steps(rows[seed]), _steps(refs[seed])
        for name in b:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
