"""`contactflow info PATH`: summarize a contact flow file, a LeRobot dataset or one of its episodes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from contactflow.cli import _checks as C
from contactflow.cli.dataset_args import add_dataset_arguments, is_dataset_path, open_from_args
from contactflow.cli.verbs import VERBS
from contactflow.core.errors import FileFormatError
from contactflow.core.io import load_flow
from contactflow.data.readers.registry import detect_format


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "info", help=VERBS["info"],
        description="Summarize a contact flow file (.cflow.safetensors), a LeRobot dataset folder, "
                    "or one episode of it (--episode).",
    )
    p.add_argument("path", type=Path, help="a .cflow.safetensors file or a dataset (LeRobot, DROID, LIBERO)")
    p.add_argument("--episode", default=None,
                   help="for a dataset: summarize this episode (index or episode id) instead of the dataset")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_dataset_arguments(p)
    p.set_defaults(func=run)


def flow_summary(path: Path) -> dict:
    """JSON-serializable summary of a contact flow file."""
    flow = load_flow(path)
    cam = flow.camera
    return {
        "kind": "contact_flow",
        "path": str(path),
        "agents": list(flow.agents),
        "stats": flow.stats(),
        "camera": None if cam is None else {
            "width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "T_world_cam": cam.T_world_cam.tolist()},
        "metadata": flow.metadata,
    }


def dataset_summary(path: Path, episode: str | None, args: argparse.Namespace | None = None) -> dict:
    """JSON-serializable summary of a dataset (any format ``open_dataset`` reads) or one of its episodes."""
    dataset = open_from_args(path, args or argparse.Namespace())
    if episode is not None:
        ep = dataset.load_episode(C.episode_key(dataset, episode))
        return {"kind": "episode", "path": str(path), **ep.summary()}
    ids = [str(i) for i in dataset.episode_ids]
    out = {"kind": "dataset", "path": str(path), "reader": detect_format(path), "episodes": len(dataset),
           "episode_ids": ids}
    if hasattr(dataset, "summary"):
        out.update(dataset.summary())
    return out


def _print_human(summary: dict) -> None:
    if summary["kind"] == "contact_flow":
        s = summary["stats"]
        print(f"contact flow  {summary['path']}")
        print(f"  frames {s['frames']} at {s['fps']:g} fps, {s['points']} points "
              f"({s['points_per_frame']['min']}..{s['points_per_frame']['max']} per frame, "
              f"mean {s['points_per_frame']['mean']:.1f}), frame {s['coordinate_frame']!r}")
        print(f"  contact in {s['frames_with_contact']} frames "
              f"(first {s['first_contact_frame']}, last {s['last_contact_frame']}), tracks {s['tracks']}")
        print(f"  mean speed {s['mean_speed_m_per_s']:.4f} m/s, mean w {s['mean_weight']:.3f}")
        print("  agents: " + ", ".join(f"{a} ({n})" for a, n in s["points_per_agent"].items()))
        cam = summary["camera"]
        if cam is None:
            print("  camera: none")
        else:
            print(f"  camera: {cam['width']}x{cam['height']}, fx {cam['fx']:.2f} fy {cam['fy']:.2f} "
                  f"cx {cam['cx']:.2f} cy {cam['cy']:.2f}")
        return
    if summary["kind"] == "dataset":
        print(f"dataset  {summary['path']}: {summary['episodes']} episodes")
        for key, value in summary.items():
            if key not in ("kind", "path", "episodes", "episode_ids", "root"):
                print(f"  {key}: {json.dumps(value) if isinstance(value, (dict, list)) else value}")
        ids = summary["episode_ids"]
        print("  episode ids: " + ", ".join(ids[:20]) + (" ..." if len(ids) > 20 else ""))
        return
    print(f"episode {summary['episode_id']} of {summary['path']}")
    for key, value in summary.items():
        if key not in ("kind", "path", "episode_id"):
            print(f"  {key}: {json.dumps(value) if isinstance(value, (dict, list)) else value}")


def run(args: argparse.Namespace) -> int:
    path: Path = args.path
    if is_dataset_path(path):
        summary = dataset_summary(path, args.episode, args)
    elif path.is_file():
        summary = flow_summary(path)
    else:
        raise FileFormatError(path, "no such file or folder")
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        _print_human(summary)
    return 0
