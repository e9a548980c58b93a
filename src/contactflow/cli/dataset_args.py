"""The dataset flags every command that opens a dataset shares (``open_dataset``'s options)."""

from __future__ import annotations

import argparse
from pathlib import Path

from contactflow.data.readers.registry import FORMATS, IMAGE_TRANSFORMS, dataset_options, open_dataset


def add_dataset_arguments(p: argparse.ArgumentParser) -> None:
    """``--format``, ``--calibration``, ``--extrinsics``, ``--image-transform``, ``--intrinsics-size``,
    ``--embodiment``, ``--base-pose`` (docs/readers.md)."""
    g = p.add_argument_group("dataset reading (docs/readers.md)")
    g.add_argument("--format", default="auto", choices=FORMATS,
                   help="dataset format (default: detected from the files)")
    g.add_argument("--calibration", default=None,
                   help="LIBERO (hdf5 or RLDS), LeRobot: calibration JSON; DROID (raw, LeRobot port or RLDS): "
                        "intrinsics.json")
    g.add_argument("--extrinsics", default=None, help="DROID: cam2base_extrinsics.json (replaces the recorded ones; "
                                                       "the only extrinsics of DROID RLDS)")
    g.add_argument("--image-transform", default=None, choices=sorted(IMAGE_TRANSFORMS),
                   help="fix the dataset's image orientation (LIBERO ports rotated 180 degrees: hflip)")
    g.add_argument("--intrinsics-size", default=None, metavar="WxH",
                   help="DROID: the image size the intrinsics refer to when they do not say (default 1280x720)")
    g.add_argument("--embodiment", default=None,
                   help="DROID: the registered embodiment that recorded the data (default droid_panda_robotiq, "
                        "DROID's Franka + Robotiq 2F-85; 'panda' for a Franka hand)")
    g.add_argument("--base-pose", default=None, metavar="X,Y,Z|FILE",
                   help="RLBench, LIBERO RLDS: the robot base in the dataset's world (their files do not store it): "
                        "x,y,z in meters "
                        "(base axes = world axes; --base-pose=-0.3,0,0.75 when x is negative) or a JSON file with "
                        "the 4x4 T_world_base")


def options_from_args(args: argparse.Namespace) -> dict:
    """The ``open_dataset`` keyword arguments the flags give (JSON-serializable)."""
    return dataset_options(getattr(args, "format", None), getattr(args, "calibration", None),
                           getattr(args, "extrinsics", None), getattr(args, "image_transform", None),
                           getattr(args, "intrinsics_size", None), getattr(args, "embodiment", None),
                           getattr(args, "base_pose", None))


def open_from_args(path: str | Path, args: argparse.Namespace):
    """``open_dataset(path, ...)`` with the flags of ``add_dataset_arguments``."""
    return open_dataset(path, **options_from_args(args))


def is_dataset_path(path: str | Path) -> bool:
    """A dataset folder, or a dataset file (LIBERO ``.hdf5``)."""
    path = Path(path)
    return path.is_dir() or (path.is_file() and path.suffix in (".hdf5", ".h5"))
