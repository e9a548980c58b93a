"""`contactflow benchmark`: world-model checkpoints + a held-out dataset -> the paper-style table."""

from __future__ import annotations

import json

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.core.errors import ValidationError
from contactflow.evaluation.paper_table import run_benchmark
from contactflow.metrics.evaluate import parse_metrics
from contactflow.model.model_names import resolve_model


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
    p.add_argument("--start", type=int, default=None,
                   help="first frame of the scored window in each episode (default: 0, or any start with --clips)")
    p.add_argument("--frames", type=int, default=17, help="window length in model frames, 4k+1 (paper: 49)")
    p.add_argument("--frame-stride", type=int, default=1,
                   help="every n-th source frame is one model frame (paper: ~8 FPS, e.g. 2 for 15 FPS DROID)")
    p.add_argument("--clips", type=int, default=None,
                   help="score this many windows, drawn with --seed (paper: 25); the selection is in results.json")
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
        resolved = resolve_model(path)
        if resolved.path is None:
            raise ValidationError("--model", "a trained checkpoint (not a random-weights preset)", repr(path))
        models[name] = str(resolved.path)
    start = args.start if args.start is not None else (None if args.clips else 0)
    result = run_benchmark(models, args.dataset, args.out, steps=args.steps, seed=args.seed,
                           metrics=parse_metrics(args.metrics), start=start, num_frames=args.frames,
                           frame_stride=args.frame_stride, clips=args.clips, flow_dir=args.flows,
                           weights_root=args.weights, progress=not args.no_progress)
    if args.json:
        print(json.dumps(result["table"], indent=2))
    else:
        print(result["markdown"])
        print(f"report: {result['report_html']}")
    return 0
