"""The object model that is posed: surface points (object frame) with normals, optional colours
and an optional triangle mesh (then visibility and gate renders use the z-buffer renderer).

Two built-in sources: the dataset's / simulator's mesh (``ObjectModel.from_mesh``, the "oracle
mesh") and the observed partial cloud itself (``ObjectModel.from_points``). The slot for a
learned reconstruction (SAM 3D Objects) is ``reconstruct.ObjectReconstructor``.

Pose convention everywhere in this package: a model point ``p`` (object frame, model units) is
at ``T_cam_object[:3, :3] @ (scale * p) + T_cam_object[:3, 3]`` in the camera frame (meters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from contactflow.core.errors import ValidationError
from contactflow.core.validate import check_array


@dataclass(frozen=True)
class ObjectModel:
    """A posable object model.

    Attributes:
        points: (N, 3) float64 surface points, object frame, model units (meters at scale 1).
        normals: (N, 3) float64 unit outward normals at ``points``.
        colors: (N, 3) float32 RGB in [0, 1], or None (the pipeline then paints the model with
            the observation's median object colour, see ``with_uniform_color``).
        vertices: (V, 3) mesh vertices, object frame, or None for a point-cloud model.
        faces: (F, 3) int64 mesh faces, or None.
        source: where the model came from (``"oracle_mesh"``, ``"partial_cloud"``, ``"sam3d_objects"``).
    """

    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray | None = None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    source: str = ""

    def __post_init__(self):
        p = check_array("model.points", self.points, (None, 3), dtype=np.float64)
        if len(p) < 4:
            raise ValidationError("model.points", "at least 4 points", f"{len(p)}")
        n = check_array("model.normals", self.normals, (len(p), 3), dtype=np.float64)
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "normals", n)
        if self.colors is not None:
            c = check_array("model.colors", self.colors, (len(p), 3), dtype=np.float32)
            if c.min() < 0 or c.max() > 1:
                raise ValidationError("model.colors", "RGB in [0, 1]", f"range [{c.min()}, {c.max()}]")
            object.__setattr__(self, "colors", c)
        if (self.vertices is None) != (self.faces is None):
            raise ValidationError("model.vertices/faces", "both or neither", "only one given")
        if self.vertices is not None:
            v = check_array("model.vertices", self.vertices, (None, 3), dtype=np.float64)
            f = check_array("model.faces", self.faces, (None, 3), dtype=np.int64)
            if len(f) and (f.min() < 0 or f.max() >= len(v)):
                raise ValidationError("model.faces", f"indices in [0, {len(v)})", f"range [{f.min()}, {f.max()}]")
            object.__setattr__(self, "vertices", v)
            object.__setattr__(self, "faces", f)

    @property
    def has_mesh(self) -> bool:
        return self.vertices is not None

    @property
    def centroid(self) -> np.ndarray:
        """(3,) mean of the surface points, object frame."""
        return self.points.mean(0)

    @classmethod
    def from_mesh(cls, vertices: np.ndarray, faces: np.ndarray, num_points: int = 3000, seed: int = 0,
                  colors: np.ndarray | None = None, source: str = "oracle_mesh") -> ObjectModel:
        """Sample ``num_points`` surface points uniformly by area on a triangle mesh.

        Normals are the face normals, oriented outward: for a watertight mesh by making the
        winding consistent with a positive volume (trimesh ``fix_normals``; right for concave
        objects such as a mug's inner wall too), else away from the mesh centroid (right for
        convex and near-convex objects). The z-buffer visibility does not depend on them.

        Args:
            vertices: (V, 3) object-frame vertices, meters.
            faces: (F, 3) int triangle indices.
            num_points: number of surface samples.
            seed: sampling seed.
            colors: (3,) one RGB colour in [0, 1] for the whole model, or None.
            source: provenance label.
        """
        v = check_array("vertices", vertices, (None, 3), dtype=np.float64)
        f = check_array("faces", faces, (None, 3), dtype=np.int64)
        tri = v[f]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cross, axis=1)
        if area.sum() <= 0:
            raise ValidationError("faces", "a mesh with positive area", "zero total area")
        rng = np.random.default_rng(seed)
        face = rng.choice(len(f), size=int(num_points), p=area / area.sum())
        r1, r2 = rng.random(num_points), rng.random(num_points)
        s = np.sqrt(r1)
        a, b, c = 1 - s, s * (1 - r2), s * r2
        pts = a[:, None] * tri[face, 0] + b[:, None] * tri[face, 1] + c[:, None] * tri[face, 2]
        outward = _outward_face_normals(v, f)
        if outward is not None:
            nrm = outward[face]
        else:
            nrm = cross[face] / np.maximum(np.linalg.norm(cross[face], axis=1, keepdims=True), 1e-300)
            center = (tri.mean(1) * area[:, None]).sum(0) / area.sum()
            nrm[((pts - center) * nrm).sum(1) < 0] *= -1
        cols = None if colors is None else np.tile(np.asarray(colors, np.float32).reshape(1, 3), (len(pts), 1))
        return cls(pts, nrm, cols, v, f, source)

    @classmethod
    def from_points(cls, points: np.ndarray, colors: np.ndarray | None = None, normals: np.ndarray | None = None,
                    viewpoint: np.ndarray | None = None, k: int = 12, source: str = "partial_cloud") -> ObjectModel:
        """A point-cloud model (e.g. the observed partial cloud, or a reconstruction's splat centres).

        Args:
            points: (N, 3) points in the model's frame.
            colors: (N, 3) RGB in [0, 1] or uint8 (divided by 255), or None.
            normals: (N, 3) unit normals, or None to estimate them from ``k`` nearest neighbours.
            viewpoint: (3,) point the estimated normals are turned towards (the camera centre in
                the model's frame for a single-view cloud); None turns them away from the centroid.
            k: neighbours used for normal estimation.
            source: provenance label.
        """
        p = check_array("points", points, (None, 3), dtype=np.float64)
        if normals is None:
            normals = estimate_normals(p, k=k, viewpoint=viewpoint)
        if colors is not None:
            colors = np.asarray(colors)
            colors = colors.astype(np.float32) / 255.0 if colors.dtype == np.uint8 else colors.astype(np.float32)
        return cls(p, normals, colors, None, None, source)

    def with_uniform_color(self, rgb: np.ndarray) -> ObjectModel:
        """The same model painted with one (3,) RGB colour in [0, 1]."""
        c = np.tile(np.asarray(rgb, np.float32).reshape(1, 3), (len(self.points), 1))
        return ObjectModel(self.points, self.normals, np.clip(c, 0, 1), self.vertices, self.faces, self.source)

    def subsampled(self, max_points: int, seed: int = 0) -> ObjectModel:
        """At most ``max_points`` of the surface points (mesh kept), chosen at random."""
        if len(self.points) <= max_points:
            return self
        idx = np.sort(np.random.default_rng(seed).choice(len(self.points), max_points, replace=False))
        cols = None if self.colors is None else self.colors[idx]
        return ObjectModel(self.points[idx], self.normals[idx], cols, self.vertices, self.faces, self.source)


def _outward_face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """(F, 3) outward unit face normals of a watertight mesh (consistent winding, positive
    volume), or None when the mesh is not watertight or trimesh is missing."""
    try:
        import trimesh
    except ImportError:  # pragma: no cover - trimesh ships with the sim extra
        return None
    tm = trimesh.Trimesh(vertices, faces, process=False)
    tm.merge_vertices()
    if not tm.is_watertight:
        return None
    trimesh.repair.fix_normals(tm)
    n = np.asarray(tm.face_normals, np.float64)
    if tm.volume < 0:
        n = -n
    return n if len(n) == len(faces) else None


def estimate_normals(points: np.ndarray, k: int = 12, viewpoint: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) unit normals of (N, 3) points from the smallest principal axis of their k neighbours.

    Oriented towards ``viewpoint`` (3,) when given, else away from the centroid.
    """
    p = np.asarray(points, np.float64)
    k = int(min(max(3, k), len(p)))
    _, idx = cKDTree(p).query(p, k=k)
    nb = p[idx] - p[idx].mean(1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    n = vecs[:, :, 0]
    ref = (np.asarray(viewpoint, float)[None] - p) if viewpoint is not None else (p - p.mean(0))
    n[(n * ref).sum(1) < 0] *= -1
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def posed_points(points: np.ndarray, T_cam_object: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(N, 3) object-frame points -> camera frame under ``(T_cam_object, scale)``."""
    T = np.asarray(T_cam_object, np.float64)
    return (float(scale) * np.asarray(points, np.float64)) @ T[:3, :3].T + T[:3, 3]


def posed_normals(normals: np.ndarray, T_cam_object: np.ndarray) -> np.ndarray:
    """(N, 3) object-frame normals -> camera frame (rotation only; uniform scale keeps them)."""
    return np.asarray(normals, np.float64) @ np.asarray(T_cam_object, np.float64)[:3, :3].T
