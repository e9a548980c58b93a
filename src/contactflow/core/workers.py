"""Worker processes that die with their parent.

``worker_initializer`` runs first in every worker process (pass it as the pool's
``initializer`` with ``initargs=(os.getpid(),)``): it asks the kernel for SIGKILL when the parent
dies (Linux ``PR_SET_PDEATHSIG``), starts a watchdog thread that exits when the parent pid
changes (other POSIX systems, and the race where the parent died before the call), and ignores
SIGINT (Ctrl-C reaches the whole process group; the parent handles it and stops the workers).
``kill_workers`` stops a pool's processes at once; the runners call it when they are
interrupted, so that a SIGTERM or Ctrl-C never waits for the episodes in flight.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time


def _parent_death_signal() -> None:
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no prctl: the watchdog covers it
        pass


def _watchdog(parent_pid: int, interval_s: float) -> None:
    while True:
        if os.getppid() != parent_pid:
            os._exit(1)
        time.sleep(interval_s)


def worker_initializer(parent_pid: int, interval_s: float = 0.5) -> None:
    """Tie this (worker) process's life to ``parent_pid``'s; see the module docstring."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _parent_death_signal()
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)
    threading.Thread(target=_watchdog, args=(parent_pid, interval_s), daemon=True,
                     name="contactflow-parent-watchdog").start()


def kill_workers(pool) -> None:
    """Kill the processes of a ``ProcessPoolExecutor`` or ``multiprocessing.Pool`` and reap them."""
    procs = getattr(pool, "_processes", None) or {}
    procs = list(procs.values()) if isinstance(procs, dict) else list(getattr(pool, "_pool", []) or [])
    for p in procs:
        try:
            p.kill()
        except (OSError, AttributeError, ValueError):
            pass
    for p in procs:
        try:
            p.join(timeout=5)
        except (OSError, AttributeError, ValueError, AssertionError):
            pass
    if hasattr(pool, "shutdown"):
        pool.shutdown(wait=False, cancel_futures=True)
    elif hasattr(pool, "terminate"):
        pool.terminate()
