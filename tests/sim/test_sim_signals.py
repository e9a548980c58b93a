"""Attack suite, part 4: `contactflow simulate --workers 2` killed mid-run (SIGTERM, kill -9)
leaves no worker alive, no temporary folder after SIGTERM and never a dataset that looks complete
(simulate has no resume: a rerun makes the dataset again, deterministically; test_sim_determinism)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from procs import alive, children

TINY = ["--width", "32", "--height", "24", "--frames", "40", "--distractors", "0", "0", "--objects", "cube_small"]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_simulate_killed_mid_run_leaves_no_orphans_and_no_partial_dataset(tmp_path, sig):
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "contactflow.cli.main", "simulate", "--out", str(out), "--episodes", "6",
           "--workers", "2", *TINY]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))
    deadline = time.time() + 120
    workers: set[int] = set()
    while time.time() < deadline and proc.poll() is None:
        workers |= set(children(proc.pid))
        # one spawned worker (the main process simulates too) + the resource tracker, running
        if len(workers) >= 2:
            time.sleep(2.0)
            break
        time.sleep(0.05)
    assert proc.poll() is None, "finished before it could be killed"
    workers |= set(children(proc.pid))
    os.kill(proc.pid, sig)
    rc = proc.wait(timeout=60)
    deadline = time.time() + 10
    while time.time() < deadline and any(alive(p) for p in workers):
        time.sleep(0.05)
    assert not [p for p in workers if alive(p)], "orphaned worker processes"
    assert not out.exists()  # the dataset appears only complete (atomic commit)
    if sig == signal.SIGTERM:
        assert rc == 128 + signal.SIGTERM and "terminated" in proc.stderr.read()
        assert not list(tmp_path.glob("*.tmp-*"))
