"""Ground-truth contact of a simulated episode.

Two ContactFlows, both in the world frame with one agent per finger (the embodiment's
``finger_labels``):

- ``"contact_points"``: pybullet's ``getContactPoints`` between each finger's links and the
  object, at the point on the object (``positionOnB``); ``metadata["normal_force_N"]`` holds each
  point's normal force and ``metadata["link"]`` its finger link. A point's displacement is the
  object's rigid motion at that point to the next frame while the same finger still touches it.
- ``"contact_patch"``: a fixed set of M points sampled once on the object's visual surface (in
  its link frame, uniformly by area), each carried rigidly with the object. Sample m is in finger
  f's patch at frame t iff finger f touches the object at t (non-empty contact points) and the
  sample lies within ``contact_patch_distance`` of finger f's collision geometry (the convex
  shapes pybullet collides, exact point-to-hull distance; inside counts as 0). Track id
  ``f * M + m``; displacements are the exact object motion of the sample (ContactFlow.from_tracks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.flow import ContactFlow
from contactflow.core.transforms import pose_from_pos_quat, transform_points
from contactflow.sim.geometry import ConvexPart, collision_parts, parts_distance
from contactflow.sim.objects import sample_object_surface
from contactflow.sim.scene import Scene


@dataclass
class FrameContacts:
    """Contact observed at one recorded frame.

    Attributes:
        T_world_object: (4, 4) object link pose.
        touching: (F,) bool, finger f has at least one contact point with the object.
        patch: (F, M) bool, sample m is in finger f's contact patch.
        points: (n, 3) contact points on the object, world, m.
        point_finger: (n,) finger index of each point.
        point_force: (n,) normal force, N.
        point_link: link name of each point.
    """

    T_world_object: np.ndarray
    touching: np.ndarray
    patch: np.ndarray
    points: np.ndarray
    point_finger: np.ndarray
    point_force: np.ndarray
    point_link: list[str]


class ContactRecorder:
    """Observes finger-object contact frame by frame and packs the ground-truth flows.

    Args:
        scene: the episode's scene.
        patch_distance: contact patch distance, m.
        density_per_cm2: surface samples per cm^2.
        max_points: cap on the samples.
        seed: surface sampling seed.
    """

    def __init__(self, scene: Scene, patch_distance: float, density_per_cm2: float, max_points: int, seed: int):
        self.scene = scene
        self.patch_distance = float(patch_distance)
        self.samples = sample_object_surface(scene.target.mesh, density_per_cm2, max_points, seed)  # (M, 3) link frame
        r = scene.robot
        self.finger_parts: list[list[tuple[int, list[ConvexPart]]]] = [
            [(link, collision_parts(scene.client, r.body, link)) for link in links] for links in r.finger_links]
        self.frames: list[FrameContacts] = []

    @property
    def num_fingers(self) -> int:
        return len(self.finger_parts)

    def _posed_parts(self, finger: int) -> list[tuple[ConvexPart, np.ndarray]]:
        import pybullet as p

        out = []
        for link, parts in self.finger_parts[finger]:
            s = p.getLinkState(self.scene.robot.body, link, computeForwardKinematics=1,
                               physicsClientId=self.scene.client)
            T_com = pose_from_pos_quat(np.asarray(s[0]), np.asarray(s[1]))
            out += [(part, T_com @ part.T_com_part) for part in parts]
        return out

    def observe(self) -> FrameContacts:
        """Record the contact state of the current simulation step."""
        import pybullet as p

        sc = self.scene
        r = sc.robot
        T_obj = sc.target.pose(sc.client)
        F, M = self.num_fingers, len(self.samples)
        touching = np.zeros(F, bool)
        patch = np.zeros((F, M), bool)
        pts, fingers, forces, links = [], [], [], []
        world = None
        for f in range(F):
            for link, _ in self.finger_parts[f]:
                for c in p.getContactPoints(r.body, sc.target.body, link, -1, physicsClientId=sc.client):
                    pts.append(c[6])
                    fingers.append(f)
                    forces.append(c[9])
                    links.append(r.link_names[link])
                    touching[f] = True
            if touching[f]:
                if world is None:
                    world = transform_points(T_obj, self.samples)
                dist = parts_distance(self._posed_parts(f), world, self.patch_distance)
                patch[f] = dist <= self.patch_distance
        frame = FrameContacts(T_obj, touching, patch, np.asarray(pts, np.float64).reshape(-1, 3),
                              np.asarray(fingers, np.int16), np.asarray(forces, np.float64), links)
        self.frames.append(frame)
        return frame

    # ------------------------------------------------------------------ packing
    def contact_patch(self, fps: float, camera: Camera | None, agents: tuple[str, ...]) -> ContactFlow:
        F, M, T = self.num_fingers, len(self.samples), len(self.frames)
        positions = np.empty((T, F * M, 3), np.float32)
        visible = np.zeros((T, F * M), bool)
        for t, fr in enumerate(self.frames):
            world = transform_points(fr.T_world_object, self.samples)
            positions[t] = np.tile(world, (F, 1))
            visible[t] = fr.patch.reshape(-1)
        return ContactFlow.from_tracks(
            positions, visible, fps, camera=camera, track_agents=np.repeat(np.arange(F), M), agents=agents,
            coordinate_frame="world",
            metadata={"source": "contactflow.sim", "kind": "contact_patch", "patch_distance_m": self.patch_distance,
                      "surface_samples": M, "track_id": "finger * surface_samples + sample"})

    def contact_points(self, fps: float, camera: Camera | None, agents: tuple[str, ...]) -> ContactFlow:
        frames, aids, forces, links = [], [], [], []
        for t, fr in enumerate(self.frames):
            n = len(fr.points)
            arr = np.zeros((n, 7), np.float32)
            arr[:, :3] = fr.points
            arr[:, 6] = 1.0
            if t + 1 < len(self.frames) and n:
                nxt = self.frames[t + 1]
                motion = nxt.T_world_object @ np.linalg.inv(fr.T_world_object)
                moved = transform_points(motion, fr.points) - fr.points
                still = nxt.touching[fr.point_finger]
                arr[:, 3:6] = np.where(still[:, None], moved, 0.0)
            frames.append(arr)
            aids.append(fr.point_finger)
            forces += fr.point_force.tolist()
            links += fr.point_link
        return ContactFlow.from_frames(
            frames, fps, camera, agent_ids=aids, agents=agents, coordinate_frame="world",
            metadata={"source": "contactflow.sim", "kind": "contact_points", "normal_force_N": forces,
                      "link": links})

    def touching(self) -> np.ndarray:
        """(T, F) bool per-frame finger contact."""
        return np.array([fr.touching for fr in self.frames]).reshape(len(self.frames), self.num_fingers)
