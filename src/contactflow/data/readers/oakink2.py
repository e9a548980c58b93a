"""OakInk2 (Zhan et al., CVPR 2024) sequences into Episodes (preview annotations).

Layout (``oakink/OakInk2-PreviewTool``)::

    <root>/anno_preview/<seq_token>.pkl
        mocap_frame_id_list   frame ids of the annotation
        frame_id_list         frame ids of the camera images (default: the mocap ids)
        obj_list              object ids
        obj_transf            obj id -> frame id -> (4, 4) object -> world, meters
        raw_mano              frame id -> {rh__pose_coeffs (1, 16, 4) quaternions wxyz,
                                           rh__tsl (1, 3), rh__betas (1, 10), lh__...}
        cam_selection         camera names, cam_intr / cam_extr: cam -> frame id -> (3, 3) / (4, 4)
    <root>/object_preview/align_ds/<obj id>/<mesh>.obj|.ply   object meshes, meters
    <root>/data/<seq_token>/<camera>/<frame id>.png|.jpg        images (optional here)

Conventions: MANO parameters are for manotorch's ``ManoLayer(rot_mode="quat", use_pca=False,
flat_hand_mean=True, center_idx=0)``: per-joint quaternions (w, x, y, z) converted here to
axis-angle, and with ``center_idx=0`` the translation ``tsl`` is the *wrist* position (the
episode's ``metadata["mano_trans_origin"]`` says ``"wrist"``; the human pipeline converts it).
manotorch always negates the x components of the left model's shape blendshapes (the
official ``MANO_LEFT.pkl`` sign bug), so ``metadata["mano_fix_left_shapedirs"]`` is True.
``cam_extr`` is world -> camera and is inverted to ``T_world_cam``; all lengths are meters. The
episode's frames are ``frame_id_list``; a camera whose images are missing is left out (listed in
``metadata["cameras_without_images"]``). The pickle holds torch tensors and is read with the
restricted unpickler (see :mod:`contactflow.data.safe_pickle` for why).
"""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
from scipy.spatial.transform import Rotation

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.transforms import invert
from contactflow.data.episode import CameraStream, Episode, HandTrack, ObjectTrack
from contactflow.data.frames import ArrayFrames
from contactflow.data.readers.listing import ListedEpisodes
from contactflow.data.safe_pickle import load_pickle

OAKINK2_FPS = 30.0
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def quat_wxyz_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3) axis-angle."""
    q = np.asarray(q, np.float64)
    flat = q.reshape(-1, 4)
    return Rotation.from_quat(flat[:, [1, 2, 3, 0]]).as_rotvec().reshape(q.shape[:-1] + (3,))


def _find_mesh(root: Path, obj_id: str) -> str | None:
    d = root / "object_preview" / "align_ds" / obj_id
    if not d.is_dir():
        return None
    found = sorted(p for p in d.iterdir() if p.suffix.lower() in (".obj", ".ply"))
    return str(found[0]) if found else None


def _images(root: Path, seq_token: str, cam: str, frame_ids: list) -> np.ndarray | None:
    d = root / "data" / seq_token / cam
    if not d.is_dir():
        return None
    by_id = {}
    for p in d.iterdir():
        if p.suffix.lower() in IMAGE_SUFFIXES and p.stem.isdigit():
            by_id[int(p.stem)] = p
    if any(int(f) not in by_id for f in frame_ids):
        return None

    return np.stack([np.asarray(iio.imread(by_id[int(f)]))[..., :3] for f in frame_ids]).astype(np.uint8)


def read_oakink2(root: str | Path, seq_token: str, cameras: list[str] | None = None) -> Episode:
    """Read one OakInk2 sequence from its preview annotation.

    Args:
        root: dataset root (holding ``anno_preview``).
        seq_token: sequence token (the ``seq_key`` with ``/`` replaced by ``++``).
        cameras: camera names to load (default ``cam_selection`` / all in ``cam_extr``).
    """
    root = Path(root)
    path = root / "anno_preview" / f"{seq_token}.pkl"
    anno = load_pickle(path)
    try:
        mocap_ids = list(anno["mocap_frame_id_list"])
        frame_ids = list(anno.get("frame_id_list", mocap_ids))
        raw_mano = anno["raw_mano"]
        obj_transf = anno["obj_transf"]
        obj_list = list(anno.get("obj_list", obj_transf.keys()))
    except (KeyError, TypeError) as exc:
        raise FileFormatError(path, f"not an OakInk2 preview annotation (missing {exc})") from exc
    T = len(frame_ids)
    if T == 0:
        raise FileFormatError(path, "empty frame_id_list")
    missing = [f for f in frame_ids if f not in raw_mano]
    if missing:
        raise FileFormatError(path, f"raw_mano has no entry for frames {missing[:5]}")
    hands = {}
    for prefix, side in (("rh", "right"), ("lh", "left")):
        key = f"{prefix}__pose_coeffs"
        if key not in raw_mano[frame_ids[0]]:
            continue
        try:
            quats = np.stack([np.asarray(raw_mano[f][key], np.float64).reshape(16, 4) for f in frame_ids])
            tsl = np.stack([np.asarray(raw_mano[f][f"{prefix}__tsl"], np.float64).reshape(3) for f in frame_ids])
            betas = np.asarray(raw_mano[frame_ids[0]][f"{prefix}__betas"], np.float64).reshape(10)
        except (KeyError, ValueError) as exc:
            raise FileFormatError(path, f"raw_mano {prefix}: {exc}") from exc
        hands[side] = HandTrack(side, mano_pose=quat_wxyz_to_axis_angle(quats).reshape(T, 48), mano_betas=betas,
                                mano_trans=tsl)
    objects = {}
    for obj_id in obj_list:
        track = obj_transf.get(obj_id)
        if track is None or any(f not in track for f in frame_ids):
            continue
        poses = np.stack([np.asarray(track[f], np.float64).reshape(4, 4) for f in frame_ids])
        objects[obj_id] = ObjectTrack(obj_id, poses, _find_mesh(root, obj_id))
    streams, no_images = {}, []
    extr, intr = anno.get("cam_extr", {}), anno.get("cam_intr", {})
    names = cameras or list(anno.get("cam_selection", extr.keys()))
    for cam in names:
        if cam not in extr or cam not in intr:
            raise ValidationError("cameras", f"names among {sorted(extr)}", repr(cam), path)
        try:
            T_cam_world = [np.asarray(extr[cam][f], np.float64).reshape(4, 4) for f in frame_ids]
            K = np.asarray(intr[cam][frame_ids[0]], np.float64).reshape(3, 3)
        except (KeyError, ValueError) as exc:
            raise FileFormatError(path, f"camera {cam}: {exc}") from exc
        rgb = _images(root, seq_token, cam, frame_ids)
        if rgb is None:
            no_images.append(cam)
            continue
        poses = np.stack([invert(p) for p in T_cam_world])
        static = np.allclose(poses, poses[:1], atol=1e-9)
        h, w = rgb.shape[1:3]
        streams[cam] = CameraStream(cam, Camera(K, w, h, poses[0]), ArrayFrames(rgb, f"{cam}.rgb"),
                                    poses=None if static else poses)
    return Episode(
        f"oakink2/{seq_token}", OAKINK2_FPS, "", cameras=streams, objects=objects, hands=hands,
        timestamps=np.arange(T) / OAKINK2_FPS,
        metadata={"source": "OakInk2", "seq_token": seq_token, "frame_ids": [int(f) for f in frame_ids],
                  "mano_flat_hand_mean": True, "mano_trans_origin": {s: "wrist" for s in hands},
                  "mano_fix_left_shapedirs": True,
                  "cameras_without_images": no_images},
    )


def is_oakink2_root(path: str | Path) -> bool:
    """An OakInk2 root: a folder holding ``anno_preview/`` with ``<seq_token>.pkl`` files."""
    d = Path(path) / "anno_preview"
    return d.is_dir() and any(p.suffix == ".pkl" for p in d.iterdir())


class OakInk2Dataset(ListedEpisodes):
    """An OakInk2 root as a dataset of views: one episode per (sequence, camera with images).

    Sequences are the ``anno_preview/<seq_token>.pkl`` files; the views of a sequence are the
    camera folders ``data/<seq_token>/<camera>/`` (each view is a separate sample, as in the
    paper), id ``oakink2/<seq_token>/<camera>``, holding only that camera. Sequences without an
    image folder are listed in ``sequences_without_images``. A view whose camera is not in the
    annotation, or whose images do not cover the annotated frames, fails when loaded, naming it.
    """

    fps = OAKINK2_FPS

    episode_noun = "OakInk2 view ids"

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not is_oakink2_root(self.root):
            raise FileFormatError(self.root, "not an OakInk2 root (expected anno_preview/<seq_token>.pkl files)")
        self._views: list[tuple[str, str]] = []
        self.sequences_without_images: list[str] = []
        for anno in sorted(p for p in (self.root / "anno_preview").iterdir() if p.suffix == ".pkl"):
            d = self.root / "data" / anno.stem
            cams = sorted(p.name for p in d.iterdir() if p.is_dir()) if d.is_dir() else []
            if not cams:
                self.sequences_without_images.append(anno.stem)
            self._views.extend((anno.stem, cam) for cam in cams)
        if not self._views:
            raise FileFormatError(self.root / "data", "no OakInk2 sequence with images "
                                                      "(data/<seq_token>/<camera>/<frame id>.png)")
        self._ids = [f"oakink2/{s}/{c}" for s, c in self._views]
        self._lengths: dict[str, int] = {}

    def _view(self, index_or_id: int | str) -> tuple[str, str]:
        return self._views[self._index(index_or_id, self.root)]

    def episode_length(self, index_or_id: int | str) -> int:
        """Frames of a view: the annotation's ``frame_id_list`` (no image decoded)."""
        seq, _ = self._view(index_or_id)
        if seq not in self._lengths:
            path = self.root / "anno_preview" / f"{seq}.pkl"
            anno = load_pickle(path)
            try:
                self._lengths[seq] = len(anno.get("frame_id_list", anno["mocap_frame_id_list"]))
            except (KeyError, TypeError, AttributeError) as exc:
                raise FileFormatError(path, f"not an OakInk2 preview annotation (missing {exc})") from exc
        return self._lengths[seq]

    def load_episode(self, index_or_id: int | str) -> Episode:
        """One view: :func:`read_oakink2` with only this camera."""
        seq, cam = self._view(index_or_id)
        ep = read_oakink2(self.root, seq, cameras=[cam])
        if cam not in ep.cameras:
            raise FileFormatError(self.root / "data" / seq / cam,
                                  "images missing for some annotated frames (frame_id_list)")
        ep.episode_id = f"oakink2/{seq}/{cam}"
        ep.metadata["camera"] = cam
        return ep

    def __repr__(self) -> str:
        return f"OakInk2Dataset({str(self.root)!r}, {len(self)} views)"
