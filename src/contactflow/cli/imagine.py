"""`contactflow imagine`: imagine the clip that follows a first frame under a contact flow.

The first frame is an image file or an episode of a LeRobot dataset (``--first-frame DATASET
--episode ID``; then the flow defaults to the episode's ground-truth contact patch and the real
clip is shown beside the imagined one). Writes ``imagined.mp4`` and ``side_by_side.mp4`` (the
imagination, the same with the contact-flow overlay, and the real clip when known).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from contactflow.cli import _checks as C
from contactflow.cli.verbs import VERBS
from contactflow.core.errors import ValidationError
from contactflow.core.io import load_flow
from contactflow.core.video import write_video
from contactflow.core.viz import overlay, side_by_side
from contactflow.data.lerobot import LeRobotDataset
from contactflow.model.configuration_contactflow import DECODE_MODES, PRESETS
from contactflow.model.dataset import resize_crop_rgb, resize_plan
from contactflow.model.world_model import ContactFlowWorldModel


def register(subparsers) -> None:
    p = subparsers.add_parser("imagine", help=VERBS["imagine"],
                              description=__doc__)
    p.add_argument("--model", required=True,
                   help="a contactflow checkpoint directory, a Wan diffusers directory (with --preset), or a "
                        "preset name (random weights; tiny presets only)")
    p.add_argument("--preset", help="preset of a plain Wan diffusers directory")
    p.add_argument("--base", help="Wan directory for a branch-only checkpoint")
    p.add_argument("--first-frame", required=True, help="image file (png/jpg) or LeRobot dataset directory")
    p.add_argument("--episode", help="episode id or index when --first-frame is a dataset")
    p.add_argument("--camera", help="camera name (default: the first static camera)")
    p.add_argument("--start", type=int, default=0, help="first frame index in the episode / flow")
    p.add_argument("--flow", help=".cflow.safetensors contact flow (default: the episode's contact_patch)")
    p.add_argument("--frames", type=int, help="clip length 4k+1 (default: the model preset's)")
    p.add_argument("--prompt", default=None)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--guidance", type=float, default=1.0, help="classifier-free guidance on the control")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--splat-radius", type=int, default=0)
    p.add_argument("--decode", default="direct", choices=DECODE_MODES,
                   help="how latents become frames (see ContactFlowWorldModel.imagine; default direct)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def load_world_model(spec: str, preset: str | None = None, base: str | None = None):
    """A ContactFlowWorldModel from a directory or a preset name."""
    if Path(spec).is_dir():
        return ContactFlowWorldModel.from_pretrained(spec, preset=preset, base=base)
    if spec in PRESETS:
        if PRESETS[spec].hf_repo is not None:
            return ContactFlowWorldModel.from_pretrained(PRESETS[spec].default_weights_dir(), preset=spec)
        return ContactFlowWorldModel.from_preset(spec)
    raise ValidationError("--model", f"a model directory or one of {sorted(PRESETS)}", repr(spec))


def run(args) -> int:
    C.int_in("--steps", args.steps, 1, 10_000)
    C.finite("--guidance", args.guidance, 0.0, 100.0)
    C.seed("--seed", args.seed)
    C.int_in("--splat-radius", args.splat_radius, 0, 64)
    C.int_in("--start", args.start, 0)
    C.clip_frames("--frames", args.frames)
    torch.set_num_threads(1)
    model = load_world_model(args.model, args.preset, args.base)
    preset = model.preset
    H, W = preset.height, preset.width
    num_frames = args.frames if args.frames is not None else preset.num_frames
    real = None
    src = Path(args.first_frame)
    if src.is_dir():
        ds = LeRobotDataset(src)
        episode = ds.load_episode(C.episode_key(ds, args.episode))
        stream = episode.camera_stream(args.camera)
        if args.start >= len(stream.rgb):
            raise ValidationError("--start", f"a frame index below the episode's {len(stream.rgb)} frames",
                                  str(args.start))
        camera, first_src = stream.camera, np.asarray(stream.rgb[args.start])
        end = min(len(stream.rgb), args.start + num_frames)
        real_src = [np.asarray(stream.rgb[t]) for t in range(args.start, end)]
        flow = load_flow(args.flow) if args.flow else episode.ground_truth.get("contact_patch")
        if flow is None:
            raise ValidationError("--flow", "a flow file (the episode has no ground-truth contact_patch)", "none")
        if args.flow:
            C.same_camera(flow.camera, camera, args.flow)
    else:
        if not args.flow:
            raise ValidationError("--flow", "a .cflow.safetensors file for an image first frame", "none")
        first_src = C.open_image(src, "--first-frame")
        flow = load_flow(args.flow)
        camera, real_src = flow.camera, None
        if camera is None:
            raise ValidationError("--flow", "a flow with a camera (to project it into the image)", "no camera")
    if args.start + num_frames > flow.num_frames:
        raise ValidationError("--frames", f"at most {flow.num_frames - args.start} frames from --start {args.start}",
                              str(num_frames))
    flow = flow.crop(args.start, num_frames)
    src_h, src_w = first_src.shape[:2]
    rw, rh, left, top = resize_plan(src_w, src_h, W, H)
    cam = camera.resized(src_w, src_h) if (camera.width, camera.height) != (src_w, src_h) else camera
    cam = cam.resized(rw, rh).cropped(left, top, W, H)
    first = resize_crop_rgb(first_src, rw, rh, left, top, W, H)
    video = model.imagine(first, flow, prompt=args.prompt, steps=args.steps, guidance=args.guidance, seed=args.seed,
                          camera=cam, splat_radius=args.splat_radius, decode=args.decode)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValidationError("--out", "an output folder", f"{out} is a file")
    out.mkdir(parents=True, exist_ok=True)
    fps = flow.fps
    write_video(out / "imagined.mp4", video, fps)
    tiles, labels = [video, overlay(video, flow, mode="flow", camera=cam)], ["imagined", "imagined + contact flow"]
    if real_src is not None and len(real_src) == num_frames:
        real = np.stack([resize_crop_rgb(f, rw, rh, left, top, W, H) for f in real_src])
        tiles.append(overlay(real, flow, mode="flow", camera=cam))
        labels.append("real + contact flow")
    write_video(out / "side_by_side.mp4", side_by_side(*tiles, labels=labels), fps)
    summary = {"imagined": str(out / "imagined.mp4"), "side_by_side": str(out / "side_by_side.mp4"),
               "frames": int(video.shape[0]), "height": H, "width": W, "preset": preset.name,
               "steps": args.steps, "guidance": args.guidance, "seed": args.seed, "decode": args.decode}
    from contactflow.core.atomic import atomic_write_json

    atomic_write_json(out / "imagine.json", summary)
    print(json.dumps(summary) if args.json else f"wrote {summary['imagined']} and {summary['side_by_side']}")
    return 0
