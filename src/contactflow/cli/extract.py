"""`contactflow extract`: contact-flow extraction over a dataset (parallel, resumable): the robot
pipeline, or the human one for TACO / OakInk2 (hand masks as the agent masks)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import fields

from contactflow.cli.dataset_args import add_dataset_arguments, options_from_args
from contactflow.cli.verbs import VERBS
from contactflow.core.errors import ValidationError
from contactflow.extract.human.pipeline import HumanExtractionConfig
from contactflow.extract.robot import RobotExtractionConfig
from contactflow.extract.runner import ExtractJob, resolve_pipeline, run_extraction
from contactflow.sim.noise import DEFAULT_NOISE, SensorNoise


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "extract", help=VERBS["extract"],
        description="Run the robot contact-flow pipeline (paper Sec. 3.3.2) on every episode of a dataset "
                    "(LeRobot with our sidecars, DROID, LIBERO: docs/readers.md), or the human pipeline "
                    "(Sec. 3.3.1: the dataset's MANO hands and object meshes; TACO, OakInk2: docs/human.md) on "
                    "every camera view. Resumable: rerun with --resume after an interruption.")
    p.add_argument("--dataset", required=True,
                   help="dataset: LeRobot folder, DROID raw folder, LIBERO .hdf5, TACO or OakInk2 root "
                        "(docs/readers.md, docs/human.md)")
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
    p.add_argument("--noise", default="none",
                   help="sensor noise applied after loading (ground truth unchanged): 'none', 'default' "
                        "(sim.noise.DEFAULT_NOISE), or key=value,... of sim.noise.SensorNoise fields")
    p.add_argument("--limit", type=int, default=None, help="only the first N episodes of the dataset")
    p.add_argument("--no-baselines", action="store_true",
                   help="with --score: do not also score the kinematics-only baseline and the oracle_pose bound")
    p.add_argument("--nouns", default="auto", choices=("auto", "spacy", "builtin"), help="noun extractor")
    p.add_argument("--camera", default=None, help="camera name (default: the first static camera)")
    p.add_argument("--allow-skips", action="store_true",
                   help="exit 0 even when episodes were skipped (unreadable input, no calibration ...); without it "
                        "the run still finishes, lists every skipped episode with its reason and exits 3")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--depth", default="dataset", choices=("dataset", "sgbm", "foundationstereo"),
                   help="depth source: the dataset's own, or estimated from its stereo recordings (DROID raw, "
                        "contactflow simulate --stereo-baseline)")
    p.add_argument("--depth-weights", default=None, help="FoundationStereo checkpoint (.pth, cfg.yaml beside it)")
    p.add_argument("--max-invalid-depth", type=float, default=None, metavar="F",
                   help="skip an episode as invalid_depth when more than this fraction of its reference frame's "
                        "depth is unknown (default 0.5; stereo leaves textureless surfaces and the leftmost "
                        "max-disparity columns unknown)")
    p.add_argument("--no-mask-cleaning", action="store_true",
                   help="use the object masks' points as they are (default: drop pixels on the support or behind "
                        "a depth edge, smooth the depth within the object, refit the object's box; docs/extract.md)")
    h = p.add_argument_group("human demonstrations (docs/human.md)")
    h.add_argument("--pipeline", default="auto", choices=("auto", "robot", "human"),
                   help="auto: human for TACO / OakInk2 datasets, robot otherwise")
    h.add_argument("--mano-dir", default=None,
                   help="folder of MANO_RIGHT.pkl / MANO_LEFT.pkl (default $CONTACTFLOW_MANO_DIR)")
    h.add_argument("--mesh-samples", type=int, default=4000, help="surface samples per object mesh (default 4000)")
    add_dataset_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.workers <= 256:
        raise ValidationError("--workers", "1 to 256 worker processes", repr(args.workers))

    if args.max_invalid_depth is not None and not 0.0 <= args.max_invalid_depth <= 1.0:
        raise ValidationError("--max-invalid-depth", "a fraction in [0, 1]", repr(args.max_invalid_depth))
    robot_kw = {"camera": args.camera}
    if args.max_invalid_depth is not None:
        robot_kw["max_invalid_depth"] = args.max_invalid_depth
    if args.no_mask_cleaning:
        robot_kw.update(mask_cleaning=None, refit_object_box=False)
    robot_cfg = RobotExtractionConfig(**robot_kw)
    job = ExtractJob(args.dataset, args.out, args.backends, robot_cfg,
                     args.score, args.nouns, options_from_args(args), args.depth, args.depth_weights,
                     baselines=not args.no_baselines, noise=parse_noise(args.noise), limit=args.limit,
                     pipeline=args.pipeline)
    if resolve_pipeline(job) == "human":
        if args.camera is not None:
            raise ValidationError("--camera", "no camera with the human pipeline (every camera view of a TACO / "
                                  "OakInk2 sequence is its own episode)", repr(args.camera))
        job = dataclasses.replace(job, config=None, pipeline="human", human=HumanExtractionConfig(
            mano_dir=args.mano_dir, mesh_samples=args.mesh_samples))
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
        for note, ids in summary.get("notes", {}).items():
            print(f"  note ({len(ids)} episode(s), e.g. {ids[0]}): {note}")
        if "score" in summary:
            print(score_table(summary, args.backends))
    if summary["status"].get("failed", 0):
        return 1
    skipped = summary["status"].get("skipped", 0)
    if skipped and not args.allow_skips:
        print(f"contactflow extract: {skipped} episode(s) skipped (listed above, reasons in "
              f"{args.out}/manifest.jsonl); exit 3 (pass --allow-skips to accept a partial dataset)", file=sys.stderr)
        return 3
    return 0


def parse_noise(text: str):
    """``none`` -> None, ``default`` -> DEFAULT_NOISE, ``key=value,...`` -> SensorNoise(...)."""
    if text in ("", "none"):
        return None
    if text == "default":
        return DEFAULT_NOISE
    kinds = {f.name: f.type for f in fields(SensorNoise)}
    kw = {}
    for part in text.split(","):
        key, _, val = part.partition("=")
        if key not in kinds or not val:
            raise ValidationError("--noise", f"'none', 'default' or key=value pairs of {sorted(kinds)}", repr(part))
        kw[key] = int(val) if kinds[key] in ("int", int) else float(val)
    return SensorNoise(**kw)


def _fmt(v, digits=3):
    return "-" if v is None else f"{v:.{digits}f}"


def _ci(s, key):
    ci = (s.get("ci95") or {}).get(key)
    return "" if not ci else f" [{ci[0]:.2f},{ci[1]:.2f}]"


def score_table(summary: dict, backends: str) -> str:
    """The extraction table: pipeline, kinematics-only baseline and oracle_pose bound per group."""
    rows = ["| group | method | episodes (missed) | F1@5mm [95% CI] | F1@1cm [95% CI] | Chamfer mm | "
            "frame P / R | onset / release abs err |", "|---|---|---|---|---|---|---|---|"]
    used = ", ".join(summary.get("score_backends") or [backends])  # sim_hand: oracle_hand_mesh
    methods = [(f"pipeline ({used})", summary["score"], summary.get("score_by_task", {}))]
    for m, v in summary.get("baselines", {}).items():
        methods.append((m, v["score"], v.get("score_by_task", {})))
    groups = [g for g in summary["score_by_task"]] + [g for g in summary["score"]]
    for g in groups:
        for name, by_emb, by_task in methods:
            s = by_task.get(g) or by_emb.get(g)
            if not s:
                continue
            rows.append(f"| {g} | {name} | {s['episodes']} ({s.get('episodes_missed', 0)}) | "
                        f"{_fmt(s.get('f1_at_5mm'))}{_ci(s, 'f1_at_5mm')} | {_fmt(s.get('f1_at_1cm'))}"
                        f"{_ci(s, 'f1_at_1cm')} | {_fmt(s.get('chamfer_mm'), 1)} | "
                        f"{_fmt(s.get('frame_precision'), 2)} / "
                        f"{_fmt(s.get('frame_recall'), 2)} | {_fmt(s.get('onset_frame_error_abs_mean'), 2)} / "
                        f"{_fmt(s.get('release_frame_error_abs_mean'), 2)} |")
    return "\n".join(rows)
