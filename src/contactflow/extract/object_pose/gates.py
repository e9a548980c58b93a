"""Render-space gates: how well the posed model reproduces the observation.

The model is rendered at the pose (mesh models: the z-buffer renderer of
``geometry.zbuffer``, each drawn pixel coloured by the nearest model point; point models:
the soft point-splat renderer without gradients on the camera-facing points, covered
area > 0.5 as the mask) and compared with
the observation:

- ``mask_iou``: |render mask & object mask| / |render mask | object mask|;
- ``depth_inlier_fraction``: over the object-mask pixels with valid observed depth, the fraction
  the render covers with ``|d_render - d_obs| < depth_tolerance``;
- ``rgb_cosine``: mean over the rendered pixels of the cosine between the rendered and the
  observed RGB vectors (a render that spills onto the table is penalised where the table's colour
  differs from the object's).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from contactflow.extract.object_pose.config import GateConfig
from contactflow.extract.object_pose.model import ObjectModel, posed_normals, posed_points
from contactflow.extract.object_pose.observation import ObjectObservation
from contactflow.extract.object_pose.splat import point_areas, render_point_splats
from contactflow.extract.object_pose.visibility import render_model_depth


@dataclass(frozen=True)
class Gates:
    """The three gate values (higher is better for all three)."""

    mask_iou: float
    depth_inlier_fraction: float
    rgb_cosine: float

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.mask_iou, self.depth_inlier_fraction, self.rgb_cosine)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ModelRender:
    """A non-differentiable render of the posed model (numpy).

    Attributes:
        mask: (H, W) bool.
        depth: (H, W) float32 meters (inf where empty).
        rgb: (H, W, 3) float32 in [0, 1] (0 where empty).
    """

    mask: np.ndarray
    depth: np.ndarray
    rgb: np.ndarray


def render_model(model: ObjectModel, T_cam_object: np.ndarray, scale: float, camera) -> ModelRender:
    """Render the posed model's mask, depth and colour (see the module docstring for how)."""
    H, W = camera.height, camera.width
    colors = model.colors if model.colors is not None else np.full((len(model.points), 3), 0.5, np.float32)
    if model.has_mesh:
        depth = render_model_depth(model, T_cam_object, scale, camera)
        mask = np.isfinite(depth)
        rgb = np.zeros((H, W, 3), np.float32)
        if mask.any():
            pm = camera.depth_to_pointmap(np.where(mask, depth, np.nan))[mask].astype(np.float64)
            T = np.asarray(T_cam_object, float)
            obj = (pm - T[:3, 3]) @ T[:3, :3] / float(scale)
            _, idx = cKDTree(model.points).query(obj)
            rgb[mask] = colors[idx]
        return ModelRender(mask, depth.astype(np.float32), rgb)
    front = (posed_normals(model.normals, T_cam_object) * posed_points(model.points, T_cam_object, scale)).sum(1) < 0
    with torch.no_grad():
        img = render_point_splats(torch.as_tensor(posed_points(model.points[front], T_cam_object, scale)),
                                  torch.as_tensor(colors[front], dtype=torch.float64), camera,
                                  torch.as_tensor(point_areas(model)[front] * float(scale) ** 2),
                                  torch.as_tensor(posed_normals(model.normals[front], T_cam_object)))
    alpha = img.alpha.numpy()
    mask = alpha > 0.5
    depth = np.where(mask, img.depth.numpy(), np.inf).astype(np.float32)
    rgb = np.where(mask[..., None], img.rgb.numpy(), 0).astype(np.float32)
    return ModelRender(mask, depth, rgb)


def gates_of_render(render: ModelRender, observation: ObjectObservation, config: GateConfig | None = None) -> Gates:
    """The three gates of a render against the observation."""
    config = config if config is not None else GateConfig()
    m = observation.mask
    r = render.mask
    union = (m | r).sum()
    iou = float((m & r).sum() / union) if union else 0.0
    d_obs = observation.depth
    valid = m & np.isfinite(d_obs) & (d_obs > 0)
    with np.errstate(invalid="ignore"):
        inl = valid & r & (np.abs(render.depth - d_obs) < config.depth_tolerance)
    depth_frac = float(inl.sum() / max(1, valid.sum()))
    if r.any():
        a = render.rgb[r].astype(np.float64)
        b = observation.rgb[r].astype(np.float64) / 255.0
        cos = (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
        rgb_cos = float(cos.mean())
    else:
        rgb_cos = 0.0
    return Gates(iou, depth_frac, rgb_cos)


def compute_gates(model: ObjectModel, T_cam_object: np.ndarray, scale: float, observation: ObjectObservation,
                  config: GateConfig | None = None) -> Gates:
    """Render the posed model and measure the three gates against ``observation``."""
    config = config if config is not None else GateConfig()
    return gates_of_render(render_model(model, T_cam_object, scale, observation.camera), observation, config)


def improves(new: Gates, old: Gates, config: GateConfig | None = None) -> bool:
    """Whether ``new`` passes the acceptance rule against ``old`` (see ``GateConfig.acceptance``)."""
    config = config if config is not None else GateConfig()
    n, o = np.array(new.as_tuple()), np.array(old.as_tuple())
    if config.acceptance == "strict_all":
        return bool((n > o).all())
    return bool((n >= o - config.tie_tolerance).all() and (n > o + config.tie_tolerance).any())
