"""LIBERO demonstration HDF5 files (robosuite / robomimic layout) read as Episodes.

Layout (Lifelong-Robot-Learning/LIBERO ``scripts/create_dataset.py``)::

    /data                       attrs: problem_info (JSON with language_instruction), env_args
                                (JSON with env_kwargs.control_freq), macros_image_convention
    /data/demo_<i>/obs/agentview_rgb      (T, H, W, 3) uint8   (128x128 in the release)
    /data/demo_<i>/obs/eye_in_hand_rgb    (T, H, W, 3) uint8
    /data/demo_<i>/obs/joint_states       (T, 7) rad (read with finger joint 1 appended: 8 joints)
    /data/demo_<i>/obs/gripper_states     (T, 2) finger joint positions, m
    /data/demo_<i>/obs/ee_states          (T, 6) eef position + axis-angle (robosuite quat2axisangle)
    /data/demo_<i>/obs/{ee_pos, ee_ori}   (T, 3) each, the halves of ee_states
    /data/demo_<i>/actions                (T, 7)
    /data/demo_<i>/{states, rewards, dones}; attrs model_file (MJCF XML of the scene)

Conventions undone here (see docs/readers.md):

- Images are rendered with OpenGL's bottom-left origin (``macros_image_convention`` "opengl",
  the default): rows are flipped at load (``img[::-1]``) so row 0 is the top. Files written with
  the "opencv" convention are left as they are.
- Gripper: robosuite's Panda fingers ``finger_joint1`` in [0, 0.04] m and ``finger_joint2`` in
  [-0.04, 0] m (robosuite ``panda_gripper.xml``); width = q1 - q2 in [0, PANDA_OPEN_WIDTH] and
  ``gripper_state = 1 - width / PANDA_OPEN_WIDTH`` (0 open .. 1 closed).
- ``ee_pose`` = world pose of robosuite's ``grip_site`` (the TCP between the fingers). ``ee_states``
  holds the grip site's position but the orientation of the ``robot0_right_hand`` body
  (robosuite 1.4's ``eef_quat`` sensor reads ``get_body_xquat(eef_name)``), 90 degrees about z
  from the grip site (measured on robosuite 1.4.1, tests/fixtures/upstream/robosuite): the
  reader turns it by ``RIGHT_HAND_TO_GRIP_SITE``. The robot base pose comes from the
  ``robot0_base`` body of ``model_file``.
- LIBERO stores no calibration. A user-supplied calibration JSON (``read_calibration``) gives K
  and ``T_world_cam`` (static) or ``T_ee_cam`` (wrist) per camera, as robosuite's
  ``camera_utils`` computes them; without one the cameras get a nominal pinhole and
  ``calibrated=False``.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError, require
from contactflow.core.transforms import pose_from_axis_angle, pose_from_pos_quat
from contactflow.data.calibration import (  # noqa: F401 (CameraCalibration, read_calibration: re-exported)
    CALIBRATION_FORMAT,
    CALIBRATION_VERSION,
    CameraCalibration,
    read_calibration,
)
from contactflow.data.embodiments import EMBODIMENTS
from contactflow.data.episode import CameraStream, Episode, RobotTrack
from contactflow.data.frames import ArrayFrames
from contactflow.data.lerobot import NOMINAL_FOV_Y_DEG
from contactflow.data.readers.listing import ListedEpisodes

PANDA_OPEN_WIDTH = 0.08
"""Finger gap of robosuite's Panda gripper when fully open: 2 x 0.04 m joint range, meters."""

LIBERO_FPS = 20.0
"""LIBERO's control frequency (``control_freq=20`` in create_dataset.py) when env_args lacks it."""

EMBODIMENT = "panda"
"""Franka Panda (robosuite's model has the same kinematics as the registered ``panda``)."""

PANDA_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8)) + ("panda_finger_joint1",)
"""The arm's 7 joints and the first finger joint (``gripper_states[:, 0]``, 0 .. 0.04 m, as the
registered Franka description's ``panda_finger_joint1``; the second finger mirrors it)."""

RIGHT_HAND_TO_GRIP_SITE = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Rotation of robosuite's Panda ``gripper0_grip_site`` in the ``robot0_right_hand`` body frame
(-90 degrees about z), measured in robosuite 1.4.1 (``libero/measurements.json`` of the upstream
fixture: ``T_body_site``); ``ee_states``' axis-angle is the body's orientation."""
_DEMO = re.compile(r"^demo_(\d+)$")


def gripper_state_from_fingers(gripper_states: np.ndarray, open_width: float = PANDA_OPEN_WIDTH
                               ) -> tuple[np.ndarray, np.ndarray]:
    """(state (T,) 0 open .. 1 closed, width (T,) m) from robosuite's two finger joint positions."""
    q = np.asarray(gripper_states, np.float64)
    width = np.clip(q[:, 0] - q[:, 1], 0.0, open_width)
    return 1.0 - width / open_width, width


def base_pose_from_mjcf(xml_text: str, body: str = "robot0_base") -> np.ndarray | None:
    """World pose of ``body`` in an MJCF model (pos / wxyz quat of it and its ancestors)."""
    try:
        root = ElementTree.fromstring(xml_text)
    except ElementTree.ParseError:
        return None
    world = root.find("worldbody")
    if world is None:
        return None

    def local(el) -> np.ndarray | None:
        if any(k in el.attrib for k in ("euler", "axisangle", "xyaxes", "zaxis")):
            return None  # only pos/quat, what robosuite writes
        pos = np.fromstring(el.get("pos", "0 0 0"), sep=" ")
        wxyz = np.fromstring(el.get("quat", "1 0 0 0"), sep=" ")
        if pos.shape != (3,) or wxyz.shape != (4,):
            return None
        return pose_from_pos_quat(pos, np.r_[wxyz[1:], wxyz[0]] / np.linalg.norm(wxyz))

    def search(el, T):
        for child in el.findall("body"):
            L = local(child)
            if L is None:
                continue
            Tc = T @ L
            if child.get("name") == body:
                return Tc
            found = search(child, Tc)
            if found is not None:
                return found
        return None

    return search(world, np.eye(4))


class LiberoDataset(ListedEpisodes):
    """LIBERO demonstrations in one HDF5 file or a folder of them, read as Episodes.

    Args:
        path: a ``*.hdf5`` file or a folder of them (one file per task).
        calibration: a calibration JSON path or dict (``read_calibration``), applied to every file;
            None leaves the cameras uncalibrated.
        open_width: finger gap of the open gripper, meters.

    Episode ids are ``demo_<i>`` for a single file and ``<file stem>/demo_<i>`` for a folder.
    """

    def __init__(self, path: str | Path, calibration: str | Path | dict | None = None,
                 open_width: float = PANDA_OPEN_WIDTH):
        self.h5py = require("h5py", "readers", "reading LIBERO HDF5 demonstrations")
        self.path = Path(path)
        if self.path.is_dir():
            files = sorted(p for p in self.path.iterdir() if p.suffix in (".hdf5", ".h5"))
        elif self.path.is_file():
            files = [self.path]
        else:
            raise FileFormatError(self.path, "LIBERO file or folder not found")
        if not files:
            raise FileFormatError(self.path, "no .hdf5 files in the folder")
        self.calibration = read_calibration(calibration) if calibration is not None else {}
        self.open_width = float(open_width)
        self._entries: list[tuple[Path, str, str]] = []
        for file in files:
            for demo in self._demos(file):
                eid = demo if self.path.is_file() else f"{file.stem}/{demo}"
                self._entries.append((file, demo, eid))
        self._ids = [e[2] for e in self._entries]

    def _open(self, file: Path):
        try:
            return self.h5py.File(file, "r")
        except OSError as exc:
            raise FileFormatError(file, f"not a readable HDF5 file: {exc}") from exc

    def _demos(self, file: Path) -> list[str]:
        with self._open(file) as f:
            if "data" not in f:
                raise FileFormatError(file, "missing group '/data'")
            demos = [k for k in f["data"].keys() if _DEMO.match(k)]
        if not demos:
            raise FileFormatError(file, "no '/data/demo_<i>' groups")
        return sorted(demos, key=lambda k: int(_DEMO.match(k).group(1)))


    def load_episode(self, index_or_id: int | str) -> Episode:
        """One demonstration as an Episode (frames read into memory, flipped upright)."""
        file, demo, episode_id = self._entries[self._index(index_or_id, self.path)]
        with self._open(file) as f:
            return self._episode(f, file, demo, episode_id)

    def _episode(self, f, file: Path, demo: str, episode_id: str) -> Episode:
        data = f["data"]
        grp = data[demo]
        where = f"{file}:/data/{demo}"
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in data.attrs.items()}

        def read(key: str, shape: tuple, T: int | None = None, dtype=np.float64) -> np.ndarray:
            if key not in grp:
                raise FileFormatError(file, f"missing dataset '/data/{demo}/{key}'")
            arr = np.asarray(grp[key][()])
            want = (T, *shape[1:])  # the first axis is the frame count (None: any)
            if arr.ndim != len(want) or any(w is not None and w != a for w, a in zip(want, arr.shape)):
                raise ValidationError(f"/data/{demo}/{key}", f"shape {want}", f"shape {arr.shape}", file)
            return arr.astype(dtype, copy=False) if dtype is not None else arr

        joints = read("obs/joint_states", (None, 7))
        T = len(joints)
        state, width = gripper_state_from_fingers(read("obs/gripper_states", (None, 2), T), self.open_width)
        if "obs/ee_states" in grp:
            ee = read("obs/ee_states", (None, 6), T)
        else:
            ee = np.concatenate([read("obs/ee_pos", (None, 3), T), read("obs/ee_ori", (None, 3), T)], axis=1)
        ee_pose = np.stack([pose_from_axis_angle(p[:3], p[3:]) for p in ee]) if T else np.zeros((0, 4, 4))
        ee_pose[:, :3, :3] = ee_pose[:, :3, :3] @ RIGHT_HAND_TO_GRIP_SITE  # right_hand body -> grip_site axes
        model_xml = grp.attrs.get("model_file")
        model_xml = model_xml.decode() if isinstance(model_xml, bytes) else model_xml
        T_world_base = base_pose_from_mjcf(model_xml) if isinstance(model_xml, str) else None

        spec = EMBODIMENTS.get(EMBODIMENT)
        fingers = read("obs/gripper_states", (None, 2), T)
        joints = np.concatenate([joints, np.clip(fingers[:, :1], 0.0, self.open_width / 2)], axis=1)
        robot = RobotTrack(EMBODIMENT, spec.resolve_path() if spec is not None else "", PANDA_JOINT_NAMES, joints,
                           state, np.eye(4) if T_world_base is None else T_world_base, width, ee_pose)
        flip = str(attrs.get("macros_image_convention", "opengl")).lower() != "opencv"
        cameras, uncalibrated = {}, []
        for key in sorted(grp["obs"].keys()):
            if not key.endswith("_rgb"):
                continue
            rgb = read(f"obs/{key}", (None, None, None, 3), T, dtype=None)
            if rgb.dtype != np.uint8:
                raise ValidationError(f"/data/{demo}/obs/{key}", "uint8 RGB", f"dtype {rgb.dtype}", file)
            if flip:
                rgb = rgb[:, ::-1]
            name = key[: -len("_rgb")]
            h, w = rgb.shape[1:3]
            cal = self.calibration.get(name)
            poses = None
            if cal is None:
                camera = Camera.from_fov(w, h, NOMINAL_FOV_Y_DEG)
                uncalibrated.append(name)
            else:
                if cal.T_ee_cam is not None:
                    poses = ee_pose @ cal.T_ee_cam
                camera = Camera(cal.K, cal.width, cal.height, cal.T_world_cam if poses is None else poses[0])
                if (cal.width, cal.height) != (w, h):
                    camera = camera.resized(w, h)
            depth = None
            if cal is not None and cal.depth_near is not None and f"obs/{name}_depth" in grp:
                z = read(f"obs/{name}_depth", (None, h, w, None), T, dtype=np.float64).reshape(T, h, w)
                z = z[:, ::-1] if flip else z
                # robosuite camera_utils.get_real_depth_map: near / (1 - z (1 - near / far))
                depth = (cal.depth_near / (1.0 - z * (1.0 - cal.depth_near / cal.depth_far))).astype(np.float32)
                depth = ArrayFrames(np.ascontiguousarray(depth), f"{key[:-4]}_depth")
            cameras[name] = CameraStream(name, camera, ArrayFrames(np.ascontiguousarray(rgb), key), depth=depth,
                                         poses=poses, calibrated=cal is not None)
        problem = _json_attr(attrs, "problem_info", file)
        env_args = _json_attr(attrs, "env_args", file)
        fps = float((env_args.get("env_kwargs") or {}).get("control_freq") or LIBERO_FPS)
        success = None
        if "rewards" in grp:
            rewards = np.asarray(grp["rewards"][()])
            success = bool(rewards.size and rewards.max() > 0)
        metadata = {"source": "libero", "libero": {"file": str(file), "demo": demo,
                                                   "problem_name": problem.get("problem_name"),
                                                   "env_name": attrs.get("env_name") or env_args.get("env_name"),
                                                   "images_flipped": flip,
                                                   "base_pose_from_model_file": T_world_base is not None},
                    "uncalibrated_cameras": uncalibrated, "calibrated": not uncalibrated}
        try:
            return Episode(episode_id, fps, str(problem.get("language_instruction", "")), cameras, robot,
                           success=success, metadata=metadata)
        except ValidationError as exc:
            raise ValidationError(exc.field, exc.expected, exc.found, where) from exc

    def __repr__(self) -> str:
        return f"LiberoDataset({str(self.path)!r}, episodes={len(self)})"


def _json_attr(attrs: dict, key: str, file: Path) -> dict:
    if key not in attrs:
        return {}
    try:
        value = json.loads(attrs[key])
    except (TypeError, json.JSONDecodeError) as exc:
        raise FileFormatError(file, f"attribute '/data.{key}' is not JSON: {exc}") from exc
    return value if isinstance(value, dict) else {}


def is_libero_file(path: str | Path) -> bool:
    """Whether ``path`` is an HDF5 file with ``/data/demo_<i>`` groups (cheap header check)."""
    path = Path(path)
    if not path.is_file() or path.suffix not in (".hdf5", ".h5"):
        return False
    try:
        h5py = require("h5py", "readers", "detecting LIBERO files")
        with h5py.File(path, "r") as f:
            return "data" in f and any(_DEMO.match(k) for k in f["data"].keys())
    except OSError:
        return False
