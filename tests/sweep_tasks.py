"""Module-level task functions for the sweep tests (picklable by reference).

Imported as ``sweep_tasks`` with tests/ on sys.path (conftest.py); the
subprocesses of tests/test_sweep_reliability.py put tests/ on their path
themselves, and dask workers get it from the test (``client.run``).
"""

import os
import signal
import time

import numpy as np
from ase import Atoms

#: A toy model for the generic runner: a chain of L atoms, "coordination" z.
TOY_PARAMETERS = [("L", int), ("z", float), ("seed", int)]


def toy_task(L, z, seed, scale=1.0):
    """A trivial task of the toy schema: deterministic from its parameters."""
    atoms = Atoms(f"X{L}", positions=np.c_[np.arange(L), np.zeros(L), np.zeros(L)],
                  cell=[L, 1.0, 1.0], pbc=True)
    modulus = scale * (z - 3.0) * (1.0 + 0.01 * seed)
    return dict(atoms=atoms, key_value_pairs=dict(modulus=modulus, scale=scale),
                data=dict(curve=np.linspace(0.0, modulus, L)))


def rope_result(dim, n, phi0, lambda_c, seed, **protocol):
    """A result shaped like run_sample's, instantly."""
    rng = np.random.default_rng(seed)
    atoms = Atoms(f"X{n}", positions=np.c_[rng.random((n, 2)) * 5, np.zeros(n)],
                  cell=[5.0, 5.0, 1.0], pbc=(True, True, dim == 3))
    atoms.arrays["radii"] = np.where(np.arange(n) % 2, 1.4, 1.0)
    kvp = dict(eps_c=-0.1 * lambda_c - 0.01 * seed + 0.05 * phi0, eps_j=-0.3 - 0.01 * seed,
               converged=True, pid=os.getpid())
    return dict(atoms=atoms, key_value_pairs=kvp, data=dict(eps=-0.01 * np.arange(1, 4)))


def slow_task(dim, n, phi0, lambda_c, seed, delay=0.2):
    """rope_result after ``delay`` seconds (two sweeps then overlap in time)."""
    time.sleep(delay)
    return rope_result(dim, n, phi0, lambda_c, seed)


def sleepy_task(dim, n, phi0, lambda_c, seed, piddir="", quick_seeds=(0,)):
    """Records its pid in ``piddir``; seeds not in ``quick_seeds`` sleep a long time.

    Stands in for a long sample: a worker that outlives its parent shows up as
    a pid file whose process still runs. The nap (seconds) is the environment
    variable ``SLEEPY_NAP`` (default 120), outside the task's key, so that a
    rerun of the same tasks can be quick.
    """
    nap = float(os.environ.get("SLEEPY_NAP", "120"))
    if piddir:
        with open(os.path.join(piddir, f"{seed}.{os.getpid()}.pid"), "w") as fh:
            fh.write(str(os.getpid()))
    if seed not in quick_seeds:
        deadline = time.monotonic() + nap
        while time.monotonic() < deadline:
            time.sleep(0.05)
    return rope_result(dim, n, phi0, lambda_c, seed)


def killing_task(dim, n, phi0, lambda_c, seed, marker_dir="", kill_seed=1, delay=0.3):
    """Kills its own worker process (SIGKILL) the first time it runs ``kill_seed``.

    The marker file makes the retry (on a restarted worker) succeed, as a worker
    lost to a node failure would be replaced.
    """
    if seed == kill_seed:
        marker = os.path.join(marker_dir, f"killed-{seed}")
        if not os.path.exists(marker):
            with open(marker, "w") as fh:
                fh.write(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(delay)
    return rope_result(dim, n, phi0, lambda_c, seed)


def sigterm(proc, timeout=60):
    """Send SIGTERM to a running subprocess (text pipes), wait for it and return its stderr;
    kill it if it does not end."""
    import signal

    try:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
    return err


def swallowed_sigterm_task(dim, n, phi0, lambda_c, seed, term_seed=1):
    """Seed ``term_seed`` sends itself SIGTERM from inside a ctypes callback, where the
    handler's exception is printed and dropped (as when llvmlite calls back while numba
    compiles), and then fails the way numba did after it; the others are rope_result."""
    if seed == term_seed:
        import ctypes

        @ctypes.CFUNCTYPE(None)
        def callback():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.5)              # the handler runs here, between bytecodes

        callback()
        raise RuntimeError("no compiled object yet (the compiler's state after the signal)")
    return rope_result(dim, n, phi0, lambda_c, seed)
