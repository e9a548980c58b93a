"""Which model points the camera sees at a pose: the single-view visible surface.

A depth camera observes only the half-shell of the object that faces it; matching the full model
against it pulls the model towards the camera by about half its depth (the "half-shell bias").
Both alignment stages therefore only use the model points that are visible at the current pose:

- ``"zbuffer"`` (meshes): the model mesh is rendered with the z-buffer renderer of
  ``geometry.zbuffer`` and a point is visible when it is within ``depth_tolerance`` of
  the rendered depth at its pixel (self-occlusion handled exactly, normals not needed);
- ``"normals"`` (any model): a point is visible when its outward normal faces the camera
  (``n . p < 0`` in the camera frame); exact for convex shapes;
- ``"none"``: every point (the biased baseline, kept for comparison).
"""

from __future__ import annotations

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.extract.object_pose.model import ObjectModel, posed_normals, posed_points
from contactflow.geometry.zbuffer import render_depth_ids

VISIBILITY_MODES = ("zbuffer", "normals", "none")


def render_model_depth(model: ObjectModel, T_cam_object: np.ndarray, scale: float, camera: Camera) -> np.ndarray:
    """(H, W) float32 z-buffer depth of the model mesh at the pose (inf where empty), meters."""
    if not model.has_mesh:
        raise ValidationError("model", "a mesh model for z-buffer rendering", "a point-cloud model")
    v = posed_points(model.vertices, T_cam_object, scale)
    return render_depth_ids(v, model.faces, np.zeros(len(model.faces), np.int32), camera).depth


def facing_camera(model: ObjectModel, T_cam_object: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(N,) bool: model points whose normal faces the camera at the pose."""
    p = posed_points(model.points, T_cam_object, scale)
    n = posed_normals(model.normals, T_cam_object)
    return (n * p).sum(1) < 0


def visible_points(model: ObjectModel, T_cam_object: np.ndarray, scale: float, camera: Camera,
                   mode: str = "zbuffer", depth_tolerance: float = 0.004) -> np.ndarray:
    """(N,) bool: which model points the camera sees at ``(T_cam_object, scale)``.

    Args:
        model: the object model.
        T_cam_object: (4, 4) pose.
        scale: uniform model scale.
        camera: intrinsics and image size.
        mode: one of ``VISIBILITY_MODES``; ``"zbuffer"`` falls back to ``"normals"`` for a
            point-cloud model.
        depth_tolerance: z-buffer test slack, meters.
    """
    if mode not in VISIBILITY_MODES:
        raise ValidationError("visibility", f"one of {VISIBILITY_MODES}", repr(mode))
    if mode == "none":
        return np.ones(len(model.points), bool)
    facing = facing_camera(model, T_cam_object, scale)
    if mode == "normals" or not model.has_mesh:
        return facing
    p = posed_points(model.points, T_cam_object, scale)
    uv, z = camera.project(p)
    row, col, inside = camera.pixel_of(uv)
    # render only the window the model covers: the z-buffer cost scales with its pixel count
    if not inside.any():
        return np.zeros(len(p), bool)
    r0, r1 = row[inside].min(), row[inside].max()
    c0, c1 = col[inside].min(), col[inside].max()
    win = camera.cropped(int(c0), int(r0), int(c1 - c0 + 1), int(r1 - r0 + 1))
    depth = render_model_depth(model, T_cam_object, scale, win)
    vis = np.zeros(len(p), bool)
    d = depth[row[inside] - r0, col[inside] - c0]
    drawn = np.isfinite(d)
    # a pixel left empty by a sliver triangle falls back to the normal test
    vis_in = np.where(drawn, z[inside] <= d + depth_tolerance, facing[inside])
    vis[np.nonzero(inside)[0]] = vis_in
    return vis
