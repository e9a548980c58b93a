"""Per-episode sidecar files: everything of an Episode that a LeRobot dataset has no place for.

One folder per episode (``contactflow/episode_XXXXXX/`` inside a dataset), format version
``SIDECAR_VERSION``; no pickle anywhere:

``episode.json``
    ``{"format": "contactflow.episode", "version": 1, "episode_id", "fps", "num_frames",
    "language", "success", "metadata", "cameras": {name: {"moving", "depth", "segmentation"}},
    "robot": {"embodiment", "urdf_path", "joint_names", ...} | null, "objects": {name: {"mesh_path",
    "mesh_scale", "segmentation_id", "extents"}}, "hands": {side: [fields]}, "ground_truth":
    {name: file}}``
``calibration.json``
    ``{camera: {"K": 3x3, "width", "height", "T_world_cam": 4x4 (camera -> world, OpenCV axes,
    meters), "calibrated": bool}}``
``arrays.safetensors``
    float64 arrays, exact: ``timestamps`` (T,), ``cameras/<name>/poses`` (T, 4, 4),
    ``robot/{joint_positions (T, J), gripper_state (T,), T_world_base (4, 4), gripper_width (T,),
    ee_pose (T, 4, 4)}``, ``objects/<name>/poses`` (T, 4, 4), ``hands/<side>/<field>``.
``depth/<camera>.npz``
    one zip member ``"%06d" % t`` per frame, (H, W) float32 (or float16) meters, NaN kept;
    members are decompressed one at a time, so frames are read lazily.
``segmentation/<camera>.npz``
    same layout, (H, W) uint16 ids (int32 where an id is outside [0, 65535]); the labels are in
    ``episode.json`` (``cameras.<name>.segmentation.labels``, id -> ``robot/<link>`` ...).
``ground_truth/<k>.cflow.safetensors``
    one ContactFlow file per ground-truth name (``contactflow.core.io`` format).
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from contactflow.core.atomic import atomic_path, atomic_write_json
from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.io import load_flow, save_flow
from contactflow.data.episode import CameraStream, Episode, HandTrack, ObjectTrack, RobotTrack
from contactflow.data.frames import FrameSource

SIDECAR_FORMAT = "contactflow.episode"
SIDECAR_VERSION = 1
NAME_PATTERN = re.compile(r"^[A-Za-z0-9_.\-]+$")
"""Camera names become file names and LeRobot feature keys (no '/', no spaces)."""

HAND_FIELDS = ("joints", "mano_pose", "mano_betas", "mano_trans", "confidence", "mesh_vertices", "mesh_faces",
               "mesh_parts", "mesh_pads")
DEPTH_DTYPES = ("float32", "float16")


# ---------------------------------------------------------------------- lazy frames
class NpzFrames:
    """Frames stored one per member of an ``.npz`` (zip) file, decompressed on access.

    Args:
        path: the ``.npz`` file.
        length: number of frames T (members ``000000`` .. ``T-1``).
        frame_shape: (H, W) shape of a frame.
        dtype: dtype frames are returned as (e.g. float32 depth, int32 segmentation).
    """

    def __init__(self, path: str | Path, length: int, frame_shape: tuple[int, ...], dtype):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileFormatError(self.path, "frame file not found")
        self._length = int(length)
        self._shape = tuple(int(s) for s in frame_shape)
        self.dtype = np.dtype(dtype)

    def __len__(self) -> int:
        return self._length

    @property
    def frame_shape(self) -> tuple[int, ...]:
        return self._shape

    def _read(self, npz, t: int) -> np.ndarray:
        name = f"{t:06d}"
        try:
            arr = npz[name]
        except KeyError as exc:
            raise FileFormatError(self.path, f"frame {name} missing") from exc
        except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
            raise FileFormatError(self.path, f"frame {name} unreadable: {exc}") from exc
        if arr.shape != self._shape:
            raise FileFormatError(self.path, f"frame {name} has shape {arr.shape}, expected {self._shape}")
        return arr.astype(self.dtype, copy=False)

    def _open(self):
        try:
            return np.load(self.path, allow_pickle=False)
        except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
            raise FileFormatError(self.path, f"not a readable npz file: {exc}") from exc

    def __getitem__(self, t: int) -> np.ndarray:
        if not -self._length <= t < self._length:
            raise IndexError(f"frame {t} out of range for {self._length} frames")
        with self._open() as npz:
            return self._read(npz, t % self._length)

    def read_all(self) -> np.ndarray:
        with self._open() as npz:
            frames = [self._read(npz, t) for t in range(self._length)]
        return np.stack(frames) if frames else np.zeros((0, *self._shape), self.dtype)


def write_frames_npz(path: Path, frames: FrameSource, dtype_of) -> None:
    """Write frames one per compressed zip member, streaming (one frame in memory at a time).

    Args:
        path: target ``.npz`` (written atomically).
        frames: the source frames.
        dtype_of: function frame -> dtype to store it as.
    """
    # fast deflate: float depth has noisy low mantissa bits, where higher levels cost 1.5-3x the
    # time for a few percent of size
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for t in range(len(frames)):
            arr = np.asarray(frames[t])
            arr = np.ascontiguousarray(arr.astype(dtype_of(arr), copy=False))
            with zf.open(f"{t:06d}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, arr, allow_pickle=False)


def _segmentation_dtype(frame: np.ndarray):
    if frame.dtype.kind not in "iu":
        raise ValidationError("segmentation", "integer instance ids", f"dtype {frame.dtype}")
    if frame.size and (frame.min() < 0 or frame.max() > np.iinfo(np.uint16).max):
        return np.int32
    return np.uint16


# ---------------------------------------------------------------------- write
def check_name(kind: str, name: str) -> str:
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise ValidationError(kind, "a name of letters, digits, '_', '.', '-'", repr(name))
    return name


def _json_ready(field: str, value, source) -> None:
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValidationError(field, "JSON-serializable values (no NaN/inf)", str(exc), source) from exc


def write_episode_sidecar(directory: str | Path, episode: Episode, depth_dtype: str = "float32") -> None:
    """Write ``episode``'s calibration, depth, segmentation, tracks and ground truth into ``directory``.

    Args:
        directory: an existing, empty folder (the caller commits it atomically).
        episode: a validated Episode.
        depth_dtype: ``"float32"`` (exact) or ``"float16"`` (half the size; ~0.05 % relative error).
    """
    directory = Path(directory)
    src = f"episode {episode.episode_id}"
    if depth_dtype not in DEPTH_DTYPES:
        raise ValidationError("depth_dtype", f"one of {DEPTH_DTYPES}", repr(depth_dtype))
    _json_ready("metadata", episode.metadata, src)
    T = episode.num_frames
    arrays: dict[str, np.ndarray] = {"timestamps": np.asarray(episode.timestamps, np.float64)}
    cameras, calibration = {}, {}
    for name, cam in episode.cameras.items():
        check_name("camera", name)
        entry = {"moving": cam.poses is not None, "depth": None, "segmentation": None}
        calibration[name] = dict(cam.camera.to_dict(), calibrated=bool(getattr(cam, "calibrated", True)))
        if cam.poses is not None:
            arrays[f"cameras/{name}/poses"] = np.asarray(cam.poses, np.float64)
        if cam.depth is not None:
            file = f"depth/{name}.npz"
            (directory / "depth").mkdir(exist_ok=True)
            write_frames_npz(directory / file, cam.depth, lambda a: np.dtype(depth_dtype))
            entry["depth"] = {"file": file, "dtype": depth_dtype, "units": "m"}
        if cam.segmentation is not None:
            file = f"segmentation/{name}.npz"
            (directory / "segmentation").mkdir(exist_ok=True)
            write_frames_npz(directory / file, cam.segmentation, _segmentation_dtype)
            entry["segmentation"] = {"file": file,
                                     "labels": {str(int(k)): str(v) for k, v in cam.segmentation_labels.items()}}
        cameras[name] = entry
    robot = None
    if episode.robot is not None:
        r = episode.robot
        robot = {"embodiment": r.embodiment, "urdf_path": str(r.urdf_path), "joint_names": list(r.joint_names)}
        arrays.update({"robot/joint_positions": r.joint_positions, "robot/gripper_state": r.gripper_state,
                       "robot/T_world_base": r.T_world_base})
        if r.gripper_width is not None:
            arrays["robot/gripper_width"] = r.gripper_width
        if r.ee_pose is not None:
            arrays["robot/ee_pose"] = r.ee_pose
    objects = {}
    for name, obj in episode.objects.items():
        objects[name] = {"mesh_path": obj.mesh_path, "mesh_scale": float(obj.mesh_scale),
                         "segmentation_id": None if obj.segmentation_id is None else int(obj.segmentation_id),
                         "extents": None if obj.extents is None else np.asarray(obj.extents, float).tolist()}
        arrays[f"objects/{name}/poses"] = obj.poses
    hands = {}
    for side, hand in episode.hands.items():
        present = [f for f in HAND_FIELDS if getattr(hand, f) is not None]
        hands[side] = present
        for f in present:
            arrays[f"hands/{side}/{f}"] = getattr(hand, f)
    ground_truth = {}
    if episode.ground_truth:
        (directory / "ground_truth").mkdir(exist_ok=True)
    for k, (name, flow) in enumerate(episode.ground_truth.items()):
        file = f"ground_truth/{k:02d}.cflow.safetensors"
        save_flow(directory / file, flow)
        ground_truth[name] = file

    with atomic_path(directory / "arrays.safetensors") as tmp:
        save_file({k: np.ascontiguousarray(np.asarray(v, np.float64)) for k, v in arrays.items()}, str(tmp))
    atomic_write_json(directory / "calibration.json", calibration)
    atomic_write_json(directory / "episode.json", {
        "format": SIDECAR_FORMAT, "version": SIDECAR_VERSION, "episode_id": episode.episode_id,
        "fps": float(episode.fps), "num_frames": T, "language": episode.language, "success": episode.success,
        "metadata": episode.metadata, "cameras": cameras, "robot": robot, "objects": objects, "hands": hands,
        "ground_truth": ground_truth, "arrays": "arrays.safetensors", "calibration": "calibration.json",
    })


# ---------------------------------------------------------------------- read
def read_json(path: Path) -> dict:
    """Load a JSON object, raising FileFormatError naming the file when it is missing or malformed."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise FileFormatError(path, "file not found") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(path, f"cannot read: {exc}") from exc
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(path, f"malformed JSON ({exc})") from exc
    if not isinstance(obj, dict):
        raise FileFormatError(path, f"expected a JSON object, found {type(obj).__name__}")
    return obj


def _need(d: dict, key: str, path: Path):
    if key not in d:
        raise FileFormatError(path, f"missing entry '{key}'")
    return d[key]


def read_episode_sidecar(directory: str | Path, rgb: dict[str, FrameSource]) -> Episode:
    """Assemble the Episode stored in ``directory`` around the given RGB frame sources.

    Args:
        directory: a sidecar folder written by ``write_episode_sidecar``.
        rgb: camera name -> its RGB frames (from the dataset's videos).

    Raises:
        FileFormatError: a sidecar file is missing, malformed or of an unknown version.
        ValidationError: the stored arrays disagree with each other or with the videos.
    """
    directory = Path(directory)
    meta_path = directory / "episode.json"
    meta = read_json(meta_path)
    if meta.get("format") != SIDECAR_FORMAT:
        raise FileFormatError(meta_path, f"not a contactflow episode sidecar (format {meta.get('format')!r})")
    if meta.get("version") != SIDECAR_VERSION:
        raise FileFormatError(meta_path, f"unsupported sidecar version {meta.get('version')!r} "
                                         f"(this build reads {SIDECAR_VERSION})")
    arrays_path = directory / _need(meta, "arrays", meta_path)
    try:
        arrays = load_file(str(arrays_path))
    except FileNotFoundError as exc:
        raise FileFormatError(arrays_path, "file not found") from exc
    except (SafetensorError, OSError, ValueError) as exc:
        raise FileFormatError(arrays_path, f"not a readable safetensors file: {exc}") from exc

    def arr(key):
        if key not in arrays:
            raise FileFormatError(arrays_path, f"missing array '{key}'")
        return arrays[key]

    calib_path = directory / meta.get("calibration", "calibration.json")
    calibration = read_json(calib_path)
    T = int(_need(meta, "num_frames", meta_path))
    src = str(directory)
    cameras = {}
    for name, entry in _need(meta, "cameras", meta_path).items():
        if name not in rgb:
            raise FileFormatError(meta_path, f"camera '{name}' has no video in the dataset")
        cal = _need(calibration, name, calib_path)
        camera = Camera.from_dict(cal, source=calib_path)
        hw = (camera.height, camera.width)
        depth = seg = None
        labels = {}
        if entry.get("depth"):
            depth = NpzFrames(directory / entry["depth"]["file"], T, hw, np.float32)
        if entry.get("segmentation"):
            seg = NpzFrames(directory / entry["segmentation"]["file"], T, hw, np.int32)
            labels = {int(k): v for k, v in entry["segmentation"].get("labels", {}).items()}
        poses = arr(f"cameras/{name}/poses") if entry.get("moving") else None
        cameras[name] = CameraStream(name, camera, rgb[name], depth, seg, labels, poses,
                                     calibrated=bool(cal.get("calibrated", True)))
    robot = None
    if meta.get("robot"):
        r = meta["robot"]
        robot = RobotTrack(
            str(_need(r, "embodiment", meta_path)), str(r.get("urdf_path", "")),
            tuple(_need(r, "joint_names", meta_path)),
            arr("robot/joint_positions"), arr("robot/gripper_state"), arr("robot/T_world_base"),
            arrays.get("robot/gripper_width"), arrays.get("robot/ee_pose"),
        )
    objects = {}
    for name, o in meta.get("objects", {}).items():
        objects[name] = ObjectTrack(name, arr(f"objects/{name}/poses"), o.get("mesh_path"),
                                    float(o.get("mesh_scale", 1.0)), o.get("segmentation_id"),
                                    None if o.get("extents") is None else np.asarray(o["extents"], float))
    hands = {side: HandTrack(side, **{f: arr(f"hands/{side}/{f}") for f in fields})
             for side, fields in meta.get("hands", {}).items()}
    ground_truth = {name: load_flow(directory / file) for name, file in meta.get("ground_truth", {}).items()}
    try:
        return Episode(
            episode_id=str(_need(meta, "episode_id", meta_path)), fps=float(_need(meta, "fps", meta_path)),
            language=str(meta.get("language", "")), cameras=cameras, robot=robot, objects=objects, hands=hands,
            ground_truth=ground_truth, timestamps=arr("timestamps"), success=meta.get("success"),
            metadata=dict(meta.get("metadata") or {}),
        )
    except ValidationError as exc:
        raise ValidationError(exc.field, exc.expected, exc.found, src) from exc
