"""Object meshes and boxes: load an object's triangles (mesh file or single-body URDF) and fit
oriented boxes to point clouds."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from contactflow.core.errors import FileFormatError, require
from contactflow.core.transforms import make_pose
from contactflow.geometry.description import load_robot_model


@functools.lru_cache(maxsize=64)
def load_object_mesh(path: str, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices (object frame, meters, scaled) and (F, 3) faces of an object description.

    A ``.urdf`` contributes the geometry of all its links at the zero configuration; any other
    file is read by trimesh.
    """
    p = Path(path)
    if not p.is_file():
        raise FileFormatError(p, "object mesh not found")
    if p.suffix.lower() in (".urdf", ".sdf"):
        model = load_robot_model(str(p), "visual", 0.0)
        fk = model.forward_kinematics({})
        vs, fs, n = [], [], 0
        for link, m in model.meshes.items():
            T = fk[link][0]
            vs.append(m.vertices @ T[:3, :3].T + T[:3, 3])
            fs.append(m.faces + n)
            n += len(m.vertices)
        if not vs:
            raise FileFormatError(p, "description has no geometry")
        v, f = np.concatenate(vs), np.concatenate(fs)
    else:
        trimesh = require("trimesh", "sim", "loading object meshes")
        try:
            mesh = trimesh.load(str(p), force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types
            raise FileFormatError(p, f"cannot load mesh: {exc}") from exc
        v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
    return v * float(scale), f


def fit_box(points_world: np.ndarray, up=(0.0, 0.0, 1.0), floor: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """An oriented box around (N, 3) world points, upright along ``up``.

    The horizontal axes are those of the smallest-area rectangle around the points projected on
    the plane normal to ``up`` (searched in 1 degree steps; the principal axes of a partially
    observed box are often diagonal to its faces, giving a box up to 1.4x too wide); the vertical
    extent runs from ``floor`` (a support height along ``up``, when given) or the lowest point to
    the highest.

    Returns:
        T_world_box: (4, 4) box center and axes.
        extents: (3,) side lengths, meters.
    """
    pts = np.asarray(points_world, np.float64)
    z = np.asarray(up, float)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    a = np.cross(z, ref)
    a /= np.linalg.norm(a)
    b = np.cross(z, a)
    plane = np.stack([pts @ a, pts @ b], 1)
    sample = plane if len(plane) <= 4000 else plane[np.linspace(0, len(plane) - 1, 4000).astype(np.int64)]
    ang = np.deg2rad(np.arange(0.0, 90.0, 1.0))
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    p1, p2 = sample @ dirs.T, sample @ np.stack([-dirs[:, 1], dirs[:, 0]], 1).T
    area = np.ptp(p1, axis=0) * np.ptp(p2, axis=0)
    k = int(np.argmin(area))
    e1 = dirs[k, 0] * a + dirs[k, 1] * b
    e2 = np.cross(z, e1)
    R = np.stack([e1, e2, z], 1)
    local = pts @ R
    lo, hi = local.min(0), local.max(0)
    if floor is not None:
        lo[2] = min(lo[2], float(floor))
    center = R @ ((lo + hi) / 2)
    return make_pose(R, center), hi - lo
