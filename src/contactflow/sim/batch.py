"""Many episodes: ``simulate_many`` runs them in K worker processes (one pybullet client each)
and yields them in index order, so a run is identical for a given seed whatever K is."""

from __future__ import annotations

import multiprocessing as mp
import os
from collections import Counter
from collections.abc import Iterator

from contactflow.core.errors import ValidationError
from contactflow.core.workers import kill_workers, worker_initializer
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


def simulate_many(config: SimConfig, num_episodes: int, seed: int = 0, workers: int = 1) -> Iterator[Episode]:
    """Yield ``num_episodes`` episodes in order; episode i uses ``episode_seed(seed, i)``.

    Args:
        config: the recipe shared by all episodes.
        num_episodes: how many (>= 1).
        seed: base seed of the run.
        workers: worker processes (1 = simulate in this process).
    """
    if int(num_episodes) != num_episodes or num_episodes < 1:
        raise ValidationError("episodes", "a positive number of episodes", repr(num_episodes))
    if int(workers) != workers or workers < 1:
        raise ValidationError("workers", "a positive number of worker processes", repr(workers))
    jobs = [(config, int(seed), i) for i in range(int(num_episodes))]
    if workers == 1:
        for job in jobs:
            yield _simulate_indexed(job)
        return
    # spawn: workers start clean (no inherited pybullet client or torch threads); they die with
    # this process (kill -9 included), and an interruption or a closed generator kills them at once
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(processes=int(min(workers, num_episodes)), initializer=worker_initializer,
                    initargs=(os.getpid(),))
    try:
        yield from pool.imap(_simulate_indexed, jobs, chunksize=1)
    except BaseException:  # an error, Ctrl-C / SIGTERM, or the consumer closed the generator
        kill_workers(pool)
        raise
    pool.close()
    pool.join()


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
