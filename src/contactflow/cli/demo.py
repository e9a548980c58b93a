"""`contactflow demo`: the main job end to end on the built-in simulator."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.demo import DemoConfig, run_demo
from contactflow.demo.config import HELDOUT_SEED_BASE
from contactflow.demo.scenes import demo_sim_config
from contactflow.model.configuration_contactflow import DECODE_MODES
from contactflow.model.predictor import load_world_model
from contactflow.verify.judges import ColorTrackJudge
from contactflow.verify.report import verify_section_html
from contactflow.verify.sim import measure_verifier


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
    p.add_argument("--verify-scenes", type=int, default=None,
                   help="held-out scenes per embodiment for the report's propose-imagine-verify-act section "
                        "(default 1 quick, 2 full; 0: no verify section)")
    p.add_argument("--verify-candidates", type=int, default=4, help="candidates per verify scene (default 4)")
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
    C.int_in("--verify-candidates", args.verify_candidates, 1, 16)
    scenes = args.verify_scenes if args.verify_scenes is not None else (1 if args.quick else 2)
    C.int_in("--verify-scenes", scenes, 0, 100)
    report = run_demo(config, extra_sections=_verify_section(config, scenes, args.verify_candidates)
                      if scenes else None)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print("\n== contactflow demo ==")
    for emb, s in report["extraction"].items():
        onset = s.get("onset_frame_error_abs_mean")
        onset = "-" if onset is None else f"{onset:.2f}"
        print(f"extraction {emb:>12}: F1@1cm {s.get('f1_at_1cm', float('nan')):.3f}  "
              f"onset err {onset} frames  status {s.get('status')}")
    for emb, r in report["rollouts"].items():
        for name, m in r["per_model"].items():
            print(f"rollouts   {emb:>12}: {name:<28} PSNR {m['psnr_masked']:.2f} dB  SSIM {m['ssim_masked']:.3f}  "
                  f"object found {_num(m['object_found'], 2)}  centroid err {_num(m['centroid_error_px'], 1)} px  "
                  f"IoU {_num(m['object_iou'], 2)}")
    for emb, v in (report.get("verify") or {}).items():
        m = (v.get("summary") or {}).get("model") or {}
        prec, rec = (m.get("precision") or {}).get("value"), (m.get("recall") or {}).get("value")
        base = ((v.get("summary") or {}).get("base_success_rate") or {}).get("value")
        print(f"verify     {emb:>12}: {len(v['seeds'])} scene(s) x {v['candidates']} candidates: judge precision "
              f"{_num(prec, 2)} recall {_num(rec, 2)} (base rate {_num(base, 2)}; filmstrips in the report)")
    print(f"time {report['timings']['total_s']:.0f} s")
    print(f"report: {report['report_html']}")
    return 0


def _num(value, digits: int) -> str:
    """A score, or "n/a" where there is none (an object never found has no centroid error)."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def _verify_section(config: DemoConfig, scenes: int, candidates: int):
    """The report's verify section: the committed contact-flow model in the loop on ``scenes``
    held-out scenes per embodiment (``contactflow verify``'s measurement, object-tracker judge),
    every candidate also executed in the simulator; per candidate a filmstrip, the verdict and the
    real outcome."""

    def section(out: Path) -> tuple[list[str], dict]:
        model = load_world_model("demo_contactflow")
        judge = ColorTrackJudge(tracker="object_track")
        seeds = [HELDOUT_SEED_BASE + 500_000 + config.seed + i for i in range(scenes)]
        results = {}
        for emb in config.embodiments:
            results[emb] = measure_verifier(model, replace(demo_sim_config(), embodiment=emb), seeds, judge=judge,
                                            steps=config.imagine_steps, num_candidates=candidates,
                                            save_dir=out / "verify" / emb, progress=config.progress)
        html = verify_section_html({"embodiments": results, "model": "demo_contactflow"},
                                   out / "report" / "assets", max_scenes=scenes)
        summary = {emb: {"seeds": seeds, "candidates": candidates, "summary": r.get("summary")}
                   for emb, r in results.items()}
        return [html], {"verify": summary}

    return section
