"""`contactflow simulate`: scripted pick-and-place episodes from the built-in pybullet tabletop,
written as a LeRobot v3.0 dataset with our sidecars (calibration, depth, segmentation,
ground-truth contact)."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time

from tqdm import tqdm

from contactflow.cli.verbs import VERBS
from contactflow.core.errors import ValidationError
from contactflow.data.lerobot import LeRobotWriter
from contactflow.sim.batch import simulate_many, summarize
from contactflow.sim.config import FAILURE_MODES, SimConfig

MAX_EPISODES = 1_000_000
MAX_WORKERS = 256


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help=VERBS["simulate"],
        description="Simulate scripted pick-and-place episodes in pybullet and write them as a LeRobot "
                    "v3.0 dataset. Deterministic for a given --seed (episode i uses a seed derived from "
                    "--seed and i, whatever --workers is).")
    p.add_argument("--out", required=True, help="dataset folder to create")
    p.add_argument("--episodes", type=int, required=True, help="number of episodes (>= 1)")
    p.add_argument("--embodiment", default="panda",
                   help="registered embodiment: panda, kuka_wsg50, sim_hand (the simulated hand), ...")
    p.add_argument("--objects", nargs="+", default=None, metavar="NAME",
                   help="target objects or patterns (cube_small duck lego mug sphere_small jenga toys/* "
                        "random_urdfs/* ...); default: the in-distribution catalog")
    p.add_argument("--failure-rate", type=float, default=0.25, help="fraction of scripted failures")
    p.add_argument("--failure-modes", nargs="+", default=list(FAILURE_MODES), choices=FAILURE_MODES,
                   help="failure modes to draw from")
    p.add_argument("--width", type=int, default=320, help="image width in pixels")
    p.add_argument("--height", type=int, default=240, help="image height in pixels")
    p.add_argument("--fps", type=float, default=8.0, help="recorded frames per second")
    p.add_argument("--frames", type=int, default=None, help="exact frames per episode (phases rescaled; 2 to 10,000)")
    p.add_argument("--distractors", type=int, nargs=2, default=(0, 2), metavar=("MIN", "MAX"),
                   help="number of distractor objects, drawn uniformly")
    p.add_argument("--cameras", type=int, default=1, help="static exterior cameras per episode")
    p.add_argument("--wrist-camera", action="store_true", help="also record a wrist camera")
    p.add_argument("--stereo-baseline", type=float, default=0.0, metavar="M",
                   help="also render a rectified right view ('<camera>_right', RGB only) of every exterior camera "
                        "this far (m) along its x axis, for extract --depth sgbm (default 0: none; ZED 2: 0.12)")
    p.add_argument("--varied", action="store_true",
                   help="the extraction benchmark's episodes (sim.config.VARIED_TASKS): pick, push and near-miss "
                        "tasks, jittered timing, tilted approaches, varied release heights, coupled fingers")
    p.add_argument("--task", default=None, choices=("pick", "push", "near_miss"),
                   help="with --varied: only this task type")
    p.add_argument("--object-scale", type=float, nargs=2, default=None, metavar=("MIN", "MAX"),
                   help="random object scale range (on top of the fit to the gripper; default 0.9 1.1)")
    p.add_argument("--seed", type=int, default=0, help="base seed")
    p.add_argument("--workers", type=int, default=1, help="worker processes")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --out")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def build_config(args: argparse.Namespace):
    kw = dict(embodiment=args.embodiment, failure_rate=args.failure_rate, failure_modes=tuple(args.failure_modes),
              width=args.width, height=args.height, fps=args.fps, num_frames=args.frames,
              distractors=tuple(args.distractors), num_exterior_cameras=args.cameras, wrist_camera=args.wrist_camera,
              stereo_baseline_m=float(getattr(args, "stereo_baseline", 0.0) or 0.0))
    if args.objects:
        kw["objects"] = tuple(args.objects)
    if getattr(args, "varied", False) or getattr(args, "task", None):
        from dataclasses import replace

        from contactflow.sim.config import VARIED_TASKS

        kw["variation"] = replace(VARIED_TASKS, force_task=args.task)
    if getattr(args, "object_scale", None):
        from dataclasses import replace

        from contactflow.sim.config import WorkspaceRanges

        kw["workspace"] = replace(WorkspaceRanges(), object_scale=tuple(args.object_scale))
    return SimConfig(**kw)


def run(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise ValidationError("--episodes", "a positive number of episodes", repr(args.episodes))
    if args.episodes > MAX_EPISODES:
        raise ValidationError("--episodes", f"at most {MAX_EPISODES:,} episodes per run", repr(args.episodes))
    if not 1 <= args.workers <= MAX_WORKERS:
        raise ValidationError("--workers", f"1 to {MAX_WORKERS} worker processes", repr(args.workers))
    if not 0 <= args.seed < 2**63:
        raise ValidationError("--seed", "an integer in [0, 2**63)", repr(args.seed))
    config = build_config(args)
    start = time.perf_counter()
    meta, frames = [], 0
    # the writer is opened first, so an unwritable --out fails before any simulation
    with contextlib.ExitStack() as stack:
        writer = stack.enter_context(LeRobotWriter(args.out, fps=config.fps, robot_type=config.embodiment,
                                                   overwrite=args.overwrite))
        bar = tqdm(total=args.episodes, desc="simulate", unit="ep", file=sys.stderr, disable=None)
        # closing: an interruption stops the worker pool at once (no orphans, nothing left running)
        episodes = stack.enter_context(contextlib.closing(simulate_many(config, args.episodes, args.seed,
                                                                        args.workers)))
        for ep in episodes:
            writer.add_episode(ep)
            meta.append({"success": ep.success, "failure_mode": ep.metadata["failure_mode"]})
            frames += ep.num_frames
            bar.update(1)
            bar.set_postfix(success=f"{sum(m['success'] for m in meta)}/{len(meta)}")
        bar.close()
    summary = summarize(meta, frames, time.perf_counter() - start)
    summary.update(out=str(args.out), embodiment=config.embodiment, seed=args.seed, workers=args.workers)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        by_mode = ", ".join(f"{k}: {v}" for k, v in summary["failures_by_mode"].items()) or "none"
        print(f"simulated {summary['episodes']} episodes ({summary['frames']} frames) in {summary['seconds']:.1f} s "
              f"-> {args.out}\n  successes: {summary['successes']}, failures: {summary['failures']} ({by_mode})")
    return 0
