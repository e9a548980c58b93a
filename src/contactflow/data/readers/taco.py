"""TACO (Liu et al., CVPR 2024) sequences into Episodes.

Layout (the dataset's README, ``leolyliu/TACO-Instructions``)::

    <root>/Hand_Poses/<triplet>/<sequence>/{left,right}_hand.pkl        frame -> {hand_pose (48,), hand_trans (3,)}
    <root>/Hand_Poses/<triplet>/<sequence>/{left,right}_hand_shape.pkl  {hand_shape (10,)}
    <root>/Object_Poses/<triplet>/<sequence>/{tool,target}_<id>.npy     (T, 4, 4) object -> world, meters
    <root>/Object_Models/<id>_cm.obj                                     meshes in centimeters
    <root>/Allocentric_RGB_Videos/<triplet>/<sequence>/<serial>.mp4      one video per camera
    <root>/Allocentric_Camera_Parameters/<triplet>/<sequence>/calibration.json
                                                                         serial -> {K (3x3), R (3x3), T (3,)}

``<triplet>`` reads ``(action, tool, target)``, e.g. ``(stir, spoon, bowl)``. Conventions: the hand
pickles are MANO parameters for ``manopth.ManoLayer(use_pca=False, flat_hand_mean=True)`` whose
translation is added to the uncentered model (same as :class:`ManoLayer`) and is in meters
(manopth reports vertices in millimeters by scaling its meter output by 1000); manopth uses
``MANO_LEFT.pkl`` as shipped (``metadata["mano_fix_left_shapedirs"]`` is False); meshes are
scaled by 0.01 (``mesh_scale``); calibration ``R, T`` map world to camera
(``x_cam = R x_world + T``, meters) and are inverted to ``T_world_cam``. Frames are the hand
pickle's keys in sorted order, at 30 fps.

The hand pickles hold torch tensors written with ``pickle.dump``; they are read with the
restricted unpickler (:mod:`contactflow.data.safe_pickle`) because a pickle can execute
code when loaded and these files come from a download.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.transforms import invert, make_pose
from contactflow.data.episode import CameraStream, Episode, HandTrack, ObjectTrack
from contactflow.data.frames import VideoFrames
from contactflow.data.readers.listing import ListedEpisodes
from contactflow.data.safe_pickle import load_pickle

TACO_FPS = 30.0
TRIPLET = re.compile(r"^\(\s*([^,]+?)\s*,\s*([^,]+?)\s*,\s*([^,]+?)\s*\)$")


def parse_triplet(triplet: str) -> tuple[str, str, str]:
    """``"(stir, spoon, bowl)"`` -> ``("stir", "spoon", "bowl")`` (action, tool, target)."""
    m = TRIPLET.match(triplet.strip().strip("'\""))
    if not m:
        raise ValidationError("triplet", "'(action, tool, target)'", repr(triplet))
    return m.group(1), m.group(2), m.group(3)


def _hand(seq_dir: Path, side: str) -> tuple[list, HandTrack] | None:
    path = seq_dir / f"{side}_hand.pkl"
    if not path.is_file():
        return None
    frames = load_pickle(path)
    if not isinstance(frames, dict) or not frames:
        raise FileFormatError(path, "expected a non-empty dict frame -> {hand_pose, hand_trans}")
    keys = sorted(frames)
    try:
        pose = np.stack([np.asarray(frames[k]["hand_pose"], np.float64).reshape(48) for k in keys])
        trans = np.stack([np.asarray(frames[k]["hand_trans"], np.float64).reshape(3) for k in keys])
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(path, f"frame entries need hand_pose (48,) and hand_trans (3,): {exc}") from exc
    shape_path = seq_dir / f"{side}_hand_shape.pkl"
    betas = None
    if shape_path.is_file():
        shape = load_pickle(shape_path)
        try:
            betas = np.asarray(shape["hand_shape"], np.float64).reshape(10)
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(shape_path, f"expected {{'hand_shape': (10,)}}: {exc}") from exc
    return keys, HandTrack(side, mano_pose=pose, mano_betas=betas, mano_trans=trans)


def _cameras(root: Path, triplet: str, sequence: str, T: int, serials) -> tuple[dict, list]:
    calib_path = root / "Allocentric_Camera_Parameters" / triplet / sequence / "calibration.json"
    video_dir = root / "Allocentric_RGB_Videos" / triplet / sequence
    if not calib_path.is_file():
        return {}, []
    try:
        calib = json.loads(calib_path.read_text())
    except json.JSONDecodeError as exc:
        raise FileFormatError(calib_path, f"not JSON: {exc}") from exc
    streams, skipped = {}, []
    for serial in (serials or sorted(calib)):
        if serial not in calib:
            raise ValidationError("cameras", f"serials among {sorted(calib)}", repr(serial), calib_path)
        c = calib[serial]
        try:
            K = np.asarray(c["K"], np.float64).reshape(3, 3)
            R = np.asarray(c["R"], np.float64).reshape(3, 3)
            t = np.asarray(c["T"], np.float64).reshape(3)
        except (KeyError, ValueError) as exc:
            raise FileFormatError(calib_path, f"camera {serial} needs K (3x3), R (3x3), T (3,): {exc}") from exc
        video = video_dir / f"{serial}.mp4"
        if not video.is_file():
            skipped.append(serial)
            continue
        frames = VideoFrames(video, 0, T)
        h, w = frames.frame_shape[:2]
        cam = Camera(K, w, h, invert(make_pose(R, t)))
        streams[serial] = CameraStream(serial, cam, frames)
    return streams, skipped


def read_taco(root: str | Path, triplet: str, sequence: str, cameras: list[str] | None = None,
              object_model_dir: str | Path | None = None) -> Episode:
    """Read one TACO sequence (all its allocentric cameras that have a video, or ``cameras``).

    Args:
        root: dataset root (the folder holding ``Hand_Poses`` etc.).
        triplet: e.g. ``"(stir, spoon, bowl)"``.
        sequence: e.g. ``"20231105_019"``.
        cameras: camera serials to load (default all with a calibration and a video).
        object_model_dir: folder of ``<id>_cm.obj`` (default ``<root>/Object_Models``).

    Raises:
        FileFormatError: a file is missing or malformed.
    """
    root = Path(root)
    action, tool, target = parse_triplet(triplet)
    hand_dir = root / "Hand_Poses" / triplet / sequence
    if not hand_dir.is_dir():
        raise FileFormatError(hand_dir, "TACO hand-pose folder not found")
    hands, keys = {}, None
    for side in ("right", "left"):
        got = _hand(hand_dir, side)
        if got is not None:
            k, track = got
            if keys is not None and len(k) != len(keys):
                raise FileFormatError(hand_dir, f"left and right hands have {len(keys)} and {len(k)} frames")
            keys, hands[side] = k, track
    if not hands:
        raise FileFormatError(hand_dir, "no right_hand.pkl or left_hand.pkl")
    T = len(keys)
    obj_dir = root / "Object_Poses" / triplet / sequence
    models = Path(object_model_dir) if object_model_dir is not None else root / "Object_Models"
    objects = {}
    for role, noun in (("tool", tool), ("target", target)):
        files = sorted(obj_dir.glob(f"{role}_*.npy"))
        if not files:
            continue
        path = files[0]
        obj_id = path.stem[len(role) + 1:]
        poses = np.load(path, allow_pickle=False).astype(np.float64)
        if poses.shape != (T, 4, 4):
            raise FileFormatError(path, f"expected ({T}, 4, 4) object poses (one per hand frame), found {poses.shape}")
        mesh = models / f"{obj_id}_cm.obj"
        name = noun if noun not in objects else f"{role}_{noun}"
        objects[name] = ObjectTrack(name, poses, str(mesh) if mesh.is_file() else None, 0.01)
    streams, skipped = _cameras(root, triplet, sequence, T, cameras)
    return Episode(
        f"taco/{triplet}/{sequence}", TACO_FPS, f"{action} the {target} with the {tool}", cameras=streams,
        objects=objects, hands=hands, timestamps=np.arange(T) / TACO_FPS,
        metadata={"source": "TACO", "triplet": triplet, "sequence": sequence, "frame_keys": [str(k) for k in keys],
                  "mano_flat_hand_mean": True, "mano_trans_origin": {s: "model" for s in hands},
                  "mano_fix_left_shapedirs": False,
                  "cameras_without_video": skipped,
                  "object_ids": {n: Path(o.mesh_path).stem if o.mesh_path else None for n, o in objects.items()}},
    )


def is_taco_root(path: str | Path) -> bool:
    """A TACO root: a folder holding ``Hand_Poses/`` and ``Allocentric_Camera_Parameters/``."""
    path = Path(path)
    return (path / "Hand_Poses").is_dir() and (path / "Allocentric_Camera_Parameters").is_dir()


class TacoDataset(ListedEpisodes):
    """A TACO root as a dataset of views: one episode per (sequence, allocentric camera).

    The paper treats every view of a human demonstration as a separate sample, so each camera
    that has a calibration and a video is its own episode, id ``taco/<triplet>/<sequence>/<serial>``
    (e.g. ``taco/(stir, spoon, bowl)/20231105_019/22070938``), holding only that camera.
    Sequences are the ``Hand_Poses/<triplet>/<sequence>/`` folders (``triplets``: only these).
    Views without a video are left out and listed in ``views_without_video``.
    """

    fps = TACO_FPS

    episode_noun = "TACO view ids"

    def __init__(self, root: str | Path, triplets: list[str] | None = None,
                 object_model_dir: str | Path | None = None):
        self.root = Path(root)
        if not is_taco_root(self.root):
            raise FileFormatError(self.root, "not a TACO root (expected Hand_Poses/ and "
                                             "Allocentric_Camera_Parameters/ folders)")
        self.object_model_dir = object_model_dir
        self._views: list[tuple[str, str, str]] = []
        self.views_without_video: list[str] = []
        for tdir in sorted(p for p in (self.root / "Hand_Poses").iterdir() if p.is_dir()):
            if triplets is not None and tdir.name not in triplets:
                continue
            parse_triplet(tdir.name)
            for sdir in sorted(p for p in tdir.iterdir() if p.is_dir()):
                calib = self.root / "Allocentric_Camera_Parameters" / tdir.name / sdir.name / "calibration.json"
                if not calib.is_file():
                    raise FileFormatError(calib, "TACO calibration not found for this sequence")
                try:
                    serials = sorted(json.loads(calib.read_text()))
                except (json.JSONDecodeError, TypeError) as exc:
                    raise FileFormatError(calib, f"not a JSON mapping serial -> camera: {exc}") from exc
                videos = self.root / "Allocentric_RGB_Videos" / tdir.name / sdir.name
                for serial in serials:
                    view = (tdir.name, sdir.name, serial)
                    if (videos / f"{serial}.mp4").is_file():
                        self._views.append(view)
                    else:
                        self.views_without_video.append(self._id(view))
        if not self._views:
            raise FileFormatError(self.root, "no TACO sequence with a calibrated camera video "
                                             "(Allocentric_RGB_Videos/<triplet>/<sequence>/<serial>.mp4)")
        self._ids = [self._id(v) for v in self._views]
        self._lengths: dict[tuple[str, str], int] = {}

    @staticmethod
    def _id(view: tuple[str, str, str]) -> str:
        return f"taco/{view[0]}/{view[1]}/{view[2]}"

    def _view(self, index_or_id: int | str) -> tuple[str, str, str]:
        return self._views[self._index(index_or_id, self.root)]

    def episode_length(self, index_or_id: int | str) -> int:
        """Frames of a view: the hand pickle's frame count (no video decoded)."""
        triplet, sequence, _ = self._view(index_or_id)
        if (triplet, sequence) not in self._lengths:
            hand_dir = self.root / "Hand_Poses" / triplet / sequence
            for side in ("right", "left"):
                path = hand_dir / f"{side}_hand.pkl"
                if path.is_file():
                    frames = load_pickle(path)
                    if not isinstance(frames, dict):
                        raise FileFormatError(path, "expected a dict frame -> {hand_pose, hand_trans}")
                    self._lengths[(triplet, sequence)] = len(frames)
                    break
            else:
                raise FileFormatError(hand_dir, "no right_hand.pkl or left_hand.pkl")
        return self._lengths[(triplet, sequence)]

    def load_episode(self, index_or_id: int | str) -> Episode:
        """One view: the sequence read by :func:`read_taco` with only this camera."""
        view = self._view(index_or_id)
        ep = read_taco(self.root, view[0], view[1], cameras=[view[2]], object_model_dir=self.object_model_dir)
        ep.episode_id = self._id(view)
        ep.metadata["camera"] = view[2]
        return ep

    def __repr__(self) -> str:
        return f"TacoDataset({str(self.root)!r}, {len(self)} views)"
