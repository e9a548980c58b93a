"""`contactflow render FLOW_FILE --out video.mp4`: draw a contact flow file as a video."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from contactflow.cli import _checks as C
from contactflow.cli.dataset_args import add_dataset_arguments, is_dataset_path, open_from_args
from contactflow.cli.verbs import VERBS
from contactflow.core.errors import ValidationError
from contactflow.core.io import load_flow
from contactflow.core.video import read_video, write_gif, write_video
from contactflow.core.viz import export_rerun, overlay


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "render", help=VERBS["render"],
        description="Draw a contact flow file over RGB frames (or black frames at the camera size).",
    )
    p.add_argument("flow_file", type=Path, help="a .cflow.safetensors file")
    p.add_argument("--out", type=Path, required=True, help="output .mp4")
    p.add_argument("--rgb", type=Path, default=None,
                   help="video, or dataset (LeRobot, DROID, LIBERO; with --episode / --camera), to draw on; "
                        "its first T frames are used (default: black frames at the camera size)")
    p.add_argument("--episode", default="0", help="with a dataset --rgb: episode index or id (default 0)")
    p.add_argument("--camera", default=None, help="with a dataset --rgb: camera name (default: the first)")
    p.add_argument("--mode", choices=("flow", "trail"), default="flow",
                   help="flow: hue = direction, brightness = magnitude, opacity = w; "
                        "trail: current contact red, next frames orange .. violet")
    p.add_argument("--splat-radius", type=int, default=1, help="square splat radius in pixels (default 1)")
    p.add_argument("--trail-length", type=int, default=6, help="future frames drawn in trail mode (default 6)")
    p.add_argument("--gif", action="store_true", help="also write an animated GIF next to --out")
    p.add_argument("--rrd", type=Path, default=None, help="also export the 3D points to this rerun .rrd")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_dataset_arguments(p)
    p.set_defaults(func=run)


def _episode_frames(root: Path, episode: str, camera: str | None, args=None) -> np.ndarray:
    dataset = open_from_args(root, args or argparse.Namespace())
    ep = dataset.load_episode(C.episode_key(dataset, episode))
    return np.asarray(ep.camera_stream(camera).rgb.read_all())


def load_background(rgb_path: Path | None, flow, episode: str = "0", camera: str | None = None,
                    args=None) -> np.ndarray:
    """(T, H, W, 3) uint8 frames to draw on: the first T frames of a video, of a dataset episode's
    camera, or black frames at the flow camera's size."""
    T = flow.num_frames
    if rgb_path is None:
        if flow.camera is None:
            raise ValidationError("camera", "a camera in the flow file to size black frames (or pass --rgb)", "None")
            C.check_bytes("camera", T * flow.camera.height * flow.camera.width * 3.0,
                    f"black frames at the flow camera's {flow.camera.width}x{flow.camera.height} x {T} frames")
        return np.zeros((T, flow.camera.height, flow.camera.width, 3), np.uint8)
    frames = _episode_frames(rgb_path, episode, camera, args) if is_dataset_path(rgb_path) else read_video(rgb_path)
    if frames.shape[0] < T:
        raise ValidationError("--rgb", f"a video with at least {T} frames (one per contact flow frame)",
                              f"{frames.shape[0]} frames", rgb_path)
    return frames[:T]


def run(args: argparse.Namespace) -> int:
    C.int_in("--splat-radius", args.splat_radius, 0, 64)
    C.int_in("--trail-length", args.trail_length, 0, 1000)
    if args.out.is_dir():
        raise ValidationError("--out", "an .mp4 file path", f"{args.out} is a folder")
    steps = ["load", "draw", "mp4"] + (["gif"] if args.gif else []) + (["rrd"] if args.rrd else [])
    bar = tqdm(total=len(steps), desc="render", unit="step", disable=args.json)
    flow = load_flow(args.flow_file)
    rgb = load_background(args.rgb, flow, args.episode, args.camera, args)
    bar.update()
    frames = overlay(rgb, flow, mode=args.mode, splat_radius=args.splat_radius, trail_length=args.trail_length)
    bar.update()
    outputs = {"mp4": str(write_video(args.out, frames, flow.fps))}
    bar.update()
    if args.gif:
        outputs["gif"] = str(write_gif(args.out.with_suffix(".gif"), frames, flow.fps))
        bar.update()
    if args.rrd:
        outputs["rrd"] = str(export_rerun(args.rrd, flow, rgb if args.rgb else None))
        bar.update()
    bar.close()
    summary = {"flow_file": str(args.flow_file), "frames": int(frames.shape[0]),
               "size": [int(frames.shape[2]), int(frames.shape[1])], "mode": args.mode, "outputs": outputs}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"rendered {summary['frames']} frames ({summary['size'][0]}x{summary['size'][1]}, "
              f"mode {args.mode}) -> " + ", ".join(outputs.values()))
    return 0
