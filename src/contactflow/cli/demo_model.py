"""`contactflow demo-model data|vae|package|evaluate`: the recipe of the committed CPU demo models
(docs/model.md has every command and the numbers).

1. ``data``: simulate demo scenes into a LeRobot dataset (``contactflow.demo.scenes``).
2. ``vae``: pretrain or fine-tune the tiny preset's VAE (``contactflow.model.train_vae``).
3. ``contactflow train``: the world models, from the VAE checkpoint.
4. ``package``: copy a trained model into a small committable directory (``contactflow.model.checkpoint``).
5. ``evaluate``: the held-out evaluation against the baselines (``contactflow.demo.heldout``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.core.atomic import atomic_write_json
from contactflow.core.errors import ValidationError
from contactflow.demo.carry import carry_clips, carry_table, evaluate_carry, first_frame_table, json_ready, steps_label
from contactflow.demo.heldout import evaluate_demo, results_table, save_strip, write_heldout_results
from contactflow.demo.scenes import DEMO_FRAMING, FRAMINGS, generate_demo_data
from contactflow.model.block_pca_vae import BlockPCAVAE, fit_block_pca
from contactflow.model.checkpoint import checkpoint_control_source, package_model
from contactflow.model.configuration_contactflow import DECODE_MODES
from contactflow.model.train_vae import load_clips, set_latent_stats, train_autoencoder
from contactflow.model.world_model import ContactFlowWorldModel


def register(subparsers) -> None:
    p = subparsers.add_parser("demo-model", help=VERBS["demo-model"],
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="step", metavar="STEP", required=True)

    g = sub.add_parser("data", help="simulate demo episodes into a LeRobot dataset")
    g.add_argument("--out", required=True)
    g.add_argument("--episodes", type=int, required=True)
    g.add_argument("--first-seed", type=int, default=0)
    g.add_argument("--size", type=int, default=64, help="rendered width = height (default 64)")
    g.add_argument("--embodiment", default=None, help="robot (default: the simulator's, panda)")
    g.add_argument("--framing", default=DEMO_FRAMING, choices=sorted(FRAMINGS),
                   help=f"camera and placement of the scenes (default {DEMO_FRAMING}, the committed models'; see "
                        "contactflow.demo.scenes.FRAMINGS)")
    g.add_argument("--grasp-height", type=float, nargs=2, metavar=("LOW", "HIGH"), default=None,
                   help="move each episode's grasp point up by U(LOW, HIGH) m (negative: lower on the object; "
                        "default: the scripted grasp, as the committed models' data)")
    g.add_argument("--failure-rate", type=float, default=0.0,
                   help="fraction of episodes that run a scripted failure (missed grasp, dropped, knocked over; "
                        "default 0: clean picks, as the committed models' data)")
    g.add_argument("--no-progress", action="store_true")
    g.set_defaults(func=run_data)

    v = sub.add_parser("vae", help="pretrain (or fine-tune the decoder of) the tiny preset's VAE; for tiny_pca, fit "
                                   "its linear codec (principal components of pixel blocks)")
    v.add_argument("--data", required=True, help="LeRobot dataset directory")
    v.add_argument("--out", required=True, help="output checkpoint directory (full tiny world model)")
    v.add_argument("--preset", default="tiny")
    v.add_argument("--steps", type=int, default=600)
    v.add_argument("--batch-size", type=int, default=8)
    v.add_argument("--time-limit", type=float, default=0.0)
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--lr", type=float, default=1e-3)
    v.add_argument("--decoder-only", action="store_true",
                   help="fine-tune only the decoder on full frames (keeps the encoder, its latents and stats)")
    v.add_argument("--crop", type=int, default=32, help="crop size (pixels)")
    v.add_argument("--frames", type=int, default=5, help="frames per training clip (4k + 1)")
    v.add_argument("--init", help="continue from this checkpoint (its VAE and its random networks)")
    v.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    v.add_argument("--object-weight", type=float, default=1.0,
                   help="loss weight of the manipulated object's pixels (segmentation labels object/)")
    v.add_argument("--agent-weight", type=float, default=1.0, help="loss weight of the robot's / hand's pixels")
    v.add_argument("--deterministic", action="store_true", help="decode the posterior mean (plain autoencoder)")
    v.set_defaults(func=run_vae)

    k = sub.add_parser("package", help="copy a trained model into a small committable directory")
    k.add_argument("--final", required=True, help="`contactflow train` output final/")
    k.add_argument("--dest", required=True)
    k.add_argument("--vae-from", help="checkpoint whose (decoder-fine-tuned) VAE replaces the model's")
    k.add_argument("--file", action="append", default=[], help="extra file copied next to the model")
    k.add_argument("--average", action="append", default=[], metavar="DIR",
                   help="a checkpoint of the same training lineage (same preset, control and codec) whose backbone "
                        "and branch weights are averaged with --final's (uniform mean, as in stochastic weight "
                        "averaging); repeat for more")
    k.add_argument("--steps", type=int, default=None,
                   help="the model's default sampling steps (manifest sampling.steps; default: keep the trained "
                        "model's, else 30): what it was evaluated with")
    k.set_defaults(func=run_package)

    e = sub.add_parser("evaluate", help="score models on held-out episodes against the baselines")
    e.add_argument("--model", action="append", required=True, metavar="NAME=DIR")
    e.add_argument("--heldout", required=True)
    e.add_argument("--out", required=True, help="results directory (results.json, results.md, strips)")
    e.add_argument("--steps", type=int, default=None, help=C.STEPS_HELP)
    e.add_argument("--guidance", type=float, default=1.0, help=C.GUIDANCE_HELP)
    e.add_argument("--start", type=int, default=12)
    e.add_argument("--decode", action="append", default=None, choices=DECODE_MODES)
    e.add_argument("--strips", type=int, default=3, help="picture strips of the first n clips")
    e.add_argument("--vae-reference", action="store_true", help="also score the VAE round trip of the truth")
    e.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(func=run_evaluate)

    c = sub.add_parser("evaluate-carry", help="does the model carry the object? (validated object tracker, "
                                              "PSNR/SSIM, 95%% CIs; docs/model.md)")
    c.add_argument("--model", action="append", required=True, metavar="NAME=DIR")
    c.add_argument("--heldout", action="append", required=True, metavar="LABEL=DATASET",
                   help="held-out LeRobot dataset per embodiment, e.g. panda=sim_heldout_panda")
    c.add_argument("--out", required=True, help="results directory (results.json, results.md, strips)")
    c.add_argument("--size", type=int, default=64, help="clip height = width (pixels)")
    c.add_argument("--steps", type=int, default=None, help=C.STEPS_HELP)
    c.add_argument("--guidance", type=float, default=1.0, help=C.GUIDANCE_HELP)
    c.add_argument("--clips", type=int, default=None, help="at most this many clips per embodiment")
    c.add_argument("--batch", type=int, default=8, help="clips imagined per batched call")
    c.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    c.add_argument("--no-progress", action="store_true")
    c.set_defaults(func=run_evaluate_carry)


def run_data(args) -> int:
    C.int_in("--episodes", args.episodes, 1, 1_000_000)
    C.seed("--first-seed", args.first_seed)
    C.int_in("--size", args.size, 16, 1024)
    C.finite("--failure-rate", args.failure_rate, 0.0, 1.0)
    print(generate_demo_data(args.out, args.episodes, args.first_seed, progress=not args.no_progress,
                             size=args.size, embodiment=args.embodiment, framing=args.framing,
                             grasp_height=args.grasp_height, failure_rate=args.failure_rate))
    return 0


def run_vae(args) -> int:
    torch.set_num_threads(args.threads)
    weighted = args.object_weight != 1.0 or args.agent_weight != 1.0
    clips, regions = load_clips(args.data, with_regions=True) if weighted else (load_clips(args.data), None)
    if args.init:
        model = ContactFlowWorldModel.from_pretrained(args.init, preset=args.preset)
    else:
        model = ContactFlowWorldModel.from_preset(args.preset, seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if isinstance(model.vae, BlockPCAVAE):  # a linear codec: fitted by an SVD, nothing to train
        fit = fit_block_pca(model.vae, clips, seed=args.seed)
        model.save_pretrained(out, extra={"vae_fit": {**fit, "data": str(args.data), "episodes": len(clips)}})
        print(json.dumps(fit))
        return 0
    log = train_autoencoder(model.vae, clips, steps=args.steps, batch_size=args.batch_size, seed=args.seed,
                            learning_rate=args.lr, crop=args.crop, frames=args.frames, decoder_only=args.decoder_only,
                            time_limit_s=args.time_limit, log_path=out / "vae_log.jsonl", regions=regions,
                            object_weight=args.object_weight, agent_weight=args.agent_weight,
                            deterministic=args.deterministic)
    if not args.decoder_only:
        set_latent_stats(model.vae, clips, frames=model.preset.num_frames)
    model.save_pretrained(out, extra={"vae_pretraining": {"steps": log[-1]["step"] if log else 0,
                                                          "data": str(args.data), "final": log[-1] if log else None}})
    print(json.dumps(log[-1] if log else {}))
    return 0


def run_package(args) -> int:
    C.int_in("--steps", args.steps, 1, 10_000, allow_none=True)
    sampling = None if args.steps is None else {"steps": args.steps}
    print(package_model(args.final, args.dest, args.vae_from, tuple(args.file), sampling=sampling,
                        average=tuple(args.average)))
    return 0


def run_evaluate(args) -> int:
    C.int_in("--steps", args.steps, 1, 10_000, allow_none=True)
    C.finite("--guidance", args.guidance, 0.0, 100.0)
    C.int_in("--start", args.start, 0)
    C.int_in("--strips", args.strips, 0, 1000)
    torch.set_num_threads(args.threads)
    models, sources = _load_models(args.model)
    result = evaluate_demo(models, args.heldout, start=args.start, steps=args.steps, guidance=args.guidance,
                           keep_videos=args.strips, decodes=tuple(args.decode or ("direct",)),
                           control_sources=sources, vae_reference=args.vae_reference,
                           progress=not args.no_progress)
    write_heldout_results(result, args.out)
    print(results_table(result))
    return 0


def run_evaluate_carry(args) -> int:
    C.int_in("--steps", args.steps, 1, 10_000, allow_none=True)
    C.int_in("--size", args.size, 16, 1024)
    C.int_in("--batch", args.batch, 1, 1024)
    C.finite("--guidance", args.guidance, 0.0, 100.0)
    torch.set_num_threads(args.threads)
    models, sources = _load_models(args.model)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, md = {}, []
    for spec in args.heldout:
        if "=" not in spec:
            raise ValidationError("--heldout", "LABEL=DATASET", repr(spec))
        label, path = spec.split("=", 1)
        clips = carry_clips(path, args.size, args.size, max_clips=args.clips)
        r = evaluate_carry(models, clips, sources, steps=args.steps, batch=args.batch, progress=not args.no_progress,
                           guidance=args.guidance)
        videos = r.pop("videos")
        save_strip(out / f"strip_{label}_{clips[0]['episode_id']}.png",
                   {"ground truth": clips[0]["rgb"], **{k: v[0] for k, v in videos.items()}})
        r["settings"].update(heldout=path, size=args.size, models={k: str(v) for k, v in
                                                                  (s.split("=", 1) for s in args.model)})
        results[label] = r
        sampling = steps_label(models, args.steps) + (f", guidance {args.guidance:g}" if args.guidance != 1.0 else "")
        md.append(f"### {label} ({len(clips)} held-out clips, {args.size}x{args.size}, {sampling})\n\n"
                  + carry_table(r) + "\n\n" + first_frame_table(r) + "\n")
        atomic_write_json(out / "results.json", json_ready(results))
        (out / "results.md").write_text("\n".join(md))
        print(md[-1], flush=True)
    return 0


def _load_models(specs: list[str]) -> tuple[dict, dict]:
    """``--model NAME=DIR`` flags -> (name -> ContactFlowWorldModel, name -> its control source)."""
    models, sources = {}, {}
    for spec in specs:
        if "=" not in spec:
            raise ValidationError("--model", "NAME=DIR", repr(spec))
        name, path = spec.split("=", 1)
        if not name.strip() or name in models:
            raise ValidationError("--model", "distinct, non-empty NAME=DIR names", repr(spec))
        models[name] = ContactFlowWorldModel.from_pretrained(path)
        sources[name] = checkpoint_control_source(Path(path))
    return models, sources
