"""``open_dataset``: one call that recognizes a dataset on disk and returns its reader.

Every reader has ``len(ds)``, ``ds.episode_ids`` and ``ds.load_episode(index_or_id) -> Episode``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.data.calibration import calibrate_episode, read_calibration
from contactflow.data.lerobot import LeRobotDataset
from contactflow.data.readers.agibot import AgiBotDataset, is_agibot_root
from contactflow.data.readers.droid import (
    DroidConfig,
    DroidLeRobotDataset,
    DroidRawDataset,
    find_episode_folders,
    is_droid_lerobot,
)
from contactflow.data.readers.libero import LiberoDataset, is_libero_file
from contactflow.data.readers.oakink2 import OakInk2Dataset, is_oakink2_root
from contactflow.data.readers.rlbench import RLBenchDataset, is_rlbench_root
from contactflow.data.readers.rlds import READERS as RLDS_READERS
from contactflow.data.readers.rlds import detect_rlds, find_rlds_root, rlds_libero_evidence
from contactflow.data.readers.taco import TacoDataset, is_taco_root
from contactflow.data.sidecar import read_json

FORMATS = ("auto", "lerobot", "contactflow", "droid_lerobot", "droid_raw", "libero", "taco", "oakink2",
           "rlbench", "agibot", "rlds_libero", "rlds_droid", "rlds")
"""``contactflow`` is a LeRobot v3.0 dataset with our sidecars (read by the same class)."""

HUMAN_FORMATS = ("taco", "oakink2")
"""Human-demonstration datasets (episodes with hands, no robot): one episode per camera view."""


def detect_format(path: str | Path) -> str:
    """The format of the dataset at ``path`` (one of ``FORMATS`` except ``auto``).

    Rules: a folder with ``meta/info.json`` is LeRobot (``droid_lerobot`` when its features are
    DROID's own columns, ``contactflow`` when it has our sidecar index); a folder holding
    ``trajectory.h5`` next to ``metadata_<id>.json`` (itself or below) is raw DROID; an HDF5 file
    with ``/data/demo_<i>`` groups, or a folder of them, is LIBERO; a folder with ``Hand_Poses/``
    and ``Allocentric_Camera_Parameters/`` is TACO; one with ``anno_preview/*.pkl`` is OakInk2; one
    holding ``[<task>/]variation<N>/episodes/episode<K>/low_dim_obs.pkl`` (or that file itself) is
    RLBench; one with ``observations/`` and ``proprio_stats/<task>/<episode>/proprio_stats.h5`` is
    AgiBot World; a TFDS prepared folder (``features.json`` + ``dataset_info.json``, itself or in a
    version subfolder) is RLDS: ``rlds_droid`` / ``rlds_libero`` when its features are DROID's /
    OpenVLA's LIBERO ones, else ``rlds``.
    """
    path = Path(path)
    if not path.exists():
        raise FileFormatError(path, "not found")
    if path.is_file():
        if is_libero_file(path):
            return "libero"
        if ".tfrecord" in path.name:
            raise FileFormatError(path, "an RLDS shard: give its folder (<name>/<version>/ with features.json and "
                                        "dataset_info.json)")
        raise FileFormatError(path, "not a recognized dataset file (expected a LIBERO .hdf5)")
    info = path / "meta" / "info.json"
    if info.is_file():
        if is_droid_lerobot(read_json(info)):
            return "droid_lerobot"
        return "contactflow" if (path / "contactflow" / "dataset.json").is_file() else "lerobot"
    if (path / "trajectory.h5").is_file():
        return "droid_raw"
    rlds = detect_rlds(path)
    if rlds is not None:
        return rlds
    if is_taco_root(path):
        return "taco"
    if is_oakink2_root(path):
        return "oakink2"
    if is_rlbench_root(path):
        return "rlbench"
    if is_agibot_root(path):
        return "agibot"
    hdf5 = sorted(p for p in path.iterdir() if p.suffix in (".hdf5", ".h5"))
    if hdf5 and all(is_libero_file(p) for p in hdf5):
        return "libero"
    if find_episode_folders(path):
        return "droid_raw"
    raise FileFormatError(path, "not a recognized dataset folder (LeRobot meta/info.json, DROID "
                                "trajectory.h5 + metadata_<id>.json, LIBERO .hdf5 files, TACO Hand_Poses/ + "
                                "Allocentric_Camera_Parameters/, OakInk2 anno_preview/, RLBench variation<N>/episodes/"
                                "episode<K>/low_dim_obs.pkl, AgiBot World observations/ + proprio_stats/, "
                                "or RLDS <name>/<version>/features.json + dataset_info.json)")


IMAGE_TRANSFORMS = {"none": lambda a: a, "vflip": lambda a: a[::-1], "hflip": lambda a: a[:, ::-1],
                    "rot180": lambda a: a[::-1, ::-1]}
"""Fixes of a dataset's image orientation applied to every frame (RGB, depth, segmentation)."""


LIBERO_PORT_FIX = ("--image-transform hflip (image_transform='hflip') for a port made from OpenVLA's regenerated "
                   "LIBERO RLDS (physical-intelligence/libero, lerobot/libero_*: images stored rotated 180 degrees "
                   "from robosuite's, i.e. mirrored against its camera model), or --image-transform none for one "
                   "written upright in robosuite's camera convention; nothing in the files says which "
                   "(docs/readers.md, LIBERO ports)")


RLDS_LIBERO_FIX = ("--image-transform hflip (image_transform='hflip') for OpenVLA's regenerated LIBERO RLDS "
                   "(libero_*_no_noops: images stored rotated 180 degrees from robosuite's, i.e. mirrored against "
                   "its camera model), or --image-transform none for LIBERO RLDS written upright in robosuite's "
                   "camera convention; nothing in the files says which (docs/readers.md, RLDS)")


def libero_port_evidence(path: str | Path) -> str | None:
    """Why the LeRobot dataset at ``path`` looks like a port of LIBERO, or None.

    Evidence from the metadata only: image features named ``image`` and ``wrist_image`` (the
    OpenVLA LIBERO RLDS cameras, kept by its LeRobot ports, bare or as ``observation.images.*``),
    or ``libero`` in the dataset folder's name (``lerobot/libero_10_image``,
    ``physical-intelligence/libero``). Whether such a port's images are rotated cannot be read
    from it (a mirror looks like any other scene), so ``open_dataset`` asks for the transform.
    """
    path = Path(path)
    info = path / "meta" / "info.json"
    feats = (read_json(info).get("features") or {}) if info.is_file() else {}
    images = {k.split(".")[-1]: k for k, v in feats.items()
              if isinstance(v, dict) and v.get("dtype") in ("video", "image")}
    if "image" in images and "wrist_image" in images:
        return (f"its image features {images['image']!r} and {images['wrist_image']!r} are the OpenVLA LIBERO "
                "RLDS cameras")
    if "libero" in path.resolve().name.lower():
        return f"its folder is named {path.resolve().name!r}"
    return None


def open_dataset(path: str | Path, format: str | None = "auto", *, calibration=None, extrinsics=None,
                 image_transform: str | None = None, intrinsics_size=None, embodiment: str | None = None,
                 **options):
    """Open the dataset at ``path`` with the reader for its format.

    Args:
        path: dataset folder or file.
        format: one of ``FORMATS``; ``auto`` (or None) detects it (``detect_format``).
        calibration: the calibration the format needs from the user: for LIBERO and LeRobot
            datasets a calibration JSON (``data.calibration.read_calibration``; static cameras only
            for LeRobot unless it records ``observation.ee_pose``), for DROID its ``intrinsics.json``
            (``DroidConfig.intrinsics_path``). Ours (``contactflow``) carry theirs in the sidecars.
        extrinsics: DROID's ``cam2base_extrinsics.json`` (``DroidConfig.extrinsics_path``).
        intrinsics_size: DROID: ``(width, height)`` the intrinsics refer to when they do not say
            (``DroidConfig.intrinsics_size``; default 1280x720).
        embodiment: DROID: the registered embodiment that recorded the data
            (``DroidConfig.embodiment``; default ``droid_panda_robotiq``).
        image_transform: one of ``IMAGE_TRANSFORMS`` applied to every frame (e.g. ``"hflip"`` for
            LIBERO ports rotated by 180 degrees, docs/readers.md); None / ``"none"`` keeps them.
            A LeRobot dataset that looks like a LIBERO port (``libero_port_evidence``) needs it
            given (``"hflip"`` or ``"none"``): None raises a ValidationError naming both; so does
            an RLDS dataset of LIBERO (``rlds.rlds_libero_evidence``).
        **options: further reader options: for DROID ``config=DroidConfig(...)``; for LIBERO
            ``open_width=``; for TACO ``triplets=``, ``object_model_dir=``; for RLBench ``base_pose=``,
            ``fps=``; for AgiBot World ``arm=``, ``gripper_closed_at=``; for RLDS ``split=``, ``fps=``
            (``rlds``), ``base_pose=`` (``rlds_libero``), ``config=DroidConfig(...)`` (``rlds_droid``).

    Returns:
        ``LeRobotDataset``, ``DroidLeRobotDataset``, ``DroidRawDataset``, ``LiberoDataset``,
        ``TacoDataset``, ``OakInk2Dataset`` (one episode per camera view), ``RLBenchDataset``,
        ``AgiBotDataset`` or ``RldsDataset`` / ``RldsLiberoDataset`` / ``RldsDroidDataset``
        (wrapped in ``TransformedDataset`` when ``image_transform`` is given). Every reader has
        ``len``, ``episode_ids`` and ``load_episode``; ``episode_length(ds, key)`` gives a
        length without decoding frames.
    """
    format = format or "auto"
    if format not in FORMATS:
        raise ValidationError("format", f"one of {FORMATS}", repr(format))
    transform = image_transform or "none"
    if transform not in IMAGE_TRANSFORMS:
        raise ValidationError("image_transform", f"one of {sorted(IMAGE_TRANSFORMS)}", repr(image_transform))
    fmt = detect_format(path) if format == "auto" else format
    if fmt == "lerobot" and image_transform is None:
        evidence = libero_port_evidence(path)
        if evidence:
            raise ValidationError("image_transform (--image-transform)", LIBERO_PORT_FIX,
                                  f"none given, and the dataset looks like a LIBERO port ({evidence})",
                                  Path(path) / "meta" / "info.json")
    if fmt in ("rlds", "rlds_libero") and image_transform is None:
        evidence = rlds_libero_evidence(path)
        if evidence:
            root = find_rlds_root(path)
            raise ValidationError("image_transform (--image-transform)", RLDS_LIBERO_FIX,
                                  f"none given, and the dataset is a LIBERO RLDS ({evidence})",
                                  (root or Path(path)) / "features.json")
    droid = {k: v for k, v in (("intrinsics_size", intrinsics_size), ("embodiment", embodiment)) if v is not None}
    if droid:
        if fmt not in ("droid_lerobot", "droid_raw", "rlds_droid"):
            raise ValidationError(f"{', '.join(sorted(droid))}", f"none for a {fmt} dataset (DROID only)",
                                  repr(droid), path)
        if "intrinsics_size" in droid:
            droid["intrinsics_size"] = parse_size(droid["intrinsics_size"])
        config = options.pop("config", None) or DroidConfig()
        options["config"] = dataclasses.replace(config, **droid)
    if "base_pose" in options:
        if fmt not in ("rlbench", "rlds_libero"):
            raise ValidationError("base_pose (--base-pose)", f"none for a {fmt} dataset (RLBench and LIBERO "
                                  "RLDS only)",
                                  "a base pose", path)
        options["base_pose"] = parse_base_pose(options["base_pose"])
    ds = _open(path, fmt, calibration, extrinsics, options)
    return ds if transform == "none" else TransformedDataset(ds, transform)


def _open(path, fmt: str, calibration, extrinsics, options: dict):
    if fmt in ("droid_lerobot", "droid_raw", "rlds_droid") and (calibration is not None or extrinsics is not None):
        config = options.pop("config", None) or DroidConfig()
        options["config"] = dataclasses.replace(
            config, intrinsics_path=calibration if calibration is not None else config.intrinsics_path,
            extrinsics_path=extrinsics if extrinsics is not None else config.extrinsics_path)
    elif extrinsics is not None:
        raise ValidationError("extrinsics", f"none for a {fmt} dataset (DROID only)", repr(str(extrinsics)))
    elif calibration is not None:
        if fmt not in ("libero", "lerobot", "rlds", "rlds_libero"):
            raise ValidationError("calibration", f"none for a {fmt} dataset (it carries its own calibration; "
                                                 "--calibration is for LIBERO, LeRobot, RLDS and DROID)",
                                  repr(str(calibration)))
        options["calibration"] = calibration
    if fmt in ("lerobot", "contactflow"):
        cal = options.pop("calibration", None)
        if options:
            raise ValidationError("options", "none for LeRobot datasets", f"{sorted(options)}")
        ds = LeRobotDataset(path)
        return ds if cal is None else CalibratedDataset(ds, cal)
    if fmt == "droid_lerobot":
        return DroidLeRobotDataset(path, **options)
    if fmt == "droid_raw":
        return DroidRawDataset(path, **options)
    if fmt == "taco":
        return TacoDataset(path, **options)
    if fmt == "oakink2":
        return OakInk2Dataset(path, **options)
    if fmt == "rlbench":
        return RLBenchDataset(path, **options)
    if fmt == "agibot":
        return AgiBotDataset(path, **options)
    if fmt in RLDS_READERS:
        return RLDS_READERS[fmt](path, **options)
    return LiberoDataset(path, **options)


class _MappedDataset:
    """A reader whose episodes pass through ``_apply`` as they are loaded; everything else is the
    wrapped reader's."""

    def __init__(self, dataset):
        self.dataset = dataset

    def __getattr__(self, name):
        return getattr(self.dataset, name)

    def __len__(self) -> int:
        return len(self.dataset)

    def __iter__(self):
        for i in range(len(self)):
            yield self.load_episode(i)

    def load_episode(self, index_or_id):
        return self._apply(self.dataset.load_episode(index_or_id))


class CalibratedDataset(_MappedDataset):
    """A reader whose episodes' cameras get a user calibration (``data.calibration``): LeRobot
    datasets, which store no camera model."""

    def __init__(self, dataset, calibration):
        super().__init__(dataset)
        self.source = calibration if isinstance(calibration, (str, Path)) else "calibration"
        self.calibration = read_calibration(calibration)

    def _apply(self, ep):
        return calibrate_episode(ep, self.calibration, self.source)

    def __repr__(self) -> str:
        return f"CalibratedDataset({self.dataset!r}, {str(self.source)!r})"


class _TransformedFrames:
    """A FrameSource whose frames are flipped or rotated on access."""

    def __init__(self, source, transform: str):
        self.source, self.transform, self._f = source, transform, IMAGE_TRANSFORMS[transform]

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, t: int) -> np.ndarray:
        return np.ascontiguousarray(self._f(np.asarray(self.source[t])))

    @property
    def frame_shape(self) -> tuple[int, ...]:
        return tuple(self.source.frame_shape)

    def read_all(self) -> np.ndarray:
        return np.stack([self[t] for t in range(len(self))]) if len(self) else self.source.read_all()


class TransformedDataset(_MappedDataset):
    """A reader whose episodes' frames (RGB, depth, segmentation) get one of ``IMAGE_TRANSFORMS``.

    Flips and 180-degree rotations keep the image size, so the camera models are left alone:
    they describe the transformed (corrected) images. ``episode.metadata["image_transform"]``
    records what was applied.
    """

    def __init__(self, dataset, transform: str):
        super().__init__(dataset)
        self.transform = transform

    def _apply(self, ep):
        for name, stream in list(ep.cameras.items()):
            ep.cameras[name] = dataclasses.replace(stream, **{
                k: _TransformedFrames(getattr(stream, k), self.transform)
                for k in ("rgb", "depth", "segmentation") if getattr(stream, k) is not None})
        ep.metadata["image_transform"] = self.transform
        return ep

    def __repr__(self) -> str:
        return f"TransformedDataset({self.dataset!r}, {self.transform!r})"


def episode_length(dataset, index_or_id) -> int:
    """Frames of one episode, from the metadata where the reader has it (no frames decoded)."""
    inner = dataset
    while isinstance(inner, (TransformedDataset, CalibratedDataset)):
        inner = inner.dataset
    if hasattr(inner, "entry"):
        return int(inner.entry(index_or_id).length)
    if hasattr(inner, "episode_length"):
        return int(inner.episode_length(index_or_id))
    return int(inner.load_episode(index_or_id).num_frames)


def parse_size(value) -> tuple[int, int]:
    """``"128x72"``, ``[128, 72]`` or ``(128, 72)`` -> ``(128, 72)`` (width, height)."""
    try:
        parts = value.lower().split("x") if isinstance(value, str) else list(value)
        w, h = (int(p) for p in parts)
    except (TypeError, ValueError, AttributeError) as exc:
        raise ValidationError("intrinsics_size (--intrinsics-size)", "WIDTHxHEIGHT, e.g. 1280x720",
                              repr(value)) from exc
    if w <= 0 or h <= 0:
        raise ValidationError("intrinsics_size (--intrinsics-size)", "positive width and height", repr(value))
    return w, h


def parse_base_pose(value) -> list:
    """RLBench's robot base in its world (``T_world_base``, 4x4 as nested lists) from ``"x,y,z"`` (a
    translation, base axes = world axes, meters), a JSON file holding a 4x4 matrix, or a 4x4 array."""
    field = "base_pose (--base-pose)"
    want = "x,y,z in meters, or a JSON file with a 4x4 T_world_base"
    if isinstance(value, (str, Path)) and Path(value).is_file():
        try:
            value = json.loads(Path(value).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise FileFormatError(value, f"not a JSON 4x4 matrix ({exc})") from exc
    if isinstance(value, str):
        try:
            xyz = [float(v) for v in value.split(",")]
        except ValueError as exc:
            raise ValidationError(field, want, repr(value)) from exc
        if len(xyz) != 3:
            raise ValidationError(field, want, repr(value))
        T = np.eye(4)
        T[:3, 3] = xyz
        return T.tolist()
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValidationError(field, want, f"shape {T.shape}" if T.shape != (4, 4) else repr(T.tolist()))
    return T.tolist()


def dataset_options(format: str | None = None, calibration=None, extrinsics=None, image_transform=None,
                    intrinsics_size=None, embodiment=None, base_pose=None) -> dict:
    """The keyword arguments of ``open_dataset`` as a JSON-serializable dict (what configs store)."""
    out = {"format": format or "auto"}
    if base_pose is not None:
        out["base_pose"] = parse_base_pose(base_pose)
    for k, v in (("calibration", calibration), ("extrinsics", extrinsics), ("image_transform", image_transform),
                 ("embodiment", embodiment)):
        if v is not None:
            out[k] = str(v)
    if intrinsics_size is not None:
        out["intrinsics_size"] = list(parse_size(intrinsics_size))
    return out
