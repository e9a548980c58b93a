"""Picture of the staged refinement on a simulator frame (for docs/object_pose.md).

``contactflow preview object-pose OUT.png --object duck --seed 0`` writes one row of panels around
the object: the observed frame, then the model's z-buffer silhouette after each stage (green:
render and mask agree, red: render only, yellow: mask only), and prints the pose error per stage.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from contactflow.core.transforms import make_pose
from contactflow.data.episode import Episode
from contactflow.extract.object_pose.accuracy import pose_error
from contactflow.extract.object_pose.config import ObjectPoseConfig
from contactflow.extract.object_pose.gates import render_model
from contactflow.extract.object_pose.observation import ObjectObservation
from contactflow.extract.object_pose.pipeline import recover_object_pose
from contactflow.extract.object_pose.reconstruct import OracleMeshReconstructor


def _panel(obs, render_mask, box, zoom):
    left, top, w, h = box
    img = obs.rgb[top:top + h, left:left + w].astype(np.float32)
    m = obs.mask[top:top + h, left:left + w]
    r = render_mask[top:top + h, left:left + w]
    over = img.copy()
    over[m & r] = [40, 200, 60]
    over[r & ~m] = [230, 40, 40]
    over[m & ~r] = [240, 200, 30]
    out = (0.35 * img + 0.65 * over).astype(np.uint8)
    return np.kron(out, np.ones((zoom, zoom, 1), np.uint8))


def refinement_picture(episode: Episode, seed: int = 0, zoom: int = 3) -> tuple[np.ndarray, list[str]]:
    """The refinement of frame 0's object pose from a perturbed start (15 deg, 4 cm off the truth).

    Returns:
        (H, W, 3) uint8 row of panels (observation, then one per stage) and one text line per
        stage (accepted, gates, pose error against the simulator's ``oracle`` pose).
    """
    stream = episode.cameras["exterior"]
    track = episode.objects[next(iter(episode.objects))]
    obs = ObjectObservation.from_camera_stream(stream, 0, track.segmentation_id)
    model = OracleMeshReconstructor.from_object_track(track).model
    T_true = stream.camera.T_cam_world @ track.poses[0]
    rng = np.random.default_rng(seed)
    d, ax = rng.normal(size=3), rng.normal(size=3)
    R = Rotation.from_rotvec(ax / np.linalg.norm(ax) * np.radians(15)).as_matrix()
    c = T_true[:3, :3] @ model.centroid + T_true[:3, 3]
    T0 = make_pose(R @ T_true[:3, :3], R @ (T_true[:3, 3] - c) + c + d / np.linalg.norm(d) * 0.04)
    res = recover_object_pose(model, obs, ObjectPoseConfig(), T0)
    box = obs.crop_box(30)
    panels, lines = [_panel(obs, np.zeros_like(obs.mask), box, zoom)], []
    for st in res.stages:
        r = render_model(res.model, st.T_cam_object, st.scale, obs.camera)
        panels.append(_panel(obs, r.mask, box, zoom))
        e = pose_error(model, st.T_cam_object, st.scale, T_true)
        lines.append(f"{st.name:15s} accepted={st.accepted!s:5s} IoU={st.gates.mask_iou:.3f} "
                     f"depth={st.gates.depth_inlier_fraction:.3f} rgb={st.gates.rgb_cosine:.3f} "
                     f"error={e['translation_m'] * 1000:.1f} mm {e['rotation_deg']:.1f} deg")
    sep = np.full((panels[0].shape[0], 4, 3), 255, np.uint8)
    return np.concatenate([x for p in panels for x in (p, sep)][:-1], axis=1), lines
