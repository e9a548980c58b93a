"""``open_dataset``: one call that recognizes a dataset on disk and returns its reader.

Every reader has ``len(ds)``, ``ds.episode_ids`` and ``ds.load_episode(index_or_id) -> Episode``.
"""

from __future__ import annotations

from pathlib import Path

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.data.lerobot import LeRobotDataset
from contactflow.data.readers.droid import DroidLeRobotDataset, DroidRawDataset, find_episode_folders, is_droid_lerobot
from contactflow.data.readers.libero import LiberoDataset, is_libero_file
from contactflow.data.sidecar import read_json

FORMATS = ("auto", "lerobot", "contactflow", "droid_lerobot", "droid_raw", "libero")
"""``contactflow`` is a LeRobot v3.0 dataset with our sidecars (read by the same class)."""


def detect_format(path: str | Path) -> str:
    """The format of the dataset at ``path`` (one of ``FORMATS`` except ``auto``).

    Rules: a folder with ``meta/info.json`` is LeRobot (``droid_lerobot`` when its features are
    DROID's own columns, ``contactflow`` when it has our sidecar index); a folder holding
    ``trajectory.h5`` next to ``metadata_<id>.json`` (itself or below) is raw DROID; an HDF5 file
    with ``/data/demo_<i>`` groups, or a folder of them, is LIBERO.
    """
    path = Path(path)
    if not path.exists():
        raise FileFormatError(path, "not found")
    if path.is_file():
        if is_libero_file(path):
            return "libero"
        raise FileFormatError(path, "not a recognized dataset file (expected a LIBERO .hdf5)")
    info = path / "meta" / "info.json"
    if info.is_file():
        if is_droid_lerobot(read_json(info)):
            return "droid_lerobot"
        return "contactflow" if (path / "contactflow" / "dataset.json").is_file() else "lerobot"
    if (path / "trajectory.h5").is_file():
        return "droid_raw"
    hdf5 = sorted(p for p in path.iterdir() if p.suffix in (".hdf5", ".h5"))
    if hdf5 and all(is_libero_file(p) for p in hdf5):
        return "libero"
    if find_episode_folders(path):
        return "droid_raw"
    raise FileFormatError(path, "not a recognized dataset folder (LeRobot meta/info.json, DROID "
                                "trajectory.h5 + metadata_<id>.json, or LIBERO .hdf5 files)")


def open_dataset(path: str | Path, format: str = "auto", **options):
    """Open the dataset at ``path`` with the reader for its format.

    Args:
        path: dataset folder or file.
        format: one of ``FORMATS``; ``auto`` detects it (``detect_format``).
        **options: reader options: for DROID ``config=DroidConfig(...)``; for LIBERO
            ``calibration=`` (path or dict) and ``open_width=``.

    Returns:
        ``LeRobotDataset``, ``DroidLeRobotDataset``, ``DroidRawDataset`` or ``LiberoDataset``.
    """
    if format not in FORMATS:
        raise ValidationError("format", f"one of {FORMATS}", repr(format))
    fmt = detect_format(path) if format == "auto" else format
    if fmt in ("lerobot", "contactflow"):
        if options:
            raise ValidationError("options", "none for LeRobot datasets", f"{sorted(options)}")
        return LeRobotDataset(path)
    if fmt == "droid_lerobot":
        return DroidLeRobotDataset(path, **options)
    if fmt == "droid_raw":
        return DroidRawDataset(path, **options)
    return LiberoDataset(path, **options)
