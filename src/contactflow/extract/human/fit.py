"""Place MANO in the scene: lift visible 2D keypoints through the pointmap, fit by least squares.

The paper does not trust a hand-pose network's direct 3D output (HaMeR's depth is inconsistent
with the pointmap), so: keypoints whose confidence is below a threshold count as occluded and are
dropped; each visible 2D keypoint is looked up in the pointmap (the 3D point of its pixel); MANO's
global orientation and translation (optionally finger pose and shape, held near their initial
values / zero by quadratic priors) are fitted so that its 21 keypoints match those 3D points in
the least-squares sense (torch LBFGS with a strong-Wolfe line search).

Note: the pointmap gives the *skin surface* seen at a keypoint's pixel, not the joint center
inside the finger; this biases the fit toward the camera by roughly a finger radius (~1 cm), the
same as in the paper's procedure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.validate import check_array
from contactflow.extract.human.mano import ManoLayer


@dataclass
class FitConfig:
    """Settings of :func:`fit_mano_to_keypoints`.

    Attributes:
        optimize_pose: also fit the 45 finger pose values (else they stay at ``init_pose``).
        optimize_shape: also fit the shape ``betas`` (else they stay at ``init_betas``).
        pose_prior_weight: weight of ``||finger_pose - init_finger_pose||^2`` (radians^-2, relative to
            squared meters of keypoint error).
        shape_prior_weight: weight of ``||betas||^2``.
        max_iterations: LBFGS iterations.
        min_visible: fewer visible keypoints than this raise (a rigid fit needs 3 non-collinear).
    """

    optimize_pose: bool = False
    optimize_shape: bool = False
    pose_prior_weight: float = 1e-4
    shape_prior_weight: float = 1e-5
    max_iterations: int = 100
    min_visible: int = 3

    def __post_init__(self):
        for name in ("pose_prior_weight", "shape_prior_weight"):
            if not getattr(self, name) >= 0:
                raise ValidationError(f"FitConfig.{name}", "a non-negative number", repr(getattr(self, name)))
        if self.max_iterations < 1:
            raise ValidationError("FitConfig.max_iterations", "at least 1", repr(self.max_iterations))
        if self.min_visible < 1:
            raise ValidationError("FitConfig.min_visible", "at least 1", repr(self.min_visible))


@dataclass
class FitResult:
    """A fitted hand.

    Attributes:
        pose: (pose_dim,) fitted pose (axis-angle, radians), same parametrization as the layer.
        betas: (S,) fitted shape.
        trans: (3,) fitted translation, meters.
        vertices: (V, 3) posed vertices, frame of the targets.
        keypoints: (21, 3) fitted keypoints.
        rmse: root-mean-square distance (meters) over the visible keypoints.
        num_visible: number of keypoints used.
    """

    pose: np.ndarray
    betas: np.ndarray
    trans: np.ndarray
    vertices: np.ndarray
    keypoints: np.ndarray
    rmse: float
    num_visible: int


def lift_keypoints(keypoints_2d: np.ndarray, confidence: np.ndarray, pointmap: np.ndarray, camera: Camera,
                   min_confidence: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Look up the 3D point under each confident 2D keypoint.

    Args:
        keypoints_2d: (K, 2) pixel coordinates (u = column, v = row).
        confidence: (K,) in [0, 1]; below ``min_confidence`` a keypoint counts as occluded.
        pointmap: (H, W, 3) camera-frame points (NaN where unknown), e.g. ``camera.depth_to_pointmap``.
        camera: the camera (image size and pixel convention).
        min_confidence: visibility threshold.

    Returns:
        points: (K, 3) camera-frame 3D points, NaN where not visible / not in the pointmap.
        visible: (K,) bool, confident and with a finite pointmap entry.
    """
    kp = check_array("keypoints_2d", keypoints_2d, (None, 2), finite=False).astype(np.float64)
    conf = check_array("confidence", confidence, (kp.shape[0],), finite=False).astype(np.float64)
    pm = check_array("pointmap", pointmap, (camera.height, camera.width, 3), finite=False)
    row, col, inside = camera.pixel_of(kp)
    pts = np.full((kp.shape[0], 3), np.nan)
    pts[inside] = pm[row[inside], col[inside]]
    visible = inside & (np.nan_to_num(conf, nan=0.0) >= min_confidence) & np.isfinite(pts).all(1)
    pts[~visible] = np.nan
    return pts, visible


def _rigid_init(model_kp: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch: rotation R and translation t with ``target ~ R @ model + t`` (rows are points)."""
    mc, tc = model_kp.mean(0), target.mean(0)
    H = (model_kp - mc).T @ (target - tc)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, tc - R @ mc


def fit_mano_to_keypoints(layer: ManoLayer, targets: np.ndarray, visible: np.ndarray,
                          init_pose: np.ndarray | None = None, init_betas: np.ndarray | None = None,
                          init_trans: np.ndarray | None = None, config: FitConfig | None = None) -> FitResult:
    """Least-squares fit of MANO's 21 keypoints to 3D targets.

    Without ``init_trans`` the global orientation and translation are initialized in closed form
    (Kabsch on the visible keypoints against the initial-pose hand), then refined by LBFGS together
    with the enabled pose/shape parameters.

    Args:
        layer: the MANO layer (defines the pose parametrization).
        targets: (21, 3) OpenPose-order keypoint targets, meters (NaN allowed where not visible).
        visible: (21,) bool, which targets to use.
        init_pose: (pose_dim,) initial pose (default zeros); its finger part is the prior's center.
        init_betas: (S,) initial shape (default zeros).
        init_trans: (3,) initial translation (default: closed-form rigid initialization).
        config: fit settings.

    Raises:
        ValidationError: fewer than ``config.min_visible`` visible keypoints.
    """
    cfg = config or FitConfig()
    tgt = check_array("targets", targets, (21, 3), finite=False).astype(np.float64)
    vis = check_array("visible", visible, (21,)).astype(bool) & np.isfinite(tgt).all(1)
    if vis.sum() < cfg.min_visible:
        raise ValidationError("visible", f"at least {cfg.min_visible} visible keypoints", f"{int(vis.sum())}")
    S = layer.shapedirs.shape[2]
    pose0 = np.zeros(layer.pose_dim) if init_pose is None else \
        check_array("init_pose", init_pose, (layer.pose_dim,)).astype(np.float64)
    betas0 = np.zeros(S) if init_betas is None else check_array("init_betas", init_betas, (S,)).astype(np.float64)
    if init_trans is None:
        rest = layer.numpy(np.concatenate([np.zeros(3), pose0[3:]]), betas0)
        wrist = rest["joints"][0, 0]
        R, t = _rigid_init(rest["keypoints"][0][vis], tgt[vis])
        pose0 = pose0.copy()
        pose0[:3] = Rotation.from_matrix(R).as_rotvec()
        # the layer rotates about the wrist joint: x' = R (x - w) + w + trans, so trans = t + R w - w
        trans0 = t + R @ wrist - wrist
    else:
        trans0 = check_array("init_trans", init_trans, (3,)).astype(np.float64)

    dt = layer.v_template.dtype
    as_t = lambda a: torch.tensor(a, dtype=dt)  # noqa: E731
    glob = as_t(pose0[:3]).requires_grad_(True)
    finger = as_t(pose0[3:]).requires_grad_(cfg.optimize_pose)
    betas = as_t(betas0).requires_grad_(cfg.optimize_shape)
    trans = as_t(trans0).requires_grad_(True)
    finger0 = as_t(pose0[3:])
    params = [glob, trans] + ([finger] if cfg.optimize_pose else []) + ([betas] if cfg.optimize_shape else [])
    target_t = as_t(np.where(vis[:, None], tgt, 0.0))
    mask = as_t(vis.astype(np.float64))
    n = float(vis.sum())

    def loss_fn():
        out = layer(torch.cat([glob, finger])[None], betas[None], trans[None])
        err = ((out.keypoints[0] - target_t) ** 2).sum(1)
        loss = (err * mask).sum() / n
        if cfg.optimize_pose:
            loss = loss + cfg.pose_prior_weight * ((finger - finger0) ** 2).sum()
        if cfg.optimize_shape:
            loss = loss + cfg.shape_prior_weight * (betas ** 2).sum()
        return loss

    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=cfg.max_iterations, line_search_fn="strong_wolfe",
                            tolerance_grad=1e-9, tolerance_change=1e-12)

    def closure():
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        pose = torch.cat([glob, finger]).numpy().copy()
        out = layer(torch.as_tensor(pose)[None], betas[None], trans[None])
        kp = out.keypoints[0].numpy()
        rmse = float(np.sqrt(((kp[vis] - tgt[vis]) ** 2).sum(1).mean()))
        return FitResult(pose, betas.numpy().copy(), trans.numpy().copy(), out.vertices[0].numpy(), kp, rmse,
                         int(vis.sum()))
