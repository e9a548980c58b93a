"""`contactflow extract`: robot contact-flow extraction over a dataset (parallel, resumable)."""

from __future__ import annotations

import argparse
import json

from contactflow.cli.verbs import VERBS
from contactflow.extract.robot import RobotExtractionConfig
from contactflow.extract.runner import ExtractJob, run_extraction


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "extract", help=VERBS["extract"],
        description="Run the robot contact-flow pipeline (paper Sec. 3.3.2) on every episode of a LeRobot "
                    "dataset with our sidecars. Resumable: rerun with --resume after an interruption.")
    p.add_argument("--dataset", required=True, help="LeRobot dataset folder")
    p.add_argument("--out", required=True, help="output folder (flows/, masks/, qc/, manifest.jsonl)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--ray-address", default=None,
                   help="run as Ray tasks on this cluster ('auto', 'ray://host:port', or 'local')")
    p.add_argument("--resume", action="store_true", help="continue a previous run into --out")
    p.add_argument("--score", action="store_true",
                   help="score against the dataset's ground-truth contact patch (per embodiment)")
    p.add_argument("--backends", default="oracle_masks", choices=("oracle_masks", "oracle_pose", "geometric"),
                   help="built-in backend set: oracle_masks (the dataset's segmentation + depth: the stand-in for "
                        "SAM3 + stereo), oracle_pose (also the object's ground-truth pose and mesh: an upper bound), "
                        "geometric (no ground truth)")
    p.add_argument("--nouns", default="auto", choices=("auto", "spacy", "builtin"), help="noun extractor")
    p.add_argument("--camera", default=None, help="camera name (default: the first static camera)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    job = ExtractJob(args.dataset, args.out, args.backends, RobotExtractionConfig(camera=args.camera),
                     args.score, args.nouns)
    summary = run_extraction(job, workers=args.workers, ray_address=args.ray_address, resume=args.resume,
                             progress=not args.no_progress).to_dict()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        st = summary["status"]
        print(f"extract: {summary['episodes']} episodes, {st.get('done', 0)} done, {st.get('skipped', 0)} skipped, "
              f"{st.get('rejected', 0)} rejected, {st.get('failed', 0)} failed "
              f"({summary['processed_now']} processed now, {summary['wall_seconds']:.1f} s) -> {args.out}")
        for k, v in summary["not_done"].items():
            print(f"  {k}: {v}")
        for emb, s in summary.get("score", {}).items():
            print(f"  score[{emb}]: F1@1cm {s.get('f1_at_1cm', 0):.3f}  F1@5mm {s.get('f1_at_5mm', 0):.3f}  "
                  f"onset |err| {s.get('onset_frame_error_abs_mean')}  release |err| "
                  f"{s.get('release_frame_error_abs_mean')}  disp err {s.get('displacement_error_mm')} mm "
                  f"({s['episodes']} episodes)")
    return 0 if summary["status"].get("failed", 0) == 0 else 1
