"""DROID (raw release and the LeRobot port ``lerobot/droid_1.0.1``) read as calibrated Episodes.

Raw episode folder (``gs://gresearch/robotics/droid_raw``, droid-dataset/droid
``docs/the-droid-dataset.md``)::

    metadata_<uuid>.json        uuid, current_task, success, {wrist,ext1,ext2}_cam_serial, ...
    trajectory.h5               /observation/robot_state/{cartesian_position (T, 6),
                                joint_positions (T, 7), gripper_position (T,)},
                                /observation/camera_extrinsics/<serial>_left (T, 6), ...
    recordings/MP4/<serial>.mp4           left view only (HD 1280x720)
    recordings/MP4/<serial>-stereo.mp4    left | right side by side (the left half is used)
    recordings/SVO/<serial>.svo           ZED recordings (not read: needs the ZED SDK)

Conventions undone here (see docs/readers.md):

- 6-vectors ``[x, y, z, rx, ry, rz]`` with extrinsic "xyz" Euler angles (scipy) ->
  ``pose_from_euler6``. Camera extrinsics are camera -> robot base of the LEFT stereo camera,
  OpenCV axes (DROID calibrates with OpenCV ChArUco); the robot base is our world frame.
- ``cartesian_position`` is the ``panda_link8`` flange (polymetis ``ee_link_name``); ``ee_pose``
  adds the Robotiq 2F-85 tool-center-point offset ``ROBOTIQ_2F85_TCP_OFFSET`` along the flange z.
- ``gripper_position`` is ``1 - width / max_width`` (droid/franka/robot.py): 0 open .. 1 closed,
  our ``gripper_state`` as is; ``gripper_width = (1 - state) * open_width`` of the embodiment
  (85 mm for the Robotiq 2F-85), and the gripper's opening joint follows from the embodiment's
  ``GripperSpec.positions_for_states`` (the 2F-85's ``finger_joint`` through its linkage).
- Embodiment: DROID's files do not say which robot recorded them; every DROID robot is a Franka
  Panda with a Robotiq 2F-85 (``droid_panda_robotiq``), the default. ``DroidConfig.embodiment``
  (``--embodiment``) names another registered one for data in DROID's layout recorded by another
  robot (the upstream fixture: robosuite's Panda with the Franka hand, ``panda``).
- Intrinsics: the improved-calibration ``intrinsics.json`` (huggingface.co/KarlP/droid) stores
  ``cameraMatrix`` as ``[fx, cx, fy, cy]`` (that ORDER), for the HD720 (1280x720) images; they
  are rescaled to the frames read (pixel-center convention).
- Video frame i belongs to trajectory step i (droid ``RecordedMultiCameraWrapper`` reads frame
  ``index``); frames after the last step are ignored.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError, require
from contactflow.core.transforms import make_pose, pose_from_euler6
from contactflow.data.embodiments import EMBODIMENTS, EmbodimentSpec
from contactflow.data.episode import CameraStream, Episode, RobotTrack
from contactflow.data.frames import VideoFrames
from contactflow.data.lerobot import NOMINAL_FOV_Y_DEG, LeRobotDataset
from contactflow.data.readers.listing import ListedEpisodes
from contactflow.data.robot_descriptions import FLANGE_TCP, ROBOTIQ_2F85_STROKE
from contactflow.data.sidecar import read_json

DROID_FPS = 15.0
"""DROID's control and recording rate (frames per second)."""

EMBODIMENT = "droid_panda_robotiq"
"""Embodiment name of DROID's Franka Panda with a Robotiq 2F-85 (looked up in the registry)."""

PANDA_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))

ROBOTIQ_2F85_TCP_OFFSET = (0.0, 0.0, FLANGE_TCP)
"""Tool center point (between the finger pads) in the ``panda_link8`` flange frame, meters.

The value the robot control stack (RCS, ``GRIPPER_TCP_OFFSETS["Robotiq2F85"]``) uses for a
Franka with a Robotiq 2F-85 when it reports "the Robotiq TCP, not the bare flange" as DROID
setups do. DROID itself records the flange (``panda_link8``, polymetis ``ee_link_name``) and does
not publish an offset ("we use the wrist site of the robot rather than the actual gripper",
droid-dataset/droid#2), so this is a documented assumption; override it with
``DroidConfig.tcp_offset``."""

ROBOTIQ_2F85_MAX_WIDTH = ROBOTIQ_2F85_STROKE
"""Robotiq 2F-85 stroke (finger opening when fully open), meters."""

HD720 = (1280, 720)
"""(width, height) of DROID's ZED recordings and of the improved-calibration intrinsics."""

CAMERA_ROLES = (("ext1", "exterior_1_left"), ("ext2", "exterior_2_left"), ("wrist", "wrist_left"))
"""metadata role prefix -> camera name (the LeRobot port's names, so both readers agree)."""

ROBOT_STATE = "observation/robot_state"
EXTRINSICS_GROUP = "observation/camera_extrinsics"
INTRINSICS_GROUP = "observation/camera_intrinsics"


@dataclass(frozen=True)
class DroidConfig:
    """What the user supplies on top of a DROID download.

    Attributes:
        intrinsics_path: improved-calibration ``intrinsics.json``: ``{episode: {serial or camera
            name: {"cameraMatrix": [fx, cx, fy, cy], "width"?, "height"?}}}`` (a bare 4-list or a
            3x3 matrix are accepted too; episode key ``"*"`` applies to every episode).
        extrinsics_path: ``cam2base_extrinsics.json`` ``{episode: {serial: [x, y, z, rx, ry, rz]}}``
            (camera -> base, left camera); overrides the recorded exterior extrinsics.
        language_path: ``droid_language_annotations.json`` ``{episode: {"language_instruction1",
            "language_instruction2", "language_instruction3"}}``; overrides ``current_task``.
        tcp_offset: (3,) TCP in the flange frame, meters (``ee_pose`` = flange @ offset); None:
            the embodiment's ``extra["flange_tcp_offset"]`` (``ROBOTIQ_2F85_TCP_OFFSET`` for DROID's).
        intrinsics_size: (width, height) the intrinsics refer to when an entry gives no
            ``width``/``height`` (DROID's HD720 recordings; ``--intrinsics-size WxH``).
        embodiment: the registered embodiment that recorded the data (``--embodiment``); DROID's
            own robots are all ``droid_panda_robotiq``.
        require_intrinsics: raise when a camera has no intrinsics; False gives it a nominal
            camera marked ``calibrated=False`` instead.
        wrist_offset: (6,) ``[x, y, z, rx, ry, rz]`` wrist-camera pose in the flange frame (DROID's
            ``<serial>_left_gripper_offset``); the LeRobot port stores only one constant wrist
            extrinsic, so without this the wrist camera is uncalibrated there.
        fps: frame rate.
    """

    intrinsics_path: str | Path | None = None
    extrinsics_path: str | Path | None = None
    language_path: str | Path | None = None
    tcp_offset: tuple[float, float, float] | None = None
    intrinsics_size: tuple[int, int] = HD720
    require_intrinsics: bool = True
    wrist_offset: tuple[float, ...] | None = None
    fps: float = DROID_FPS
    embodiment: str = EMBODIMENT

    def __post_init__(self):
        if self.tcp_offset is not None and (len(self.tcp_offset) != 3 or not np.isfinite(self.tcp_offset).all()):
            raise ValidationError("DroidConfig.tcp_offset", "3 finite numbers (m)", repr(self.tcp_offset))
        if self.embodiment not in EMBODIMENTS:
            raise ValidationError("DroidConfig.embodiment (--embodiment)", f"one of {sorted(EMBODIMENTS)}",
                                  repr(self.embodiment))
        if len(self.intrinsics_size) != 2 or min(self.intrinsics_size) <= 0:
            raise ValidationError("DroidConfig.intrinsics_size", "(width, height) > 0", repr(self.intrinsics_size))
        if self.wrist_offset is not None and len(self.wrist_offset) != 6:
            raise ValidationError("DroidConfig.wrist_offset", "None or 6 numbers", repr(self.wrist_offset))
        if not self.fps > 0:
            raise ValidationError("DroidConfig.fps", "a positive frame rate", repr(self.fps))

    @property
    def spec(self) -> EmbodimentSpec:
        return EMBODIMENTS[self.embodiment]

    @property
    def tcp(self) -> tuple[float, float, float]:
        """The flange -> TCP offset used (``tcp_offset``, else the embodiment's)."""
        if self.tcp_offset is not None:
            return tuple(map(float, self.tcp_offset))
        return tuple(map(float, self.spec.extra.get("flange_tcp_offset", ROBOTIQ_2F85_TCP_OFFSET)))


# ---------------------------------------------------------------------- conversions
def intrinsics_from_droid(values, field_name: str = "cameraMatrix", source=None) -> np.ndarray:
    """(3, 3) K from DROID's ``[fx, cx, fy, cy]`` (note the order) or from a 3x3 matrix."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValidationError(field_name, "[fx, cx, fy, cy] or a 3x3 matrix", repr(values), source) from exc
    if arr.shape == (4,):
        fx, cx, fy, cy = arr
        arr = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if arr.shape != (3, 3) or not np.isfinite(arr).all():
        raise ValidationError(field_name, "[fx, cx, fy, cy] or a finite 3x3 matrix", f"shape {arr.shape}", source)
    return arr


def flange_to_tcp(tcp_offset=ROBOTIQ_2F85_TCP_OFFSET) -> np.ndarray:
    """(4, 4) ``T_flange_tcp``: a pure translation along the flange axes."""
    return make_pose(translation=np.asarray(tcp_offset, np.float64))


def is_zero_filled(extrinsics: np.ndarray) -> bool:
    """True when every 6-vector is all zeros (some LeRobot derivatives write that for "unknown")."""
    arr = np.asarray(extrinsics, np.float64)
    return bool(arr.size) and bool(np.all(arr == 0.0))


def camera_poses_from_extrinsics(extrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(first-frame ``T_world_cam``, per-frame poses or None when the camera never moves).

    Args:
        extrinsics: (6,) or (T, 6) camera -> base 6-vectors.
    """
    poses = pose_from_euler6(np.atleast_2d(np.asarray(extrinsics, np.float64)))
    if len(poses) == 1 or np.allclose(poses, poses[:1], atol=1e-9):
        return poses[0], None
    return poses[0], poses


def scaled_camera(K: np.ndarray, calib_size: tuple[int, int], frame_size: tuple[int, int],
                  T_world_cam: np.ndarray) -> Camera:
    """Camera for frames of ``frame_size`` (w, h) from K given at ``calib_size`` (w, h)."""
    cam = Camera(K, int(calib_size[0]), int(calib_size[1]), T_world_cam)
    if tuple(calib_size) != tuple(frame_size):
        cam = cam.resized(int(frame_size[0]), int(frame_size[1]))
    return cam


def _gripper_state(values: np.ndarray, field_name: str, source) -> np.ndarray:
    g = np.asarray(values, np.float64).reshape(-1)
    if g.size and (g.min() < -0.02 or g.max() > 1.02):
        raise ValidationError(field_name, "gripper positions in [0, 1] (0 open, 1 closed)",
                              f"range [{g.min():.3g}, {g.max():.3g}]", source)
    return np.clip(g, 0.0, 1.0)  # encoder noise puts a few values just outside


def _embodiment_urdf(spec: EmbodimentSpec) -> str:
    """The description file of a shipped description; "" for a generated one (extraction builds it)."""
    return "" if spec.build is not None else spec.resolve_path()


def robot_track(joints: np.ndarray, gripper: np.ndarray, cartesian: np.ndarray, config: DroidConfig,
                source) -> RobotTrack:
    """DROID's proprioception as a RobotTrack (base = world, ``ee_pose`` at the embodiment's TCP).

    The joints are the 7 arm joints followed by the gripper's opening joints, set from
    ``gripper_position`` through ``GripperSpec.positions_for_states`` (the description's fingers
    move with the recorded opening)."""
    gripper_state = _gripper_state(gripper, "gripper_position", source)
    flange = pose_from_euler6(np.asarray(cartesian, np.float64))
    spec = config.spec
    g = spec.gripper
    arm = np.asarray(joints, np.float64).reshape(len(gripper_state), -1)
    fingers = g.positions_for_states(gripper_state)
    return RobotTrack(
        embodiment=spec.name, urdf_path=_embodiment_urdf(spec), joint_names=PANDA_JOINT_NAMES + tuple(g.opening_joints),
        joint_positions=np.concatenate([arm, fingers], axis=1), gripper_state=gripper_state,
        T_world_base=np.eye(4), gripper_width=(1.0 - gripper_state) * g.open_width,
        ee_pose=flange @ flange_to_tcp(config.tcp),
    )


def check_principal_point(camera: Camera, field_name: str, calib_size: tuple[int, int], source) -> None:
    """Reject intrinsics whose principal point, scaled to the frames, lies outside the middle half of
    the image: they refer to another image size than the one assumed (``--intrinsics-size``)."""
    cx, cy = float(camera.K[0, 2]), float(camera.K[1, 2])
    w, h = camera.width, camera.height
    if not (0.25 * w <= cx + 0.5 <= 0.75 * w and 0.25 * h <= cy + 0.5 <= 0.75 * h):
        raise ValidationError(
            field_name, f"intrinsics for {calib_size[0]}x{calib_size[1]} images (else --intrinsics-size WxH) "
            f"with a principal point near the centre of the {w}x{h} frames", f"({cx:.1f}, {cy:.1f})", source)


# ---------------------------------------------------------------------- user calibration files
class _JsonByEpisode:
    """A JSON file keyed by episode (``"*"`` for all), then by serial / camera name."""

    def __init__(self, path: str | Path | None):
        self.path = None if path is None else Path(path)
        self.data = read_json(self.path) if self.path is not None else {}

    def lookup(self, episode_keys: list[str], camera_keys: list[str]):
        for ek in [*episode_keys, "*"]:
            per_episode = self.data.get(ek)
            if isinstance(per_episode, dict):
                for ck in camera_keys:
                    if ck in per_episode:
                        return per_episode[ck]
        return None


def _entry_intrinsics(entry, config: DroidConfig, field_name: str, source) -> tuple[np.ndarray, tuple[int, int]]:
    """(K, (width, height) it refers to) from one intrinsics.json entry."""
    size = tuple(config.intrinsics_size)
    if isinstance(entry, dict):
        if "cameraMatrix" not in entry:
            raise ValidationError(f"{field_name}.cameraMatrix", "present", f"keys {sorted(entry)}", source)
        if "width" in entry and "height" in entry:
            size = (int(entry["width"]), int(entry["height"]))
        entry = entry["cameraMatrix"]
    return intrinsics_from_droid(entry, field_name, source), size


def _language_of(annotations: _JsonByEpisode, episode_keys: list[str]) -> list[str]:
    for ek in episode_keys:
        rec = annotations.data.get(ek)
        if isinstance(rec, dict):
            return [str(rec[k]) for k in sorted(rec) if k.startswith("language_instruction") and rec[k]]
    return []


# ---------------------------------------------------------------------- raw episodes
class _H5:
    """Field access into trajectory.h5 with errors that name the file and the dataset path."""

    def __init__(self, h5file, path: Path):
        self.f = h5file
        self.path = path

    def has(self, key: str) -> bool:
        return key in self.f

    def read(self, key: str, shape: tuple, T: int | None = None) -> np.ndarray:
        if key not in self.f:
            raise FileFormatError(self.path, f"missing dataset '/{key}'")
        arr = np.asarray(self.f[key][()])
        if len(shape) == 1 and arr.ndim == 2 and arr.shape[1] == 1:
            arr = arr[:, 0]  # (T, 1) gripper positions
        want = (T, *shape[1:])  # the first axis is the frame count (None: any)
        if arr.ndim != len(want) or any(w is not None and w != a for w, a in zip(want, arr.shape)):
            raise ValidationError(f"/{key}", f"shape {want}", f"shape {arr.shape}", self.path)
        if arr.dtype.kind in "fc" and not np.isfinite(arr).all():
            raise ValidationError(f"/{key}", "finite values", "NaN/inf entries", self.path)
        return arr


class _LeftHalfFrames:
    """The left view of side-by-side stereo frames (DROID ``*-stereo.mp4``), lazily."""

    def __init__(self, source):
        self.source = source

    def __len__(self) -> int:
        return len(self.source)

    @property
    def frame_shape(self) -> tuple[int, ...]:
        h, w, c = self.source.frame_shape
        return (h, w // 2, c)

    def __getitem__(self, t: int) -> np.ndarray:
        frame = self.source[t]
        return frame[:, : frame.shape[1] // 2]

    def read_all(self) -> np.ndarray:
        frames = self.source.read_all()
        return frames[:, :, : frames.shape[2] // 2]


def _video_frame_count(path: Path) -> int | None:
    """Frame count from the container header (None when the header does not say)."""
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise FileFormatError(path, "no video stream")
            n = int(container.streams.video[0].frames or 0)
    except (av.error.InvalidDataError, av.error.FFmpegError, OSError) as exc:
        raise FileFormatError(path, f"cannot open video: {exc}") from exc
    return n or None


def _open_recording(folder: Path, serial: str, T: int):
    """RGB frames of camera ``serial`` for T steps: ``<serial>.mp4`` or the left of ``-stereo``."""
    mp4_dir = folder / "recordings" / "MP4"
    left, stereo = mp4_dir / f"{serial}.mp4", mp4_dir / f"{serial}-stereo.mp4"
    path = left if left.is_file() else stereo if stereo.is_file() else None
    if path is None:
        return None
    n = _video_frame_count(path)
    if n is not None and n < T:
        raise ValidationError(f"recordings/MP4/{path.name}", f"at least {T} frames (one per trajectory step)",
                              f"{n} frames", path)
    frames = VideoFrames(path, start=0, length=T)
    return _LeftHalfFrames(frames) if path == stereo else frames


def _stereo_entry(folder: Path, h5: _H5, serial: str, T: int) -> dict | None:
    """``{"path", "baseline_m"}`` of a camera's side-by-side ``<serial>-stereo.mp4``, or None.

    The baseline is the distance between the recorded ``<serial>_left`` and ``<serial>_right``
    extrinsics at the first step (DROID records both); without the right one there is no entry.
    """
    path = folder / "recordings" / "MP4" / f"{serial}-stereo.mp4"
    left, right = f"{EXTRINSICS_GROUP}/{serial}_left", f"{EXTRINSICS_GROUP}/{serial}_right"
    if not (path.is_file() and h5.has(left) and h5.has(right)):
        return None
    a, b = h5.read(left, (None, 6), T)[0], h5.read(right, (None, 6), T)[0]
    return {"path": str(path), "baseline_m": float(np.linalg.norm(b[:3] - a[:3]))}


def _wrist_extrinsics(h5: _H5, serial: str, T: int, cartesian: np.ndarray, config: DroidConfig
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(6-vectors that define it, (T, 4, 4) per-step poses) of the wrist camera.

    Order: the per-step ``<serial>_left`` extrinsics DROID records (already composed with the
    flange pose, ``RobotEnv.get_camera_extrinsics``) > ``config.wrist_offset`` > the recorded
    ``<serial>_left_gripper_offset``; the last two are composed with the flange pose here. Without
    any of them the returned 6-vectors are zeros (uncalibrated).
    """
    per_step = f"{EXTRINSICS_GROUP}/{serial}_left"
    flange = pose_from_euler6(cartesian)
    if h5.has(per_step):
        ext = h5.read(per_step, (None, 6), T)
        return ext, pose_from_euler6(ext)
    offset_key = f"{EXTRINSICS_GROUP}/{serial}_left_gripper_offset"
    if config.wrist_offset is not None:
        offset = np.asarray(config.wrist_offset, np.float64)
    elif h5.has(offset_key):
        offset = np.asarray(h5.f[offset_key][()], np.float64).reshape(-1, 6)[0]
    else:
        return np.zeros((T, 6)), np.broadcast_to(np.eye(4), (T, 4, 4)).copy()
    return np.tile(offset, (T, 1)), flange @ pose_from_euler6(offset)


def find_episode_folders(root: str | Path) -> list[Path]:
    """DROID episode folders under ``root`` (``root`` itself when it is one), sorted."""
    root = Path(root)
    if (root / "trajectory.h5").is_file():
        return [root]
    return sorted({p.parent for p in root.rglob("trajectory.h5") if any(p.parent.glob("metadata_*.json"))})


def read_droid_episode(folder: str | Path, config: DroidConfig | None = None) -> Episode:
    """One raw DROID episode folder as an Episode.

    Args:
        folder: the folder holding ``metadata_<uuid>.json``, ``trajectory.h5`` and ``recordings/``.
        config: user-supplied calibration files and conventions.

    Raises:
        FileFormatError: a file or an HDF5 field is missing or unreadable.
        ValidationError: arrays of the wrong shape or length, missing intrinsics.
    """
    config = config or DroidConfig()
    h5py = require("h5py", "readers", "reading DROID trajectory.h5 files")
    folder = Path(folder)
    metas = sorted(folder.glob("metadata_*.json"))
    if not metas:
        raise FileFormatError(folder, "no metadata_<id>.json in the episode folder")
    meta_path = metas[0]
    meta = read_json(meta_path)
    episode_id = str(meta.get("uuid") or meta_path.stem[len("metadata_"):])
    episode_keys = [episode_id, folder.name]
    traj_path = folder / "trajectory.h5"
    if not traj_path.is_file():
        raise FileFormatError(traj_path, "trajectory.h5 not found")
    intrinsics = _JsonByEpisode(config.intrinsics_path)
    extrinsics = _JsonByEpisode(config.extrinsics_path)
    try:
        h5file = h5py.File(traj_path, "r")
    except OSError as exc:
        raise FileFormatError(traj_path, f"not a readable HDF5 file: {exc}") from exc
    with h5file:
        h5 = _H5(h5file, traj_path)
        joints = h5.read(f"{ROBOT_STATE}/joint_positions", (None, 7))
        T = len(joints)
        gripper = h5.read(f"{ROBOT_STATE}/gripper_position", (None,), T)
        cartesian = h5.read(f"{ROBOT_STATE}/cartesian_position", (None, 6), T)
        robot = robot_track(joints, gripper, cartesian, config, traj_path)
        cameras, uncalibrated, stereo = {}, [], {}
        for role, name in CAMERA_ROLES:
            serial = meta.get(f"{role}_cam_serial")
            if not serial:
                continue
            serial = str(serial)
            frames = _open_recording(folder, serial, T)
            if frames is None:
                warnings.warn(f"{folder}: no recordings/MP4/{serial}.mp4 for camera {name}; skipped", stacklevel=2)
                continue
            h, w = frames.frame_shape[:2]
            if role == "wrist":
                ext, poses = _wrist_extrinsics(h5, serial, T, cartesian, config)
                T_world_cam = poses[0]
            else:
                # cam2base override > per-step h5 > metadata; exterior cameras are static
                override = extrinsics.lookup(episode_keys, [serial, f"{serial}_left"])
                ext_key = f"{EXTRINSICS_GROUP}/{serial}_left"
                if override is not None:
                    ext = check_6vec(override, f"{serial}", config.extrinsics_path)
                elif h5.has(ext_key):
                    ext = h5.read(ext_key, (None, 6), T)
                elif meta.get(f"{role}_cam_extrinsics") is not None:
                    ext = check_6vec(meta[f"{role}_cam_extrinsics"], f"{role}_cam_extrinsics", meta_path)
                else:
                    ext = np.zeros(6)
                T_world_cam, poses = camera_poses_from_extrinsics(ext)
            calibrated = not is_zero_filled(ext)
            K, size = _raw_intrinsics(intrinsics, h5, episode_keys, serial, name, config, needed=calibrated)
            calibrated = calibrated and K is not None
            camera = (scaled_camera(K, size, (w, h), T_world_cam) if K is not None
                      else Camera.from_fov(w, h, NOMINAL_FOV_Y_DEG, T_world_cam))
            if K is not None:
                check_principal_point(camera, f"intrinsics[{episode_id}][{serial}]", size,
                                      config.intrinsics_path or traj_path)
            if not calibrated:
                uncalibrated.append(name)
            cameras[name] = CameraStream(name, camera, frames, poses=poses, calibrated=calibrated)
            pair = _stereo_entry(folder, h5, serial, T)
            if pair is not None:
                stereo[name] = pair
    instructions = _language_of(_JsonByEpisode(config.language_path), episode_keys) if config.language_path else []
    language = instructions[0] if instructions else str(meta.get("current_task", ""))
    success = _success_of(meta, folder)
    metadata = {"source": "droid_raw", "droid": {"folder": str(folder), "uuid": episode_id,
                                                 "serials": {n: str(meta.get(f"{r}_cam_serial", "")) for r, n in
                                                             CAMERA_ROLES},
                                                 "instructions": instructions or [language],
                                                 "tcp_offset_m": list(config.tcp),
                                                 "ee_pose": "panda_link8 flange @ tcp_offset",
                                                 "embodiment": config.embodiment,
                                                 "stereo": stereo},
                "uncalibrated_cameras": uncalibrated, "calibrated": not uncalibrated}
    _warn_uncalibrated(uncalibrated)
    try:
        return Episode(episode_id, config.fps, language, cameras, robot, success=success, metadata=metadata)
    except ValidationError as exc:
        raise ValidationError(exc.field, exc.expected, exc.found, folder) from exc


def _raw_intrinsics(intrinsics: _JsonByEpisode, h5: _H5, episode_keys: list[str], serial: str, name: str,
                    config: DroidConfig, needed: bool) -> tuple[np.ndarray | None, tuple[int, int] | None]:
    """(K, the (width, height) it refers to) of one raw camera, or (None, None) when allowed.

    Order: the user's intrinsics.json > ``/observation/camera_intrinsics/<serial>_left`` (3x3)."""
    episode_id = episode_keys[0]
    entry = intrinsics.lookup(episode_keys, [serial, f"{serial}_left", name])
    if entry is not None:
        return _entry_intrinsics(entry, config, f"intrinsics[{episode_id}][{serial}]", config.intrinsics_path)
    key = f"{INTRINSICS_GROUP}/{serial}_left"
    if h5.has(key):
        raw = np.asarray(h5.f[key][()], np.float64)
        return intrinsics_from_droid(raw.reshape(-1, 3, 3)[0], f"/{key}", h5.path), tuple(config.intrinsics_size)
    if needed and config.require_intrinsics:
        raise ValidationError(
            f"intrinsics[{episode_id}][{serial}]",
            f"intrinsics of camera {name} (serial {serial}) in the intrinsics.json given as "
            "DroidConfig.intrinsics_path or in trajectory.h5 /observation/camera_intrinsics",
            "none", config.intrinsics_path or h5.path)
    return None, None


def _success_of(meta: dict, folder: Path) -> bool | None:
    """The metadata's ``success``, else DROID's folder convention (``.../success/...``)."""
    if "success" in meta:
        return bool(meta["success"])
    parts = folder.as_posix()
    return True if "/success/" in parts else False if "/failure/" in parts else None


def check_6vec(value, field_name: str, source) -> np.ndarray:
    """A finite (6,) or (T, 6) extrinsics array."""
    try:
        arr = np.asarray(value, np.float64)
    except (TypeError, ValueError) as exc:
        raise ValidationError(field_name, "[x, y, z, rx, ry, rz]", repr(value), source) from exc
    if arr.shape[-1:] != (6,) or arr.ndim > 2 or not np.isfinite(arr).all():
        raise ValidationError(field_name, "finite [x, y, z, rx, ry, rz]", f"shape {arr.shape}", source)
    return arr


def _warn_uncalibrated(names: list[str]) -> None:
    # the text leaves out the episode id so that Python shows it once per camera set, not once per
    # episode of a 76k-episode dataset; each episode's list is in metadata["uncalibrated_cameras"]
    if names:
        warnings.warn(f"DROID cameras {names} have no usable extrinsics/intrinsics (zero-filled, a constant "
                      "pose for the moving wrist camera, or missing): marked uncalibrated "
                      "(episode.metadata['uncalibrated_cameras'] lists them per episode)", stacklevel=3)


class DroidRawDataset(ListedEpisodes):
    """Raw DROID episode folders under ``root`` (or ``root`` itself), read one at a time.

    Args:
        root: an episode folder, or a folder with episode folders anywhere below it.
        config: user-supplied intrinsics/extrinsics/language files and conventions.
    """

    def __init__(self, root: str | Path, config: DroidConfig | None = None):
        self.root = Path(root)
        if not self.root.exists():
            raise FileFormatError(self.root, "DROID folder not found")
        self.config = config or DroidConfig()
        self.folders = find_episode_folders(self.root)
        if not self.folders:
            raise FileFormatError(self.root, "no DROID episode (trajectory.h5 next to metadata_<id>.json) found")
        self._ids = [self._id_of(f) for f in self.folders]

    @staticmethod
    def _id_of(folder: Path) -> str:
        metas = sorted(folder.glob("metadata_*.json"))
        return metas[0].stem[len("metadata_"):] if metas else folder.name

    def load_episode(self, index_or_id: int | str) -> Episode:
        return read_droid_episode(self.folders[self._index(index_or_id, self.root)], self.config)

    def __repr__(self) -> str:
        return f"DroidRawDataset({str(self.root)!r}, episodes={len(self)})"


# ---------------------------------------------------------------------- LeRobot port
PORT_STATE = "observation.state."
PORT_EXTRINSICS = "camera_extrinsics."
PORT_CAMERAS = ("exterior_1_left", "exterior_2_left", "wrist_left")


def is_droid_lerobot(info: dict) -> bool:
    """Whether a LeRobot ``info.json`` describes the DROID port (its own column names)."""
    features = info.get("features") or {}
    return f"{PORT_STATE}cartesian_position" in features and f"{PORT_STATE}joint_position" in features


class DroidLeRobotDataset:
    """The LeRobot port of DROID (``lerobot/droid_1.0.1``, v3.0) as calibrated Episodes.

    A mapping layer over ``LeRobotDataset(root).read_columns(i)``: ``observation.state.
    {joint_position, gripper_position, cartesian_position}`` -> robot track, and
    ``camera_extrinsics.<camera>`` (one 6-vector per frame, constant within an episode) -> camera
    poses. All-zero extrinsics (written by derivatives that had none) leave the camera
    uncalibrated with a warning; so does the wrist camera unless ``config.wrist_offset`` is given
    (the port keeps only one constant wrist extrinsic). Intrinsics come from
    ``config.intrinsics_path`` keyed by the episode id (``episode_000012``), the episode index
    (``"12"``) or ``"*"``, then by camera name.

    Args:
        root: the dataset folder.
        config: user-supplied calibration files and conventions.
    """

    def __init__(self, root: str | Path, config: DroidConfig | None = None):
        self.root = Path(root)
        self.config = config or DroidConfig()
        self.dataset = LeRobotDataset(self.root)
        if not is_droid_lerobot(self.dataset.info):
            raise FileFormatError(Path(self.root) / "meta/info.json",
                                  f"not the DROID LeRobot port: no '{PORT_STATE}cartesian_position' and "
                                  f"'{PORT_STATE}joint_position' features")
        self._intrinsics = _JsonByEpisode(self.config.intrinsics_path)

    def __len__(self) -> int:
        return len(self.dataset)

    @property
    def episode_ids(self) -> list[str]:
        return self.dataset.episode_ids

    def __iter__(self):
        for i in range(len(self)):
            yield self.load_episode(i)

    def load_episode(self, index_or_id: int | str) -> Episode:
        """One episode with DROID's columns mapped to a calibrated Episode."""
        entry = self.dataset.entry(index_or_id)
        base = self.dataset.load_episode(index_or_id)
        cols = self.dataset.read_columns(index_or_id)
        src = f"{entry.data_path} (episode {entry.index})"
        T = base.num_frames

        def column(name: str, width: int) -> np.ndarray:
            if name not in cols:
                raise FileFormatError(entry.data_path, f"missing column '{name}'")
            arr = np.asarray(cols[name], np.float64).reshape(T, -1)
            if arr.shape[1] != width:
                raise ValidationError(name, f"{width} values per frame", f"{arr.shape[1]}", src)
            return arr

        cartesian = column(f"{PORT_STATE}cartesian_position", 6)
        robot = robot_track(column(f"{PORT_STATE}joint_position", 7),
                            column(f"{PORT_STATE}gripper_position", 1)[:, 0], cartesian, self.config, src)
        flange = pose_from_euler6(cartesian)
        episode_keys = [entry.episode_id, str(entry.index)]
        cameras, uncalibrated = {}, []
        for name, stream in base.cameras.items():
            h, w = stream.rgb.frame_shape[:2]
            ext_name = f"{PORT_EXTRINSICS}{name}"
            ext = column(ext_name, 6) if ext_name in cols else np.zeros((T, 6))
            calibrated = not is_zero_filled(ext)
            T_world_cam, poses = camera_poses_from_extrinsics(ext) if calibrated else (np.eye(4), None)
            if name.startswith("wrist"):
                if self.config.wrist_offset is not None:
                    poses = flange @ pose_from_euler6(np.asarray(self.config.wrist_offset, np.float64))
                    T_world_cam, calibrated = poses[0], True
                else:
                    calibrated, poses = False, None
            entry_k = self._intrinsics.lookup(episode_keys, [name])
            if entry_k is not None:
                K, size = _entry_intrinsics(entry_k, self.config, f"intrinsics[{entry.episode_id}][{name}]",
                                            self.config.intrinsics_path)
                camera = scaled_camera(K, size, (w, h), T_world_cam)
                check_principal_point(camera, f"intrinsics[{entry.episode_id}][{name}]", size,
                                      self.config.intrinsics_path)
            elif self.config.require_intrinsics and calibrated:
                raise ValidationError(f"intrinsics[{entry.episode_id}][{name}]",
                                      f"intrinsics of camera {name} in the intrinsics.json given as "
                                      "DroidConfig.intrinsics_path (keyed by episode id, index or '*')",
                                      "none", self.config.intrinsics_path or src)
            else:
                camera, calibrated = Camera.from_fov(w, h, NOMINAL_FOV_Y_DEG, T_world_cam), False
            if not calibrated:
                uncalibrated.append(name)
            cameras[name] = CameraStream(name, camera, stream.rgb, poses=poses, calibrated=calibrated)
        success = base.success
        if success is None:
            for key in ("file_path", "recording_folderpath"):
                if key in cols and len(cols[key]):
                    success = "/success/" in str(cols[key][0])
                    break
        instructions = [str(cols[k][0]) for k in ("language_instruction", "language_instruction_2",
                                                  "language_instruction_3") if k in cols and T and str(cols[k][0])]
        language = base.language or (instructions[0] if instructions else "")
        metadata = dict(base.metadata, source="droid_lerobot",
                        droid={"instructions": instructions, "tcp_offset_m": list(self.config.tcp),
                               "ee_pose": "panda_link8 flange @ tcp_offset", "embodiment": self.config.embodiment},
                        uncalibrated_cameras=uncalibrated, calibrated=not uncalibrated)
        _warn_uncalibrated(uncalibrated)
        try:
            return Episode(base.episode_id, base.fps, language, cameras, robot, timestamps=base.timestamps,
                           success=success, metadata=json.loads(json.dumps(metadata, default=str)))
        except ValidationError as exc:
            raise ValidationError(exc.field, exc.expected, exc.found, src) from exc

    def __repr__(self) -> str:
        return f"DroidLeRobotDataset({str(self.root)!r}, episodes={len(self)})"
