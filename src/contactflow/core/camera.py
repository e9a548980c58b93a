"""Pinhole camera in the OpenCV convention with the pixel-center convention of DESIGN.md.

Pixel (row i, col j) has its center at (u = j, v = i); a projection (u, v) lands in column
``floor(u + 0.5)`` and row ``floor(v + 0.5)``. Resizing from W to W' scales intrinsics as
``fx' = fx * s`` and ``cx' = (cx + 0.5) * s - 0.5`` with ``s = W' / W`` (same for y).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from contactflow.core.errors import ValidationError
from contactflow.core.transforms import invert, transform_points
from contactflow.core.validate import check_array, describe


@dataclass(frozen=True)
class Camera:
    """A calibrated pinhole camera.

    Attributes:
        K: (3, 3) intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
        width: image width in pixels.
        height: image height in pixels.
        T_world_cam: (4, 4) camera-to-world pose, OpenCV axes (x right, y down, z forward).
    """

    K: np.ndarray
    width: int
    height: int
    T_world_cam: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self):
        K = check_array("camera.K", self.K, (3, 3), dtype=np.float64)
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValidationError("camera.K", "positive focal lengths fx, fy", f"fx={K[0, 0]}, fy={K[1, 1]}")
        if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0 or K[0, 1] != 0:
            raise ValidationError("camera.K", "[[fx,0,cx],[0,fy,cy],[0,0,1]]", describe(K))
        T = check_array("camera.T_world_cam", self.T_world_cam, (4, 4), dtype=np.float64)
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise ValidationError("camera.T_world_cam", "a rigid 4x4 transform", describe(T))
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or v <= 0:
                raise ValidationError(f"camera.{name}", "a positive integer", repr(v))
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "T_world_cam", T)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_fov(cls, width: int, height: int, fov_y_deg: float, T_world_cam=None) -> Camera:
        """Camera with square pixels and the principal point at the image center.

        The center is at ``((W - 1) / 2, (H - 1) / 2)`` under the pixel-center convention.
        """
        fy = height / 2.0 / np.tan(np.deg2rad(fov_y_deg) / 2.0)
        K = np.array([[fy, 0, (width - 1) / 2.0], [0, fy, (height - 1) / 2.0], [0, 0, 1.0]])
        return cls(K, width, height, np.eye(4) if T_world_cam is None else T_world_cam)

    @classmethod
    def look_at(cls, K, width: int, height: int, eye, target, up=(0.0, 0.0, 1.0)) -> Camera:
        """Camera at ``eye`` looking at ``target`` with world ``up`` pointing up in the image."""
        eye = np.asarray(eye, float)
        z = np.asarray(target, float) - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, np.asarray(up, float))
        if np.linalg.norm(x) < 1e-9:
            raise ValidationError("up", "a vector not parallel to the viewing direction", repr(up))
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
        return cls(K, width, height, T)

    # ------------------------------------------------------------------ properties
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def T_cam_world(self) -> np.ndarray:
        """World-to-camera transform."""
        return invert(self.T_world_cam)

    # ------------------------------------------------------------------ geometry
    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) camera-frame points.

        Returns:
            uv: (N, 2) float64 continuous pixel coordinates (u = column, v = row); NaN where z <= 0.
            z: (N,) depth along the optical axis, meters.
        """
        p = check_array("points_cam", points_cam, (None, 3)).astype(np.float64)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * p[:, 0] / z + self.cx
            v = self.fy * p[:, 1] / z + self.cy
        uv = np.stack([u, v], axis=1)
        uv[z <= 0] = np.nan
        return uv, z

    def pixel_of(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integer pixel (row, col) of continuous (N, 2) ``uv`` and an inside-the-image mask."""
        uv = np.asarray(uv, np.float64)
        finite = np.isfinite(uv).all(axis=1)
        col = np.floor(np.where(finite, uv[:, 0], -1.0) + 0.5).astype(np.int64)
        row = np.floor(np.where(finite, uv[:, 1], -1.0) + 0.5).astype(np.int64)
        inside = finite & (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)
        return row, col, inside

    def unproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates with (N,) depths (meters, along z) -> (N, 3) camera points."""
        uv = check_array("uv", uv, (None, 2)).astype(np.float64)
        depth = check_array("depth", depth, (uv.shape[0],), finite=False).astype(np.float64)
        x = (uv[:, 0] - self.cx) / self.fx * depth
        y = (uv[:, 1] - self.cy) / self.fy * depth
        return np.stack([x, y, depth], axis=1)

    def depth_to_pointmap(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) metric depth -> (H, W, 3) float32 camera-frame pointmap.

        Non-finite or non-positive depth gives NaN points (no silent zeros).
        """
        depth = check_array("depth", depth, (self.height, self.width), finite=False)
        d = depth.astype(np.float32)
        valid = np.isfinite(d) & (d > 0)
        d = np.where(valid, d, np.nan)
        cols = np.arange(self.width, dtype=np.float32)
        rows = np.arange(self.height, dtype=np.float32)
        x = (cols[None, :] - self.cx) / self.fx * d
        y = (rows[:, None] - self.cy) / self.fy * d
        return np.stack([x, y, d], axis=-1)

    def world_to_cam(self, points_world: np.ndarray) -> np.ndarray:
        return transform_points(self.T_cam_world, points_world)

    def cam_to_world(self, points_cam: np.ndarray) -> np.ndarray:
        return transform_points(self.T_world_cam, points_cam)

    # ------------------------------------------------------------------ image ops
    def resized(self, width: int, height: int) -> Camera:
        """The camera after resizing the image to (width, height), pixel-center convention."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = (self.cx + 0.5) * sx - 0.5
        K[1, 2] = (self.cy + 0.5) * sy - 0.5
        return Camera(K, width, height, self.T_world_cam)

    def cropped(self, left: int, top: int, width: int, height: int) -> Camera:
        """The camera after cropping the window starting at column ``left``, row ``top``."""
        if left < 0 or top < 0 or left + width > self.width or top + height > self.height:
            raise ValidationError(
                "crop", f"a window inside {self.width}x{self.height}",
                f"left={left}, top={top}, width={width}, height={height}",
            )
        K = self.K.copy()
        K[0, 2] -= left
        K[1, 2] -= top
        return Camera(K, width, height, self.T_world_cam)

    def with_pose(self, T_world_cam: np.ndarray) -> Camera:
        return Camera(self.K, self.width, self.height, T_world_cam)

    # ------------------------------------------------------------------ (de)serialization
    def to_dict(self) -> dict:
        return {
            "K": self.K.tolist(),
            "width": self.width,
            "height": self.height,
            "T_world_cam": self.T_world_cam.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict, source=None) -> Camera:
        try:
            return cls(np.asarray(d["K"], float), int(d["width"]), int(d["height"]),
                       np.asarray(d.get("T_world_cam", np.eye(4)), float))
        except KeyError as exc:
            raise ValidationError(f"camera.{exc.args[0]}", "present", "missing", source) from exc
        except ValidationError as exc:
            raise ValidationError(exc.field, exc.expected, exc.found, source) from exc


def check_same_camera(flow_camera: Camera | None, camera: Camera | None, flow_source, field_name: str = "--flow",
                      tol: float = 1e-3) -> None:
    """Refuse a contact flow recorded with another camera than the frames' (another scene or view,
    or frames whose camera is a nominal guess): intrinsics (after scaling to the frames' size) and
    pose must agree. Nothing to compare when either camera is None."""
    if flow_camera is None or camera is None:
        return
    K1, K2 = np.asarray(flow_camera.K, float), np.asarray(camera.K, float)
    scale = np.array([[camera.width / flow_camera.width], [camera.height / flow_camera.height], [1.0]])
    pose1, pose2 = np.asarray(flow_camera.T_world_cam, float), np.asarray(camera.T_world_cam, float)
    if not (np.allclose(K1 * scale, K2, rtol=1e-2, atol=0.5) and np.allclose(pose1, pose2, atol=tol)):
        raise ValidationError(field_name, "a contact flow recorded with the frames' camera (same scene and view; "
                                          "a dataset without a camera model needs --calibration)",
                              "a flow with another camera (intrinsics or pose differ)", flow_source)
