"""The simulated hand's posed mesh per frame (``data.sim_hand``): what the recorder stores as the
episode's ``HandTrack`` (``mesh_vertices``, ``mesh_faces``, ``mesh_parts``, ``mesh_pads``), the
stand-in for a hand-mesh estimator's output (HaMeR's MANO mesh). The vertices are exactly the
rendered visual meshes, posed by each link's URDF frame (pybullet forward kinematics)."""

from __future__ import annotations

import numpy as np

from contactflow.core.transforms import pose_from_pos_quat, transform_points
from contactflow.data.episode import HandTrack
from contactflow.data.sim_hand import SIDE, hand_link_meshes
from contactflow.sim.robot import SimRobot


class HandMeshRecorder:
    """Poses the hand's link meshes frame by frame.

    Args:
        robot: the loaded ``sim_hand`` embodiment.
    """

    def __init__(self, robot: SimRobot):
        self.robot = robot
        meshes = hand_link_meshes()
        self.links = [(robot.link_index[name], m) for name, m in sorted(meshes.items())]
        offsets = np.cumsum([0] + [len(m.vertices) for _, m in self.links])
        self.faces = np.concatenate([m.faces + o for (_, m), o in zip(self.links, offsets)])
        self.parts = np.concatenate([np.full(len(m.vertices), m.part) for _, m in self.links])
        self.pads = np.concatenate([m.pad for _, m in self.links])
        self.frames: list[np.ndarray] = []

    def posed(self) -> np.ndarray:
        """(V, 3) world vertices now."""
        import pybullet as p

        out = []
        for link, mesh in self.links:
            s = p.getLinkState(self.robot.body, link, computeForwardKinematics=1, physicsClientId=self.robot.client)
            out.append(transform_points(pose_from_pos_quat(np.asarray(s[4]), np.asarray(s[5])), mesh.vertices))
        return np.concatenate(out)

    def record(self) -> None:
        self.frames.append(self.posed())

    def hand_track(self) -> HandTrack:
        return HandTrack(SIDE, mesh_vertices=np.stack(self.frames), mesh_faces=self.faces.astype(np.int64),
                         mesh_parts=self.parts.astype(np.int64), mesh_pads=self.pads.astype(bool))
