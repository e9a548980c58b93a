"""Depth for datasets that record none: stereo depth estimators and the episode depth step.

The paper turns DROID's ZED stereo pairs into pointmaps with FoundationStereo (and MapAnything
where there is no second view). Here:

- ``DepthEstimator``: the protocol, ``estimate(left, right, K, baseline_m) -> (H, W) float32``
  metric depth along z of the LEFT camera (NaN where unknown);
- ``SGBMStereo``: a classical built-in on OpenCV's semi-global block matching (extra
  ``stereo``: ``opencv-python-headless``), ``depth = fx * baseline / disparity``;
- ``FoundationStereo``: the adapter for the paper's model, weights by explicit path (never
  downloaded); it needs the FoundationStereo code (github.com/NVlabs/FoundationStereo) on the
  path;
- ``add_stereo_depth(episode, estimator)``: fills ``stream.depth`` of every camera that has a
  stereo recording (DROID raw: ``metadata["droid"]["stereo"]``, a side-by-side MP4; the
  simulator's ``--stereo-baseline``: ``metadata["stereo"]``, a right camera stream of the
  episode) and no depth yet (``replace=True``: also over the dataset's depth);
- ``require_depth(episode, camera)``: the clear error when a camera has no depth and nothing
  to estimate it from.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from contactflow.core.errors import MissingWeightsError, ValidationError, require
from contactflow.data.frames import ArrayFrames, VideoFrames

DEPTH_SOURCES = ("dataset", "sgbm", "foundationstereo")


@runtime_checkable
class DepthEstimator(Protocol):
    """Metric depth of the left image of a rectified stereo pair."""

    name: str

    def estimate(self, left: np.ndarray, right: np.ndarray, K: np.ndarray, baseline_m: float) -> np.ndarray:
        """(H, W) float32 depth along the left camera's z, meters; NaN where unknown."""
        ...


def _check_pair(left: np.ndarray, right: np.ndarray, baseline_m: float) -> None:
    if left.shape != right.shape or left.ndim != 3 or left.shape[2] != 3:
        raise ValidationError("stereo pair", "two (H, W, 3) images of one size", f"{left.shape} and {right.shape}")
    if not baseline_m > 0:
        raise ValidationError("baseline_m", "a positive stereo baseline, meters", repr(baseline_m))


@dataclass
class SGBMStereo:
    """OpenCV ``StereoSGBM`` on a rectified pair (DROID's ZED MP4s are rectified).

    Attributes:
        max_disparity: largest disparity searched, pixels (rounded up to a multiple of 16); None:
            a quarter of the image width, at most 64 (SGBM leaves the ``max_disparity`` leftmost
            columns without depth: 64 on 128-pixel-wide frames would lose half the image).
        block_size: matching block, pixels (odd).
        uniqueness: OpenCV ``uniquenessRatio`` (percent margin of the best match).
        min_depth_m: depths nearer than this are dropped (NaN).
    """

    max_disparity: int | None = None
    block_size: int = 5
    uniqueness: int = 10
    min_depth_m: float = 0.05
    name: str = "sgbm"

    def estimate(self, left: np.ndarray, right: np.ndarray, K: np.ndarray, baseline_m: float) -> np.ndarray:
        cv2 = require("cv2", "stereo", "SGBM stereo depth")
        _check_pair(left, right, baseline_m)
        max_d = self.max_disparity if self.max_disparity is not None else min(64, np.asarray(left).shape[1] // 4)
        n = int(max(16, np.ceil(max_d / 16) * 16))
        b = self.block_size
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=n, blockSize=b, P1=8 * 3 * b * b,
                                     P2=32 * 3 * b * b, disp12MaxDiff=1, uniquenessRatio=self.uniqueness,
                                     speckleWindowSize=50, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        gl = cv2.cvtColor(np.ascontiguousarray(left), cv2.COLOR_RGB2GRAY)
        gr = cv2.cvtColor(np.ascontiguousarray(right), cv2.COLOR_RGB2GRAY)
        disp = sgbm.compute(gl, gr).astype(np.float32) / 16.0
        depth = np.full(disp.shape, np.nan, np.float32)
        ok = disp > 0.5
        depth[ok] = float(K[0, 0]) * float(baseline_m) / disp[ok]
        depth[depth < self.min_depth_m] = np.nan
        return depth


@dataclass
class FoundationStereo:
    """NVlabs FoundationStereo, loaded from an explicit checkpoint path.

    Args:
        weights: the checkpoint file (``model_best_bp2.pth``) with its ``cfg.yaml`` beside it.
        iters: refinement iterations (the authors' default 32).
        device: torch device.
    """

    weights: str | Path
    iters: int = 32
    device: str = "cpu"
    name: str = "foundationstereo"

    def __post_init__(self):
        path = Path(self.weights) if self.weights else Path("<none given>")
        if not path.is_file():
            raise MissingWeightsError("FoundationStereo", path, "github.com/NVlabs/FoundationStereo (its README's "
                                      "checkpoint links)", hint="pass the .pth with --depth-weights PATH; its "
                                      "cfg.yaml must sit beside it")
        self._model = None

    def _load(self):
        torch = require("torch", "model", "FoundationStereo")
        omegaconf = require("omegaconf", "model", "FoundationStereo's cfg.yaml")
        try:
            from core.foundation_stereo import FoundationStereo as Net  # the authors' repository on sys.path
        except ImportError as exc:
            raise MissingWeightsError("FoundationStereo code", "core/foundation_stereo.py on PYTHONPATH",
                                      "github.com/NVlabs/FoundationStereo",
                                      hint="clone it and put its root on PYTHONPATH") from exc
        cfg = omegaconf.OmegaConf.load(Path(self.weights).parent / "cfg.yaml")
        net = Net(cfg)
        state = torch.load(self.weights, map_location="cpu", weights_only=False)
        net.load_state_dict(state.get("model", state))
        self._model = net.to(self.device).eval()
        return self._model

    def estimate(self, left: np.ndarray, right: np.ndarray, K: np.ndarray, baseline_m: float) -> np.ndarray:
        torch = require("torch", "model", "FoundationStereo")
        _check_pair(left, right, baseline_m)
        net = self._model or self._load()
        to = lambda a: torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1)[None].float().to(self.device)  # noqa: E731
        with torch.no_grad():
            disp = net.forward(to(left), to(right), iters=self.iters, test_mode=True)
        disp = disp.squeeze().cpu().numpy().astype(np.float32)
        depth = np.full(disp.shape, np.nan, np.float32)
        ok = disp > 0.5
        depth[ok] = float(K[0, 0]) * float(baseline_m) / disp[ok]
        return depth


def make_estimator(source: str, weights: str | None = None) -> DepthEstimator | None:
    """``"dataset"`` -> None (use the dataset's depth); ``"sgbm"``; ``"foundationstereo"`` (needs ``weights``)."""
    if source not in DEPTH_SOURCES:
        raise ValidationError("depth", f"one of {DEPTH_SOURCES}", repr(source))
    if source == "dataset":
        return None
    if source == "sgbm":
        return SGBMStereo()
    return FoundationStereo(weights)


def stereo_pairs(path: str | Path, length: int) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) (T, H, W, 3) frames of a side-by-side stereo video (DROID ``<serial>-stereo.mp4``)."""
    frames = VideoFrames(Path(path), start=0, length=length).read_all()
    w = frames.shape[2] // 2
    return frames[:, :, :w], frames[:, :, w:2 * w]


def stereo_entries(metadata: dict) -> dict:
    """``{camera: {"path" | "right_camera", "baseline_m"}}``: the stereo pairs an episode lists,
    in ``metadata["stereo"]`` (the simulator) or ``metadata[<source>]["stereo"]`` (DROID raw)."""
    stereo = {}
    for value in [metadata] + list(metadata.values()):
        if isinstance(value, dict) and isinstance(value.get("stereo"), dict):
            stereo.update(value["stereo"])
    return stereo


def _right_frames(episode, name: str, entry: dict) -> tuple[np.ndarray, np.ndarray, str]:
    """(left, right, where) frames of camera ``name``'s stereo pair."""
    if "right_camera" in entry:
        right_name = entry["right_camera"]
        if right_name not in episode.cameras:
            raise ValidationError(f"episode {episode.episode_id} metadata.stereo[{name}].right_camera",
                                  f"a camera of the episode ({sorted(episode.cameras)})", repr(right_name))
        left = np.asarray(episode.cameras[name].rgb.read_all() if hasattr(episode.cameras[name].rgb, "read_all")
                          else episode.cameras[name].rgb)
        rs = episode.cameras[right_name].rgb
        right = np.asarray(rs.read_all() if hasattr(rs, "read_all") else rs)
        return left, right, f"cameras[{right_name}]"
    left, right = stereo_pairs(entry["path"], episode.num_frames)
    return left, right, str(entry["path"])


def add_stereo_depth(episode, estimator: DepthEstimator, cameras: list[str] | None = None, replace: bool = False):
    """Fill ``depth`` of the episode's cameras that have a stereo recording and no depth (in place).

    Stereo recordings are listed by the reader in ``episode.metadata[<source>]["stereo"]``
    (``{camera: {"path", "baseline_m"}}``; DROID raw) or by the simulator in
    ``episode.metadata["stereo"]`` (``{camera: {"right_camera", "baseline_m"}}``).
    ``replace``: estimate also where the camera has depth (the estimate replaces it; the
    explicit ``extract --depth sgbm`` on a dataset that has both). ``episode.metadata["depth"]``
    records the estimator per camera. Returns the episode.
    """
    stereo = stereo_entries(episode.metadata)
    done = {}
    for name, stream in list(episode.cameras.items()):
        if (stream.depth is not None and not replace) or name not in stereo or (cameras is not None
                                                                                 and name not in cameras):
            continue
        cam = stream.require_calibration("stereo depth")
        left, right, where = _right_frames(episode, name, stereo[name])
        if left.shape[1:3] != (cam.height, cam.width) or right.shape != left.shape:
            raise ValidationError(f"cameras[{name}] stereo frames", f"{cam.width}x{cam.height} left and right",
                                  f"{left.shape[2]}x{left.shape[1]} and {right.shape[2]}x{right.shape[1]}", where)
        depth = np.stack([estimator.estimate(left[t], right[t], cam.K, float(stereo[name]["baseline_m"]))
                          for t in range(episode.num_frames)])
        episode.cameras[name] = dataclasses.replace(stream, depth=ArrayFrames(depth, f"cameras[{name}].depth"))
        done[name] = {"estimator": estimator.name, "baseline_m": float(stereo[name]["baseline_m"])}
    episode.metadata.setdefault("depth", {}).update(done)
    return episode


def require_depth(episode, camera: str) -> None:
    """Raise a ValidationError naming what to provide when ``camera`` has no depth."""
    stream = episode.cameras[camera]
    if stream.depth is not None:
        return
    has_stereo = camera in stereo_entries(episode.metadata)
    if has_stereo:
        fix = "--depth sgbm (or --depth foundationstereo --depth-weights PATH): this camera has a stereo recording"
    elif episode.metadata.get("source") in ("lerobot", "droid_lerobot"):
        fix = ("depth: LeRobot holds RGB only; extract from the source recording (DROID raw --depth sgbm, "
               "LIBERO + depth planes), train with --flow-dir")
    elif str(episode.metadata.get("source", "")).startswith("rlds"):
        fix = ("depth: RLDS holds RGB only (no depth, no stereo pair); extract from the source recording (LIBERO "
               "hdf5 + calibration depth planes, DROID raw --depth sgbm) and train on this dataset with --flow-dir")
    else:
        fix = ("a dataset with depth, or stereo recordings for --depth sgbm / foundationstereo "
               "(this camera has neither)")
    where = next((v[k] for v in episode.metadata.values() if isinstance(v, dict)
                  for k in ("file", "folder", "dataset") if isinstance(v.get(k), str)), None)
    raise ValidationError(f"episode {episode.episode_id} cameras[{camera}].depth", fix, "no depth", where)
