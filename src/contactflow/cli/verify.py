"""`contactflow verify`: propose-imagine-verify-act on simulated held-out scenes, with the judge
scored against what really happens when every candidate is executed, beside the baselines
(base rate, reject-all, random pick) and the simulator-as-world-model upper bound.

`--policy-eval` also (and only) prints the world model as a policy evaluator: success judged on
imagined rollouts vs real success for policies mixing the candidate strategies (Pearson and
Spearman correlation with scene-bootstrap CIs)."""

from __future__ import annotations

import json
import os
from dataclasses import replace

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.core.atomic import atomic_write_json
from contactflow.core.errors import ValidationError
from contactflow.demo.config import HELDOUT_SEED_BASE
from contactflow.demo.scenes import DEMO_FRAMING, FRAMINGS, demo_sim_config
from contactflow.model.configuration_contactflow import DECODE_MODES
from contactflow.model.predictor import load_world_model
from contactflow.verify.judges import ColorTrackJudge, GeminiJudge, OpenAICompatibleJudge
from contactflow.verify.report import markdown_tables
from contactflow.verify.sim import measure_verifier, rejudge_saved


def register(subparsers) -> None:
    p = subparsers.add_parser("verify", help=VERBS["verify"], description=__doc__)
    p.add_argument("--model", default=["demo_contactflow"], nargs="+",
                   help="world model: a committed demo model name (default demo_contactflow), a checkpoint folder, a "
                        "Hugging Face id in the local cache, or 'simulator' (only the simulator as a perfect world "
                        "model: the upper bound). Several models (NAME or LABEL=NAME) verify the same scenes, "
                        "candidates and executions (simulated once); a robot-silhouette model gets each plan's "
                        "silhouette by kinematic replay")
    p.add_argument("--scenes", type=int, default=3, help="held-out simulated scenes per embodiment (default 3)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed offset")
    p.add_argument("--embodiment", default="panda", nargs="+", help="one or more embodiments (panda kuka_wsg50)")
    p.add_argument("--framing", default=DEMO_FRAMING, choices=sorted(FRAMINGS),
                   help=f"camera and placement of the scenes (default {DEMO_FRAMING}: the committed demo models')")
    p.add_argument("--candidates", "-K", type=int, default=6,
                   help="K candidates per scene: the 4 strategies, then perturbed clean plans (default 6)")
    p.add_argument("--rounds", type=int, default=1, help="proposal rounds before giving up without acting")
    p.add_argument("--threshold", type=float, default=0.5, help="minimum judge confidence to accept (default 0.5)")
    p.add_argument("--steps", type=int, default=None, help=C.STEPS_HELP)
    p.add_argument("--decode", default="direct", choices=DECODE_MODES, help="how imagined latents become frames")
    p.add_argument("--guidance", type=float, default=1.0, help=C.GUIDANCE_HELP)
    p.add_argument("--judge", default="color", choices=("color", "openai", "gemini"),
                   help="color: the built-in object-tracking judge; openai: an OpenAI-compatible /chat/completions "
                        "VLM; gemini: Gemini's REST API")
    p.add_argument("--judge-model", default=None, help="VLM model name (openai/gemini judges)")
    p.add_argument("--judge-base-url", default=None,
                   help="VLM endpoint root, e.g. http://127.0.0.1:8000/v1 (no credentials in it)")
    p.add_argument("--judge-api-key-env", default=None,
                   help="environment variable holding the API key (default OPENAI_API_KEY / GEMINI_API_KEY)")
    p.add_argument("--judge-votes", type=int, default=1, help="VLM answers per video (majority decides)")
    p.add_argument("--no-simulator-bound", action="store_true", help="skip the simulator-as-world-model bound")
    p.add_argument("--no-oracle-anticipation", action="store_true",
                   help="skip the oracle-mesh anticipation F1 (upper bound of the recovered object's)")
    p.add_argument("--policy-eval", action="store_true",
                   help="print the world model as a policy evaluator (correlations across policies)")
    p.add_argument("--save", default=None, help="save per candidate the imagined video, judge masks, verdict here")
    p.add_argument("--time-limit", type=float, default=None, help="stop starting new scenes after this many seconds")
    p.add_argument("--checkpoint", default=None,
                   help="write the records so far here after every scene (one file per embodiment: NAME.EMB.json; with "
                        "several models NAME.EMB.MODEL.json)")
    p.add_argument("--rejudge", default=None, nargs="+",
                   help="re-judge saved runs (their --out or --checkpoint JSON, run with --save) with --judge instead "
                        "of simulating and imagining again")
    p.add_argument("--judge-tracker", default="auto", choices=("auto", "object_track", "color"),
                   help="how the color judge finds the object (auto: the validated object tracker when installed)")
    p.add_argument("--out", default=None, help="write the result as JSON here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--markdown", action="store_true", help="print the figures as markdown tables")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def make_judge(args):
    if args.judge == "color":
        return ColorTrackJudge(tracker=getattr(args, "judge_tracker", "auto"))
    if args.judge == "openai":
        return OpenAICompatibleJudge(args.judge_model or "gpt-4o",
                                     args.judge_base_url or os.environ.get("OPENAI_BASE_URL", "https://api.openai.com/v1"),
                                     api_key_env=args.judge_api_key_env or "OPENAI_API_KEY", votes=args.judge_votes)
    return GeminiJudge(args.judge_model or "gemini-2.5-pro",
                       args.judge_base_url or "https://generativelanguage.googleapis.com",
                       api_key_env=args.judge_api_key_env or "GEMINI_API_KEY", votes=args.judge_votes)


def _fmt(ci: dict | None) -> str:
    if not ci or ci.get("value") is None:
        return "undefined"
    lo, hi = ci["ci"]
    return f"{ci['value']:.2f} [{lo:.2f}, {hi:.2f}]" if lo is not None else f"{ci['value']:.2f}"


def run(args) -> int:
    C.int_in("--scenes", args.scenes, 1, 10_000)
    C.int_in("--steps", args.steps, 1, 10_000, allow_none=True)
    C.seed("--seed", args.seed)
    if args.rejudge:
        return _rejudge(args)
    specs = args.model if isinstance(args.model, list) else [args.model]
    labels = [sp.split("=", 1)[0] if "=" in sp else sp for sp in specs]
    if len(set(labels)) != len(labels):
        raise ValidationError("--model", "distinct model labels (use LABEL=NAME)", " ".join(specs))
    if len(specs) > 1 and "simulator" in specs:
        raise ValidationError("--model", "learned models (the simulator bound is measured with each anyway)",
                              " ".join(specs))
    model, model_name = None, labels[0]
    if specs != ["simulator"]:
        loaded = {lab: load_world_model(sp.split("=", 1)[1] if "=" in sp else sp) for lab, sp in zip(labels, specs)}
        model = loaded if len(specs) > 1 else loaded[labels[0]]
    judge = make_judge(args)
    embodiments = args.embodiment if isinstance(args.embodiment, list) else [args.embodiment]
    seeds = [HELDOUT_SEED_BASE + 500_000 + args.seed + i for i in range(args.scenes)]
    results = {}
    for emb in embodiments:
        config = replace(demo_sim_config(framing=args.framing), embodiment=emb)
        results[emb] = measure_verifier(
            model, config, seeds, judge=judge, steps=args.steps, num_candidates=args.candidates, rounds=args.rounds,
            threshold=args.threshold, decode=args.decode, guidance=args.guidance,
            simulator_bound=not args.no_simulator_bound or model is None,
            oracle_anticipation=not args.no_oracle_anticipation, save_dir=args.save, progress=not args.no_progress,
            time_limit_s=args.time_limit, checkpoint=None if not args.checkpoint else (
                f"{args.checkpoint}.{emb}" if isinstance(model, dict) else f"{args.checkpoint}.{emb}.json"))
        if isinstance(model, dict):
            for lab in labels:
                results[emb][lab]["model_name"] = lab
        else:
            results[emb]["model_name"] = model_name
    if isinstance(model, dict):  # one result per model, each in the single-model layout
        outs = {lab: {"command": "contactflow verify", "model": lab, "seeds": [seeds[0], seeds[-1]],
                      "embodiments": {emb: results[emb][lab] for emb in results}} for lab in labels}
        if args.out:
            atomic_write_json(args.out, {"command": "contactflow verify", "models": labels, "runs": outs})
        if args.json:
            print(json.dumps({"models": labels, "runs": outs}, indent=2))
        else:
            for lab in labels:
                _print(outs[lab]["embodiments"], lab, args.policy_eval, args.markdown)
        return 0
    out = {"command": "contactflow verify", "model": model_name, "seeds": [seeds[0], seeds[-1]], "embodiments": results}
    return _emit(args, out)


def _rejudge(args) -> int:
    judge = make_judge(args)
    results, model_name = {}, None
    for path in args.rejudge:
        data = json.loads(open(path).read())
        per = data["embodiments"] if "embodiments" in data else {data["embodiment"]: data}
        model_name = data.get("model", model_name)
        for emb, meta in per.items():
            results[emb] = rejudge_saved(meta, replace(demo_sim_config(framing=args.framing), embodiment=emb), judge,
                                         progress=not args.no_progress)
            results[emb]["model_name"] = meta.get("model_name", model_name)
            model_name = results[emb]["model_name"] or model_name
    out = {"command": "contactflow verify --rejudge", "model": model_name, "sources": list(args.rejudge),
           "embodiments": results}
    return _emit(args, out)


def _emit(args, out: dict) -> int:
    """Write ``out`` to ``--out``, then print it as JSON (``--json``) or as tables."""
    if args.out:
        atomic_write_json(args.out, out)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        _print(out["embodiments"], out["model"], args.policy_eval, args.markdown)
    return 0


def _print(results: dict, model_name: str, policy_eval: bool, markdown: bool = False) -> None:
    if markdown:
        print(markdown_tables({"model": model_name, "embodiments": results}))
        return
    for emb, r in results.items():
        s = r["summary"]
        print(f"== {emb}: {s['scenes']} scenes x {r['num_candidates']} candidates, judge {r['judge']} "
              f"({r['judge_tracker']}), threshold {r['threshold']}, decode {r['decode']}")
        print(f"base success rate {_fmt(s['base_success_rate'])}; random pick executes "
              f"{_fmt(s['baselines']['random_pick']['executed_success'])}; reject-all never acts (recall 0)")
        for wm in ("model", "simulator"):
            if wm in s:
                m = s[wm]
                label = (model_name or "learned model") if wm == "model" else "simulator (upper bound)"
                print(f"{label:>28}: precision {_fmt(m['precision'])}, recall {_fmt(m['recall'])}, accuracy "
                      f"{_fmt(m['accuracy'])}; acted {m['acted_fraction']:.0%}, executed success "
                      f"{_fmt(m['executed_success'])}")
        for src in ("anticipation_recovered", "anticipation_oracle_mesh"):
            if src in s:
                print(f"{src}: F1@1cm vs executed ground truth {_fmt(s[src]['f1_at_1cm_mean'])}")
        if policy_eval:
            pe = r["policy_evaluation"]
            for p, v in pe["policies"].items():
                print(f"  policy {p:>13}: real {v['real_success']:.2f}" +
                      "".join(f", judged_{w} {v[f'judged_{w}']:.2f}" for w in ("model", "simulator")
                              if f"judged_{w}" in v))
            for wm in ("model", "simulator"):
                if wm in pe:
                    print(f"  {wm}: Pearson {_fmt(pe[wm]['pearson'])}, Spearman {_fmt(pe[wm]['spearman'])}")
