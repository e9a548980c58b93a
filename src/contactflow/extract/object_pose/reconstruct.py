"""Where the object model comes from: the ``ObjectReconstructor`` slot (SAM 3D Objects in the
paper) and the built-ins that run here.

- ``OracleMeshReconstructor``: the dataset's / simulator's mesh of the object ("oracle mesh").
- ``PartialCloudReconstructor``: the observed partial cloud itself (its own frame is the camera
  frame shifted to the cloud's centroid); useful to re-find an object seen once in later frames.
- ``SAM3DObjectsReconstructor``: the adapter for SAM 3D Objects, loaded from a local checkout
  and checkpoint directory, else ``MissingWeightsError``.

A reconstruction is a model plus the pose it comes with (SAM 3D Objects predicts a layout:
rotation, translation, scale in the camera frame), the starting point of the refinement.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from contactflow.backends.learned import default_weights_dir
from contactflow.core.errors import MissingWeightsError, ValidationError, require
from contactflow.core.transforms import make_pose
from contactflow.extract.object_pose.model import ObjectModel
from contactflow.extract.object_pose.observation import ObjectObservation
from contactflow.geometry.meshes import load_object_mesh

SAM3D_SOURCE = ("https://github.com/facebookresearch/sam-3d-objects (checkpoints from Hugging Face "
                "facebook/sam-3d-objects, gated: checkpoints/hf/pipeline.yaml and its weights)")


@dataclass(frozen=True)
class Reconstruction:
    """A model and its initial pose in the camera frame.

    Attributes:
        model: the object model.
        T_cam_object: (4, 4) initial pose (``p_cam = R (scale p) + t``).
        scale: initial uniform scale.
    """

    model: ObjectModel
    T_cam_object: np.ndarray
    scale: float = 1.0


@runtime_checkable
class ObjectReconstructor(Protocol):
    """Single-view object reconstruction (slot for SAM 3D Objects)."""

    name: str

    def reconstruct(self, observation: ObjectObservation) -> Reconstruction:
        """A metric model of the masked object and its initial camera-frame pose."""
        ...


class OracleMeshReconstructor:
    """The object's known mesh (dataset or simulator), posed at a given initial guess.

    Args:
        vertices: (V, 3) object-frame vertices, meters.
        faces: (F, 3) triangles.
        T_cam_object_init: (4, 4) initial pose; None puts the model's centroid on the observed
            centroid with the identity rotation.
        num_points: surface samples of the model.
        seed: sampling seed.
    """

    name = "oracle_mesh"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, T_cam_object_init: np.ndarray | None = None,
                 num_points: int = 3000, seed: int = 0):
        self.model = ObjectModel.from_mesh(vertices, faces, num_points, seed)
        self.T_init = None if T_cam_object_init is None else np.asarray(T_cam_object_init, float)

    @classmethod
    def from_object_track(cls, track, T_cam_object_init: np.ndarray | None = None, **kwargs) -> OracleMeshReconstructor:
        """From a ``data.episode.ObjectTrack`` (its ``mesh_path`` and ``mesh_scale``)."""
        if not track.mesh_path:
            raise ValidationError(f"objects[{track.name}].mesh_path", "a mesh file", "None")
        v, f = load_object_mesh(str(track.mesh_path), float(track.mesh_scale))
        return cls(v, f, T_cam_object_init, **kwargs)

    def reconstruct(self, observation: ObjectObservation) -> Reconstruction:
        T = self.T_init
        if T is None:
            T = make_pose(np.eye(3), observation.points.mean(0) - self.model.centroid)
        return Reconstruction(self.model, T, 1.0)


class PartialCloudReconstructor:
    """The observed partial cloud as the model (with its colours), at its own (exact) pose."""

    name = "partial_cloud"

    def reconstruct(self, observation: ObjectObservation) -> Reconstruction:
        c = observation.points.mean(0)
        model = ObjectModel.from_points(observation.points - c, observation.colors, viewpoint=-c)
        return Reconstruction(model, make_pose(np.eye(3), c), 1.0)


class SAM3DObjectsReconstructor:
    """SAM 3D Objects (``notebook/inference.py`` ``Inference(config_file)``, called with the image,
    the mask and the pointmap), turned into an ``ObjectModel``: the Gaussian centres as points
    (normals estimated), their DC colours, and the predicted layout (quaternion wxyz, translation,
    scale; PyTorch3D row-vector convention ``p_cam = (s p) @ R + t`` in PyTorch3D camera axes,
    x left / y up, converted to OpenCV axes here) as the initial pose.

    Args:
        repo: local checkout of facebookresearch/sam-3d-objects (its ``notebook/`` is imported);
            default ``$CONTACTFLOW_WEIGHTS/sam3d_objects/repo``.
        config_file: the pipeline config, default ``<repo>/checkpoints/hf/pipeline.yaml``.
        seed: sampling seed of the generator.
        min_opacity: Gaussians below this opacity are not part of the model.
    """

    name = "sam3d_objects"

    def __init__(self, repo: str | Path | None = None, config_file: str | Path | None = None, seed: int = 42,
                 min_opacity: float = 0.5):
        self.repo = Path(repo) if repo else default_weights_dir("sam3d_objects") / "repo"
        self.config_file = Path(config_file) if config_file else self.repo / "checkpoints" / "hf" / "pipeline.yaml"
        if not self.config_file.is_file():
            raise MissingWeightsError("SAM 3D Objects", self.config_file, SAM3D_SOURCE,
                                      "clone the repository there and download its checkpoints")
        require("sam3d_objects", "sam3d", "SAM 3D Objects reconstruction")
        sys.path.insert(0, str(self.repo / "notebook"))
        inference = require("inference", "sam3d", "SAM 3D Objects reconstruction")
        self.pipeline = inference.Inference(str(self.config_file), compile=False)
        self.seed, self.min_opacity = seed, min_opacity

    def reconstruct(self, observation: ObjectObservation) -> Reconstruction:
        cam = observation.camera
        pointmap = cam.depth_to_pointmap(observation.depth) * np.array([-1.0, -1.0, 1.0], np.float32)
        out = self.pipeline(observation.rgb, observation.mask, seed=self.seed,
                            pointmap=torch.as_tensor(pointmap))
        gs = out["gaussian"][0]
        xyz = gs.get_xyz.detach().cpu().double().numpy()
        keep = gs.get_opacity.detach().cpu().numpy().reshape(-1) >= self.min_opacity
        sh0 = gs._features_dc.detach().cpu().double().numpy().reshape(len(xyz), -1)[:, :3]
        colors = np.clip(0.5 + 0.28209479177387814 * sh0, 0, 1)  # SH degree-0 -> RGB

        q = out["rotation"].detach().cpu().double().numpy().reshape(4)  # w, x, y, z
        R_row = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        t = out["translation"].detach().cpu().double().numpy().reshape(3)
        s = float(out["scale"].detach().cpu().double().numpy().reshape(-1)[0])
        flip = np.diag([-1.0, -1.0, 1.0])  # PyTorch3D camera -> OpenCV camera
        # row-vector p @ R_row is R_row.T @ p in column form
        T = make_pose(flip @ R_row.T, flip @ t)
        model = ObjectModel.from_points(xyz[keep], colors[keep], source=self.name)
        return Reconstruction(model, T, s)
