"""Fixtures of the object-pose tests: a synthetic RGB-D view of an asymmetric box (a box with a
cube on one corner of its top face, so no sign flip maps it onto itself), rendered with the
z-buffer mesh renderer, and a small simulator episode."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from contactflow.core.camera import Camera
from contactflow.core.transforms import make_pose
from contactflow.extract.object_pose import ObjectModel, ObjectObservation, posed_points
from contactflow.geometry.zbuffer import render_depth_ids

OBJECT_RGB = np.array([200, 60, 40], np.uint8)
BACKGROUND_RGB = np.array([110, 120, 115], np.uint8)


def box_mesh(extents, center=(0.0, 0.0, 0.0)):
    """(8, 3) vertices and (12, 3) outward-wound faces of an axis-aligned box."""
    e = np.asarray(extents, float) / 2
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * e + np.asarray(center)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def asymmetric_box_mesh():
    """A 10 x 6 x 4 cm box with a 3 cm cube standing on one corner of its top face."""
    v1, f1 = box_mesh((0.10, 0.06, 0.04))
    v2, f2 = box_mesh((0.03, 0.03, 0.03), center=(0.035, 0.015, 0.035))
    return np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])


def render_observation(vertices, faces, T_cam_object, camera, scale=1.0) -> ObjectObservation:
    """The exact RGB-D observation of a mesh at a pose (uniform object colour on a plain background)."""
    r = render_depth_ids(posed_points(vertices, T_cam_object, scale), faces, np.zeros(len(faces), np.int32), camera)
    rgb = np.tile(BACKGROUND_RGB, (camera.height, camera.width, 1))
    rgb[r.mask] = OBJECT_RGB
    depth = np.where(r.mask, r.depth, np.nan).astype(np.float32)
    return ObjectObservation.from_frame(rgb, depth, r.mask, camera)


def perturb(T, model_centroid, translation_m, angle_deg, seed=0):
    """T rotated by ``angle_deg`` about the posed centroid (random axis) and shifted by ``translation_m``."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=3)
    d *= translation_m / np.linalg.norm(d)
    ax = rng.normal(size=3)
    R = Rotation.from_rotvec(ax / np.linalg.norm(ax) * np.radians(angle_deg)).as_matrix()
    c = T[:3, :3] @ model_centroid + T[:3, 3]
    return make_pose(R @ T[:3, :3], R @ (T[:3, 3] - c) + c + d)


class SyntheticScene:
    def __init__(self, width=160, height=120):
        self.camera = Camera.from_fov(width, height, 50.0)
        self.vertices, self.faces = asymmetric_box_mesh()
        self.model = ObjectModel.from_mesh(self.vertices, self.faces, num_points=3000, seed=0)
        R = Rotation.from_rotvec([0.5, -0.7, 0.3]).as_matrix()
        self.T_true = make_pose(R, [0.02, -0.01, 0.55])
        self.observation = render_observation(self.vertices, self.faces, self.T_true, self.camera)


@pytest.fixture(scope="session")
def perturb_pose():
    """The ``perturb`` function (pose shifted and rotated about its centroid)."""
    return perturb


@pytest.fixture(scope="session")
def scene():
    return SyntheticScene()


@pytest.fixture(scope="session")
def sim_duck():
    """Frame 0 of a 160x120 simulator episode with the duck: (observation, oracle reconstructor, T_cam_object)."""
    from contactflow.extract.object_pose import OracleMeshReconstructor
    from contactflow.sim import SimConfig, simulate_episode

    ep = simulate_episode(SimConfig(objects=("duck",), width=160, height=120, num_frames=2, distractors=(0, 0),
                                    failure_rate=0.0), seed=0)
    stream = ep.cameras["exterior"]
    track = ep.objects[next(iter(ep.objects))]
    obs = ObjectObservation.from_camera_stream(stream, 0, track.segmentation_id)
    rec = OracleMeshReconstructor.from_object_track(track)
    return obs, rec, stream.camera.T_cam_world @ track.poses[0]
