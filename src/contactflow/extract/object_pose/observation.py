"""The observation a pose is recovered against: one calibrated RGB-D frame and the object mask,
with the object's partial point cloud (depth unprojected inside the mask, camera frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_erosion

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.validate import check_array


@dataclass(frozen=True)
class ObjectObservation:
    """One view of the object.

    Attributes:
        camera: the calibrated camera (only intrinsics and size are used; poses are camera frame).
        rgb: (H, W, 3) uint8 image.
        depth: (H, W) float32 metric depth along z, meters; NaN or <= 0 where unknown.
        mask: (H, W) bool object mask.
        points: (M, 3) float64 camera-frame points of the mask pixels with valid depth.
        colors: (M, 3) float32 RGB in [0, 1] of those pixels.
        pixels: (M, 2) int64 (row, col) of those pixels.
    """

    camera: Camera
    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    points: np.ndarray
    colors: np.ndarray
    pixels: np.ndarray

    @classmethod
    def from_frame(cls, rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, camera: Camera,
                   min_points: int = 10, erode: int = 0) -> ObjectObservation:
        """Build the observation, unprojecting depth inside the mask.

        Args:
            rgb: (H, W, 3) uint8.
            depth: (H, W) meters (NaN / <= 0 unknown).
            mask: (H, W) bool object mask.
            camera: intrinsics matching the image size.
            min_points: fewer valid object points than this raises ValidationError.
            erode: erode the mask by this many pixels before unprojecting (drops depth-edge
                pixels that mix object and background on real sensors); the gates still use
                the full mask.
        """
        H, W = camera.height, camera.width
        rgb = check_array("observation.rgb", rgb, (H, W, 3))
        if rgb.dtype != np.uint8:
            raise ValidationError("observation.rgb", "uint8", str(rgb.dtype))
        depth = check_array("observation.depth", depth, (H, W), finite=False, dtype=np.float32)
        mask = check_array("observation.mask", mask, (H, W)).astype(bool)
        use = mask
        if erode > 0:
            use = binary_erosion(mask, iterations=int(erode))
        valid = use & np.isfinite(depth) & (depth > 0)
        if valid.sum() < min_points:
            raise ValidationError("observation.mask", f"at least {min_points} object pixels with valid depth",
                                  f"{int(valid.sum())}")
        rows, cols = np.nonzero(valid)
        pts = camera.depth_to_pointmap(depth)[rows, cols].astype(np.float64)
        colors = rgb[rows, cols].astype(np.float32) / 255.0
        return cls(camera, rgb, depth, mask, pts, colors, np.stack([rows, cols], 1).astype(np.int64))

    @classmethod
    def from_camera_stream(cls, stream, t: int, segmentation_id: int, **kwargs) -> ObjectObservation:
        """Frame ``t`` of a ``data.episode.CameraStream`` with the mask ``segmentation == segmentation_id``."""
        if stream.depth is None or stream.segmentation is None:
            raise ValidationError(f"cameras[{stream.name}]", "depth and segmentation", "missing")
        seg = np.asarray(stream.segmentation[t])
        return cls.from_frame(np.asarray(stream.rgb[t]), np.asarray(stream.depth[t]), seg == segmentation_id,
                              stream.camera, **kwargs)

    @property
    def median_color(self) -> np.ndarray:
        """(3,) median RGB in [0, 1] of the object pixels."""
        return np.median(self.colors, axis=0)

    def crop_box(self, margin: int) -> tuple[int, int, int, int]:
        """(left, top, width, height) of the mask's bounding box grown by ``margin`` pixels."""
        rows, cols = np.nonzero(self.mask)
        H, W = self.mask.shape
        top, left = max(0, rows.min() - margin), max(0, cols.min() - margin)
        bottom, right = min(H, rows.max() + margin + 1), min(W, cols.max() + margin + 1)
        return int(left), int(top), int(right - left), int(bottom - top)
