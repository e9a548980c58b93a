"""`contactflow verify`: propose-imagine-verify-act on simulated scenes, with the judge scored
against what really happens when every candidate is executed."""

from __future__ import annotations

import json
from dataclasses import replace

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.core.atomic import atomic_write_json
from contactflow.demo.config import HELDOUT_SEED_BASE
from contactflow.demo.scenes import demo_sim_config
from contactflow.model.predictor import load_world_model
from contactflow.verify.sim import measure_verifier


def register(subparsers) -> None:
    p = subparsers.add_parser("verify", help=VERBS["verify"], description=__doc__)
    p.add_argument("--model", default="demo_contactflow",
                   help="world model: a committed demo model name (default demo_contactflow), a checkpoint folder, a "
                        "Hugging Face id in the local cache, or 'simulator' (the simulator as a perfect world model: "
                        "the upper bound)")
    p.add_argument("--scenes", type=int, default=3, help="simulated scenes (default 3)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed offset")
    p.add_argument("--embodiment", default="panda")
    p.add_argument("--steps", type=int, default=20, help="world-model sampling steps")
    p.add_argument("--out", default=None, help="write the result as JSON here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    C.int_in("--scenes", args.scenes, 1, 10_000)
    C.int_in("--steps", args.steps, 1, 10_000)
    C.seed("--seed", args.seed)
    model = args.model
    if model != "simulator":
        model = load_world_model(model)
    config = replace(demo_sim_config(), embodiment=args.embodiment)
    seeds = [HELDOUT_SEED_BASE + 500_000 + args.seed + i for i in range(args.scenes)]
    result = measure_verifier(model, config, seeds, steps=args.steps, progress=not args.no_progress)
    if args.out:
        atomic_write_json(args.out, result)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    c = result["confusion"]
    n = c["tp"] + c["fp"] + c["tn"] + c["fn"]
    print(f"scenes {len(result['scenes'])}, candidates {n}, judge {result['judge']}")
    print(f"judge vs reality: precision {c['precision']}, recall {c['recall']}, accuracy {c['accuracy']:.2f}; "
          f"success rate without verification {c['base_success_rate']:.2f}")
    print(f"acted in {result['acted_fraction']:.0%} of scenes; success when acting: {result['executed_success_rate']}")
    return 0
