"""Hand and object masks by rendering meshes into the camera (the human "agent mask").

The hand's agent mask is the MANO mesh rendered with the shared z-buffer rasterizer
(:func:`contactflow.geometry.zbuffer.render_depth_ids`): every triangle is filled and
the nearest wins, so the mask is exactly the silhouette of the posed mesh (not dilated; the
contact test dilates separately). Face ids are the finger of the face's first vertex, so the
render also says which finger covers each pixel. The render ignores occluders that are not in
it (e.g. the object in front of the hand), i.e. it is the amodal hand silhouette; pass the
object's mesh in the same call to get the modal one.
"""

from __future__ import annotations

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.transforms import transform_points
from contactflow.geometry.zbuffer import DepthRender, render_depth_ids


def render_mesh(vertices_world: np.ndarray, faces: np.ndarray, camera: Camera, face_ids: np.ndarray | None = None,
                T_cam_world: np.ndarray | None = None, near: float = 0.02) -> DepthRender:
    """Render a world-frame mesh into ``camera`` (pose ``T_cam_world`` overrides the camera's own).

    Returns:
        DepthRender: (H, W) depth (inf where empty) and ids (face ids, -1 where empty).
    """
    T = camera.T_cam_world if T_cam_world is None else T_cam_world
    v_cam = transform_points(T, np.asarray(vertices_world, np.float64))
    ids = np.zeros(len(faces), np.int32) if face_ids is None else np.asarray(face_ids, np.int32)
    return render_depth_ids(v_cam, faces, ids, camera, near=near)


def face_fingers(faces: np.ndarray, vertex_fingers: np.ndarray) -> np.ndarray:
    """(F,) finger index of each face (the finger of its first vertex)."""
    return np.asarray(vertex_fingers)[np.asarray(faces)[:, 0]].astype(np.int32)
