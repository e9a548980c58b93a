"""Stages 6-7: front/back finger classification and per-frame finger contact.

- A finger is *front* when it is between the camera and the object: its pad center is closer
  to the camera (smaller z) than the center of the object's box.
- Front-finger contact: the object's observed points (reference pointmap) at the pixels where
  the object mask and the finger's rendered mask overlap, kept where the point lies within
  ``contact_distance`` of the finger's surface (surface samples of the finger links, posed by
  forward kinematics).
- Back-finger contact: the back finger rendered alone (so the object and the other finger do not
  hide it); the rendered depth inside its overlap with the object mask, unprojected, kept where
  the point lies behind the object's observed surface and within ``contact_distance`` of the
  object's box, and only while the gripper is closing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from contactflow.backends.protocols import Box3D
from contactflow.core.camera import Camera
from contactflow.core.transforms import transform_points
from contactflow.extract.robot.kinematics import EpisodeKinematics
from contactflow.extract.robot.render import shift_image
from contactflow.extract.robot.scene import ObservedObject
from contactflow.geometry.zbuffer import render_depth_ids


@dataclass
class FingerGeometry:
    """Per finger: surface samples and triangles of its links (link frames)."""

    links: tuple[str, ...]
    samples: list[np.ndarray]  # per link (S_l, 3)
    vertices: list[np.ndarray]  # per link (V_l, 3)
    faces: list[np.ndarray]  # per link (F_l, 3)

    @classmethod
    def of(cls, kin: EpisodeKinematics, links: tuple[str, ...], total_samples: int, seed: int = 0) -> FingerGeometry:
        links = tuple(lk for lk in links if lk in kin.model.meshes)
        areas = []
        for lk in links:
            m = kin.model.meshes[lk]
            tri = m.vertices[m.faces]
            areas.append(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
        tot = sum(areas) or 1.0
        samples = [kin.model.surface_samples(lk, max(50, int(total_samples * a / tot)), seed + i)
                   for i, (lk, a) in enumerate(zip(links, areas))]
        return cls(links, samples, [kin.model.meshes[lk].vertices for lk in links],
                   [kin.model.meshes[lk].faces for lk in links])

    def pad_center_world(self, kin: EpisodeKinematics, t: int) -> np.ndarray:
        """(3,) center of the finger's first link (the pad link of the gripper spec)."""
        return transform_points(kin.link_poses[self.links[0]][t], self.samples[0]).mean(0)

    def samples_world(self, kin: EpisodeKinematics, t: int) -> np.ndarray:
        return np.concatenate([transform_points(kin.link_poses[lk][t], s) for lk, s in zip(self.links, self.samples)])

    def render(self, kin: EpisodeKinematics, t: int, camera: Camera):
        vs, fs, n = [], [], 0
        for lk, v, f in zip(self.links, self.vertices, self.faces):
            vs.append(transform_points(camera.T_cam_world @ kin.link_poses[lk][t], v))
            fs.append(f + n)
            n += len(v)
        faces = np.concatenate(fs)
        return render_depth_ids(np.concatenate(vs), faces, np.zeros(len(faces), np.int32), camera)


def is_front_finger(finger_center_world: np.ndarray, obj: ObservedObject, camera: Camera) -> bool:
    """Whether the finger is between the camera and the object: its pad center is closer to the
    camera than the center of the object's box (the visible surface alone would be biased toward
    the camera)."""
    z_f = camera.world_to_cam(np.asarray(finger_center_world, float).reshape(1, 3))[0, 2]
    z_o = camera.world_to_cam(obj.box.T_world_box[:3, 3][None])[0, 2]
    return bool(z_f < z_o)


@dataclass
class FingerContact:
    """Contact points of one finger in one frame.

    Attributes:
        points_world: (n, 3) meters.
        distance: (n,) gap to the finger surface (front) or the object box (back), meters.
        keys: (n,) int64 identity of each point: the object pixel it was observed at (front) or
            -1 (back: rendered, no identity across frames).
    """

    points_world: np.ndarray
    distance: np.ndarray
    keys: np.ndarray

    @classmethod
    def none(cls) -> FingerContact:
        return cls(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64))

    def __len__(self) -> int:
        return len(self.points_world)


def front_finger_contact(finger_samples_world: np.ndarray, obj: ObservedObject,
                         contact_distance: float) -> FingerContact:
    """Object points within ``contact_distance`` of the front finger's surface.

    ``obj`` holds the points visible in the frame plus the reference points the robot hides
    (``current_object_model``): the hidden ones are the paper's "object points in the overlap of
    the object mask and the front finger's mask"; visible ones next to the finger count as well.
    """
    if len(obj.points_world) == 0:
        return FingerContact.none()
    lo, hi = finger_samples_world.min(0) - contact_distance, finger_samples_world.max(0) + contact_distance
    near = np.nonzero(((obj.points_world >= lo) & (obj.points_world <= hi)).all(1))[0]
    if len(near) == 0:
        return FingerContact.none()
    d, _ = cKDTree(finger_samples_world).query(obj.points_world[near], k=1, distance_upper_bound=contact_distance)
    keep = np.isfinite(d)
    return FingerContact(obj.points_world[near[keep]], d[keep], obj.pixels[near[keep]].astype(np.int64))


def back_finger_contact(finger_depth: np.ndarray, finger_samples_world: np.ndarray, obj: ObservedObject,
                        camera: Camera, contact_distance: float,
                        object_surface: np.ndarray | None = None) -> FingerContact:
    """Contact of a finger behind the object, whose side of the object is never observed.

    Two parts: (a) the paper's rule, the back finger's rendered depth inside its overlap with the
    object mask, unprojected, kept where it lies behind the object's visible surface and within
    ``contact_distance`` of the object box; (b) where the finger is beside rather than behind
    the object (little overlap in the image), the finger's own surface samples within
    ``contact_distance`` of the object box (the box stands in for the unobserved back side).
    Both are then moved onto the nearest point of the box surface (contact is on the object).

    Args:
        finger_depth: (H, W) the back finger rendered alone (inf where absent), meters.
        finger_samples_world: (S, 3) surface samples of the finger, world frame.
        object_surface: (M, 3) samples of the object's whole surface (a dataset mesh, posed),
            when known: then the contact is the samples within ``contact_distance`` of the
            finger instead of the box rule.
    """
    if object_surface is not None and len(object_surface):
        d, _ = cKDTree(finger_samples_world).query(object_surface, k=1, distance_upper_bound=contact_distance)
        keep = np.isfinite(d)
        return FingerContact(object_surface[keep], d[keep], np.full(int(keep.sum()), -1, np.int64))
    parts = []
    sel = np.isfinite(finger_depth) & obj.mask
    sel &= finger_depth > obj.depth - contact_distance  # not in front of the visible surface
    if sel.any():
        rows, cols = np.nonzero(sel)
        uv = np.stack([cols, rows], 1).astype(np.float64)
        parts.append(camera.cam_to_world(camera.unproject(uv, finger_depth[rows, cols].astype(np.float64))))
    parts.append(np.asarray(finger_samples_world, np.float64))
    pts = np.concatenate(parts)
    d = obj.box.distance(pts)
    keep = d <= contact_distance
    # the contact lies on the object: move the finger-surface points onto the box surface
    surface = obj.box.closest_surface_points(pts[keep])
    return FingerContact(surface, d[keep], np.full(int(keep.sum()), -1, np.int64))


def finger_mask_shifted(render_mask: np.ndarray, shift: tuple[int, int]) -> np.ndarray:
    dy, dx = shift
    return render_mask if (dy, dx) == (0, 0) else shift_image(render_mask, dy, dx, False)


def finger_presses(box: Box3D, samples_now: np.ndarray, samples_next: np.ndarray, contact_distance: float,
                   min_approach: float = 5e-4) -> bool:
    """Whether an open finger pushes into the object box rather than passing beside it.

    The finger's samples within ``contact_distance`` of the box are followed to the next frame
    (the same samples, posed by the next frame's kinematics): the finger presses when their median
    signed distance to this frame's box falls by more than ``min_approach`` (it moves into the
    face; a pushed object gives way, so the box of this frame is the one to move into). A finger
    descending beside a face, as on a pick's approach, moves along it and does not press.

    Args:
        box: the object's box in this frame.
        samples_now, samples_next: (S, 3) the finger's surface samples at this and the next frame.
    """
    d_now = box.signed_distance(samples_now)
    near = d_now <= contact_distance
    if not near.any():
        return False
    d_next = box.signed_distance(np.asarray(samples_next)[near])
    return bool(np.median(d_next - d_now[near]) < -min_approach)
