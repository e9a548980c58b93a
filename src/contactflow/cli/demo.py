"""`contactflow demo`: the main job end to end on the built-in simulator."""

from __future__ import annotations

import json

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.demo import DemoConfig, run_demo
from contactflow.model.configuration_contactflow import DECODE_MODES


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help=VERBS["demo"],
                              description=__doc__)
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--quick", action="store_true", help="the small version (a couple of minutes)")
    p.add_argument("--seed", type=int, default=0, help="held-out scene seed (default 0)")
    p.add_argument("--episodes", type=int, default=None, help="held-out episodes per embodiment")
    p.add_argument("--steps", type=int, default=None, help="world-model sampling steps")
    p.add_argument("--decode", action="append", default=None,
                   choices=DECODE_MODES,
                   help="decoding(s) scored, repeatable (default: direct and first_frame_composite)")
    p.add_argument("--json", action="store_true", help="print report.json to stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args) -> int:
    C.seed("--seed", args.seed)
    C.int_in("--episodes", args.episodes, 1, 100_000, allow_none=True)
    C.int_in("--steps", args.steps, 1, 10_000, allow_none=True)

    config = DemoConfig(out=args.out, quick=args.quick, seed=args.seed, episodes_per_embodiment=args.episodes,
                        imagine_steps=args.steps, progress=not args.no_progress,
                        **({"decodes": tuple(args.decode)} if args.decode else {}))
    report = run_demo(config)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print("\n== contactflow demo ==")
    for emb, s in report["extraction"].items():
        print(f"extraction {emb:>12}: F1@1cm {s.get('f1_at_1cm', float('nan')):.3f}  "
              f"onset err {s.get('onset_frame_error_abs_mean')} frames  status {s.get('status')}")
    for emb, r in report["rollouts"].items():
        for name, m in r["per_model"].items():
            print(f"rollouts   {emb:>12}: {name:<28} PSNR {m['psnr_masked']:.2f} dB  SSIM {m['ssim_masked']:.3f}  "
                  f"object found {_num(m['object_found'], 2)}  centroid err {_num(m['centroid_error_px'], 1)} px  "
                  f"IoU {_num(m['object_iou'], 2)}")
    print(f"time {report['timings']['total_s']:.0f} s")
    print(f"report: {report['report_html']}")
    return 0


def _num(value, digits: int) -> str:
    """A score, or "n/a" where there is none (an object never found has no centroid error)."""
    return "n/a" if value is None else f"{value:.{digits}f}"
