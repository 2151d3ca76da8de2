"""How a sweep's tasks run: progress display, interruptions, worker processes.

Part of :mod:`asestiff.protocols.sweep` (see its docstring, "Execution" and
"Interruptions"): the progress display, SIGTERM as an interruption
(:class:`SweepTerminated`), the initializer that makes pool workers exit with
their parent, the shutdown of a pool, the CPU count and the dask import.
"""

import ctypes
import math
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager

#: Seconds between checks of the parent by a worker's fallback watchdog thread.
_WATCH_INTERVAL = 1.0


def _format_seconds(seconds):
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    if hours:
        return f"{hours}h{minutes:02d}m"
    if minutes:
        return f"{minutes}m{secs:02d}s"
    return f"{secs}s"


class _Progress:
    """tqdm bar on stderr when tqdm is importable, else one line per finished task."""

    def __init__(self, total, skipped, enabled, name="sweep"):
        self.total, self.skipped, self.enabled, self.name = total, skipped, enabled, name
        self.done = self.failed = 0
        self.start = time.perf_counter()
        self.bar = None
        if enabled and total:
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=total, file=sys.stderr, unit="task", desc=name,
                                dynamic_ncols=True)
                self.bar.set_postfix(skipped=skipped, failed=0)

    def log(self, message):
        """A message on stderr (always, also with progress off) that leaves the bar intact."""
        if self.bar is not None:
            self.bar.write(message, file=sys.stderr)
        else:
            print(message, file=sys.stderr, flush=True)

    def skip(self):
        """A task found stored by another writer before it was submitted."""
        self.skipped += 1
        self.total -= 1
        if self.bar is not None:
            self.bar.total = self.total
            self.bar.set_postfix(skipped=self.skipped, failed=self.failed, refresh=True)

    def update(self, ok):
        if ok:
            self.done += 1
        else:
            self.failed += 1
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix(skipped=self.skipped, failed=self.failed, refresh=False)
            self.bar.update(1)
            return
        finished = self.done + self.failed
        elapsed = time.perf_counter() - self.start
        eta = elapsed / finished * (self.total - finished)
        self.log(f"{self.name}: {finished}/{self.total} done, {self.skipped} skipped, "
                 f"{self.failed} failed, elapsed {_format_seconds(elapsed)}, "
                 f"ETA {_format_seconds(eta)}")

    def close(self):
        if self.bar is not None:
            self.bar.close()


# -- interruptions and worker lifetime ------------------------------------------------

class SweepTerminated(KeyboardInterrupt):
    """SIGTERM arrived during a sweep; raised in the main thread like Ctrl-C's
    ``KeyboardInterrupt`` (of which it is a subclass, so that the same clean-up
    runs and no ``except Exception`` swallows it). ``exit_code`` is 128 + 15."""

    exit_code = 128 + signal.SIGTERM


# Set by the SIGTERM handler. Its exception can be lost: raised inside a ctypes callback
# (llvmlite calls one while numba compiles or loads a cached kernel) it is printed and
# dropped, and the task then fails with whatever state the compiler was left in. So the
# runner reads this flag after every task, and a task that fails once SIGTERM came stops
# the sweep instead of being recorded as a failure (asestiff 0.9: one did, and the sweep
# went on).
_TERMINATED = threading.Event()


@contextmanager
def sigterm_as_interrupt():
    """Within the block, SIGTERM raises :class:`SweepTerminated` in the main thread.

    Does nothing outside the main thread, or where SIGTERM already has a
    handler other than the default (someone else decided what it does). The
    handler also sets a flag that :func:`raise_if_terminated` reads, for the places
    where the raise itself can be swallowed (a ctypes callback).
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL):
        yield
        return

    def handler(signum, frame):
        _TERMINATED.set()
        raise SweepTerminated("terminated by SIGTERM")

    _TERMINATED.clear()
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        _TERMINATED.clear()


def raise_if_terminated(cause=None):
    """Raise :class:`SweepTerminated` (from ``cause``) if SIGTERM arrived and was lost."""
    if _TERMINATED.is_set():
        raise SweepTerminated("terminated by SIGTERM") from cause


def _parent_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else (pid reused): gone for us
        return False
    return True


def _die_with_parent_linux():
    """Ask the kernel for SIGKILL when the parent dies; True if it accepted."""
    if not sys.platform.startswith("linux"):
        return False
    pr_set_pdeathsig = 1
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(sweep_pid, parent_pid):
    """Fallback where prctl is missing: exit once the parent is gone.

    A thread, so it runs only while the task releases the GIL (pure Python,
    sleeping, I/O); compiled kernels that hold it delay the exit to their return.
    """
    while True:
        time.sleep(_WATCH_INTERVAL)
        if os.getppid() != parent_pid or not _parent_alive(sweep_pid):
            os._exit(1)


def _worker_init(sweep_pid):
    """Initializer of every pool worker: exit with the parent, leave signals to it."""
    # A forked worker inherits the parent's Python-level SIGTERM handler, which
    # would only run between bytecodes (never inside a compiled kernel).
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # Ctrl-C reaches the whole process group; the parent stops the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent_pid = os.getppid()   # the sweep, or a fork server that exits with it
    watched = _die_with_parent_linux()
    if not _parent_alive(sweep_pid) or os.getppid() != parent_pid:
        os._exit(1)             # the parent died before the kernel was asked
    if not watched:
        threading.Thread(target=_watch_parent, args=(sweep_pid, parent_pid), daemon=True,
                         name="asestiff-parent-watch").start()


def _terminate_pool(executor, processes):
    """Shut a process pool down now: drop queued tasks, kill the running ones."""
    executor.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    deadline = time.monotonic() + 5.0
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()


def _cpu_count():
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _import_dask():
    try:
        import dask.distributed
    except ImportError as exc:
        raise ImportError("a dask scheduler needs dask.distributed: "
                          "pip install 'asestiff[dask]'") from exc
    return dask.distributed
