"""`contactflow train CONFIG`: train a contact-flow world model (accelerate; `accelerate launch` for
multi-GPU / multi-node). CONFIG is a preset name or a YAML/JSON TrainConfig; flags override it."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

import torch

from contactflow.cli.dataset_args import add_dataset_arguments, options_from_args
from contactflow.cli.verbs import VERBS
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.locking import OutputLock
from contactflow.data.readers.registry import open_dataset
from contactflow.model.configuration_train import TrainConfig
from contactflow.model.dataset import ContactFlowClipDataset, extraction_file, precompute_latents
from contactflow.model.train import load_model, train


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help=VERBS["train"],
                              description=__doc__)
    p.add_argument("config", help="preset name (tiny, wan22_ti2v_5b, ...) or a YAML/JSON TrainConfig file")
    p.add_argument("--data", action="append", default=None,
                   help="dataset (LeRobot folder, DROID raw folder, LIBERO .hdf5, TACO / OakInk2 root; data.source); "
                        "repeat to mix sources (the dataset flags below apply to the first)")
    p.add_argument("--flow-dir", action="append", default=None,
                   help="extraction output (contactflow extract --out: flows/, masks/; data.flow_dir); one per --data "
                        "when mixing ('none': that source's ground truth)")
    p.add_argument("--mix", default=None,
                   help="sampling weights of the --data sources, one per --data, e.g. 0.7,0.3 (TrainConfig.mix)")
    p.add_argument("--no-agent-mask", action="store_true",
                   help="train without agent masks when the data has neither segmentation nor extraction masks")
    p.add_argument("--allow-skips", action="store_true",
                   help="train on the episodes that have a contact flow and list the others (default: refuse "
                        "when an episode's flow is missing, e.g. skipped by the extraction)")
    p.add_argument("--weights", help="Wan diffusers directory or contactflow checkpoint to start from")
    p.add_argument("--output", help="output directory (output_dir)")
    p.add_argument("--max-steps", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float, help="learning rate")
    p.add_argument("--resume", help="'latest' or a checkpoint directory")
    p.add_argument("--trainable", choices=("branch", "all"))
    p.add_argument("--lora-rank", type=int)
    p.add_argument("--mixed-precision", choices=("no", "bf16", "fp16"))
    p.add_argument("--gradient-checkpointing", action="store_true", default=None)
    p.add_argument("--no-control", action="store_true", help="train with the control zeroed (ablation)")
    p.add_argument("--time-limit", type=float, help="stop after this many seconds (time_limit_s)")
    p.add_argument("--seed", type=int)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any field, dotted for data (e.g. data.height=96); VALUE is JSON or a string")
    p.add_argument("--precompute-latents", metavar="DIR",
                   help="encode all windows with the VAE into DIR (mixed --data sources: DIR/source-1, "
                        "DIR/source-2, ...), then train on those latents (data.latents_dir, each extra source's)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_dataset_arguments(p)
    p.set_defaults(func=run)


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def build_config(args):
    config = TrainConfig.load(args.config)
    d = config.to_dict()
    flags = {"weights": args.weights, "output_dir": args.output, "max_steps": args.max_steps,
             "batch_size": args.batch_size, "learning_rate": args.lr, "resume": args.resume,
             "trainable": args.trainable, "lora_rank": args.lora_rank, "mixed_precision": args.mixed_precision,
             "gradient_checkpointing": args.gradient_checkpointing, "time_limit_s": args.time_limit,
             "seed": args.seed}
    d.update({k: v for k, v in flags.items() if v is not None})
    if args.no_control:
        d["use_control"] = False
    data = list(args.data or [])
    flows = [None if f.lower() == "none" else f for f in (args.flow_dir or [])]
    if flows and data and len(flows) != len(data):
        raise ValidationError("--flow-dir", f"one per --data ({len(data)})", f"{len(flows)}")
    if data:
        d["data"]["source"] = data[0]
        d["extra_sources"] = [{"source": src, **({"flow_dir": flows[i + 1]} if flows else {})}
                              for i, src in enumerate(data[1:])]
    if flows and flows[0] is not None:
        d["data"]["flow_dir"] = flows[0]
    if args.mix:
        try:
            d["mix"] = [float(x) for x in args.mix.split(",")]
        except ValueError as exc:
            raise ValidationError("--mix", "comma-separated weights (0.7,0.3)", repr(args.mix)) from exc
        sources = 1 + len(d.get("extra_sources") or [])
        if len(d["mix"]) != sources:
            raise ValidationError("--mix", f"one weight per --data source ({sources})",
                                  f"{len(d['mix'])} weights ({args.mix})")
    if getattr(args, "no_agent_mask", False):
        d["data"]["no_agent_mask"] = True
    options = options_from_args(args)
    if options != {"format": "auto"}:
        d["data"]["dataset_options"] = options
    for item in args.set:
        if "=" not in item:
            raise ValidationError("--set", "KEY=VALUE", repr(item))
        key, value = item.split("=", 1)
        target, name = (d["data"], key[5:]) if key.startswith("data.") else (d, key)
        if name not in target:
            fields = sorted(target)
            raise ValidationError(f"--set {key}", f"one of {fields}", "an unknown field")
        target[name] = _value(value)
    config = TrainConfig.from_dict(d)
    if not config.data.source:
        raise ValidationError("data.source", "a dataset (--data PATH)", "nothing")
    return _check_flows(config, getattr(args, "allow_skips", False))


def _check_flows(config, allow_skips: bool):
    """Check that every episode of each source with a ``flow_dir`` has a contact flow there (an
    extraction output folder with ``flows/``, or a folder of flows; the training dataset's own
    lookup rule): missing ones are an error, or with ``--allow-skips`` left out of that source
    and listed one by one on stderr."""
    kept_per_source = []
    for k, data in enumerate(config.source_configs()):
        kept_per_source.append(_source_episodes(data, allow_skips, "--flow-dir" if k == 0 else
                                                f"--flow-dir (source {k + 1}, {data.source})"))
    first = kept_per_source[0]
    data = dataclasses.replace(config.data, episodes=first) if first is not None else config.data
    extra = [dict(src, episodes=kept) if kept is not None else src
             for src, kept in zip(config.extra_sources, kept_per_source[1:])]
    return dataclasses.replace(config, data=data, extra_sources=extra)


def _source_episodes(data, allow_skips: bool, field: str) -> list[str] | None:
    """The episodes of one source that have a flow when some do not (``--allow-skips``), else None
    (keep the source's episode selection); raises when flows are missing without ``--allow-skips``."""
    if not data.flow_dir:
        return None
    flow_dir = Path(data.flow_dir)
    if not flow_dir.is_dir():
        raise FileFormatError(flow_dir, f"{field}: no such folder")
    ids = [str(e) for e in open_dataset(data.source, **(data.dataset_options or {})).episode_ids]
    wanted = data.episodes
    if wanted is not None:
        ids = [ids[e] if isinstance(e, int) and 0 <= e < len(ids) else str(e) for e in wanted]
    missing = [e for e in ids if not extraction_file(flow_dir, e, "flow").is_file()]
    if missing and not allow_skips:
        raise ValidationError(field, f"a contact flow for each of the {len(ids)} episodes of {data.source}",
                              f"{len(missing)} missing ({', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}; "
                              "skipped by the extraction? pass --allow-skips to train without them)", flow_dir)
    for e in missing:
        print(f"train: skipped episode {e}: no contact flow in {flow_dir}", file=sys.stderr)
    kept = [e for e in ids if e not in missing]
    if not kept:
        raise ValidationError(field, "at least one episode with a contact flow", "none", flow_dir)
    return kept if missing else None


def latents_folders(root: str, sources: int) -> list[str]:
    """Where ``--precompute-latents ROOT`` writes: ROOT for one source, ROOT/source-1, ROOT/source-2,
    ... (``data`` first, then each of ``extra_sources``) when sources are mixed."""
    if sources == 1:
        return [root]
    return [str(Path(root) / f"source-{i + 1}") for i in range(sources)]


def _precompute(config, root: str):
    """Encode every source's windows with the model's VAE (reusing folders already complete) and
    return the config that trains on them."""
    torch.set_num_threads(max(1, config.num_threads))
    model = load_model(config)
    sources = config.source_configs()
    folders = latents_folders(root, len(sources))
    for data, folder in zip(sources, folders):
        print(f"train: latents of {data.source} -> {folder}", flush=True)
        precompute_latents(model, ContactFlowClipDataset(dataclasses.replace(data, latents_dir=None)), folder)
    extra = [dict(src, latents_dir=folder) for src, folder in zip(config.extra_sources, folders[1:])]
    return dataclasses.replace(config, data=dataclasses.replace(config.data, latents_dir=folders[0]),
                               extra_sources=extra)


def run(args) -> int:
    config = build_config(args)
    if args.precompute_latents:
        config = _precompute(config, args.precompute_latents)
    # one writer per output folder (the main process of an `accelerate launch` holds the lock)
    lock = OutputLock(config.output_dir, "--output") if int(os.environ.get("RANK", "0")) == 0 else None
    if lock is not None:
        lock.acquire()
    try:
        summary = train(config, progress=not args.json, on_start=lambda line: print(line, flush=True))
    finally:
        if lock is not None:
            lock.release()
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"trained {summary['steps']} steps in {summary['seconds']:.0f} s, last loss {summary['loss']:.4f}; "
              f"model in {summary['final']}, log {summary['log']}")
    return 0
