"""Geometric built-ins that run without learned weights.

- ``SupportPlaneDetector3D``: RANSAC fit of the support plane in the pointmap, then connected
  components (3D, voxel graph) of what stands on it, one oriented box per component.
- ``CroppedCloudSegmenter2D``: the mask of pixels whose pointmap points fall inside the 3D box
  (the projection of the cropped cloud, consistent with depth by construction: a pixel is in the
  mask only if the surface it sees is inside the box).
- ``GeometricInteractionFilter``: predicts interaction as "gripper closed while the TCP is at the
  object" and rejects samples whose estimated contact frames disagree with that prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from contactflow.backends.protocols import Box3D, FilterDecision, FrameObservation, InteractionSample
from contactflow.core.errors import ValidationError
from contactflow.core.transforms import invert, transform_points
from contactflow.geometry.meshes import fit_box


@dataclass(frozen=True)
class PlaneFit:
    """A plane ``n . x = d`` (world frame, unit normal pointing up) and its inlier count."""

    normal: np.ndarray
    offset: float
    inliers: int


def fit_support_plane(points: np.ndarray, up=(0.0, 0.0, 1.0), max_tilt_deg: float = 30.0,
                      inlier_distance: float = 0.01, iterations: int = 200, seed: int = 0) -> PlaneFit | None:
    """RANSAC: the plane with most inliers among those whose normal is within ``max_tilt_deg`` of ``up``.

    Args:
        points: (N, 3) world points (finite).
        inlier_distance: point-to-plane distance counted as inlier, meters.

    Returns:
        The refined plane (least squares on the inliers), or None when fewer than 3 points.
    """
    pts = np.asarray(points, np.float64)
    if len(pts) < 3:
        return None
    up = np.asarray(up, float) / np.linalg.norm(up)
    rng = np.random.default_rng(seed)
    sample = pts if len(pts) <= 20000 else pts[rng.choice(len(pts), 20000, replace=False)]
    idx = rng.integers(0, len(sample), size=(iterations, 3))
    a, b, c = sample[idx[:, 0]], sample[idx[:, 1]], sample[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n[ok] /= norm[ok, None]
    n *= np.where((n @ up) < 0, -1.0, 1.0)[:, None]
    ok &= (n @ up) >= np.cos(np.deg2rad(max_tilt_deg))
    if not ok.any():
        return None
    n, a = n[ok], a[ok]
    d = np.einsum("ij,ij->i", n, a)
    counts = (np.abs(sample @ n.T - d[None]) < inlier_distance).sum(0)
    best = int(np.argmax(counts))
    inl = pts[np.abs(pts @ n[best] - d[best]) < inlier_distance]
    centroid = inl.mean(0)
    _, _, vt = np.linalg.svd(inl - centroid, full_matrices=False)
    normal = vt[-1] if vt[-1] @ up >= 0 else -vt[-1]
    return PlaneFit(normal, float(normal @ centroid), int(len(inl)))


def euclidean_clusters(points: np.ndarray, radius: float) -> np.ndarray:
    """(N,) cluster label of each point: connected components of the graph linking points closer than ``radius``."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    n = len(points)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else \
        coo_matrix((n, n))
    return connected_components(graph, directed=False)[1]


class SupportPlaneDetector3D:
    """Boxes of the things standing on the support plane (no names: labels are ``cluster<k>``).

    Args:
        up: world up direction; the support plane normal must be within ``max_tilt_deg`` of it.
        min_height: points closer than this to the plane belong to it, meters.
        max_height: points higher than this above the plane are ignored (robot, clutter), meters.
        voxel: voxel size of the downsampled cloud that is clustered, meters.
        cluster_radius: points closer than this are in the same object, meters.
        min_points: clusters with fewer voxels are dropped.
    """

    name = "geometric"

    def __init__(self, up=(0.0, 0.0, 1.0), max_tilt_deg: float = 30.0, min_height: float = 0.008,
                 max_height: float = 0.4, voxel: float = 0.005, cluster_radius: float = 0.012, min_points: int = 15):
        self.up = np.asarray(up, float)
        self.max_tilt_deg = max_tilt_deg
        self.min_height = min_height
        self.max_height = max_height
        self.voxel = voxel
        self.cluster_radius = cluster_radius
        self.min_points = min_points

    def detect(self, frame: FrameObservation, nouns: list[str]) -> list[Box3D]:
        if frame.pointmap is None:
            raise ValidationError("frame.pointmap", "a pointmap for the geometric detector", "None")
        pts = frame.pointmap.reshape(-1, 3)
        pts = frame.camera.cam_to_world(pts[np.isfinite(pts).all(1)].astype(np.float64))
        plane = fit_support_plane(pts, self.up, self.max_tilt_deg)
        if plane is None:
            return []
        h = pts @ plane.normal - plane.offset
        above = pts[(h > self.min_height) & (h < self.max_height)]
        if len(above) == 0:
            return []
        keys = np.floor(above / self.voxel).astype(np.int64)
        _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        vox = above[first]
        labels = euclidean_clusters(vox, self.cluster_radius)
        boxes = []
        for k in range(labels.max() + 1):
            members = labels == k
            if members.sum() < self.min_points:
                continue
            cluster_pts = above[members[inverse.reshape(-1)]]
            T, ext = fit_box(cluster_pts, plane.normal, floor=plane.offset)
            boxes.append(Box3D(f"cluster{len(boxes)}", T, ext, float(min(1.0, members.sum() / 200)), self.name))
        return boxes


class CroppedCloudSegmenter2D:
    """The object mask as the pixels whose pointmap point lies inside the (grown) 3D box.

    Args:
        margin: the box is grown by this much, meters.
        floor_clearance: points within this height of the box bottom are the support, not the
            object, meters.
    """

    name = "cropped_cloud"

    def __init__(self, margin: float = 0.003, floor_clearance: float = 0.004):
        self.margin = margin
        self.floor_clearance = floor_clearance

    def segment(self, frame: FrameObservation, prompt: str, box: Box3D | None = None) -> np.ndarray:
        H, W = frame.camera.height, frame.camera.width
        if box is None or frame.pointmap is None:
            return np.zeros((H, W), bool)
        pts = frame.pointmap.reshape(-1, 3)
        T_box_cam = invert(box.T_world_box) @ frame.camera.T_world_cam
        half = np.asarray(box.extents) / 2
        grown = half + self.margin
        # only points within the camera-frame extremes of the grown box's corners can be inside it
        # (a box is convex); the test below decides, on those points only (NaN points fail both)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * grown
        corners_cam = transform_points(invert(T_box_cam), corners)
        slack = 1e-6 * (1.0 + float(np.abs(corners_cam).max()))
        lo, hi = corners_cam.min(0) - slack, corners_cam.max(0) + slack
        near = np.ones(len(pts), bool)
        for k in range(3):
            near &= (pts[:, k] >= lo[k]) & (pts[:, k] <= hi[k])
        idx = np.flatnonzero(near)
        local = transform_points(T_box_cam, pts[idx].astype(np.float64))
        inside = (np.abs(local) <= grown).all(1) & (local[:, 2] > -half[2] + self.floor_clearance)
        mask = np.zeros(H * W, bool)
        mask[idx[inside]] = True
        return mask.reshape(H, W)


class GeometricInteractionFilter:
    """Predicted interaction = every closed-gripper run that starts with the TCP within ``reach``
    of the object's box (the box where the object rests before the grasp; the object then
    travels with the gripper until it opens).

    Rejects a sample when the temporal IoU of predicted interaction frames and estimated contact
    frames is below ``min_iou`` (both empty counts as agreement). Only closed-gripper frames are
    judged: the prediction says nothing about contact with an open hand (pushes), so estimated
    open-gripper contact neither supports nor contradicts it.

    Args:
        reach: TCP-to-box distance under which the gripper counts as at the object, meters.
        min_iou: the agreement needed to keep a sample.
    """

    name = "geometric_interaction"

    def __init__(self, reach: float = 0.03, min_iou: float = 0.5):
        self.reach = reach
        self.min_iou = min_iou

    def predict(self, sample: InteractionSample) -> np.ndarray:
        closed = np.asarray(sample.gripper_state) >= sample.closing_threshold
        near = np.asarray(sample.tcp_to_object) <= self.reach
        pred = np.zeros_like(closed)
        t, T = 0, len(closed)
        while t < T:
            if not closed[t]:
                t += 1
                continue
            end = t
            while end < T and closed[end]:
                end += 1
            if near[t:min(end, t + 3)].any():
                pred[t:end] = True
            t = end
        return pred

    def judge(self, sample: InteractionSample) -> FilterDecision:
        pred = self.predict(sample)
        closed = np.asarray(sample.gripper_state) >= sample.closing_threshold
        est = np.asarray(sample.contact_frames, bool) & closed
        union = int((pred | est).sum())
        iou = 1.0 if union == 0 else float((pred & est).sum() / union)
        ok = iou >= self.min_iou
        reason = "" if ok else (f"predicted interaction frames disagree with the estimated contact "
                                f"(temporal IoU {iou:.2f} < {self.min_iou})")
        return FilterDecision(ok, iou, reason, {"predicted_frames": int(pred.sum()), "contact_frames": int(est.sum())})
