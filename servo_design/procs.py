"""Worker pools whose processes die with their parent.

A ``kill -9`` of the tool must not leave pool workers behind: orphans hold
memory, block forever on their task queue and keep the caller's stdout/stderr
pipes open, so a script waiting on the tool hangs. Two mechanisms, both set up
by :func:`init_worker`, the initializer of every pool of :func:`worker_pool`:

- Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``. The kernel kills the worker
  when the thread that created it exits, even while the worker is inside a
  compiled call. This is the primary mechanism. It is set only when the pool
  is created in the main thread (the main thread ends only with the process;
  another thread may end while the pool lives and would take the workers
  with it).
- Everywhere (the portable fallback): a daemon thread in the worker that exits
  the process once the parent's sentinel (``multiprocessing.parent_process()``:
  a pipe whose write end only the parent holds on POSIX, a process handle on
  Windows) reports the parent gone, or ``os.getppid()`` changes (POSIX
  reparenting). Being a Python thread, it stalls while a compiled call holds
  the GIL and acts when the call returns.

The multiprocessing resource tracker of a spawn pool is not a pool worker (it
runs no initializer). It exits at EOF on its pipe, whose write end is held by
the parent and by each spawned worker (``tracker_fd``); so it exits as soon as
the parent and the workers are gone, which the mechanisms above ensure.

Test hooks (environment variables, read by :func:`init_worker`; for
tests/test_reliability_procs.py, not for users):

- ``SERVO_DESIGN_TEST_WORKER_SLEEP=<seconds>``: each worker sleeps this long
  after its protection is set up, so that a test can kill the parent while
  the workers exist (e.g. during the figure stage of ``run``).
- ``SERVO_DESIGN_TEST_NO_PDEATHSIG=1``: skip ``PR_SET_PDEATHSIG`` so that the
  portable fallback alone is tested on Linux.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor

PR_SET_PDEATHSIG = 1            # <linux/prctl.h>
PR_GET_PDEATHSIG = 2
POLL_S = 0.5                    # the fallback's period for the getppid check
EXIT_ORPHANED = 1               # nobody reads it: the parent is gone
SLEEP_ENV = "SERVO_DESIGN_TEST_WORKER_SLEEP"
NO_PDEATHSIG_ENV = "SERVO_DESIGN_TEST_NO_PDEATHSIG"


def _libc():
    return ctypes.CDLL(None, use_errno=True)


def set_pdeathsig(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent (thread) exits.

    Returns
    -------
    bool
        True if set (Linux); False elsewhere or if ``prctl`` is unavailable.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        rc = _libc().prctl(ctypes.c_int(PR_SET_PDEATHSIG), ctypes.c_ulong(int(sig)), ctypes.c_ulong(0),
                           ctypes.c_ulong(0), ctypes.c_ulong(0))
    except (OSError, AttributeError):
        return False
    return rc == 0


def get_pdeathsig() -> int:
    """The parent-death signal of this process (0: none; always 0 off Linux)."""
    if not sys.platform.startswith("linux"):
        return 0
    sig = ctypes.c_int(0)
    try:
        _libc().prctl(ctypes.c_int(PR_GET_PDEATHSIG), ctypes.byref(sig), ctypes.c_ulong(0), ctypes.c_ulong(0),
                      ctypes.c_ulong(0))
    except (OSError, AttributeError):
        return 0
    return sig.value


def _parent_sentinel():
    import multiprocessing as mp
    parent = mp.parent_process()
    return None if parent is None else parent.sentinel


def _watch_parent(parent_pid: int, sentinel) -> None:
    """Exit the process once the parent is gone (the fallback; runs in a daemon thread)."""
    from multiprocessing.connection import wait
    while True:
        if sentinel is not None:
            try:
                if wait([sentinel], timeout=POLL_S):
                    os._exit(EXIT_ORPHANED)       # EOF / handle signalled: the parent exited
            except OSError:
                sentinel = None                   # unusable sentinel: getppid alone
        else:
            time.sleep(POLL_S)
        if os.name == "posix" and os.getppid() != parent_pid:
            os._exit(EXIT_ORPHANED)               # reparented: the parent exited


def start_watchdog(parent_pid: int) -> threading.Thread:
    """Start the portable fallback: a daemon thread that exits the process when the parent is gone."""
    t = threading.Thread(target=_watch_parent, args=(parent_pid, _parent_sentinel()),
                         name="servo-design parent watchdog", daemon=True)
    t.start()
    return t


def init_worker(parent_pid: int, pdeathsig: bool) -> None:
    """Pool initializer: die with the parent (see the module docstring).

    Parameters
    ----------
    parent_pid
        The pid of the process that created the pool.
    pdeathsig
        Set ``PR_SET_PDEATHSIG(SIGKILL)`` (Linux); only when the pool was
        created from the parent's main thread.
    """
    if pdeathsig and not os.environ.get(NO_PDEATHSIG_ENV):
        set_pdeathsig(signal.SIGKILL)
    # the parent may have died before prctl took effect: then no signal comes
    if os.name == "posix" and os.getppid() != parent_pid:
        os._exit(EXIT_ORPHANED)
    start_watchdog(parent_pid)
    delay = os.environ.get(SLEEP_ENV)
    if delay:
        time.sleep(float(delay))


def worker_pool(max_workers: int, method: str) -> ProcessPoolExecutor:
    """A ``ProcessPoolExecutor`` whose workers die with this process.

    Submit from the thread that creates the pool: concurrent.futures starts
    the workers in the submitting thread, and the parent-death signal follows
    the creating thread. (``max_tasks_per_child`` is not offered: with it the
    executor's manager thread starts replacement workers.)

    Parameters
    ----------
    max_workers
        Number of worker processes.
    method
        multiprocessing start method, e.g. ``"spawn"`` or ``"fork"``.
    """
    import multiprocessing as mp
    main = threading.current_thread() is threading.main_thread()
    return ProcessPoolExecutor(max_workers=max_workers, mp_context=mp.get_context(method),
                               initializer=init_worker, initargs=(os.getpid(), main))


def can_fork() -> bool:
    """Whether this process may fork workers safely: a fork platform, not a daemonic pool worker
    (which may not have children), and no other working (non-daemon) thread, beside which a fork
    can deadlock (rich's refresh thread is a daemon; Dask's worker threads are not)."""
    import multiprocessing as mp
    return ("fork" in mp.get_all_start_methods() and not mp.current_process().daemon
            and sum(not t.daemon for t in threading.enumerate()) == 1)


_FORK_FUN = None


def _call_forked(item):
    return _FORK_FUN(item)


def map_forked(fun, items, workers: int = 2) -> list:
    """``[fun(x) for x in items]``, computed in ``workers`` forked processes that die with this one.

    ``fun`` may be a closure: the workers inherit it by the fork, only the items and the results
    are pickled. Serial where forking is not safe (:func:`can_fork`), with one worker or item, or
    where the pool cannot be made (no resources); the results are the same either way.
    """
    global _FORK_FUN
    items = list(items)
    if workers > 1 and len(items) > 1 and can_fork():
        from concurrent.futures.process import BrokenProcessPool
        _FORK_FUN = fun
        try:
            with worker_pool(min(workers, len(items)), "fork") as ex:
                return list(ex.map(_call_forked, items))
        except (BrokenProcessPool, OSError):
            pass
        finally:
            _FORK_FUN = None
    return [fun(x) for x in items]
