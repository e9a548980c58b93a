"""Stages 6-7 and 9-10 as functions over one frame / one clip, shared by extraction and by
inference-time anticipation (``contactflow.extract.anticipate``), so that a planned trajectory's
contact flow is built exactly as a recorded episode's.

- :func:`finger_contact_frame`: the front/back finger rule and the closeness confidence of one
  frame (the per-frame body of ``extract_robot_episode``'s stage 7, with the same
  ``RobotExtractionConfig`` fields: ``contact_distance``, ``closeness_sigma``,
  ``min_front_points``, ``min_contact_points``).
- :func:`wrist_moved`: the lock rule (translation plus rotation counted as ``lock_motion`` per
  0.05 rad).
- :func:`flow_from_frame_points`: stages 9-10 (track ids, displacements with Hough smoothing,
  packing, camera frame, the core confidence modulation).

The pipeline module still has its own copies of these bodies (``pipeline.py`` is being split into
stage functions on another branch); ``tests/extract/test_anticipate.py`` pins that both give the
same contact on a simulated grasp.
"""

from __future__ import annotations

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.confidence import modulate_confidence
from contactflow.core.flow import ContactFlow
from contactflow.core.transforms import rotation_angle_between
from contactflow.extract.robot.config import RobotExtractionConfig
from contactflow.extract.robot.contact import (
    FingerContact,
    FingerGeometry,
    back_finger_contact,
    finger_presses,
    front_finger_contact,
    is_front_finger,
)
from contactflow.extract.robot.kinematics import EpisodeKinematics
from contactflow.extract.robot.render import shift_image
from contactflow.extract.robot.scene import ObservedObject
from contactflow.extract.robot.tracks import FramePoints, assign_track_ids, displacements


def wrist_moved(T_a: np.ndarray, T_b: np.ndarray, lock_motion: float) -> bool:
    """Whether the grip frame moved more than ``lock_motion`` (rotation counted as ``lock_motion``
    per 0.05 rad) between two poses."""
    return bool(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]) + rotation_angle_between(T_a, T_b) * lock_motion / 0.05
                > lock_motion)


def closed_at_object(tcp_xyz: np.ndarray, box, cfg: RobotExtractionConfig) -> bool:
    """Whether a gripper that first reads closed with its TCP at ``tcp_xyz`` (3,) closed at the
    object: within ``cfg.approach_margin`` of the object's box. A hand closed away from the object
    (a closed hand swept into it) cannot take hold: its contact is a push, and never arms the
    rigid carry (extraction and anticipation both)."""
    return float(box.distance(np.asarray(tcp_xyz, float).reshape(1, 3))[0]) <= cfg.approach_margin


def finger_contact_frame(kin: EpisodeKinematics, t: int, fingers: list[FingerGeometry], obj_t: ObservedObject,
                         fallback: ObservedObject, camera: Camera, cfg: RobotExtractionConfig, phase_id: int,
                         surface_t: np.ndarray | None = None, shift: tuple[int, int] = (0, 0),
                         observed_only: bool = False, pressing_only: bool = False) -> tuple[FramePoints, list[str]]:
    """Contact points of every finger in frame ``t`` and each finger's role (extraction's stages
    6-7 for one frame; the extraction pipeline and anticipation both call this).

    Front finger: observed object points near its surface (plus the box rule's points with
    ``cfg.front_box_rule``, or when fewer than ``cfg.min_front_points``); back finger: its
    rendered depth inside the object and its surface samples near the box (or the known surface
    near it). ``observed_only``: every finger takes only observed object points near its surface
    (the extraction's open-gripper rule when ``cfg.open_box_rule`` is off). ``pressing_only`` (the
    open gripper with ``cfg.open_box_rule``): a finger gets the box rule only while it presses into
    the object box (``contact.finger_presses``: its near samples move into the box by the next
    frame), else only observed points.

    Args:
        kin: kinematics (recorded episode or planned trajectory).
        fingers: per-finger geometry.
        obj_t: the object as known in this frame (observed + hidden reference points, or the
            recovered model); ``fallback`` decides front/back when ``obj_t`` has no points.
        cfg: the extraction config (the same fields as the pipeline's stage 7).
        phase_id: grasp phase (front-finger keys are offset by ``phase_id * H * W``).
        surface_t: whole-surface samples of the object when known (back-finger rule).
        shift: the robot render's alignment shift in this frame (rows, cols).

    Returns:
        ``(FramePoints, roles)``; the points are empty when fewer than ``cfg.min_contact_points``.
    """
    H, W = camera.height, camera.width
    pts, ags, keys, dists, roles = [], [], [], [], []
    for i, fg in enumerate(fingers):
        samples = fg.samples_world(kin, t)
        observed_i = observed_only
        if pressing_only and not observed_only and len(obj_t.points_world):
            # the finger's motion to the next frame (at the last frame, from the previous one)
            a, b = ((samples, fg.samples_world(kin, t + 1)) if t + 1 < kin.num_frames else
                    (fg.samples_world(kin, t - 1), samples) if t > 0 else (samples, samples))
            observed_i = not finger_presses(obj_t.box, a, b, cfg.contact_distance)
        front = is_front_finger(fg.pad_center_world(kin, t), obj_t if len(obj_t.points_world) else fallback, camera)
        roles.append("front" if front else "back")
        r = fg.render(kin, t, camera)
        dy, dx = int(shift[0]), int(shift[1])
        depth_i = r.depth if (dy, dx) == (0, 0) else shift_image(r.depth, dy, dx, np.inf)
        if not len(obj_t.points_world):
            c = FingerContact.none()
        elif front or observed_i:
            c = front_finger_contact(samples, obj_t, cfg.contact_distance)
            c.keys[:] = c.keys + phase_id * H * W
            if (cfg.front_box_rule or len(c) < cfg.min_front_points) and not observed_i:
                # the face under this finger may be barely observed (e.g. the object was picked up
                # while the fingers were still closing): use the box rule too
                b = back_finger_contact(depth_i, samples, obj_t, camera, cfg.contact_distance, surface_t)
                c = FingerContact(np.concatenate([c.points_world, b.points_world]),
                                  np.concatenate([c.distance, b.distance]), np.concatenate([c.keys, b.keys]))
        else:
            c = back_finger_contact(depth_i, samples, obj_t, camera, cfg.contact_distance, surface_t)
        pts.append(c.points_world)
        ags.append(np.full(len(c), i, np.int16))
        keys.append(c.keys)
        dists.append(c.distance)
    fp = FramePoints(np.concatenate(pts), np.concatenate(ags), np.concatenate(keys),
                     np.exp(-0.5 * (np.concatenate(dists) / cfg.closeness_sigma) ** 2))
    if len(fp) < cfg.min_contact_points:
        fp = FramePoints()
    return fp, roles


def flow_from_frame_points(frames: list[FramePoints], fps: float, camera: Camera, agents: tuple[str, ...],
                           cfg: RobotExtractionConfig, metadata: dict) -> ContactFlow:
    """Stages 9-10: track ids, displacements (Hough-smoothed), packing, camera frame, confidence
    modulation (``cfg.confidence``; None skips it)."""
    ids = assign_track_ids(frames, cfg.match_radius)
    disp, _ = displacements(frames, ids, cfg.match_radius, cfg.hough)
    packed = [np.concatenate([f.points, d, np.clip(f.weights, 0, 1)[:, None]], 1).astype(np.float32)
              if len(f) else np.zeros((0, 7), np.float32) for f, d in zip(frames, disp)]
    flow = ContactFlow.from_frames(packed, fps, camera, ids, [f.agents for f in frames], agents=tuple(agents),
                                   coordinate_frame="world", metadata=metadata).to_camera(camera)
    if cfg.confidence is not None and flow.num_points:
        flow = modulate_confidence(flow, cfg.confidence)
    return flow
