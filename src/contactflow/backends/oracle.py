"""Oracle backends, named for what they read from the Episode (simulator ground truth or a
dataset's annotations); they never look at pixels.

- ``oracle_masks`` (``OracleMaskDetector3D``, ``OracleSegmenter2D``): segmentation masks and depth
  only, the stand-in for SAM3 + a stereo/depth camera. Boxes are fitted to the masked pointmap of
  the frame they are asked about; nothing about the object's pose, extents or mesh is read.
- ``oracle_pose`` (``OraclePoseDetector3D``): also the object's ground-truth pose in every frame
  and its mesh (``ObjectPoseOracle``): the labelled upper bound, not a perception result.
"""

from __future__ import annotations

import numpy as np

from contactflow.backends.geometric import euclidean_clusters
from contactflow.backends.protocols import Box3D, FrameObservation
from contactflow.core.errors import ValidationError
from contactflow.core.transforms import compose, make_pose
from contactflow.data.episode import CameraStream, Episode, ObjectTrack
from contactflow.geometry.meshes import fit_box, load_object_mesh
from contactflow.geometry.surface import sample_surface


def noun_matches(noun: str, name: str) -> bool:
    """Whether a candidate noun names an object (``"cube"`` matches ``"cube_small"``, ``"red cube"``)."""
    n = noun.lower().strip()
    words = name.lower().replace("_", " ").replace("-", " ").replace("/", " ").split()
    n_words = n.replace("_", " ").split()
    if not n_words:
        return False
    return n == name.lower() or n_words[-1] in words or any(w.rstrip("s") == n_words[-1].rstrip("s") for w in words)


def mesh_box(obj: ObjectTrack, t: int) -> Box3D:
    """The box of an ObjectTrack's mesh, posed at frame t."""
    v, _ = load_object_mesh(str(obj.mesh_path), float(obj.mesh_scale))
    lo, hi = v.min(0), v.max(0)
    return Box3D(obj.name, compose(obj.poses[t], make_pose(translation=(lo + hi) / 2)), hi - lo)


def box_covers_mask(episode: Episode, stream: CameraStream, obj_name: str, box_at, min_fraction: float = 0.6,
                    margin: float = 0.005) -> bool:
    """Whether most segmented points of the object (in the first of the first five frames where it
    is visible) fall inside ``box_at(t)``; True when there is nothing to check against (some
    datasets' meshes are not expressed in the frame of their poses)."""
    if stream.segmentation is None or stream.depth is None:
        return True
    seg = OracleSegmenter2D(episode, stream.name)
    for t in range(min(len(stream.depth), 5)):
        mask = seg.object_mask(obj_name, t)
        if mask.sum() < 10:
            continue
        pm = stream.camera.depth_to_pointmap(np.asarray(stream.depth[t], np.float32))[mask]
        pts = stream.camera.cam_to_world(pm[np.isfinite(pm).all(1)])
        return bool(box_at(t).contains(pts, margin).mean() >= min_fraction)
    return True


def _mask_box(episode: Episode, stream: CameraStream, obj_name: str, frame: FrameObservation,
              source: str) -> Box3D | None:
    """A box fitted to the object's segmented pointmap points of ``frame`` (None: < 4 points)."""
    if stream.segmentation is None or frame.pointmap is None:
        return None
    mask = OracleSegmenter2D(episode, stream.name).object_mask(obj_name, frame.index)
    return box_of_mask_points(obj_name, mask, frame.pointmap, frame.camera, source)


def robust_mask_points(mask: np.ndarray, pointmap: np.ndarray, radius: float = 0.01) -> np.ndarray:
    """(N, 3) camera-frame pointmap points of a mask, keeping its largest 3D cluster (points
    linked closer than ``radius``): edge pixels that bleed onto a background far behind the
    object are dropped (those next to it in depth are not: a known weakness under mask noise)."""
    pts = pointmap[np.asarray(mask, bool)]
    pts = pts[np.isfinite(pts).all(1)]
    if len(pts) < 8:
        return pts
    sample = pts if len(pts) <= 6000 else pts[np.linspace(0, len(pts) - 1, 6000).astype(np.int64)]
    labels = euclidean_clusters(sample, radius)
    return sample[labels == np.bincount(labels).argmax()]


def box_of_mask_points(label: str, mask: np.ndarray, pointmap: np.ndarray, camera, source: str) -> Box3D | None:
    """An upright box (world frame) around a mask's robust points (``robust_mask_points``);
    None below 4 points."""
    pts = robust_mask_points(mask, pointmap)
    if len(pts) < 4:
        return None
    T, ext = fit_box(camera.cam_to_world(pts))
    return Box3D(label, T, ext, 1.0, source)


class OracleMaskDetector3D:
    """``oracle_masks`` 3D boxes: for each object a noun names, a box fitted to its segmented
    pointmap points in the frame asked about (what SAM3 masks on a depth camera give); the
    object's pose, extents and mesh are never read.

    Args:
        episode: the episode whose segmentation is the answer.
        camera_name: the camera (default: the first static one).
        all_when_unmatched: when no noun names an object, return every object (the interaction
            stage then picks the one the TCP enters).
    """

    name = "oracle_masks"

    def __init__(self, episode: Episode, camera_name: str | None = None, all_when_unmatched: bool = True):
        self.episode = episode
        self.stream = episode.camera_stream(camera_name)
        self.all_when_unmatched = all_when_unmatched

    def detect(self, frame: FrameObservation, nouns: list[str]) -> list[Box3D]:
        names = [n for n in self.episode.objects if any(noun_matches(k, n) for k in nouns)]
        if not names and self.all_when_unmatched:
            names = list(self.episode.objects)
        boxes = [_mask_box(self.episode, self.stream, n, frame, self.name) for n in names]
        return [b for b in boxes if b is not None]


class OraclePoseDetector3D:
    """``oracle_pose`` 3D boxes from the Episode's objects: mesh + pose, else extents + pose (each
    only when the box covers the object's segmented points), else a box fitted to the segmented
    points. Also the object's whole surface (``surface_at``, from the mesh) for the unobserved
    back side. Implements ``ObjectPoseOracle``: the upper bound, it reads the object's pose.

    Args:
        episode: the episode whose ``objects`` are the answer.
        camera_name: camera whose segmentation is used for objects without mesh or extents.
        all_when_unmatched: when no noun names an object, return every object (the interaction
            stage then picks the one the TCP enters).
    """

    name = "oracle_pose"

    def __init__(self, episode: Episode, camera_name: str | None = None, all_when_unmatched: bool = True):
        self.episode = episode
        self.stream = episode.camera_stream(camera_name)
        self.all_when_unmatched = all_when_unmatched
        self._cache: dict = {}

    def _mesh_consistent(self, obj_name: str, t: int) -> bool:
        """Whether the mesh, posed by the track, covers the object's segmented points (some
        datasets' meshes are not in the frame of their poses; then the mesh is not used)."""
        key = (obj_name, "mesh_ok")
        if key not in self._cache:
            obj = self.episode.objects[obj_name]
            self._cache[key] = box_covers_mask(self.episode, self.stream, obj_name, lambda t: mesh_box(obj, t))
        return self._cache[key]

    def _extents_consistent(self, obj_name: str) -> bool:
        key = (obj_name, "extents_ok")
        if key not in self._cache:
            obj = self.episode.objects[obj_name]
            self._cache[key] = box_covers_mask(self.episode, self.stream, obj_name,
                                               lambda t: Box3D(obj_name, obj.poses[t], np.asarray(obj.extents, float)))
        return self._cache[key]

    def knows(self, obj_name: str) -> bool:
        """Whether the episode has a pose track for this object."""
        return obj_name in self.episode.objects

    def box_at(self, obj_name: str, t: int, camera) -> Box3D | None:
        """``ObjectPoseOracle``: the object's box at frame t."""
        return self.box_of(obj_name, FrameObservation(t, None, None, None, camera))

    def surface_at(self, obj_name: str, t: int) -> np.ndarray | None:
        """``ObjectPoseOracle``: samples of the object's whole surface at frame t (None: no mesh)."""
        return self.surface_of(obj_name, t)

    def box_of(self, obj_name: str, frame: FrameObservation) -> Box3D | None:
        obj = self.episode.objects[obj_name]
        if obj.mesh_path and self._mesh_consistent(obj_name, frame.index):
            b = mesh_box(obj, frame.index)
            return Box3D(obj_name, b.T_world_box, b.extents, 1.0, self.name)
        if obj.extents is not None and self._extents_consistent(obj_name):
            return Box3D(obj_name, obj.poses[frame.index], np.asarray(obj.extents, float), 1.0, self.name)
        return _mask_box(self.episode, self.stream, obj_name, frame, self.name)

    def surface_of(self, obj_name: str, t: int, count: int = 4000) -> np.ndarray | None:
        """(count, 3) world-frame samples of the object's whole surface at frame t (from its mesh),
        or None when the dataset has no usable mesh."""
        obj = self.episode.objects[obj_name]
        if not obj.mesh_path or not self._mesh_consistent(obj_name, t):
            return None
        key = (obj_name, "samples", count)
        if key not in self._cache:
            v, f = load_object_mesh(str(obj.mesh_path), float(obj.mesh_scale))
            self._cache[key] = sample_surface(v, f, count, seed=0)
        T = obj.poses[t]
        return self._cache[key] @ T[:3, :3].T + T[:3, 3]

    def detect(self, frame: FrameObservation, nouns: list[str]) -> list[Box3D]:
        names = [n for n in self.episode.objects if any(noun_matches(k, n) for k in nouns)]
        if not names and self.all_when_unmatched:
            names = list(self.episode.objects)
        boxes = [self.box_of(n, frame) for n in names]
        return [b for b in boxes if b is not None]


OracleDetector3D = OraclePoseDetector3D
"""Deprecated name of ``OraclePoseDetector3D`` (kept for ``extract.anticipate`` and ``verify.sim``,
which take the object's mesh at its frame-0 pose on purpose)."""


class OracleSegmenter2D:
    """``oracle_masks`` 2D masks from the Episode's segmentation: ``object/<name>`` labels (or the
    object's ``segmentation_id``) for object prompts, ``robot/`` labels for the prompt ``"robot"``.

    Args:
        episode: the episode with a segmented camera stream.
        camera_name: the camera (default: the first static one).
    """

    name = "oracle_masks"

    def __init__(self, episode: Episode, camera_name: str | None = None):
        self.episode = episode
        self.stream: CameraStream = episode.camera_stream(camera_name)
        if self.stream.segmentation is None:
            raise ValidationError(f"cameras[{self.stream.name}].segmentation", "a segmentation for oracle masks",
                                  "None", f"episode {episode.episode_id}")

    def object_ids(self, obj_name: str) -> list[int]:
        ids = [i for i, lab in self.stream.segmentation_labels.items() if lab == f"object/{obj_name}"]
        obj = self.episode.objects.get(obj_name)
        if not ids and obj is not None and obj.segmentation_id is not None:
            ids = [int(obj.segmentation_id)]
        return ids

    def object_mask(self, obj_name: str, t: int) -> np.ndarray:
        return np.isin(self.stream.segmentation[t], self.object_ids(obj_name))

    def robot_mask(self, t: int) -> np.ndarray:
        return np.isin(self.stream.segmentation[t], self.stream.label_ids("robot/"))

    def segment(self, frame: FrameObservation, prompt: str, box: Box3D | None = None) -> np.ndarray:
        if prompt == "robot":
            return self.robot_mask(frame.index)
        name = box.label if box is not None and box.label in self.episode.objects else None
        if name is None:
            name = next((n for n in self.episode.objects if noun_matches(prompt, n)), None)
        if name is None:
            return np.zeros((self.stream.camera.height, self.stream.camera.width), bool)
        return self.object_mask(name, frame.index)
