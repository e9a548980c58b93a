"""``python -m benchmarks.extract_speed_grid OUT.npz [--compare BEFORE.npz]``: extraction frames
per CPU-second on a grid wider than ``bench_extract`` (docs/extract.md "Throughput").

Grid: Panda and Kuka-WSG50 x varied pick / push (``contactflow simulate --varied``) x seeds 1, 2 x
no noise / ``DEFAULT_NOISE`` x the oracle_masks, oracle_pose and geometric backend sets: 48
extractions of 41 frames at 320x240, single-threaded, timed by ``time.process_time`` (best of
``--repeats``). Writes each case's CPU seconds and its flow (points, offsets, track ids) to OUT.npz,
so that two code versions can be compared for speed and for identical output: run it once per
version (``PYTHONPATH=<version>/src``), then ``--compare`` prints per-case frames/s/core before ->
after and whether the flows are equal.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

EMBODIMENTS = ("panda", "kuka_wsg50")
TASKS = ("pick", "push")
SEEDS = (1, 2)
NOISES = ("none", "default")
PRESETS = ("oracle_masks", "oracle_pose", "geometric")


def measure(out: str, repeats: int) -> None:
    from contactflow.extract.robot import RobotBackends, RobotExtractionConfig, extract_robot_episode
    from contactflow.extract.robot.config import EpisodeSkipped
    from contactflow.extract.robot.kinematics import episode_kinematics
    from contactflow.sim import SimConfig, simulate_episode
    from contactflow.sim.config import VARIED_TASKS
    from contactflow.sim.noise import DEFAULT_NOISE, apply_sensor_noise

    cfg = RobotExtractionConfig()
    res: dict[str, np.ndarray] = {}
    for e in EMBODIMENTS:
        for task in TASKS:
            for seed in SEEDS:
                ep0 = simulate_episode(SimConfig(embodiment=e, num_frames=41, failure_rate=0.0, distractors=(0, 0),
                                                 variation=dataclasses.replace(VARIED_TASKS, force_task=task)),
                                       seed=seed)
                for noise in NOISES:
                    ep = ep0 if noise == "none" else apply_sensor_noise(ep0, DEFAULT_NOISE, seed=seed)
                    episode_kinematics(ep.robot, cfg.mesh_source, cfg.decimate_cell)
                    for preset in PRESETS:
                        key = f"{e}/{task}/{seed}/{noise}/{preset}"
                        best, flow, skip = np.inf, None, ""
                        for _ in range(max(1, repeats)):
                            t0 = time.process_time()
                            try:
                                flow = extract_robot_episode(ep, cfg, RobotBackends.preset(preset, ep)).flow
                            except EpisodeSkipped as exc:
                                skip = exc.code
                            best = min(best, time.process_time() - t0)
                        res[key + "/cpu"] = np.array(best)
                        res[key + "/frames"] = np.array(ep.num_frames)
                        if flow is not None:
                            res[key + "/points"] = flow.points
                            res[key + "/offsets"] = flow.offsets
                            res[key + "/tracks"] = flow.track_ids if flow.track_ids is not None else np.zeros(0)
                        else:
                            res[key + "/skip"] = np.array(skip)
                        print(f"{key:45s} {ep.num_frames / best:7.1f} frames/s/core {skip}", flush=True)
    np.savez(out, **res)


def compare(before: str, after: str) -> None:
    a, b = np.load(before), np.load(after)
    keys = sorted({k.rsplit("/", 1)[0] for k in a.files})
    slowest: dict = {}
    for k in keys:
        fa, fb = a[k + "/frames"] / a[k + "/cpu"], b[k + "/frames"] / b[k + "/cpu"]
        if k + "/points" in a.files and k + "/points" in b.files:
            same = a[k + "/points"].shape == b[k + "/points"].shape and np.array_equal(a[k + "/points"],
                                                                                       b[k + "/points"])
            eq = "equal" if same else "differs"
        else:
            eq = "skipped" if (k + "/skip" in a.files and k + "/skip" in b.files) else "skip differs"
        print(f"{k:45s} {fa:7.1f} -> {fb:7.1f} frames/s/core  x{fb / fa:4.2f}  flow {eq}")
        e, _, _, _, preset = k.split("/")
        lo = slowest.setdefault((e, preset), [np.inf, np.inf])
        lo[0], lo[1] = min(lo[0], fa), min(lo[1], fb)
    for (e, preset), (x, y) in sorted(slowest.items()):
        print(f"slowest {e:11s} {preset:13s} {x:6.1f} -> {y:6.1f} frames/s/core")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="npz to write (or, with --compare, the after run)")
    parser.add_argument("--compare", metavar="BEFORE", help="compare the before run's npz with OUT")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    if args.compare:
        compare(args.compare, args.out)
    else:
        measure(args.out, args.repeats)


if __name__ == "__main__":
    main()
