"""`contactflow extract`: robot contact-flow extraction over a dataset (parallel, resumable)."""

from __future__ import annotations

import argparse
import json
import sys

from contactflow.cli.dataset_args import add_dataset_arguments, options_from_args
from contactflow.cli.verbs import VERBS
from contactflow.core.errors import ValidationError
from contactflow.extract.robot import RobotExtractionConfig
from contactflow.extract.runner import ExtractJob, run_extraction


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "extract", help=VERBS["extract"],
        description="Run the robot contact-flow pipeline (paper Sec. 3.3.2) on every episode of a dataset "
                    "(LeRobot with our sidecars, DROID, LIBERO: docs/readers.md). Resumable: rerun with --resume "
                    "after an interruption.")
    p.add_argument("--dataset", required=True,
                   help="dataset: LeRobot folder, DROID raw folder, LIBERO .hdf5 (docs/readers.md)")
    p.add_argument("--out", required=True, help="output folder (flows/, masks/, qc/, manifest.jsonl)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--ray-address", default=None,
                   help="run as Ray tasks on this cluster ('auto', 'ray://host:port', or 'local')")
    p.add_argument("--resume", action="store_true", help="continue a previous run into --out")
    p.add_argument("--score", action="store_true",
                   help="score against the dataset's ground-truth contact patch (per embodiment)")
    p.add_argument("--backends", default="oracle", choices=("oracle", "geometric"),
                   help="built-in backends: the dataset's own masks/boxes, or classical geometry")
    p.add_argument("--nouns", default="auto", choices=("auto", "spacy", "builtin"), help="noun extractor")
    p.add_argument("--camera", default=None, help="camera name (default: the first static camera)")
    p.add_argument("--allow-skips", action="store_true",
                   help="exit 0 even when episodes were skipped (unreadable input, no calibration ...); without it "
                        "the run still finishes, lists every skipped episode with its reason and exits 3")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--depth", default="dataset", choices=("dataset", "sgbm", "foundationstereo"),
                   help="depth source: the dataset's own, or estimated from its stereo recordings (DROID raw)")
    p.add_argument("--depth-weights", default=None, help="FoundationStereo checkpoint (.pth, cfg.yaml beside it)")
    add_dataset_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.workers <= 256:
        raise ValidationError("--workers", "1 to 256 worker processes", repr(args.workers))

    job = ExtractJob(args.dataset, args.out, args.backends, RobotExtractionConfig(camera=args.camera),
                     args.score, args.nouns, options_from_args(args), args.depth, args.depth_weights)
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
        for item in summary["redone"][:50]:
            print(f"  redone {item['id']}: {item['why']}")
        for item in summary["items"][:50]:
            print(f"  {item['status']} {item['id']}: {item['reason']}: {item['detail']}")
        if len(summary["items"]) > 50:
            print(f"  ... {len(summary['items']) - 50} more in {args.out}/manifest.jsonl")
        for emb, s in summary.get("score", {}).items():
            print(f"  score[{emb}]: F1@1cm {s.get('f1_at_1cm', 0):.3f}  F1@5mm {s.get('f1_at_5mm', 0):.3f}  "
                  f"onset |err| {s.get('onset_frame_error_abs_mean')}  release |err| "
                  f"{s.get('release_frame_error_abs_mean')}  disp err {s.get('displacement_error_mm')} mm "
                  f"({s['episodes']} episodes)")
    if summary["status"].get("failed", 0):
        return 1
    skipped = summary["status"].get("skipped", 0)
    if skipped and not args.allow_skips:
        print(f"contactflow extract: {skipped} episode(s) skipped (listed above, reasons in "
              f"{args.out}/manifest.jsonl); exit 3 (pass --allow-skips to accept a partial dataset)", file=sys.stderr)
        return 3
    return 0
