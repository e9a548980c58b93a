"""Consistency checks of a dataset's object geometry against its segmentation (used by the oracle)."""

from __future__ import annotations

import numpy as np


def mesh_box(obj, t: int):
    """The box of an ObjectTrack's mesh, posed at frame t."""
    from contactflow.backends.protocols import Box3D
    from contactflow.core.transforms import compose, make_pose
    from contactflow.geometry.meshes import load_object_mesh

    v, _ = load_object_mesh(str(obj.mesh_path), float(obj.mesh_scale))
    lo, hi = v.min(0), v.max(0)
    return Box3D(obj.name, compose(obj.poses[t], make_pose(translation=(lo + hi) / 2)), hi - lo)


def box_covers_mask(detector, obj_name: str, box_at, min_fraction: float = 0.6, margin: float = 0.005) -> bool:
    """Whether most segmented points of the object (in the first of the first five frames where it
    is visible) fall inside ``box_at(t)``; True when there is nothing to check against (some
    datasets' meshes are not expressed in the frame of their poses)."""
    from contactflow.backends.oracle import OracleSegmenter2D

    ep, st = detector.episode, detector.stream
    if st.segmentation is None or st.depth is None:
        return True
    seg = OracleSegmenter2D(ep, st.name)
    for t in range(min(len(st.depth), 5)):
        mask = seg.object_mask(obj_name, t)
        if mask.sum() < 10:
            continue
        pm = st.camera.depth_to_pointmap(np.asarray(st.depth[t], np.float32))[mask]
        pts = st.camera.cam_to_world(pm[np.isfinite(pm).all(1)])
        return bool(box_at(t).contains(pts, margin).mean() >= min_fraction)
    return True
