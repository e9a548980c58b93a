"""Stages 1-4: candidate nouns, their 3D boxes, the interacting object, and its point cloud and mask."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactflow.backends.protocols import Box3D, FrameObservation
from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.transforms import transform_points
from contactflow.data.episode import CameraStream
from contactflow.extract.robot.config import EpisodeSkipped


def observe(stream: CameraStream, t: int, camera: Camera) -> FrameObservation:
    """The frame observation (RGB, depth, pointmap) of frame ``t``."""
    depth = None if stream.depth is None else np.asarray(stream.depth[t], np.float32)
    pointmap = None if depth is None else camera.depth_to_pointmap(depth)
    return FrameObservation(int(t), np.asarray(stream.rgb[t]), depth, pointmap, camera)


def check_reference_depth(obs: FrameObservation, max_invalid: float) -> None:
    """Raise ``EpisodeSkipped`` when the reference frame has no depth or mostly invalid depth."""
    if obs.depth is None:
        raise EpisodeSkipped("missing_depth", "the camera stream has no depth (pointmap) to crop the object from")
    d = obs.depth
    invalid = float(np.mean(~(np.isfinite(d) & (d > 0))))
    if invalid > max_invalid:
        raise EpisodeSkipped("invalid_depth", f"{invalid:.0%} of the reference frame's depth is NaN/inf/<=0 "
                                              f"(at most {max_invalid:.0%} allowed)")


@dataclass
class Interaction:
    """Stage 3 result.

    Attributes:
        box: the interacting object's box.
        index: its index among the candidates.
        frames_inside: (T,) bool, frames where the TCP is inside the (grown) box.
        entry_frame: first such frame.
        tcp_distance: (T,) TCP distance to the box, meters.
    """

    box: Box3D
    index: int
    frames_inside: np.ndarray
    entry_frame: int
    tcp_distance: np.ndarray


def select_interacting_object(boxes: list[Box3D], tcp_world: np.ndarray, closed: np.ndarray,
                              entry_margin: float) -> Interaction:
    """The candidate whose box the TCP enters (most frames inside while the gripper is closed,
    then most frames inside, then earliest entry).

    Args:
        boxes: candidate boxes (world frame).
        tcp_world: (T, 3) TCP positions, meters.
        closed: (T,) bool, gripper closed.
        entry_margin: boxes are grown by this, meters.

    Raises:
        EpisodeSkipped: ``no_candidates`` or ``no_interaction`` (the TCP enters no box).
    """
    if not boxes:
        raise EpisodeSkipped("no_candidates", "the detector found no candidate object")
    best, best_key = None, None
    for i, box in enumerate(boxes):
        inside = box.contains(tcp_world, entry_margin)
        if not inside.any():
            continue
        key = (int((inside & closed).sum()), int(inside.sum()), -int(np.argmax(inside)))
        if best_key is None or key > best_key:
            best, best_key = i, key
    if best is None:
        raise EpisodeSkipped("no_interaction", f"the TCP enters none of the {len(boxes)} candidate boxes "
                                               f"({', '.join(b.label for b in boxes)})")
    box = boxes[best]
    inside = box.contains(tcp_world, entry_margin)
    return Interaction(box, best, inside, int(np.argmax(inside)), box.distance(tcp_world))


@dataclass
class ObservedObject:
    """The object as observed at one frame: what the contact stages know about it (not the posable
    ``extract.object_pose.ObjectModel``).

    Attributes:
        points_world: (N, 3) observed surface points, meters, world frame.
        pixels: (N,) flat pixel index (row * W + col) each point was seen at (or projects to).
        mask: (H, W) bool object mask in the image.
        depth: (H, W) float32 depth of the object surface where ``mask`` (inf elsewhere), meters.
        box: the object's box (world frame).
        frame: the frame this model describes.
    """

    points_world: np.ndarray
    pixels: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    box: Box3D
    frame: int


def object_model_from_observation(obs: FrameObservation, mask: np.ndarray, box: Box3D,
                                  margin: float = 0.01) -> ObservedObject:
    """Stage 4: the pointmap inside the mask, cropped by the (grown) box.

    Raises:
        EpisodeSkipped: ``empty_object_mask`` when nothing remains.
    """
    mask = np.asarray(mask, bool)
    H, W = obs.camera.height, obs.camera.width
    if mask.shape != (H, W):
        raise ValidationError("object mask", f"shape {(H, W)}", f"shape {mask.shape}")
    if not mask.any():
        raise EpisodeSkipped("empty_object_mask", f"the object mask of '{box.label}' is empty in frame {obs.index}")
    flat = np.nonzero(mask.reshape(-1))[0]
    pts_cam = obs.pointmap.reshape(-1, 3)[flat].astype(np.float64)
    ok = np.isfinite(pts_cam).all(1)
    pts_world = obs.camera.cam_to_world(pts_cam[ok]) if ok.any() else np.zeros((0, 3))
    flat = flat[ok]
    inside = box.contains(pts_world, margin)
    pts_world, flat = pts_world[inside], flat[inside]
    if len(flat) == 0:
        raise EpisodeSkipped("empty_object_mask", f"no pointmap point of the '{box.label}' mask lies in its 3D box")
    keep_mask = np.zeros(H * W, bool)
    keep_mask[flat] = True
    depth = np.full(H * W, np.inf, np.float32)
    depth[flat] = obs.pointmap.reshape(-1, 3)[flat, 2]
    return ObservedObject(pts_world, flat, keep_mask.reshape(H, W), depth.reshape(H, W), box, obs.index)


def moved_object_model(model: ObservedObject, T_new_old: np.ndarray, camera: Camera, frame: int) -> ObservedObject:
    """The object model after a rigid motion: points moved, re-projected into the camera with a
    z-buffer (so the mask and depth stay consistent with what is in front), box moved."""
    pts = transform_points(T_new_old, model.points_world)
    uv, z = camera.project(camera.world_to_cam(pts))
    row, col, inside = camera.pixel_of(uv)
    inside &= z > 0
    H, W = camera.height, camera.width
    flat = np.where(inside, row * W + col, -1)
    depth = np.full(H * W, np.inf, np.float32)
    np.minimum.at(depth, flat[inside], z[inside].astype(np.float32))
    mask = np.isfinite(depth).reshape(H, W)
    b = model.box
    box = Box3D(b.label, T_new_old @ b.T_world_box, b.extents, b.score, b.source)
    return ObservedObject(pts[inside], flat[inside], mask, depth.reshape(H, W), box, frame)


def current_object_model(obs: FrameObservation, visible_mask: np.ndarray, reference: ObservedObject,
                         robot_mask: np.ndarray, box: Box3D, depth_tolerance: float = 0.005,
                         margin: float = 0.01) -> ObservedObject:
    """The object as seen in frame ``obs.index``: its visible points there, plus the reference
    points that the robot now hides (the paper's overlap of the object mask of the reference frame
    with the robot mask).

    A reference point is kept when the pixel it projects to shows the robot in front of it (depth
    smaller by more than ``depth_tolerance``); where the frame's depth is *behind* the point, the
    point is gone (the object moved) and is dropped; where it agrees, the point is visible and
    already among the visible points.

    Args:
        obs: the frame (with pointmap).
        visible_mask: (H, W) object pixels in this frame (robot pixels removed).
        reference: the object before contact (its points and their depth).
        robot_mask: (H, W) robot pixels of this frame.
        box: the object's box in this frame (visible points are cropped by it, grown by ``margin``).
    """
    cam = obs.camera
    H, W = cam.height, cam.width
    flat = np.nonzero(np.asarray(visible_mask, bool).reshape(-1))[0]
    pm = obs.pointmap.reshape(-1, 3)
    pts_cam = pm[flat].astype(np.float64)
    ok = np.isfinite(pts_cam).all(1)
    flat, pts_cam = flat[ok], pts_cam[ok]
    vis_world = cam.cam_to_world(pts_cam) if len(flat) else np.zeros((0, 3))
    inside = box.contains(vis_world, margin) if len(flat) else np.zeros(0, bool)
    flat, vis_world, vis_z = flat[inside], vis_world[inside], pts_cam[inside, 2] if len(pts_cam) else np.zeros(0)
    # reference points hidden by the robot in this frame
    ref_cam = cam.world_to_cam(reference.points_world)
    uv, z = cam.project(ref_cam)
    row, col, ins = cam.pixel_of(uv)
    pix = np.where(ins, row * W + col, 0)
    d_now = obs.depth.reshape(-1)[pix].astype(np.float64)
    d_now = np.where(np.isfinite(d_now) & (d_now > 0), d_now, np.inf)
    hidden = ins & robot_mask.reshape(-1)[pix] & (d_now < z - depth_tolerance)
    hid_flat, hid_world, hid_z = pix[hidden], reference.points_world[hidden], z[hidden]
    pts = np.concatenate([vis_world, hid_world])
    pixels = np.concatenate([flat, hid_flat]).astype(np.int64)
    zs = np.concatenate([vis_z, hid_z]).astype(np.float32)
    mask = np.zeros(H * W, bool)
    mask[pixels] = True
    depth = np.full(H * W, np.inf, np.float32)
    np.minimum.at(depth, pixels, zs)
    return ObservedObject(pts, pixels, mask.reshape(H, W), depth.reshape(H, W), box, obs.index)
