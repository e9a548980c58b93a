"""Render-and-compare refinement of the rigid pose and a uniform scale.

The model points are splatted with the differentiable soft point-splat renderer (``splat``) into
a crop around the object mask (downsampled by an integer stride to ``max_render_side``), and
Adam minimises

    L = w_mask (1 - softIoU(A, M)) + w_depth mean_M[A huber((D - D_obs) / depth_scale)]
        + w_rgb (1 - sum(A cos(C, I)) / sum(A))

over a rotation vector and a translation applied about the model's current centroid in the
camera frame, and log(scale) applied about the model centroid in the object frame. The iterate
with the lowest loss is returned.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial import cKDTree

from contactflow.core.camera import Camera
from contactflow.core.transforms import make_pose
from contactflow.extract.object_pose.config import RenderCompareConfig
from contactflow.extract.object_pose.model import ObjectModel, posed_normals, posed_points
from contactflow.extract.object_pose.observation import ObjectObservation
from contactflow.extract.object_pose.splat import point_areas, render_point_splats
from contactflow.extract.object_pose.visibility import visible_points


@dataclass(frozen=True)
class RenderCompareResult:
    """Outcome of render-and-compare.

    Attributes:
        T_cam_object: (4, 4) best pose.
        scale: best scale.
        loss_history: loss per iteration.
        best_iteration: index of the best iterate.
        render_size: (width, height) of the optimised crop after downsampling.
    """

    T_cam_object: np.ndarray
    scale: float
    loss_history: list = field(default_factory=list)
    best_iteration: int = 0
    render_size: tuple[int, int] = (0, 0)


@dataclass(frozen=True)
class CompareTarget:
    """The observation cropped and downsampled to the render grid (torch, float64).

    Attributes:
        camera: the crop camera.
        mask: (h, w) observed mask as float (fraction of the block that is object).
        depth: (h, w) observed depth (0 where unknown), meters.
        depth_valid: (h, w) float, 1 where the block is object with valid depth.
        rgb: (h, w, 3) observed colour in [0, 1].
    """

    camera: Camera
    mask: torch.Tensor
    depth: torch.Tensor
    depth_valid: torch.Tensor
    rgb: torch.Tensor


def compare_target(observation: ObjectObservation, margin: int, max_side: int) -> CompareTarget:
    """Crop the observation around its mask and block-average it down to at most ``max_side``."""
    left, top, w, h = observation.crop_box(margin)
    stride = max(1, int(np.ceil(max(w, h) / max_side)))
    W0, H0 = observation.camera.width, observation.camera.height
    # whole blocks only; a side shorter than one block grows to one (shifted to stay inside)
    w, h = min(W0, max(stride, w // stride * stride)), min(H0, max(stride, h // stride * stride))
    left, top = min(left, W0 - w), min(top, H0 - h)
    cam = observation.camera.cropped(left, top, w, h)
    sl = (slice(top, top + h), slice(left, left + w))
    m = observation.mask[sl].astype(np.float64)
    d = observation.depth[sl].astype(np.float64)
    dv = (observation.mask[sl] & np.isfinite(d) & (d > 0)).astype(np.float64)
    d = np.where(dv > 0, d, 0.0)
    rgb = observation.rgb[sl].astype(np.float64) / 255.0
    if stride > 1:
        cam = cam.resized(w // stride, h // stride)

        def block(a):
            return a.reshape(h // stride, stride, w // stride, stride, *a.shape[2:]).mean((1, 3))

        cnt = block(dv)
        d = np.where(cnt > 0, block(d * dv) / np.maximum(cnt, 1e-12), 0.0)
        m, rgb, dv = block(m), block(rgb), (cnt > 0.5).astype(np.float64)
    t = torch.as_tensor
    return CompareTarget(cam, t(m), t(d), t(dv), t(rgb))


def _points_for_splatting(model: ObjectModel, num_points: int, seed: int) -> ObjectModel:
    """``num_points`` model points: a mesh model is resampled that densely (the soft mask's
    interior coverage is noisier the fewer points fall in a pixel), colours taken from the
    nearest original point; a point model is subsampled."""
    if not model.has_mesh or len(model.points) >= num_points:
        return model.subsampled(num_points, seed)
    dense = ObjectModel.from_mesh(model.vertices, model.faces, num_points, seed, source=model.source)
    if model.colors is None:
        return dense
    _, idx = cKDTree(model.points).query(dense.points)
    return ObjectModel(dense.points, dense.normals, model.colors[idx], dense.vertices, dense.faces, model.source)


def _skew(w: torch.Tensor) -> torch.Tensor:
    z = torch.zeros((), dtype=w.dtype)
    return torch.stack([torch.stack([z, -w[2], w[1]]), torch.stack([w[2], z, -w[0]]),
                        torch.stack([-w[1], w[0], z])])


def compare_loss(img, target: CompareTarget, config: RenderCompareConfig) -> torch.Tensor:
    """The composite loss of a ``SplatImage`` against the target (see the module docstring)."""
    A, M = img.alpha, target.mask
    inter = (A * M).sum()
    union = (A + M - A * M).sum().clamp(min=1e-9)
    l_mask = 1.0 - inter / union
    res = (img.depth - target.depth) / config.depth_scale
    hub = torch.nn.functional.huber_loss(res, torch.zeros_like(res), reduction="none", delta=1.0)
    l_depth = (A * target.depth_valid * hub).sum() / target.depth_valid.sum().clamp(min=1.0)
    cos = torch.nn.functional.cosine_similarity(img.rgb, target.rgb, dim=-1, eps=1e-6)
    l_rgb = 1.0 - (A * cos).sum() / A.sum().clamp(min=1e-9)
    return config.weight_mask * l_mask + config.weight_depth * l_depth + config.weight_rgb * l_rgb


def render_and_compare(model: ObjectModel, observation: ObjectObservation, T_init: np.ndarray, scale_init: float,
                       config: RenderCompareConfig | None = None, seed: int = 0) -> RenderCompareResult:
    """Refine ``(T_init, scale_init)`` by minimising the composite render loss with Adam.

    Args:
        model: the object model; it must carry colours (the pipeline paints colourless models).
        observation: the observed frame.
        T_init: (4, 4) starting pose.
        scale_init: starting uniform scale.
        config: stage parameters.
        seed: seed of the point subset.
    """
    config = config if config is not None else RenderCompareConfig()
    model = _points_for_splatting(model, config.max_points, seed)
    colors = model.colors if model.colors is not None else np.full((len(model.points), 3), 0.5, np.float32)
    target = compare_target(observation, config.crop_margin, config.max_render_side)
    T0 = np.asarray(T_init, np.float64)
    s0 = float(scale_init)
    two_sided = False
    if config.cull_backfaces and model.has_mesh:
        # the points the z-buffer sees at the start pose (the refinement moves it by a few
        # degrees at most); their normals' signs are not trusted, so foreshorten by |cos|
        keep = visible_points(model, T0, s0, observation.camera, "zbuffer", depth_tolerance=0.0015)
        two_sided = True
    elif config.cull_backfaces:
        p0 = posed_points(model.points, T0, s0)
        cos_view = (posed_normals(model.normals, T0) * p0).sum(1) / np.linalg.norm(p0, axis=1)
        keep = cos_view < 0.3  # facing the camera, with slack for the rotation still to come
    else:
        keep = np.ones(len(model.points), bool)
    if keep.sum() < 16:
        keep = np.ones(len(model.points), bool)
    pts_obj = torch.as_tensor(model.points[keep])
    nrm_obj = torch.as_tensor(model.normals[keep])
    areas = torch.as_tensor(point_areas(model)[keep])
    cols = torch.as_tensor(colors[keep], dtype=torch.float64)
    c_obj = torch.as_tensor(model.points.mean(0))
    R0 = torch.as_tensor(T0[:3, :3])
    t0 = torch.as_tensor(T0[:3, 3])
    c_cam0 = R0 @ (s0 * c_obj) + t0
    rotvec = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    trans = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    log_s = torch.zeros(1, dtype=torch.float64, requires_grad=bool(config.optimize_scale))
    groups = [{"params": [rotvec], "lr": config.lr_rotation}, {"params": [trans], "lr": config.lr_translation}]
    if config.optimize_scale:
        groups.append({"params": [log_s], "lr": config.lr_log_scale})
    opt = torch.optim.Adam(groups)

    def current():
        s = s0 * torch.exp(log_s[0])
        R = torch.linalg.matrix_exp(_skew(rotvec))
        # scale about the model centroid, rotate about the posed centroid, then translate
        p_obj = c_obj + s / s0 * (pts_obj - c_obj)
        p_cam = (R @ (((s0 * p_obj) @ R0.T + t0) - c_cam0).T).T + c_cam0 + trans
        return p_cam, R, s

    best = (float("inf"), T0, s0, 0)
    history = []
    for it in range(config.iterations + 1):
        opt.zero_grad()
        p_cam, R, s = current()
        n_cam = nrm_obj @ (R @ R0).T
        img = render_point_splats(p_cam, cols, target.camera, areas * s ** 2, n_cam, config.sigma_px, config.window,
                                  two_sided=two_sided)
        loss = compare_loss(img, target, config)
        lv = float(loss.detach())
        history.append(lv)
        if lv < best[0]:
            with torch.no_grad():
                Rn, sn = R.detach().numpy(), float(s.detach())
                # p_cam = R (R0 s p + t0 - c) + c + trans  ->  rotation R R0, translation below
                t_new = Rn @ (T0[:3, 3] - c_cam0.numpy()) + c_cam0.numpy() + trans.detach().numpy()
                # the scale acts about c_obj: fold its shift R R0 (s0 - s) c_obj into the translation
                t_new = t_new + Rn @ T0[:3, :3] @ (s0 * (1 - sn / s0) * c_obj.numpy())
                best = (lv, make_pose(Rn @ T0[:3, :3], t_new), sn, it)
        if it == config.iterations:
            break
        loss.backward()
        opt.step()
    return RenderCompareResult(best[1], best[2], history, best[3], (target.camera.width, target.camera.height))

