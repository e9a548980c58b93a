"""Hand-pose and hand-contact models: protocols, built-in implementations, real-model adapters.

- :class:`HandPoseEstimator`: per frame, the hands in an image as 21 2D keypoints (OpenPose
  order) with per-keypoint confidence, optionally MANO parameters. Slot for HaMeR
  (:class:`HaMeRHandPose`, loads from a local checkpoint directory); built-in
  :class:`OracleHandPose` projects a dataset's own MANO hands into the camera (what TACO/OakInk2
  provide) and marks keypoints hidden behind the depth map as low-confidence.
- :class:`HandContactEstimator`: per-vertex contact probability of the MANO mesh. Slot for HACO
  (:class:`HACOHandContact`, right-hand model: left hands are fed mirrored); built-in
  :class:`GeometricHandContact`: a vertex is in contact when an object point lies within a
  distance of it (a classical proximity test, not a learned model).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from scipy.ndimage import map_coordinates
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from contactflow.core.camera import Camera
from contactflow.core.errors import MissingWeightsError, ValidationError, require
from contactflow.core.validate import check_array

HAMER_SOURCE = "https://github.com/geopavlakos/hamer (fetch_demo_data.sh: _DATA/hamer_ckpts)"
HACO_SOURCE = "https://github.com/dqj5182/HACO_RELEASE (CC BY-NC; export the network to TorchScript)"


@dataclass
class HandPoseEstimate:
    """One hand seen in one image.

    Attributes:
        side: ``"right"`` or ``"left"``.
        keypoints_2d: (21, 2) pixel coordinates (u = column, v = row), OpenPose order.
        confidence: (21,) per-keypoint confidence in [0, 1] (low = occluded).
        hand_confidence: overall confidence of the detection in [0, 1].
        mano_pose: (48,) axis-angle MANO pose with the global orientation in the camera frame
            (flat hand mean), or None.
        betas: (10,) MANO shape, or None.
        trans_cam: (3,) the model's own camera-frame translation estimate (not trusted; the
            pipeline re-fits to the pointmap), or None.
    """

    side: str
    keypoints_2d: np.ndarray
    confidence: np.ndarray
    hand_confidence: float = 1.0
    mano_pose: np.ndarray | None = None
    betas: np.ndarray | None = None
    trans_cam: np.ndarray | None = None

    def __post_init__(self):
        if self.side not in ("right", "left"):
            raise ValidationError("HandPoseEstimate.side", "'right' or 'left'", repr(self.side))
        self.keypoints_2d = check_array("keypoints_2d", self.keypoints_2d, (21, 2), finite=False).astype(np.float64)
        self.confidence = np.clip(check_array("confidence", self.confidence, (21,), finite=False), 0, 1)


@runtime_checkable
class HandPoseEstimator(Protocol):
    """Detects hands and their 2D keypoints in one frame."""

    def estimate(self, rgb: np.ndarray, camera: Camera, t: int) -> list[HandPoseEstimate]:
        """Hands in ``rgb`` ((H, W, 3) uint8) seen by ``camera``; ``t`` is the frame index."""
        ...


@runtime_checkable
class HandContactEstimator(Protocol):
    """Per-vertex contact probability of a posed MANO mesh."""

    def per_vertex_contact(self, rgb: np.ndarray, camera: Camera, vertices_cam: np.ndarray, side: str,
                           object_points_cam: np.ndarray | None = None) -> np.ndarray:
        """(V,) contact probability in [0, 1] of the (V, 3) camera-frame hand vertices."""
        ...


# ---------------------------------------------------------------------------- built-ins
class OracleHandPose:
    """Dataset hands projected into the camera ("oracle": the dataset's MANO fits, not a detector).

    Args:
        keypoints_world: side -> (T, 21, 3) world keypoints (OpenPose order), NaN where unknown.
        depth: optional (T, H, W) depth source (indexable by frame) used for occlusion: a keypoint
            more than ``occlusion_tolerance`` behind the depth map gets ``occluded_confidence``.
        hand_confidence: side -> (T,) per-frame confidence (default 1).
        occlusion_tolerance: meters; keypoints sit inside the finger, ~1 cm behind its skin.
        occluded_confidence: confidence given to occluded keypoints.
    """

    def __init__(self, keypoints_world: dict[str, np.ndarray], depth=None,
                 hand_confidence: dict[str, np.ndarray] | None = None, occlusion_tolerance: float = 0.02,
                 occluded_confidence: float = 0.1):
        self.keypoints_world = {s: check_array(f"keypoints_world[{s}]", k, (None, 21, 3), finite=False)
                                for s, k in keypoints_world.items()}
        self.depth = depth
        self.hand_confidence = hand_confidence or {}
        self.occlusion_tolerance = float(occlusion_tolerance)
        self.occluded_confidence = float(occluded_confidence)

    def estimate(self, rgb: np.ndarray, camera: Camera, t: int) -> list[HandPoseEstimate]:
        out = []
        for side, kps in self.keypoints_world.items():
            kw = kps[t]
            if not np.isfinite(kw).all():
                continue
            kc = camera.world_to_cam(kw)
            uv, z = camera.project(kc)
            row, col, inside = camera.pixel_of(uv)
            conf = np.where(inside, 1.0, 0.0)
            if self.depth is not None:
                d = np.asarray(self.depth[t], np.float64)
                seen = np.full(21, np.nan)
                seen[inside] = d[row[inside], col[inside]]
                hidden = np.isfinite(seen) & (seen > 0) & (z > seen + self.occlusion_tolerance)
                conf = np.where(hidden, self.occluded_confidence, conf)
            hc = self.hand_confidence.get(side)
            out.append(HandPoseEstimate(side, np.nan_to_num(uv, nan=-1.0), conf,
                                        1.0 if hc is None else float(hc[t])))
        return out


class GeometricHandContact:
    """Built-in contact model: probability 1 for hand vertices within ``distance`` of the object.

    Not a learned model. With ``falloff > 0`` the probability decays linearly from 1 at
    ``distance`` to 0 at ``distance + falloff``.
    """

    def __init__(self, distance: float = 0.01, falloff: float = 0.0):
        if not distance > 0 or falloff < 0:
            raise ValidationError("GeometricHandContact", "distance > 0 and falloff >= 0", f"{distance}, {falloff}")
        self.distance = float(distance)
        self.falloff = float(falloff)

    def per_vertex_contact(self, rgb, camera, vertices_cam, side, object_points_cam=None) -> np.ndarray:
        v = check_array("vertices_cam", vertices_cam, (None, 3))
        if object_points_cam is None or len(object_points_cam) == 0:
            return np.zeros(len(v))
        d, _ = cKDTree(np.asarray(object_points_cam, np.float64)).query(v, k=1)
        if self.falloff == 0:
            return (d <= self.distance).astype(np.float64)
        return np.clip(1.0 - (d - self.distance) / self.falloff, 0.0, 1.0)


# ---------------------------------------------------------------------------- real models
def _hand_box(uv: np.ndarray, camera: Camera, pad: float = 1.2) -> tuple[float, float, float]:
    """Square box (center u, center v, size) around projected points, ``pad`` times their extent."""
    ok = np.isfinite(uv).all(1)
    if not ok.any():
        raise ValidationError("vertices_cam", "a hand in front of the camera", "no projectable vertex")
    lo, hi = uv[ok].min(0), uv[ok].max(0)
    c = (lo + hi) / 2
    return float(c[0]), float(c[1]), float(max(hi - lo) * pad + 1)


def _crop(rgb: np.ndarray, cu: float, cv: float, size: float, out: int, flip: bool) -> np.ndarray:
    """(out, out, 3) float32 crop (bilinear), mirrored horizontally when ``flip``."""
    g = (np.arange(out) + 0.5) / out - 0.5
    uu = cu + g[None, :] * size
    vv = cv + g[:, None] * size
    if flip:
        uu = uu[:, ::-1]
    uu, vv = np.broadcast_to(uu, (out, out)), np.broadcast_to(vv, (out, out))
    img = rgb.astype(np.float32) / 255.0
    return np.stack([map_coordinates(img[..., c], [vv, uu], order=1, mode="constant") for c in range(3)], -1)


class HACOHandContact:
    """HACO (Jung et al. 2025) per-vertex hand contact, from a local TorchScript export.

    Expects ``<checkpoint_dir>/haco.ts``: a TorchScript module mapping a (B, 3, 256, 256) RGB crop
    (ImageNet-normalized, hand centered) to (B, 778) contact logits; export it from the official
    release (the network's forward with its crop preprocessing). HACO is trained on right hands
    only, so a left hand's crop is mirrored horizontally before inference; since MANO's left and
    right meshes share their vertex order, the per-vertex output applies to the left mesh as is.
    Outputs ``sigmoid(logits)`` (the release thresholds at 0.5).

    Raises:
        MissingWeightsError: the export is not in ``checkpoint_dir``.
    """

    MEAN = np.array([0.485, 0.456, 0.406], np.float32)
    STD = np.array([0.229, 0.224, 0.225], np.float32)

    def __init__(self, checkpoint_dir: str | Path, device: str = "cpu", crop_size: int = 256):
        self.path = Path(checkpoint_dir) / "haco.ts"
        if not self.path.is_file():
            raise MissingWeightsError("HACO", self.path, HACO_SOURCE)
        self.torch = torch
        self.device = device
        self.crop_size = int(crop_size)
        self.net = torch.jit.load(str(self.path), map_location=device).eval()

    def per_vertex_contact(self, rgb, camera, vertices_cam, side, object_points_cam=None) -> np.ndarray:
        v = check_array("vertices_cam", vertices_cam, (None, 3))
        uv, _ = camera.project(v)
        cu, cv, size = _hand_box(uv, camera)
        crop = (_crop(np.asarray(rgb), cu, cv, size, self.crop_size, flip=side == "left") - self.MEAN) / self.STD
        x = self.torch.from_numpy(np.ascontiguousarray(crop.transpose(2, 0, 1)))[None].to(self.device)
        with self.torch.no_grad():
            logits = self.net(x)
        p = self.torch.sigmoid(logits).reshape(-1).cpu().numpy().astype(np.float64)
        if p.shape[0] != len(v):
            raise ValidationError("HACO output", f"{len(v)} per-vertex logits", f"{p.shape[0]}", str(self.path))
        return p


class HaMeRHandPose:
    """HaMeR (Pavlakos et al. 2024) hand-pose estimation from a local checkpoint directory.

    Expects ``<checkpoint_dir>/checkpoints/hamer.ckpt`` and ``<checkpoint_dir>/model_config.yaml``
    (HaMeR's ``_DATA/hamer_ckpts``) and the ``hamer`` package (plus its MANO files, see
    :mod:`contactflow.extract.human.mano`). HaMeR needs hand boxes: pass a ``detector`` callable
    ``rgb -> list[(side, box_xyxy (4,), keypoint_confidence (21,) or None)]`` (HaMeR's demo uses
    ViTPose keypoints, keeping those with confidence > 0.5; HaMeR itself gives none, so without
    a keypoint confidence every keypoint gets 1). HaMeR regresses right hands; left crops are
    mirrored and the 2D keypoints mirrored back, as in HaMeR's demo. Only the 2D keypoints and
    the MANO pose/shape are used downstream (its 3D translation is not trusted, paper Sec 3.3.1).

    Raises:
        MissingWeightsError: the checkpoint is not there.
        MissingDependencyError: the ``hamer`` package is not installed.
    """

    def __init__(self, checkpoint_dir: str | Path, detector=None, device: str = "cpu"):
        root = Path(checkpoint_dir)
        self.ckpt = root / "checkpoints" / "hamer.ckpt"
        if not self.ckpt.is_file() or not (root / "model_config.yaml").is_file():
            raise MissingWeightsError("HaMeR", self.ckpt, HAMER_SOURCE,
                                      hint="the folder must also hold model_config.yaml")
        hamer_models = require("hamer.models", "hamer", "HaMeR hand-pose estimation")
        self.dataset_mod = require("hamer.datasets.vitdet_dataset", "hamer", "HaMeR hand-pose estimation")
        self.torch = torch
        self.device = device
        self.model, self.model_cfg = hamer_models.load_hamer(str(self.ckpt))
        self.model = self.model.to(device).eval()
        self.detector = detector

    def estimate(self, rgb: np.ndarray, camera: Camera, t: int) -> list[HandPoseEstimate]:
        if self.detector is None:
            raise ValidationError("HaMeRHandPose.detector", "a hand-box detector callable", "None")
        dets = list(self.detector(rgb))
        if not dets:
            return []
        boxes = np.stack([np.asarray(b, np.float64) for _, b, _ in dets])
        right = np.array([s == "right" for s, _, _ in dets], np.float64)
        ds = self.dataset_mod.ViTDetDataset(self.model_cfg, np.ascontiguousarray(rgb[..., ::-1]), boxes, right)
        out_list = []
        for i in range(len(ds)):
            item = ds[i]
            batch = {k: (self.torch.as_tensor(v)[None].to(self.device) if not isinstance(v, str) else v)
                     for k, v in item.items()}
            with self.torch.no_grad():
                out = self.model(batch)
            kp = out["pred_keypoints_2d"][0].cpu().numpy()  # normalized crop coords in [-0.5, 0.5]
            side, box, kconf = dets[i]
            is_right = side == "right"
            kp[:, 0] = kp[:, 0] * (1 if is_right else -1)
            size = float(item["box_size"]) if np.isscalar(item["box_size"]) else float(np.ravel(item["box_size"])[0])
            center = np.asarray(item["box_center"], np.float64).reshape(2)
            uv = kp * size + center
            mp = out["pred_mano_params"]
            go = mp["global_orient"][0].reshape(-1, 3, 3).cpu().numpy()
            hp = mp["hand_pose"][0].reshape(-1, 3, 3).cpu().numpy()
            aa = Rotation.from_matrix(np.concatenate([go, hp])).as_rotvec()
            if not is_right:  # mirror the right-hand estimate back to a left hand
                aa = aa * np.array([1.0, -1.0, -1.0])
            conf = np.ones(21) if kconf is None else np.asarray(kconf, np.float64)
            out_list.append(HandPoseEstimate(side, uv, conf, 1.0, aa.reshape(48),
                                             mp["betas"][0].cpu().numpy().astype(np.float64)))
        return out_list
