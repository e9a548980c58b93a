"""Rasterize a ContactFlow into the sparse 7-channel control video (DESIGN.md, exactly).

Rules:

- Points are expressed in the camera frame first (a world-frame clip is moved through
  ``camera.T_world_cam``; a camera-frame clip given another camera is moved via the world frame).
- OpenCV pinhole projection ``u = fx * x / z + cx``, ``v = fy * y / z + cy`` through the clip's
  camera (or the ``camera`` argument), with intrinsics rescaled by :meth:`Camera.resized` when
  the target (height, width) differs from the camera's image size.
- Pixel-center convention: a projection (u, v) lands in column ``floor(u + 0.5)``, row
  ``floor(v + 0.5)``; outside ``[0, W) x [0, H)`` the point is dropped and counted
  (``dropped_outside``); points with ``z <= 0`` are dropped and counted (``dropped_behind``).
- When several points fall on one pixel the nearest to the camera (smallest z) wins; ties go to
  the higher w; remaining ties to the point stored first.
- Each pixel holds the winner's ``(x, y, z, dx, dy, dz, w)`` (camera frame); zeros elsewhere;
  ``valid`` marks the pixels that hold a point.
- Optional square splat of radius r: every point that lands fills the (2r + 1)^2 window around
  its pixel (clipped to the image) under the same nearest-wins rule; the drop counts refer to
  points, never to splat pixels.

Implementation: one key per (point, pixel) candidate -- (linear pixel index over all frames,
depth, -w) -- ordered once for the whole clip (a sort by pixel, then a full sort of only the
candidates that share a pixel); the first candidate of each pixel is scattered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow

NUM_CHANNELS = 7


@dataclass
class Raster:
    """A rasterized contact flow clip.

    Attributes:
        video: (T, 7, H, W) float32 ``(x, y, z, dx, dy, dz, w)`` per pixel, camera frame, meters;
            zeros where no point (numpy array, or torch tensor from :func:`rasterize_torch`).
        valid: (T, H, W) bool, True where a point landed.
        dropped_behind: number of points with z <= 0 (not drawn).
        dropped_outside: number of points projecting outside the image (not drawn).
        camera: the camera actually used (intrinsics rescaled to (H, W)).
    """

    video: object
    valid: object
    dropped_behind: int
    dropped_outside: int
    camera: Camera | None = None


def _check_size(height: int, width: int, splat_radius: int) -> tuple[int, int, int]:
    for name, v in (("height", height), ("width", width)):
        if int(v) != v or v <= 0:
            raise ValidationError(name, "a positive integer", repr(v))
    if int(splat_radius) != splat_radius or splat_radius < 0:
        raise ValidationError("splat_radius", "a non-negative integer", repr(splat_radius))
    return int(height), int(width), int(splat_radius)


def prepare(flow: ContactFlow, height: int, width: int, camera: Camera | None = None) -> tuple[np.ndarray, Camera]:
    """The clip's points in the target camera frame and the camera rescaled to (height, width).

    Returns:
        points: (N, 7) float32 camera-frame points of ``flow`` (frames as in ``flow.offsets``).
        camera: the target camera with intrinsics for a ``width`` x ``height`` image.
    """
    target = camera if camera is not None else flow.camera
    if target is None:
        raise ValidationError("camera", "a Camera (the clip has none; pass camera=...)", "None")
    if flow.coordinate_frame == "world":
        pts = flow.to_camera(target).points
    elif camera is not None and flow.camera is not None and not np.allclose(
            camera.T_world_cam, flow.camera.T_world_cam, atol=1e-9):
        pts = flow.to_camera(target).points
    else:
        pts = flow.points
    if (target.width, target.height) != (width, height):
        target = target.resized(width, height)
    return pts, target


def _splat_offsets(radius: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.arange(-radius, radius + 1)
    dr, dc = np.meshgrid(r, r, indexing="ij")
    return dr.ravel(), dc.ravel()


def _nearest_per_pixel(pixel: np.ndarray, depth: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Indices of the winning candidate of each distinct pixel: smallest depth, then largest
    weight, then smallest index (the order of the inputs).

    Sorting by pixel alone is cheap; only the few candidates that share a pixel with another
    need the full (pixel, depth, -weight) order.
    """
    order = np.argsort(pixel, kind="stable")
    sorted_pixel = pixel[order]
    starts = np.ones(order.size, bool)
    starts[1:] = sorted_pixel[1:] != sorted_pixel[:-1]
    ends = np.ones(order.size, bool)
    ends[:-1] = starts[1:]
    alone = starts & ends
    shared = order[~alone]
    if shared.size == 0:
        return order
    # lexsort: the last key is primary -> pixel, then depth ascending, then weight descending;
    # lexsort is stable, so the remaining ties keep the input order
    sub = shared[np.lexsort((shared, -weight[shared], depth[shared], pixel[shared]))]
    sub_pixel = pixel[sub]
    first = np.ones(sub.size, bool)
    first[1:] = sub_pixel[1:] != sub_pixel[:-1]
    return np.concatenate([order[alone], sub[first]])


def rasterize(
    flow: ContactFlow,
    height: int,
    width: int,
    camera: Camera | None = None,
    splat_radius: int = 0,
) -> Raster:
    """Rasterize ``flow`` into a (T, 7, height, width) float32 control video (numpy).

    Args:
        flow: the clip (camera or world frame).
        height: output image height in pixels.
        width: output image width in pixels.
        camera: camera to project through (default: ``flow.camera``); its intrinsics are rescaled
            to (height, width) with :meth:`Camera.resized` when its image size differs. A
            camera-frame clip is moved into it (via the world frame) when both cameras are known
            and their poses differ; a camera-frame clip without a camera is taken to be in it.
        splat_radius: square splat radius r in pixels (each point fills (2r + 1)^2 pixels).

    Returns:
        A :class:`Raster` with numpy ``video`` and ``valid``.
    """
    height, width, splat_radius = _check_size(height, width, splat_radius)
    pts, cam = prepare(flow, height, width, camera)
    T = flow.num_frames
    video = np.zeros((T, NUM_CHANNELS, height, width), np.float32)
    valid = np.zeros((T, height, width), bool)
    if pts.shape[0] == 0:
        return Raster(video, valid, 0, 0, cam)
    frame = flow.frame_index
    uv, z = cam.project(pts[:, :3])
    behind = z <= 0
    row, col, inside = cam.pixel_of(uv)
    keep = np.nonzero(inside)[0]
    dropped_behind = int(behind.sum())
    dropped_outside = int((~behind & ~inside).sum())
    if keep.size == 0:
        return Raster(video, valid, dropped_behind, dropped_outside, cam)
    row, col, frame = row[keep], col[keep], frame[keep]
    src = keep
    if splat_radius:
        dr, dc = _splat_offsets(splat_radius)
        row = (row[:, None] + dr[None, :]).ravel()
        col = (col[:, None] + dc[None, :]).ravel()
        frame = np.repeat(frame, dr.size)
        src = np.repeat(keep, dr.size)
        ok = (row >= 0) & (row < height) & (col >= 0) & (col < width)
        row, col, frame, src = row[ok], col[ok], frame[ok], src[ok]
    pixel = (frame.astype(np.int64) * height + row) * width + col
    win = _nearest_per_pixel(pixel, z[src], pts[src, 6])
    # flat channel-major indices: a plain 1-D scatter is ~1.5x faster than mixed fancy indexing
    plane = height * width
    base = frame[win].astype(np.int64) * (NUM_CHANNELS * plane) + pixel[win] % plane
    channel_offsets = np.arange(NUM_CHANNELS, dtype=np.int64)[:, None] * plane
    video.reshape(-1)[(base[None, :] + channel_offsets).ravel()] = pts[src[win]].T.ravel()
    valid.reshape(-1)[pixel[win]] = True
    return Raster(video, valid, dropped_behind, dropped_outside, cam)


def _nearest_per_pixel_torch(pixel, depth, weight):
    """Torch twin of :func:`_nearest_per_pixel` (same winners, same order of evaluation)."""
    order = torch.sort(pixel, stable=True).indices
    sorted_pixel = pixel[order]
    starts = torch.ones_like(sorted_pixel, dtype=torch.bool)
    starts[1:] = sorted_pixel[1:] != sorted_pixel[:-1]
    ends = torch.ones_like(starts)
    ends[:-1] = starts[1:]
    alone = starts & ends
    shared = order[~alone]
    if shared.numel() == 0:
        return order
    # successive stable sorts from the least to the most significant key == numpy's lexsort;
    # ``shared`` is index-ascending within a pixel, so full ties keep the input order
    sub = shared
    for key in (-weight, depth, pixel):
        sub = sub[torch.sort(key[sub], stable=True).indices]
    sub_pixel = pixel[sub]
    first = torch.ones_like(sub_pixel, dtype=torch.bool)
    first[1:] = sub_pixel[1:] != sub_pixel[:-1]
    return torch.cat([order[alone], sub[first]])


def rasterize_points_torch(
    points,
    frame_index,
    num_frames: int,
    K,
    height: int,
    width: int,
    splat_radius: int = 0,
) -> Raster:
    """Torch rasterizer on tensors of any device; same rules as :func:`rasterize`.

    Args:
        points: (N, 7) float tensor ``(x, y, z, dx, dy, dz, w)`` in the camera frame.
        frame_index: (N,) integer tensor, frame of each point in ``[0, num_frames)``.
        num_frames: T.
        K: (3, 3) intrinsics for a ``width`` x ``height`` image (tensor or array).
        height: output height H.
        width: output width W.
        splat_radius: square splat radius in pixels.

    Returns:
        A :class:`Raster` whose ``video`` (T, 7, H, W) float32 and ``valid`` (T, H, W) bool are
        tensors on ``points.device`` (``camera`` is None).
    """
    height, width, splat_radius = _check_size(height, width, splat_radius)
    device = points.device
    # float64 keeps the pixel assignment identical to the numpy path; MPS has no float64
    fdt = torch.float32 if device.type == "mps" else torch.float64
    if device.type == "cpu":
        # numpy's calloc-backed zeros (kernel-zeroed, huge pages) are ~3x cheaper than torch.zeros'
        # memset for the 0.5 GB of a 49-frame 832x480 clip; the tensor shares that memory
        video = torch.from_numpy(np.zeros((num_frames, NUM_CHANNELS, height, width), np.float32))
        valid = torch.from_numpy(np.zeros((num_frames, height, width), bool))
    else:
        video = torch.zeros((num_frames, NUM_CHANNELS, height, width), dtype=torch.float32, device=device)
        valid = torch.zeros((num_frames, height, width), dtype=torch.bool, device=device)
    if points.shape[0] == 0:
        return Raster(video, valid, 0, 0, None)
    K = torch.as_tensor(K, dtype=fdt, device=device)
    p = points.to(fdt)
    z = p[:, 2]
    behind = z <= 0
    safe_z = torch.where(behind, torch.ones_like(z), z)
    u = K[0, 0] * p[:, 0] / safe_z + K[0, 2]
    v = K[1, 1] * p[:, 1] / safe_z + K[1, 2]
    col = torch.floor(u + 0.5)
    row = torch.floor(v + 0.5)
    inside = ~behind & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    dropped_behind = int(behind.sum())
    dropped_outside = int((~behind & ~inside).sum())
    keep = torch.nonzero(inside).squeeze(1)
    if keep.numel() == 0:
        return Raster(video, valid, dropped_behind, dropped_outside, None)
    row, col = row[keep].long(), col[keep].long()
    frame = frame_index.to(device=device, dtype=torch.long)[keep]
    src = keep
    if splat_radius:
        dr, dc = (torch.as_tensor(a, device=device) for a in _splat_offsets(splat_radius))
        row = (row[:, None] + dr[None, :]).reshape(-1)
        col = (col[:, None] + dc[None, :]).reshape(-1)
        frame = frame.repeat_interleave(dr.numel())
        src = src.repeat_interleave(dr.numel())
        ok = (row >= 0) & (row < height) & (col >= 0) & (col < width)
        row, col, frame, src = row[ok], col[ok], frame[ok], src[ok]
    pixel = (frame * height + row) * width + col
    win = _nearest_per_pixel_torch(pixel, z[src], points[src, 6].to(fdt))
    t_w, r_w, c_w = frame[win], row[win], col[win]
    video[t_w, :, r_w, c_w] = points[src[win]].to(torch.float32)
    valid[t_w, r_w, c_w] = True
    return Raster(video, valid, dropped_behind, dropped_outside, None)


def rasterize_torch(
    flow: ContactFlow,
    height: int,
    width: int,
    camera: Camera | None = None,
    splat_radius: int = 0,
    device="cpu",
) -> Raster:
    """:func:`rasterize` computed with torch on ``device``; returns tensors on that device.

    Same arguments and rules as :func:`rasterize` (plus ``device``); the result is identical to
    the numpy path. Data loaders holding packed points as tensors call
    :func:`rasterize_points_torch` directly.
    """
    height, width, splat_radius = _check_size(height, width, splat_radius)
    pts, cam = prepare(flow, height, width, camera)
    points = torch.from_numpy(np.array(pts, np.float32)).to(device)
    frame = torch.as_tensor(flow.frame_index, device=device)
    out = rasterize_points_torch(points, frame, flow.num_frames, cam.K, height, width, splat_radius)
    out.camera = cam
    return out
