"""Exact point-to-convex-shape distances, used to find the object surface samples that lie
within the contact-patch distance of a finger's collision geometry.

pybullet collides a link's mesh as its convex hull, boxes as boxes and spheres/capsules
analytically; :class:`ConvexPart` mirrors that, so "distance to the finger" here is the distance
to exactly the geometry the physics engine uses (its small collision margin aside).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactflow.core.transforms import pose_from_pos_quat, transform_points
from contactflow.sim.objects import _primitive_mesh


def point_triangle_distance(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N,) distance from each of N points to the nearest of F triangles.

    Args:
        points: (N, 3) float64.
        triangles: (F, 3, 3) float64 vertices.

    Closest point on a triangle after Ericson, Real-Time Collision Detection 5.1.5, vectorized
    over all point-triangle pairs.
    """
    p = points[:, None, :]
    a, b, c = (triangles[None, :, i, :] for i in range(3))
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + ab * v[..., None] + ac * w[..., None]  # interior of the face
        # edge regions
        t_ab = np.clip(np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0), 0, 1)
        on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        t_ac = np.clip(np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0), 0, 1)
        on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        t_bc = np.clip(np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0), 0, 1)
        on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    closest = np.where(on_bc[..., None], b + (c - b) * t_bc[..., None], closest)
    closest = np.where(on_ac[..., None], a + ac * t_ac[..., None], closest)
    closest = np.where(on_ab[..., None], a + ab * t_ab[..., None], closest)
    # vertex regions
    closest = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, closest)
    closest = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, closest)
    return np.sqrt(((p - closest) ** 2).sum(-1)).min(axis=1)


@dataclass(frozen=True)
class ConvexPart:
    """One convex collision shape in its link's center-of-mass frame.

    Attributes:
        T_com_part: (4, 4) pose of the shape in the link's center-of-mass (inertial) frame.
        kind: ``"sphere"``, ``"capsule"`` or ``"hull"``.
        radius: sphere/capsule radius, m.
        half_length: capsule half length along its z axis, m.
        triangles: (F, 3, 3) hull triangles in the part frame (``"hull"``).
        planes: (F, 4) outward face planes ``n . x + d`` of the hull (``"hull"``).
        lo: (3,) lower corner of the part's bounding box (part frame).
        hi: (3,) upper corner.
    """

    T_com_part: np.ndarray
    kind: str
    radius: float = 0.0
    half_length: float = 0.0
    triangles: np.ndarray | None = None
    planes: np.ndarray | None = None
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None

    @classmethod
    def hull(cls, T_com_part: np.ndarray, mesh) -> ConvexPart:
        hull = mesh.convex_hull
        tri = np.asarray(hull.triangles, np.float64)
        normals = np.asarray(hull.face_normals, np.float64)
        d = -(normals * tri[:, 0]).sum(-1)
        return cls(T_com_part, "hull", triangles=tri, planes=np.concatenate([normals, d[:, None]], 1),
                   lo=hull.bounds[0].copy(), hi=hull.bounds[1].copy())

    def distance(self, points_part: np.ndarray, cutoff: float) -> np.ndarray:
        """(N,) distance of part-frame points to this shape (0 inside); ``inf`` where surely > cutoff."""
        if self.kind == "sphere":
            return np.maximum(np.linalg.norm(points_part, axis=1) - self.radius, 0.0)
        if self.kind == "capsule":
            z = np.clip(points_part[:, 2], -self.half_length, self.half_length)
            axis = np.stack([np.zeros_like(z), np.zeros_like(z), z], 1)
            return np.maximum(np.linalg.norm(points_part - axis, axis=1) - self.radius, 0.0)
        out = np.full(len(points_part), np.inf)
        near = np.all((points_part >= self.lo - cutoff) & (points_part <= self.hi + cutoff), axis=1)
        if not near.any():
            return out
        q = points_part[near]
        signed = q @ self.planes[:, :3].T + self.planes[:, 3]
        inside = np.all(signed <= 0, axis=1)
        dist = np.zeros(len(q))
        if (~inside).any():
            dist[~inside] = point_triangle_distance(q[~inside], self.triangles)
        out[near] = dist
        return out


def parts_distance(parts: list[tuple[ConvexPart, np.ndarray]], points_world: np.ndarray, cutoff: float) -> np.ndarray:
    """(N,) distance of world points to the union of parts posed by ``T_world_part`` (m)."""
    best = np.full(len(points_world), np.inf)
    for part, T_world_part in parts:
        T_part_world = np.linalg.inv(T_world_part)
        best = np.minimum(best, part.distance(transform_points(T_part_world, points_world), cutoff))
    return best


def collision_parts(client: int, body: int, link: int) -> list[ConvexPart]:
    """The convex collision shapes of one link, as pybullet reports them (link COM frame)."""
    import pybullet as p

    parts = []
    for shape in p.getCollisionShapeData(body, link, physicsClientId=client):
        geom, dims, filename = shape[2], shape[3], shape[4]
        T = pose_from_pos_quat(np.asarray(shape[5]), np.asarray(shape[6]))
        if geom == p.GEOM_SPHERE:
            parts.append(ConvexPart(T, "sphere", radius=float(dims[0])))
        elif geom == p.GEOM_CAPSULE:
            parts.append(ConvexPart(T, "capsule", radius=float(dims[1]), half_length=float(dims[0]) / 2))
        else:
            mesh = _primitive_mesh(geom, dims, filename, dims)
            if mesh is not None and len(mesh.faces):
                parts.append(ConvexPart.hull(T, mesh))
    return parts
