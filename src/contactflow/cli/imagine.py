"""`contactflow imagine`: imagine the clip that follows a first frame under a contact flow.

The first frame is an image file or an episode of a dataset (LeRobot, DROID, LIBERO) (``--first-frame DATASET
--episode ID``; then the flow defaults to the episode's ground-truth contact patch and the real
clip is shown beside the imagined one). Writes ``imagined.mp4`` and ``side_by_side.mp4`` (the
imagination, the same with the contact-flow overlay, and the real clip when known). The frame and
camera are resized and cropped by the model's processor exactly as in training; inputs unlike the
training inputs (resolution, camera, embodiment) get a warning.

From an episode it also writes ``pred/<clip>.mp4``, ``gt/<clip>.mp4`` (the real clip at model
resolution) and ``masks/<clip>.agentmask.npz`` (its agent masks), frames 1..T-1 (frame 0 is the
given one), so that ``contactflow evaluate
--pred OUT/pred --gt OUT/gt --masks OUT/masks`` scores it.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

from contactflow.cli import _checks as C
from contactflow.cli.dataset_args import add_dataset_arguments, is_dataset_path, open_from_args
from contactflow.cli.verbs import VERBS
from contactflow.core.agent_masks import encode_agent_masks
from contactflow.core.atomic import atomic_write_bytes, atomic_write_json
from contactflow.core.errors import ValidationError
from contactflow.core.io import load_flow
from contactflow.core.video import write_video
from contactflow.core.viz import overlay, side_by_side
from contactflow.extract.robot.output import safe_name
from contactflow.model.configuration_contactflow import DECODE_MODES
from contactflow.model.predictor import ImagineSettings, load_world_model
from contactflow.model.processor_contactflow import OutOfDistributionWarning


def register(subparsers) -> None:
    p = subparsers.add_parser("imagine", help=VERBS["imagine"],
                              description=__doc__)
    p.add_argument("--model", required=True,
                   help="a committed demo model name (demo_contactflow, ...), a contactflow checkpoint directory, "
                        "a Wan diffusers directory (with --preset), a Hugging Face id in the local cache, or a "
                        "preset name (random weights; tiny presets only)")
    p.add_argument("--preset", help="preset of a plain Wan diffusers directory")
    p.add_argument("--base", help="Wan directory for a branch-only checkpoint")
    p.add_argument("--first-frame", required=True,
                   help="image file (png/jpg) or a dataset (LeRobot, DROID, LIBERO: docs/readers.md)")
    p.add_argument("--episode", help="episode id or index when --first-frame is a dataset")
    p.add_argument("--camera", help="camera name (default: the first static camera)")
    p.add_argument("--start", type=int, default=0, help="first frame index in the episode / flow")
    p.add_argument("--flow", help=".cflow.safetensors contact flow (default: the episode's contact_patch)")
    p.add_argument("--frames", type=int, help="clip length 4k+1 (default: the model preset's)")
    p.add_argument("--prompt", default=None)
    p.add_argument("--steps", type=int, default=None, help=C.STEPS_HELP)
    p.add_argument("--guidance", type=float, default=1.0, help=C.GUIDANCE_HELP)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--splat-radius", type=int, default=0)
    p.add_argument("--decode", default="direct", choices=DECODE_MODES,
                   help="how latents become frames (see ContactFlowWorldModel.imagine; default direct)")
    p.add_argument("--clip-name", help="name of the clip in OUT/pred, OUT/gt, OUT/masks (default "
                                       "episode_<id>_start<start>, '/' in the id as '_')")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--json", action="store_true")
    add_dataset_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    C.int_in("--steps", args.steps, 1, 10_000, allow_none=True)
    C.finite("--guidance", args.guidance, 0.0, 100.0)
    C.seed("--seed", args.seed)
    C.int_in("--splat-radius", args.splat_radius, 0, 64)
    C.int_in("--start", args.start, 0)
    C.clip_frames("--frames", args.frames)
    torch.set_num_threads(1)
    wm = load_world_model(args.model, preset=args.preset, base=args.base)
    processor = wm.processor
    H, W = processor.config.height, processor.config.width
    num_frames = args.frames if args.frames is not None else processor.config.num_frames
    if num_frames != processor.config.num_frames:
        processor = type(processor)(dataclasses.replace(processor.config, num_frames=num_frames))
    stride = processor.config.frame_stride
    real_src = agent_src = None
    embodiment = None
    src = Path(args.first_frame)
    if is_dataset_path(src):
        ds = open_from_args(src, args)
        episode = ds.load_episode(C.episode_key(ds, args.episode))
        stream = episode.camera_stream(args.camera)
        if args.start >= len(stream.rgb):
            raise ValidationError("--start", f"a frame index below the episode's {len(stream.rgb)} frames",
                                  str(args.start))
        camera, first_src = stream.camera, np.asarray(stream.rgb[args.start])
        frames = [args.start + i * stride for i in range(num_frames)]
        if frames[-1] < len(stream.rgb):
            real_src = np.stack([np.asarray(stream.rgb[t]) for t in frames])
            if stream.has_agent_labels:  # RLBench's unnamed handles say nothing about the robot: no masks
                agent_src = np.stack([stream.agent_mask(t) for t in frames])
        flow = load_flow(args.flow) if args.flow else episode.ground_truth.get("contact_patch")
        embodiment = episode.robot.embodiment if episode.robot is not None else None
        if flow is None:
            raise ValidationError("--flow", "a flow file (the episode has no ground-truth contact_patch)", "none")
        if args.flow:
            C.same_camera(flow.camera, camera, args.flow)
    else:
        if not args.flow:
            raise ValidationError("--flow", "a .cflow.safetensors file for an image first frame", "none")
        first_src = C.open_image(src, "--first-frame")
        flow = load_flow(args.flow)
        camera = flow.camera
        if camera is None:
            raise ValidationError("--flow", "a flow with a camera (to project it into the image)", "no camera")
    span = (num_frames - 1) * stride + 1
    if args.start + span > flow.num_frames:
        raise ValidationError("--frames", f"at most {(flow.num_frames - args.start - 1) // stride + 1} frames from "
                                          f"--start {args.start} at frame stride {stride}", str(num_frames))
    flow = flow.crop(args.start, span).resample(stride)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", OutOfDistributionWarning)
        inputs = processor.prepare(first_src, [flow], camera, embodiment)
    notes = [str(w.message) for w in caught if issubclass(w.category, OutOfDistributionWarning)]
    for note in notes:
        print(f"warning: outside the training distribution: {note}", file=sys.stderr)
    settings = ImagineSettings(steps=args.steps, guidance=args.guidance, seed=args.seed, prompt=args.prompt,
                               decode=args.decode)
    video = wm.model.imagine(inputs.first_frame, inputs.control, prompt=settings.prompt, steps=settings.steps,
                             guidance=settings.guidance, seed=settings.seed, decode=settings.decode)[0]
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValidationError("--out", "an output folder", f"{out} is a file")
    out.mkdir(parents=True, exist_ok=True)
    fps = processor.config.fps
    cam = inputs.camera
    write_video(out / "imagined.mp4", video, fps)
    tiles, labels = [video, overlay(video, flow, mode="flow", camera=cam)], ["imagined", "imagined + contact flow"]
    summary = {"imagined": str(out / "imagined.mp4"), "side_by_side": str(out / "side_by_side.mp4"),
               "frames": int(video.shape[0]), "height": H, "width": W, "fps": fps, "frame_stride": stride,
               "model": args.model, "preset": wm.preset.name, "steps": wm.model.resolve_steps(args.steps),
               "guidance": args.guidance,
               "seed": args.seed, "decode": args.decode, "source_size": [int(first_src.shape[1]),
                                                                          int(first_src.shape[0])],
               "out_of_distribution": notes}
    if real_src is not None:
        # the ground truth at model resolution, cut exactly like the model's input: `contactflow
        # evaluate --pred OUT/pred --gt OUT/gt --masks OUT/masks` scores the imagination
        w = processor.window(real_src, camera, flow, agent_src)
        real = w["rgb"]
        for sub in ("pred", "gt", "masks"):
            (out / sub).mkdir(exist_ok=True)
        # ids with folders in them (RLBench's <task>/variation<N>/episode<K>, AgiBot World's
        # <task>/<episode>) become one file name, as the extraction's outputs: evaluate reads the
        # clips directly under pred/ and gt/
        clip = args.clip_name or f"episode_{safe_name(episode.episode_id)}_start{args.start}"
        # frames 1..T-1: frame 0 is the given frame (the paper's protocol scores the imagined ones)
        write_video(out / "pred" / f"{clip}.mp4", video[1:], fps)
        write_video(out / "gt" / f"{clip}.mp4", real[1:], fps)
        if agent_src is not None:
            atomic_write_bytes(out / "masks" / f"{clip}.agentmask.npz", encode_agent_masks(w["agent_mask"][1:]))
        tiles.append(overlay(real, flow, mode="flow", camera=cam))
        labels.append("real + contact flow")
        summary.update({"scored_frames": f"1..{num_frames - 1}", "pred": str(out / "pred" / f"{clip}.mp4"),
                        "gt": str(out / "gt" / f"{clip}.mp4"),
                        "masks": str(out / "masks" / f"{clip}.agentmask.npz") if agent_src is not None else None,
                        "evaluate": f"contactflow evaluate --pred {out / 'pred'} --gt {out / 'gt'}"
                                    + (f" --masks {out / 'masks'}" if agent_src is not None else "")})
    write_video(out / "side_by_side.mp4", side_by_side(*tiles, labels=labels), fps)
    atomic_write_json(out / "imagine.json", summary)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {summary['imagined']} and {summary['side_by_side']}")
        if "evaluate" in summary:
            print(f"score it: {summary['evaluate']}")
    return 0
