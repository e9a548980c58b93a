"""`contactflow study anticipate|invariance`: the extraction studies of docs/extract.md on simulator
datasets (anticipated contact flow against the ground truth; the same motion by two embodiments)."""

from __future__ import annotations

import json

from contactflow.cli.verbs import VERBS
from contactflow.extract.anticipate import score_dataset
from contactflow.extract.invariance import invariance


def register(subparsers) -> None:
    p = subparsers.add_parser("study", help=VERBS["study"],
                              description=__doc__)
    sub = p.add_subparsers(dest="study", metavar="STUDY", required=True)
    a = sub.add_parser("anticipate", help="score the contact flow anticipated from the planned trajectory")
    a.add_argument("--dataset", required=True, help="simulator LeRobot dataset (with ground truth)")
    a.set_defaults(func=run_anticipate)
    v = sub.add_parser("invariance", help="object-frame distance of two embodiments' flows of the same motion")
    v.add_argument("--dataset-a", required=True)
    v.add_argument("--out-a", required=True, help="extraction output of dataset A")
    v.add_argument("--dataset-b", required=True)
    v.add_argument("--out-b", required=True, help="extraction output of dataset B")
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=run_invariance)


def run_anticipate(args) -> int:
    print(json.dumps(score_dataset(args.dataset), indent=2))
    return 0


def run_invariance(args) -> int:
    res = {"extracted": invariance(args.dataset_a, args.out_a, args.dataset_b, args.out_b),
           "ground_truth": invariance(args.dataset_a, args.out_a, args.dataset_b, args.out_b, "ground_truth")}
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    for k, r in res.items():
        print(f"{k}: {r['pairs_compared']} pairs, per-frame symmetric Chamfer (object frame) "
              f"{r['per_frame_chamfer_mm_mean']} mm, patch Chamfer {r['patch_chamfer_mm_mean']} mm")
    return 0
