"""`contactflow benchmark`: world-model checkpoints + a held-out dataset -> the paper-style table."""

from __future__ import annotations

import json
from pathlib import Path

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.core.errors import ValidationError
from contactflow.demo.run import MODELS_DIR
from contactflow.evaluation.paper_table import run_benchmark
from contactflow.metrics.evaluate import parse_metrics


def register(subparsers) -> None:
    p = subparsers.add_parser("benchmark", help=VERBS["benchmark"],
                              description=__doc__)
    p.add_argument("--model", action="append", required=True, metavar="NAME=CHECKPOINT",
                   help="a model to evaluate (repeatable); CHECKPOINT may be a committed demo model name")
    p.add_argument("--dataset", required=True, help="LeRobot dataset of held-out episodes")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--flows", default=None, help="extraction output folder (default: the dataset's ground truth)")
    p.add_argument("--metrics", default=None, help="comma list (default: psnr, ssim + those with weights)")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--start", type=int, default=0, help="first frame of the scored window")
    p.add_argument("--frames", type=int, default=17, help="window length, 4k+1")
    p.add_argument("--weights", default=None, help="weights cache (default $CONTACTFLOW_WEIGHTS)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    C.int_in("--steps", args.steps, 1, 10_000)
    C.seed("--seed", args.seed)
    C.int_in("--start", args.start, 0)
    C.clip_frames("--frames", args.frames, allow_none=False)
    models = {}
    for spec in args.model:
        if "=" not in spec:
            raise ValidationError("--model", "NAME=CHECKPOINT", repr(spec))
        name, path = spec.split("=", 1)
        if not name.strip() or not path.strip():
            raise ValidationError("--model", "NAME=CHECKPOINT with a non-empty name and checkpoint", repr(spec))
        if name in models:
            raise ValidationError("--model", "distinct model names (each is a row of the table)",
                                  f"{name!r} given twice")
        models[name] = path if Path(path).is_dir() else str(MODELS_DIR / path)
    result = run_benchmark(models, args.dataset, args.out, steps=args.steps, seed=args.seed,
                           metrics=parse_metrics(args.metrics), start=args.start, num_frames=args.frames,
                           flow_dir=args.flows, weights_root=args.weights, progress=not args.no_progress)
    if args.json:
        print(json.dumps(result["table"], indent=2))
    else:
        print(result["markdown"])
        print(f"report: {result['report_html']}")
    return 0
