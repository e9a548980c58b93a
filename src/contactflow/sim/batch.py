"""Many episodes: ``simulate_many`` runs them in K processes (one pybullet client each: this one
and K - 1 spawned workers) and yields them in index order, so a run is identical for a given seed
whatever K is."""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import traceback
from collections import Counter
from collections.abc import Iterator

from contactflow.core.errors import ValidationError
from contactflow.core.workers import worker_initializer
from contactflow.data.episode import Episode
from contactflow.sim.config import SimConfig
from contactflow.sim.runner import episode_seed, simulate_episode


def episode_id(index: int) -> str:
    return f"sim_{index:06d}"


def _simulate_indexed(job: tuple[SimConfig, int, int]) -> Episode:
    config, base_seed, index = job
    ep = simulate_episode(config, episode_seed(base_seed, index), episode_id=episode_id(index))
    ep.metadata["index"] = int(index)
    ep.metadata["base_seed"] = int(base_seed)
    return ep


def _claim(counter, num_episodes: int) -> int | None:
    """The next episode index nobody has taken, or None when all are taken."""
    with counter.get_lock():
        k = int(counter.value)
        if k >= num_episodes:
            return None
        counter.value = k + 1
        return k


def _worker_loop(config: SimConfig, seed: int, num_episodes: int, counter, results, parent_pid: int) -> None:
    """A spawned worker: simulate the episodes it claims until none is left; send each (or the
    error that stopped it) to the parent."""
    worker_initializer(parent_pid)
    while (k := _claim(counter, num_episodes)) is not None:
        try:
            results.put((k, _simulate_indexed((config, seed, k)), None))
        except Exception as exc:  # reported to the parent, which raises it
            results.put((k, None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
            return


class WorkerError(RuntimeError):
    """A worker process failed (the message carries its traceback) or died."""


def simulate_many(config: SimConfig, num_episodes: int, seed: int = 0, workers: int = 1) -> Iterator[Episode]:
    """Yield ``num_episodes`` episodes in order; episode i uses ``episode_seed(seed, i)``.

    With ``workers`` K > 1 this process simulates too (it is warm: its imports, pybullet client
    and file caches are loaded), next to K - 1 spawned workers; each process takes the next
    episode nobody has taken. A spawned worker's start-up (interpreter, imports, pybullet client,
    the first episode's one-time loads: about 0.9 CPU-s, 60% of a 41-frame episode) is paid K - 1
    times, not K times, and this process never idles waiting for the pool to start.

    Args:
        config: the recipe shared by all episodes.
        num_episodes: how many (>= 1).
        seed: base seed of the run.
        workers: simulating processes (1 = only this one).

    Raises:
        WorkerError: a spawned worker failed or died.
    """
    if int(num_episodes) != num_episodes or num_episodes < 1:
        raise ValidationError("episodes", "a positive number of episodes", repr(num_episodes))
    if int(workers) != workers or workers < 1:
        raise ValidationError("workers", "a positive number of worker processes", repr(workers))
    n = int(num_episodes)
    if workers == 1 or n == 1:
        for i in range(n):
            yield _simulate_indexed((config, int(seed), i))
        return
    # spawn: workers start clean (no inherited pybullet client or torch threads); they die with
    # this process (kill -9 included), and an interruption or a closed generator kills them at once
    ctx = mp.get_context("spawn")
    counter = ctx.Value("q", 0)
    results = ctx.Queue()
    procs = [ctx.Process(target=_worker_loop, args=(config, int(seed), n, counter, results, os.getpid()),
                         daemon=True, name=f"contactflow-sim-{k + 1}") for k in range(int(min(workers, n)) - 1)]
    for proc in procs:
        proc.start()
    done: dict[int, Episode] = {}
    try:
        for i in range(n):
            while i not in done:
                _collect(results, done, block=False)
                if i in done:
                    break
                k = _claim(counter, n)
                if k is not None:
                    done[k] = _simulate_indexed((config, int(seed), k))
                else:
                    _collect(results, done, block=True, procs=procs)
            yield done.pop(i)
    except BaseException:  # an error, Ctrl-C / SIGTERM, or the consumer closed the generator
        _kill(procs)
        raise
    for proc in procs:
        proc.join()


def _collect(results, done: dict, block: bool, procs=()) -> None:
    """Move the episodes the workers sent into ``done`` (waiting for one when ``block``)."""
    while True:
        try:
            k, ep, error = results.get(timeout=1.0) if block else results.get_nowait()
        except queue.Empty:
            if not block:
                return
            if not any(p.is_alive() for p in procs):
                raise WorkerError("every simulation worker exited with episodes still missing") from None
            continue
        if error is not None:
            raise WorkerError(f"episode {k} failed in a worker: {error}")
        done[k] = ep
        block = False


def _kill(procs) -> None:
    for proc in procs:
        try:
            proc.kill()
        except (OSError, ValueError, AttributeError):
            pass
    for proc in procs:
        try:
            proc.join(timeout=5)
        except (OSError, ValueError, AssertionError):
            pass


def summarize(episodes_meta: list[dict], frames: int, seconds: float) -> dict:
    """Run summary from each episode's ``{"success", "failure_mode"}``."""
    successes = sum(bool(m["success"]) for m in episodes_meta)
    failures = Counter(m["failure_mode"] for m in episodes_meta if not m["success"])
    return {
        "episodes": len(episodes_meta),
        "successes": successes,
        "failures": len(episodes_meta) - successes,
        "failures_by_mode": dict(sorted(failures.items())),
        "frames": int(frames),
        "seconds": round(float(seconds), 3),
        "frames_per_second": round(frames / seconds, 3) if seconds > 0 else None,
    }
