"""The kinematics-only baseline: no perception at all. While the gripper is closed (state at or
above the closing threshold), every finger's inner face (the surface samples facing the other
finger, within ``face_depth`` of its innermost point along the closing axis) is the contact;
while open, nothing. Each sample keeps its track id, its displacement is the finger's own motion
to the next frame. This is what a reader of the gripper signal and the URDF alone can say."""

from __future__ import annotations

import numpy as np

from contactflow.core.flow import ContactFlow
from contactflow.core.transforms import invert, transform_points
from contactflow.data.episode import Episode
from contactflow.extract.robot.contact import FingerGeometry
from contactflow.extract.robot.kinematics import episode_kinematics

NAME = "kinematics_only"


def inner_face_samples(fg: FingerGeometry, kin, t: int, closing_axis: np.ndarray, face_depth: float) -> np.ndarray:
    """Indices of finger ``fg``'s samples on its inner face at frame t (TCP frame, closing axis)."""
    pts = transform_points(invert(kin.tcp[t]), fg.samples_world(kin, t))
    c = pts @ closing_axis
    if c.mean() > 0:
        return np.nonzero(c <= c.min() + face_depth)[0]
    return np.nonzero(c >= c.max() - face_depth)[0]


def kinematics_only_flow(episode: Episode, face_depth: float = 0.002, finger_samples: int = 3000,
                         dataset_root: str | None = None, camera: str | None = None) -> ContactFlow:
    """The baseline's contact flow (world frame, finger agents) for a robot episode."""
    kin = episode_kinematics(episode.robot, "visual", 0.02, dataset_root)
    g = kin.spec.gripper
    closed = np.asarray(episode.robot.gripper_state, float) >= g.closing_threshold
    axis = np.asarray(g.closing_axis, float)
    # the pad link of each finger (the first of its links): a WSG50 finger's bar reaches furthest
    # in along the closing axis near the wrist, not where it grips
    fingers = [FingerGeometry.of(kin, links[:1], finger_samples, seed=i) for i, links in enumerate(kin.finger_links)]
    T = episode.num_frames
    cam = episode.camera_stream(camera).camera
    faces = [inner_face_samples(fg, kin, int(np.argmax(closed)) if closed.any() else 0, axis, face_depth)
             for fg in fingers]
    offsets = np.cumsum([0] + [len(fg.samples_world(kin, 0)) for fg in fingers])
    frames, ids, agents = [], [], []
    for t in range(T):
        if not closed[t]:
            frames.append(np.zeros((0, 7), np.float32))
            ids.append(np.zeros(0, np.int64))
            agents.append(np.zeros(0, np.int16))
            continue
        nxt = min(t + 1, T - 1)
        pts, disp, tid, ag = [], [], [], []
        for i, (fg, face) in enumerate(zip(fingers, faces)):
            p = fg.samples_world(kin, t)[face]
            q = fg.samples_world(kin, nxt)[face] if closed[nxt] and nxt != t else p
            pts.append(p)
            disp.append(q - p)
            tid.append(offsets[i] + face)
            ag.append(np.full(len(face), i, np.int16))
        p, d = np.concatenate(pts), np.concatenate(disp)
        frames.append(np.concatenate([p, d, np.ones((len(p), 1))], 1).astype(np.float32))
        ids.append(np.concatenate(tid).astype(np.int64))
        agents.append(np.concatenate(ag))
    return ContactFlow.from_frames(frames, episode.fps, cam, ids, agents, agents=tuple(g.finger_labels),
                                   coordinate_frame="world",
                                   metadata={"source_episode": episode.episode_id, "extractor": NAME})
