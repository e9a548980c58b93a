"""RLBench demonstrations (stepjam/RLBench ``tools/dataset_generator.py`` layout) read as Episodes.

Layout written by ``save_demo`` (``rlbench/backend/const.py`` names)::

    <task>/variation<N>/variation_descriptions.pkl      list of instruction strings (pickle)
    <task>/variation<N>/episodes/episode<K>/low_dim_obs.pkl
                                                        pickled ``rlbench.demo.Demo`` of
                                                        ``rlbench.backend.observation.Observation``
                                                        (image fields set to None before pickling)
    <task>/variation<N>/episodes/episode<K>/<cam>_rgb/<i>.png     uint8 RGB
    <task>/variation<N>/episodes/episode<K>/<cam>_depth/<i>.png   depth in [0, 1] packed in RGB by
                                                        ``float_array_to_rgb_image(d, 2**24 - 1)``
    <task>/variation<N>/episodes/episode<K>/<cam>_mask/<i>.png    object handles as RGB bytes
                                                        (handle = R + 256 G + 65536 B)

with ``<cam>`` among ``left_shoulder, right_shoulder, overhead, wrist, front``. Each observation's
``misc`` holds ``<cam>_camera_extrinsics`` (4x4 camera -> world, PyRep ``get_matrix``),
``<cam>_camera_intrinsics`` (3x3, PyRep ``get_intrinsic_matrix``: *negative* focal lengths,
principal point ``(W/2, H/2)``), ``<cam>_camera_near`` / ``_far`` (m).

Conventions undone here (docs/readers.md, "RLBench"):

- Depth: ``near + d * (far - near)`` m, as RLBench's ``get_stored_demos`` does.
- Camera: PyRep's model maps pixel (u, v) with depth z to ``(u - cx) z / fx`` with ``fx < 0``
  (``pointcloud_from_depth_and_camera_params``); in OpenCV axes that is ``K = diag(|fx|, |fy|)``
  and ``T_world_cam = extrinsics @ diag(-1, -1, 1, 1)``. The principal point ``W/2`` counts from
  the image corner; under our pixel-center convention it is ``W/2 - 0.5`` (the frustum is
  symmetric), so our rays are PyRep's shifted by half a pixel.
- ``gripper_pose`` is ``[x, y, z, qx, qy, qz, qw]`` (PyRep ``get_pose``, quaternion xyzw) of the
  ``Panda_tip``; ``gripper_matrix`` the same as 4x4 (preferred when present).
- The pickle is never loaded with ``pickle.load``: :class:`RLBenchUnpickler` resolves only the
  globals listed in ``RLBENCH_ALLOWED`` and rebuilds the two RLBench classes as plain records.
"""

from __future__ import annotations

import io
import pickle
import re
import warnings
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.transforms import pose_from_pos_quat
from contactflow.data.embodiments import EMBODIMENTS
from contactflow.data.episode import CameraStream, Episode, RobotTrack
from contactflow.data.frames import ArrayFrames
from contactflow.data.lerobot import NOMINAL_FOV_Y_DEG
from contactflow.data.readers.listing import ListedEpisodes

CAMERAS = ("left_shoulder", "right_shoulder", "overhead", "wrist", "front")
"""RLBench's cameras (``ObservationConfig``); ``active`` is not saved by the dataset generator."""

DEPTH_SCALE = 2**24 - 1
"""``rlbench.backend.const.DEPTH_SCALE``: depth in [0, 1] times this, packed into 24 RGB bits."""

RLBENCH_FPS = 20.0
"""PyRep's default simulation step is 0.05 s and RLBench records one observation per step."""

EMBODIMENT = "panda"
PANDA_OPEN_WIDTH = 0.08
"""CoppeliaSim Panda gripper: two prismatic finger joints of 0 .. 0.04 m each."""

PANDA_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8)) + ("panda_finger_joint1", "panda_finger_joint2")
"""PyRep's ``Panda_joint1..7`` and ``Panda_gripper_joint1/2`` (the order RLBench stores them in) under
the pybullet ``panda.urdf`` names. Both fingers are kept: they move independently (a grasp off the
object's center leaves them centimeters apart), so deriving the second from the first (the URDF's
mimic) would put one finger in the wrong place."""
PYREP_TO_OPENCV = np.diag([-1.0, -1.0, 1.0, 1.0])
"""Right-multiplied onto PyRep's camera matrix: its x/y axes point against OpenCV's (fx, fy < 0)."""

_EPISODE = re.compile(r"^episode(\d+)$")
_VARIATION = re.compile(r"^variation(\d+)$")


class RLBenchRecord:
    """Plain stand-in for ``rlbench.demo.Demo`` / ``rlbench.backend.observation.Observation``:
    keeps the pickled ``__dict__`` and runs nothing of RLBench."""

    kind = "record"

    def __setstate__(self, state):
        if not isinstance(state, dict):
            raise pickle.UnpicklingError(f"{self.kind}: expected a dict state, found {type(state).__name__}")
        self.state = state


class DemoRecord(RLBenchRecord):
    kind = "rlbench.demo.Demo"


class ObservationRecord(RLBenchRecord):
    kind = "rlbench.backend.observation.Observation"


def _numpy_globals() -> dict:
    try:
        from numpy._core.multiarray import _reconstruct, scalar  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1
        from numpy.core.multiarray import _reconstruct, scalar
    out = {}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out[(mod, "_reconstruct")] = _reconstruct
        out[(mod, "scalar")] = scalar
    out[("numpy", "ndarray")] = np.ndarray
    out[("numpy", "dtype")] = np.dtype
    return out


RLBENCH_ALLOWED = {
    ("rlbench.demo", "Demo"): DemoRecord,
    ("rlbench.backend.observation", "Observation"): ObservationRecord,
    ("builtins", "object"): object,
    ("copyreg", "_reconstructor"): __import__("copyreg")._reconstructor,
    ("copy_reg", "_reconstructor"): __import__("copyreg")._reconstructor,
    ("_codecs", "encode"): __import__("_codecs").encode,
    **_numpy_globals(),
}
"""Every global an RLBench pickle may name: the two RLBench classes (mapped to records), numpy
arrays / dtypes / scalars (numpy 1 and 2 module names; numpy 2's ``numpy.dtypes.*DType`` classes
resolve to ``np.dtype``), and the protocol's own helpers. Anything else is refused."""


class RLBenchUnpickler(pickle.Unpickler):
    """Unpickler resolving only ``RLBENCH_ALLOWED`` (so reading a pickle runs no foreign code)."""

    def __init__(self, file, source: str | Path):
        super().__init__(file, encoding="latin1")
        self.source = str(source)

    def find_class(self, module: str, name: str):
        if (module, name) in RLBENCH_ALLOWED:
            return RLBENCH_ALLOWED[(module, name)]
        if module in ("numpy.dtypes",) and name.endswith("DType"):
            return np.dtype
        raise FileFormatError(self.source, f"pickle refers to '{module}.{name}', which is not on the RLBench "
                                           "allow-list (rlbench Demo/Observation, numpy arrays and scalars)")


def load_rlbench_pickle(path: str | Path):
    """The content of an RLBench pickle with records in place of RLBench objects."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "file not found")
    try:
        return RLBenchUnpickler(io.BytesIO(path.read_bytes()), path).load()
    except FileFormatError:
        raise
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, TypeError, ValueError,
            KeyError) as exc:
        raise FileFormatError(path, f"not a readable RLBench pickle ({type(exc).__name__}: {exc})") from exc


def observations_of(value, path: Path) -> list[dict]:
    """The per-step state dicts of a loaded ``low_dim_obs.pkl`` (a Demo or a list of Observations)."""
    obs = value.state.get("_observations") if isinstance(value, DemoRecord) else value
    if not isinstance(obs, list) or not obs or not all(isinstance(o, ObservationRecord) for o in obs):
        raise FileFormatError(path, "expected a pickled rlbench.demo.Demo whose _observations are "
                                    f"rlbench Observations, found {type(value).__name__}")
    return [o.state for o in obs]


def decode_depth_png(rgb: np.ndarray) -> np.ndarray:
    """RLBench's 24-bit depth PNG (R high byte) -> the stored value in [0, 1]."""
    rgb = np.asarray(rgb).astype(np.int64)
    return (rgb[..., 0] * 65536 + rgb[..., 1] * 256 + rgb[..., 2]) / DEPTH_SCALE


def decode_mask_png(rgb: np.ndarray) -> np.ndarray:
    """RLBench's mask PNG (object handle as R + 256 G + 65536 B) -> (H, W) int32 handles."""
    rgb = np.asarray(rgb).astype(np.int64)
    return (rgb[..., 0] + rgb[..., 1] * 256 + rgb[..., 2] * 65536).astype(np.int32)


def camera_from_pyrep(intrinsics, extrinsics, width: int, height: int, source) -> tuple[Camera, np.ndarray]:
    """(Camera in OpenCV axes and our pixel-center convention, ``T_world_cam``) from PyRep's
    ``get_intrinsic_matrix`` and ``get_matrix``."""
    K = np.asarray(intrinsics, np.float64)
    E = np.asarray(extrinsics, np.float64)
    if K.shape != (3, 3) or E.shape != (4, 4) or not (np.isfinite(K).all() and np.isfinite(E).all()):
        raise ValidationError("misc.<cam>_camera_intrinsics/extrinsics", "a 3x3 and a 4x4 finite matrix",
                              f"shapes {K.shape} and {E.shape}", source)
    # PyRep renders at the resolution K was made for: principal point (W/2, H/2) from the corner
    w0, h0 = int(round(2 * K[0, 2])), int(round(2 * K[1, 2]))
    K_cv = np.array([[abs(K[0, 0]), 0.0, K[0, 2] - 0.5], [0.0, abs(K[1, 1]), K[1, 2] - 0.5], [0.0, 0.0, 1.0]])
    T = E @ PYREP_TO_OPENCV
    cam = Camera(K_cv, w0, h0, T)
    if (w0, h0) != (width, height):
        cam = cam.resized(width, height)
    return cam, T


def _read_pngs(folder: Path, T: int) -> list[np.ndarray] | None:
    if not folder.is_dir():
        return None
    files = [folder / f"{i}.png" for i in range(T)]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise FileFormatError(folder, f"expected {T} images 0.png .. {T - 1}.png (one per observation), "
                                      f"missing {missing[:3]}")
    try:
        return [np.asarray(iio.imread(f)) for f in files]
    except (OSError, ValueError) as exc:
        raise FileFormatError(folder, f"unreadable PNG: {exc}") from exc


def is_rlbench_root(path: str | Path) -> bool:
    """A dataset root (``<task>/variation<N>/episodes/episode<K>/low_dim_obs.pkl``), a task folder
    or a single episode folder."""
    return bool(find_rlbench_episodes(path))


def find_rlbench_episodes(path: str | Path) -> list[Path]:
    path = Path(path)
    if not path.is_dir():
        return []
    if (path / "low_dim_obs.pkl").is_file():
        return [path]
    found = list(path.glob("variation*/episodes/episode*/low_dim_obs.pkl"))
    found += list(path.glob("*/variation*/episodes/episode*/low_dim_obs.pkl"))

    def key(p: Path):
        ep, var = p.parent, p.parent.parent.parent
        return (var.parent.name, int(_VARIATION.match(var.name).group(1)) if _VARIATION.match(var.name) else -1,
                int(_EPISODE.match(ep.name).group(1)) if _EPISODE.match(ep.name) else -1)

    return [p.parent for p in sorted(set(found), key=key)]


class RLBenchDataset(ListedEpisodes):
    """RLBench demonstrations as Episodes: a dataset root, a task folder or one episode folder.

    Args:
        path: the folder.
        base_pose: (4, 4) ``T_world_base`` of the Panda in RLBench's world. RLBench's files do not
            store it; without it the robot track gets the identity, ``metadata["rlbench"]
            ["base_pose_known"]`` is False and a warning names this option (robot geometry from
            joints is then not in the cameras' world frame).
        fps: frames per second (default 20: PyRep's 0.05 s step).

    Episode ids are ``<task>/variation<N>/episode<K>``.
    """

    episode_noun = "RLBench episode ids"

    def __init__(self, path: str | Path, base_pose=None, fps: float = RLBENCH_FPS):
        self.path = Path(path)
        if not self.path.exists():
            raise FileFormatError(self.path, "RLBench folder not found")
        self._folders = find_rlbench_episodes(self.path)
        if not self._folders:
            raise FileFormatError(self.path, "no RLBench episodes (expected <task>/variation<N>/episodes/"
                                             "episode<K>/low_dim_obs.pkl)")
        self.base_pose = None if base_pose is None else np.asarray(base_pose, np.float64)
        if self.base_pose is not None and self.base_pose.shape != (4, 4):
            raise ValidationError("base_pose", "a 4x4 T_world_base", f"shape {self.base_pose.shape}")
        self.fps = float(fps)
        self._ids = [self._id(f) for f in self._folders]

    @staticmethod
    def _id(folder: Path) -> str:
        var = folder.parent.parent
        return f"{var.parent.name}/{var.name}/{folder.name}"

    def _folder(self, index_or_id) -> tuple[Path, str]:
        i = self._index(index_or_id, self.path)
        return self._folders[i], self._ids[i]

    def episode_length(self, index_or_id) -> int:
        folder, _ = self._folder(index_or_id)
        path = folder / "low_dim_obs.pkl"
        return len(observations_of(load_rlbench_pickle(path), path))

    def load_episode(self, index_or_id) -> Episode:
        folder, episode_id = self._folder(index_or_id)
        pkl = folder / "low_dim_obs.pkl"
        obs = observations_of(load_rlbench_pickle(pkl), pkl)
        T = len(obs)

        def field(name: str, shape: tuple, required: bool = True):
            vals = [o.get(name) for o in obs]
            if any(v is None for v in vals):
                if required:
                    i = next(i for i, v in enumerate(vals) if v is None)
                    raise FileFormatError(pkl, f"observation {i} has no '{name}'")
                return None
            try:
                arr = np.stack([np.asarray(v, np.float64).reshape(shape) for v in vals])
            except ValueError as exc:
                raise ValidationError(f"low_dim_obs.pkl[*].{name}", f"shape {shape}",
                                      f"{np.shape(vals[0])} ({exc})", pkl) from exc
            return arr

        joints = field("joint_positions", (7,))
        fingers = field("gripper_joint_positions", (2,), required=False)
        if fingers is not None:
            width = np.clip(fingers.sum(axis=1), 0.0, PANDA_OPEN_WIDTH)
            state = 1.0 - width / PANDA_OPEN_WIDTH
            finger_q = np.clip(fingers, 0.0, PANDA_OPEN_WIDTH / 2)
        else:
            opened = field("gripper_open", (1,))[:, 0]
            state, width = 1.0 - np.clip(opened, 0, 1), None
            finger_q = np.repeat((np.clip(opened, 0, 1) * PANDA_OPEN_WIDTH / 2)[:, None], 2, axis=1)
        matrix = field("gripper_matrix", (4, 4), required=False)
        if matrix is not None:
            ee_pose = matrix
        else:
            pose = field("gripper_pose", (7,))
            ee_pose = np.stack([pose_from_pos_quat(p[:3], p[3:]) for p in pose])
        spec = EMBODIMENTS.get(EMBODIMENT)
        if self.base_pose is None:
            warnings.warn(f"{folder}: RLBench stores no robot base pose; the robot track uses the identity. "
                          "Give base_pose= (T_world_base of the Panda) for geometry from joints", stacklevel=2)
        robot = RobotTrack(EMBODIMENT, spec.resolve_path() if spec is not None else "", PANDA_JOINT_NAMES,
                           np.concatenate([joints, finger_q], axis=1), state,
                           np.eye(4) if self.base_pose is None else self.base_pose, width, ee_pose)

        miscs = [o.get("misc") or {} for o in obs]
        cameras, uncalibrated, depth_without_planes = {}, [], []
        for cam in CAMERAS:
            rgb = _read_pngs(folder / f"{cam}_rgb", T)
            if rgb is None:
                continue
            rgb = np.stack([a[..., :3] for a in rgb]).astype(np.uint8)
            h, w = rgb.shape[1:3]
            kint, kext = f"{cam}_camera_intrinsics", f"{cam}_camera_extrinsics"
            calibrated = all(kint in m and kext in m for m in miscs)
            poses = None
            if calibrated:
                pairs = [camera_from_pyrep(m[kint], m[kext], w, h, f"{pkl}: misc[{cam}]") for m in miscs]
                camera = pairs[0][0]
                all_T = np.stack([p[1] for p in pairs])
                if not np.allclose(all_T, all_T[:1], atol=1e-9):
                    poses = all_T
            else:
                camera = Camera.from_fov(w, h, NOMINAL_FOV_Y_DEG)
                uncalibrated.append(cam)
            depth = None
            packed = _read_pngs(folder / f"{cam}_depth", T)
            if packed is not None:
                near = [m.get(f"{cam}_camera_near") for m in miscs]
                far = [m.get(f"{cam}_camera_far") for m in miscs]
                if any(v is None for v in near + far):
                    depth_without_planes.append(cam)
                else:
                    d = np.stack([decode_depth_png(a[..., :3]) for a in packed])
                    n, f = np.asarray(near, np.float64)[:, None, None], np.asarray(far, np.float64)[:, None, None]
                    depth = ArrayFrames((n + d * (f - n)).astype(np.float32), f"{cam}_depth")
            seg, labels = None, {}
            masks = _read_pngs(folder / f"{cam}_mask", T)
            if masks is not None:
                seg = np.stack([decode_mask_png(a[..., :3]) for a in masks])
                labels = {int(hd): f"handle/{int(hd)}" for hd in np.unique(seg)}
                seg = ArrayFrames(seg, f"{cam}_mask")
            cameras[cam] = CameraStream(cam, camera, ArrayFrames(rgb, f"{cam}_rgb"), depth=depth, segmentation=seg,
                                        segmentation_labels=labels, poses=poses, calibrated=calibrated)
        if not cameras:
            raise FileFormatError(folder, f"no camera image folders (<cam>_rgb/ for <cam> in {CAMERAS})")
        descriptions = self._descriptions(folder)
        var = folder.parent.parent
        metadata = {"source": "rlbench",
                    "rlbench": {"folder": str(folder), "task": var.parent.name, "variation": var.name,
                                "descriptions": descriptions, "base_pose_known": self.base_pose is not None,
                                "depth_without_near_far": depth_without_planes,
                                "variation_index": _plain(miscs[0].get("variation_index"))},
                    "uncalibrated_cameras": uncalibrated, "calibrated": not uncalibrated}
        try:
            return Episode(episode_id, self.fps, descriptions[0] if descriptions else "", cameras, robot,
                           success=True, metadata=metadata)
        except ValidationError as exc:
            raise ValidationError(exc.field, exc.expected, exc.found, folder) from exc

    @staticmethod
    def _descriptions(folder: Path) -> list[str]:
        path = folder.parent.parent / "variation_descriptions.pkl"
        if not path.is_file():
            return []
        value = load_rlbench_pickle(path)
        if not isinstance(value, (list, tuple)) or not all(isinstance(s, str) for s in value):
            raise FileFormatError(path, f"expected a list of instruction strings, found {type(value).__name__}")
        return list(value)

    def __repr__(self) -> str:
        return f"RLBenchDataset({str(self.path)!r}, episodes={len(self)})"


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    return v if isinstance(v, (int, float, str, type(None))) else str(v)
