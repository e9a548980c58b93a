"""Protocols of the learned models extraction uses, and the plain data they exchange.

Each slot has built-ins that run anywhere (``oracle_masks``: the dataset's own masks and depth;
``oracle_pose``: also the object's pose and mesh, the upper bound; ``geometric``: classical
geometry on the pointmap) and an adapter for the paper's model that loads it from a local path
(``wilddet3d``, ``sam3``, ``robointer``). Extra capabilities are protocols of their own
(``ObjectPoseOracle``), passed in their own slot, never probed for.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.transforms import invert, transform_points


@dataclass(frozen=True)
class Box3D:
    """An oriented 3D box in the world frame.

    Attributes:
        label: the noun (or cluster name) the box was found for.
        T_world_box: (4, 4) pose of the box center and axes.
        extents: (3,) full side lengths along the box axes, meters.
        score: detector confidence in [0, 1].
        source: which detector produced it (``"oracle_masks"``, ``"oracle_pose"``, ``"geometric"``,
            ``"wilddet3d"``).
    """

    label: str
    T_world_box: np.ndarray
    extents: np.ndarray
    score: float = 1.0
    source: str = ""

    def contains(self, points_world: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: which (N, 3) world points lie inside the box grown by ``margin`` meters."""
        local = transform_points(invert(self.T_world_box), np.asarray(points_world, np.float64).reshape(-1, 3))
        return (np.abs(local) <= np.asarray(self.extents) / 2 + margin).all(axis=1)

    def distance(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) distance of world points to the box (0 inside), meters."""
        local = transform_points(invert(self.T_world_box), np.asarray(points_world, np.float64).reshape(-1, 3))
        outside = np.maximum(np.abs(local) - np.asarray(self.extents) / 2, 0.0)
        return np.linalg.norm(outside, axis=1)

    def signed_distance(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) distance of world points to the box surface, negative inside, meters."""
        local = transform_points(invert(self.T_world_box), np.asarray(points_world, np.float64).reshape(-1, 3))
        q = np.abs(local) - np.asarray(self.extents, float) / 2
        return np.where((q <= 0).all(1), q.max(1), np.linalg.norm(np.maximum(q, 0.0), axis=1))

    def closest_surface_points(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) the point of the box surface nearest to each (N, 3) world point."""
        half = np.asarray(self.extents, float) / 2
        local = transform_points(invert(self.T_world_box), np.asarray(points_world, np.float64).reshape(-1, 3))
        q = np.clip(local, -half, half)
        inside = (np.abs(local) < half).all(1)
        if inside.any():  # inside: push out through the nearest face
            gap = half[None] - np.abs(q[inside])
            axis = gap.argmin(1)
            rows = np.arange(len(axis))
            sub = q[inside]
            sub[rows, axis] = np.sign(sub[rows, axis] + 1e-12) * half[axis]
            q[inside] = sub
        return transform_points(self.T_world_box, q)

    def corners(self) -> np.ndarray:
        """(8, 3) world-frame corners."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return transform_points(self.T_world_box, signs * np.asarray(self.extents) / 2)

    def to_dict(self) -> dict:
        return {"label": self.label, "T_world_box": np.asarray(self.T_world_box).tolist(),
                "extents": np.asarray(self.extents).tolist(), "score": float(self.score), "source": self.source}


@dataclass(frozen=True)
class FrameObservation:
    """One camera frame with what detectors and segmenters may look at.

    Attributes:
        index: frame index in the episode.
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 meters along z (NaN/0 unknown), or None.
        pointmap: (H, W, 3) float32 camera-frame points (NaN unknown), or None.
        camera: the calibrated camera (``T_world_cam`` included).
    """

    index: int
    rgb: np.ndarray
    depth: np.ndarray | None
    pointmap: np.ndarray | None
    camera: Camera


@dataclass(frozen=True)
class InteractionSample:
    """What an interaction filter judges: the estimated contact against the observations.

    Attributes:
        episode_id: id of the episode.
        language: the task text.
        contact_frames: (T,) bool, frames where the extraction found contact.
        gripper_state: (T,) 0 open .. 1 closed.
        tcp_to_object: (T,) distance of the TCP to the interacting object's box, meters.
        closing_threshold: the embodiment's closed threshold on ``gripper_state``.
        rgb: (T, H, W, 3) uint8 frames, or None when the filter does not need them.
    """

    episode_id: str
    language: str
    contact_frames: np.ndarray
    gripper_state: np.ndarray
    tcp_to_object: np.ndarray
    closing_threshold: float
    rgb: np.ndarray | None = None


@dataclass(frozen=True)
class FilterDecision:
    """Verdict of an interaction filter.

    Attributes:
        accepted: keep the sample.
        score: agreement in [0, 1] between the filter's prediction and the estimate.
        reason: why (always set when rejected).
        details: JSON-serializable extras.
    """

    accepted: bool
    score: float
    reason: str = ""
    details: dict = field(default_factory=dict)


@runtime_checkable
class Detector3D(Protocol):
    """Open-vocabulary 3D box detection (slot for WildDet3D)."""

    name: str

    def detect(self, frame: FrameObservation, nouns: list[str]) -> list[Box3D]:
        """Boxes (world frame) of the objects named by ``nouns`` visible in ``frame``."""
        ...


@runtime_checkable
class Segmenter2D(Protocol):
    """Text-prompted 2D segmentation (slot for SAM3; the robot prompt for the fine-tuned robot SAM3)."""

    name: str

    def segment(self, frame: FrameObservation, prompt: str, box: Box3D | None = None) -> np.ndarray:
        """(H, W) bool mask of ``prompt`` (an object noun, or ``"robot"``) in ``frame``."""
        ...


@runtime_checkable
class InteractionFilter(Protocol):
    """Rejects samples whose predicted interaction grossly disagrees with the estimate (RobotInter slot)."""

    name: str

    def judge(self, sample: InteractionSample) -> FilterDecision: ...


@runtime_checkable
class NounExtractor(Protocol):
    """Candidate object nouns from a task instruction."""

    name: str

    def nouns(self, text: str) -> list[str]: ...


@runtime_checkable
class ObjectPoseOracle(Protocol):
    """Ground truth of the object's pose in every frame and of its whole surface (a dataset's
    pose track + mesh). Not perception: the ``oracle_pose`` upper bound uses it."""

    name: str

    def knows(self, obj_name: str) -> bool:
        """Whether poses of this object are known."""
        ...

    def box_at(self, obj_name: str, t: int, camera: Camera) -> Box3D | None:
        """The object's box (world frame) at frame t, or None."""
        ...

    def surface_at(self, obj_name: str, t: int) -> np.ndarray | None:
        """(M, 3) world samples of the object's whole surface at frame t, or None (no mesh)."""
        ...
