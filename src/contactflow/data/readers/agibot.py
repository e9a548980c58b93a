"""AgiBot World (Alpha / Beta release layout) read as Episodes.

Layout (the dataset card of ``agibot-world/AgiBotWorld-Alpha``; the ``parameters/.../parameters/
camera`` nesting is what the release tars extract to, and is also accepted without the inner
``parameters``)::

    task_info/task_<task_id>.json           [{"episode_id", "task_name", "init_scene_text",
                                              "label_info": {"action_config": [...]}}, ...]
    observations/<task_id>/<episode_id>/videos/<cam>_color.mp4      head, hand_left, hand_right
                                                                    (+ fisheye views, not read)
    observations/<task_id>/<episode_id>/depth/<cam>_depth_*.png     uint16 millimeters (head)
    parameters/<task_id>/<episode_id>/[parameters/]camera/<cam>_intrinsic_params.json
                                             {"intrinsic": {"fx", "fy", "ppx", "ppy"}}
    parameters/<task_id>/<episode_id>/[parameters/]camera/<cam>_extrinsic_params_aligned.json
                                             one entry per frame: {"extrinsic": {"rotation_matrix"
                                             (3x3), "translation_vector" (3)}}, camera -> world
    proprio_stats/<task_id>/<episode_id>/proprio_stats.h5
        state/joint/position (T, 14) rad    left arm joints 0-6, right arm joints 0-6
        state/effector/position (T, 2)      left, right gripper
        state/end/position (T, 2, 3) m      left, right end flange
        state/end/orientation (T, 2, 4)     quaternions x, y, z, w
        timestamp (T,)                      nanoseconds

See docs/readers.md ("AgiBot World") for what is assumed. The robot (AgiBot G1 / A2D) has no
public arm description: its episodes carry the embodiment ``agibot_g1``, a gripper-only
description of assumed dimensions driven by the recorded end pose (``EmbodimentSpec.driven_by ==
"ee_pose"``, ``contactflow.data.robot_descriptions``), so extraction renders and masks the gripper
of the arm chosen by ``arm=``, not the arms.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError, require
from contactflow.core.transforms import make_pose, pose_from_pos_quat
from contactflow.data.embodiments import get_embodiment
from contactflow.data.episode import CameraStream, Episode, RobotTrack
from contactflow.data.frames import ArrayFrames, VideoFrames
from contactflow.data.readers.listing import ListedEpisodes

AGIBOT_FPS = 30.0
EMBODIMENT = "agibot_g1"
"""The registered gripper-only embodiment (``contactflow.data.embodiments.AGIBOT_G1``)."""
PINHOLE_CAMERAS = ("head", "hand_left", "hand_right")
JOINT_NAMES = tuple(f"left_joint_{i}" for i in range(7)) + tuple(f"right_joint_{i}" for i in range(7))
"""The 14 ``state/joint/position`` columns, named as in the LeRobot ports of AgiBot World."""
GRIPPER_FULL_SCALE = 120.0
"""Range of ``state/effector/position`` for the gripper in the release (0 .. 120)."""
ARMS = {"left": 0, "right": 1}
_ID = re.compile(r"^\d+$")


def is_agibot_root(path: str | Path) -> bool:
    """A folder with ``proprio_stats/<task>/<episode>/proprio_stats.h5`` and ``observations/``."""
    path = Path(path)
    return (path / "observations").is_dir() and (path / "proprio_stats").is_dir() and \
        any((path / "proprio_stats").glob("*/*/proprio_stats.h5"))


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FileFormatError(path, f"not readable JSON: {exc}") from exc


def read_intrinsics(path: Path) -> tuple[np.ndarray, tuple[int, int] | None]:
    """K from ``{"intrinsic": {"fx", "fy", "ppx", "ppy"[, "width", "height"]}}``."""
    d = _read_json(path)
    intr = d.get("intrinsic") if isinstance(d, dict) else None
    if not isinstance(intr, dict):
        raise FileFormatError(path, "missing field 'intrinsic' (expected {\"intrinsic\": {fx, fy, ppx, ppy}})")
    try:
        fx, fy, cx, cy = (float(intr[k]) for k in ("fx", "fy", "ppx", "ppy"))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValidationError("intrinsic.fx/fy/ppx/ppy", "four numbers", repr(intr), path) from exc
    size = (int(intr["width"]), int(intr["height"])) if "width" in intr and "height" in intr else None
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), size


def read_aligned_extrinsics(path: Path, T: int) -> np.ndarray:
    """(T, 4, 4) camera -> world from ``*_extrinsic_params_aligned.json`` (one entry per frame)."""
    d = _read_json(path)
    if not isinstance(d, list):
        raise FileFormatError(path, f"expected a list of per-frame entries, found {type(d).__name__}")
    if len(d) < T:
        raise ValidationError(path.name, f"at least {T} per-frame extrinsics (one per proprio_stats step)",
                              f"{len(d)}", path)
    out = np.tile(np.eye(4), (T, 1, 1))
    for i, entry in enumerate(d[:T]):
        try:
            e = entry["extrinsic"]
            out[i, :3, :3] = np.asarray(e["rotation_matrix"], np.float64).reshape(3, 3)
            out[i, :3, 3] = np.asarray(e["translation_vector"], np.float64).reshape(3)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValidationError(f"[{i}].extrinsic.rotation_matrix/translation_vector", "a 3x3 and a 3-vector",
                                  f"{exc}", path) from exc
    if not np.isfinite(out).all():
        raise ValidationError(path.name, "finite extrinsics", "NaN or inf", path)
    return out


class AgiBotDataset(ListedEpisodes):
    """AgiBot World episodes as Episodes (one per ``proprio_stats/<task>/<episode>``).

    Args:
        root: the dataset root (holding ``observations/``, ``parameters/``, ``proprio_stats/``,
            ``task_info/``).
        arm: the arm whose gripper and end flange fill the single-gripper ``RobotTrack``
            (``"right"`` or ``"left"``); both arms' joints are kept. ``ee_pose`` is that arm's
            flange moved along its z axis by the ``agibot_g1`` embodiment's
            ``extra["flange_tcp_offset"]`` (the TCP of the assumed gripper).
        gripper_closed_at: ``"max"`` reads ``state/effector/position`` 0 as open and 120 as closed,
            ``"min"`` the reverse (the card's direction is not confirmed here; docs/readers.md).

    Episode ids are ``<task_id>/<episode_id>``.
    """

    fps = AGIBOT_FPS

    episode_noun = "AgiBot episode ids (<task>/<episode>)"

    def __init__(self, root: str | Path, arm: str = "right", gripper_closed_at: str = "max"):
        self.h5py = require("h5py", "readers", "reading AgiBot World proprio_stats.h5")
        self.root = Path(root)
        if not is_agibot_root(self.root):
            raise FileFormatError(self.root, "not an AgiBot World root (expected observations/ and "
                                             "proprio_stats/<task_id>/<episode_id>/proprio_stats.h5)")
        if arm not in ARMS:
            raise ValidationError("arm", f"one of {sorted(ARMS)}", repr(arm))
        if gripper_closed_at not in ("max", "min"):
            raise ValidationError("gripper_closed_at", "'max' or 'min'", repr(gripper_closed_at))
        self.arm, self.gripper_closed_at = arm, gripper_closed_at
        self.flange_tcp = tuple(float(v) for v in get_embodiment(EMBODIMENT).extra["flange_tcp_offset"])
        pairs = []
        for h5 in (self.root / "proprio_stats").glob("*/*/proprio_stats.h5"):
            task, ep = h5.parent.parent.name, h5.parent.name
            if _ID.match(task) and _ID.match(ep):
                pairs.append((int(task), int(ep)))
        if not pairs:
            raise FileFormatError(self.root / "proprio_stats", "no <task_id>/<episode_id>/proprio_stats.h5 "
                                                               "with numeric ids")
        self._pairs = sorted(pairs)
        self._ids = [f"{t}/{e}" for t, e in self._pairs]
        self._task_info: dict[int, list] = {}

    def _pair(self, index_or_id) -> tuple[int, int]:
        return self._pairs[self._index(index_or_id, self.root)]

    def _h5(self, task: int, ep: int) -> Path:
        return self.root / "proprio_stats" / str(task) / str(ep) / "proprio_stats.h5"

    def episode_length(self, index_or_id) -> int:
        task, ep = self._pair(index_or_id)
        path = self._h5(task, ep)
        with self._open(path) as f:
            if "state/joint/position" not in f:
                raise FileFormatError(path, "missing dataset 'state/joint/position'")
            return int(f["state/joint/position"].shape[0])

    def _open(self, path: Path):
        try:
            return self.h5py.File(path, "r")
        except OSError as exc:
            raise FileFormatError(path, f"not a readable HDF5 file: {exc}") from exc

    def _camera_dir(self, task: int, ep: int) -> Path | None:
        base = self.root / "parameters" / str(task) / str(ep)
        for d in (base / "parameters" / "camera", base / "camera"):
            if d.is_dir():
                return d
        return None

    def _task_entry(self, task: int, ep: int) -> dict:
        if task not in self._task_info:
            path = self.root / "task_info" / f"task_{task}.json"
            info = _read_json(path) if path.is_file() else []
            if not isinstance(info, list):
                raise FileFormatError(path, f"expected a list of episode entries, found {type(info).__name__}")
            self._task_info[task] = info
        for entry in self._task_info[task]:
            if isinstance(entry, dict) and str(entry.get("episode_id")) == str(ep):
                return entry
        return {}

    def load_episode(self, index_or_id) -> Episode:
        task, ep = self._pair(index_or_id)
        path = self._h5(task, ep)
        with self._open(path) as f:
            def read(key: str, shape: tuple, T: int | None = None) -> np.ndarray:
                if key not in f:
                    raise FileFormatError(path, f"missing dataset '{key}'")
                arr = np.asarray(f[key][()])
                want = (T, *shape[1:])
                if arr.ndim != len(want) or any(w is not None and w != a for w, a in zip(want, arr.shape)):
                    raise ValidationError(key, f"shape {want}", f"shape {arr.shape}", path)
                return arr.astype(np.float64)

            joints = read("state/joint/position", (None, 14))
            T = len(joints)
            effector = read("state/effector/position", (None, 2), T)
            end_pos = read("state/end/position", (None, 2, 3), T)
            end_quat = read("state/end/orientation", (None, 2, 4), T)
            stamps = np.asarray(f["timestamp"][()]) if "timestamp" in f else None
        if T == 0:
            raise FileFormatError(path, "empty episode (state/joint/position has 0 rows)")
        a = ARMS[self.arm]
        g = np.clip(effector[:, a] / GRIPPER_FULL_SCALE, 0.0, 1.0)
        state = g if self.gripper_closed_at == "max" else 1.0 - g
        norms = np.linalg.norm(end_quat[:, a], axis=1)
        if np.any(norms < 1e-6):
            raise ValidationError("state/end/orientation", "unit quaternions (x, y, z, w)",
                                  f"norm {norms.min():.3g} at step {int(norms.argmin())}", path)
        flange = np.stack([pose_from_pos_quat(p, q / np.linalg.norm(q))
                           for p, q in zip(end_pos[:, a], end_quat[:, a])])
        ee_pose = flange @ make_pose(translation=np.asarray(self.flange_tcp, np.float64))[None]
        robot = RobotTrack(EMBODIMENT, "", JOINT_NAMES, joints, state, np.eye(4), None, ee_pose)
        timestamps = None
        if stamps is not None and stamps.shape == (T,) and np.all(np.diff(stamps.astype(np.float64)) > 0):
            timestamps = (stamps - stamps[0]).astype(np.float64) * 1e-9
        cameras, uncalibrated, not_read = self._cameras(task, ep, T)
        entry = self._task_entry(task, ep)
        language = ". ".join(s for s in (entry.get("task_name"), entry.get("init_scene_text")) if s)
        actions = (entry.get("label_info") or {}).get("action_config") or []
        metadata = {"source": "agibot_world",
                    "agibot": {"task_id": task, "episode_id": ep, "arm": self.arm,
                               "gripper_closed_at": self.gripper_closed_at,
                               "ee_pose": "state/end flange @ translate(flange_tcp_offset)",
                               "flange_tcp_offset": list(self.flange_tcp),
                               "action_config": [{k: a_.get(k) for k in ("start_frame", "end_frame", "action_text",
                                                                         "skill")} for a_ in actions
                                                 if isinstance(a_, dict)],
                               "cameras_not_read": not_read},
                    "uncalibrated_cameras": uncalibrated, "calibrated": not uncalibrated}
        try:
            return Episode(f"{task}/{ep}", AGIBOT_FPS, language, cameras, robot, timestamps=timestamps,
                           metadata=metadata)
        except ValidationError as exc:
            raise ValidationError(exc.field, exc.expected, exc.found, path) from exc

    def _cameras(self, task: int, ep: int, T: int):
        obs = self.root / "observations" / str(task) / str(ep)
        videos = obs / "videos"
        if not videos.is_dir():
            raise FileFormatError(videos, "missing folder (expected videos/<cam>_color.mp4)")
        params = self._camera_dir(task, ep)
        cameras, uncalibrated, not_read = {}, [], []
        for mp4 in sorted(videos.glob("*_color.mp4")):
            name = mp4.name[: -len("_color.mp4")]
            if name not in PINHOLE_CAMERAS:
                not_read.append(name)  # fisheye views: no pinhole model
                continue
            frames = VideoFrames(mp4)
            if len(frames) < T:
                raise ValidationError(mp4.name, f"at least {T} frames (one per proprio_stats step)",
                                      f"{len(frames)} frames", mp4)
            frames = VideoFrames(mp4, 0, T)
            h, w = frames.frame_shape[:2]
            intr = params / f"{name}_intrinsic_params.json" if params else None
            extr = params / f"{name}_extrinsic_params_aligned.json" if params else None
            if intr is None or not intr.is_file() or not extr.is_file():
                raise FileFormatError(intr.parent if intr is not None else self.root / "parameters" / str(task) /
                                      str(ep), f"camera '{name}': missing {name}_intrinsic_params.json or "
                                               f"{name}_extrinsic_params_aligned.json")
            K, size = read_intrinsics(intr)
            poses = read_aligned_extrinsics(extr, T)
            cw, ch = size or (w, h)
            camera = Camera(K, cw, ch, poses[0])
            if (cw, ch) != (w, h):
                camera = camera.resized(w, h)
            static = np.allclose(poses, poses[:1], atol=1e-9)
            depth = self._depth(obs / "depth", name, T, h, w)
            cameras[name] = CameraStream(name, camera, frames, depth=depth, poses=None if static else poses)
        if not cameras:
            names = ", ".join(c + "_color.mp4" for c in PINHOLE_CAMERAS)
            raise FileFormatError(videos, f"no pinhole camera video ({names})")
        return cameras, uncalibrated, not_read

    @staticmethod
    def _depth(folder: Path, name: str, T: int, h: int, w: int):
        files = sorted(folder.glob(f"{name}_depth*.png")) if folder.is_dir() else []
        if not files:
            return None
        if len(files) < T:
            raise ValidationError(f"depth/{name}_depth*.png", f"{T} images (one per step)", f"{len(files)}", folder)
        z = np.stack([np.asarray(iio.imread(p)) for p in files[:T]])
        if z.dtype != np.uint16 or z.shape[1:] != (h, w):
            raise ValidationError(f"depth/{name}_depth*.png", f"uint16 millimeters of {w}x{h}",
                                  f"{z.dtype} {z.shape[1:]}", folder)
        return ArrayFrames((z.astype(np.float32) / 1000.0), f"{name}_depth")

    def __repr__(self) -> str:
        return f"AgiBotDataset({str(self.root)!r}, episodes={len(self)})"
