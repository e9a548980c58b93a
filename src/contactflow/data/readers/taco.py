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
