"""Pictures of contact flow: overlays on RGB frames, side-by-side tiles, rerun export.

Both overlay modes draw what the rasterizer (:mod:`contactflow.core.raster`) puts in the control
video, so the picture shows exactly the pixels the model is conditioned on.

- ``mode="flow"``: each contact pixel is colored by its projected 2D displacement
  ``(du, dv)`` (pixels per frame step, from projecting ``p`` and ``p + d`` through the camera):
  hue = direction, ``hue = atan2(dv, du) / (2 pi)`` mod 1 (red = moving right in the image,
  chartreuse = down, cyan = left, violet = up); brightness
  ``V = MIN_BRIGHTNESS + (1 - MIN_BRIGHTNESS) * min(1, |(du, dv)| / flow_scale_px)`` so a still
  contact is dim but visible and a contact moving ``flow_scale_px`` pixels per step or faster is
  at full brightness; saturation 1; opacity = ``w``.
- ``mode="trail"``: frame t shows the contact of frame t in red, and those of frames
  t + 1 .. t + trail_length in orange, yellow, green, cyan, blue, violet (the colors cycle for
  longer trails); nearer frames are drawn over farther ones; opacity = ``w``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from contactflow.core.atomic import atomic_path
from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError, require
from contactflow.core.flow import ContactFlow
from contactflow.core.raster import rasterize
from contactflow.core.video import check_frames

MODES = ("flow", "trail")
TRAIL_COLORS = np.array([
    (255, 0, 0),      # current frame: red
    (255, 140, 0),    # +1 orange
    (255, 230, 0),    # +2 yellow
    (0, 200, 0),      # +3 green
    (0, 230, 230),    # +4 cyan
    (0, 60, 255),     # +5 blue
    (150, 0, 220),    # +6 violet
], np.uint8)
MIN_BRIGHTNESS = 0.35
DEFAULT_FLOW_SCALE_PX = 8.0
CHUNK_FRAMES = 16  # frames rasterized at once: bounds memory for long episodes


def frame_window(flow: ContactFlow, start: int, stop: int) -> ContactFlow:
    """Frames ``start .. stop - 1`` of ``flow`` with their displacements untouched (unlike ``crop``)."""
    a, b = int(flow.offsets[start]), int(flow.offsets[stop])
    return ContactFlow(flow.points[a:b], flow.offsets[start:stop + 1] - a, flow.fps, flow.camera,
                       flow.track_ids[a:b], flow.agent_ids[a:b], flow.agents, flow.coordinate_frame,
                       flow.metadata)


def hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectorized HSV (each (N,) in [0, 1]) -> (N, 3) float RGB in [0, 1]."""
    h6 = (np.asarray(h, float) % 1.0) * 6.0
    i = np.floor(h6).astype(int) % 6
    f = h6 - np.floor(h6)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    table = np.stack([
        np.stack([v, t, p], -1), np.stack([q, v, p], -1), np.stack([p, v, t], -1),
        np.stack([p, q, v], -1), np.stack([t, p, v], -1), np.stack([v, p, q], -1),
    ], 0)
    return table[i, np.arange(i.size)]


def flow_colors(values: np.ndarray, camera: Camera, flow_scale_px: float = DEFAULT_FLOW_SCALE_PX) -> np.ndarray:
    """(N, 3) float RGB in [0, 1] of camera-frame points ``values`` (N, >= 6) for the flow mode."""
    p0 = values[:, 0:3].astype(np.float64)
    p1 = p0 + values[:, 3:6]
    uv0, _ = camera.project(p0)
    uv1, _ = camera.project(p1)
    duv = np.nan_to_num(uv1 - uv0)  # the moved point behind the camera: no defined 2D motion
    hue = np.arctan2(duv[:, 1], duv[:, 0]) / (2 * np.pi)
    magnitude = np.linalg.norm(duv, axis=1)
    value = MIN_BRIGHTNESS + (1 - MIN_BRIGHTNESS) * np.minimum(1.0, magnitude / flow_scale_px)
    return hsv_to_rgb(hue, np.ones_like(hue), value)


def _blend(pixels: np.ndarray, index: np.ndarray, color: np.ndarray, alpha: np.ndarray) -> None:
    """In place on (H * W, 3) ``pixels``: ``p[index] = (1 - alpha) p[index] + alpha color`` (0..255)."""
    base = pixels[index].astype(np.float32)
    a = alpha.astype(np.float32)[:, None]
    pixels[index] = np.clip(np.rint((1 - a) * base + a * color), 0, 255).astype(np.uint8)


def overlay(
    rgb: np.ndarray,
    flow: ContactFlow,
    mode: str = "flow",
    camera: Camera | None = None,
    splat_radius: int = 1,
    trail_length: int = 6,
    flow_scale_px: float = DEFAULT_FLOW_SCALE_PX,
) -> np.ndarray:
    """Draw ``flow`` over RGB frames.

    Args:
        rgb: (T, H, W, 3) uint8 frames, T = ``flow.num_frames``.
        flow: the clip.
        mode: ``"flow"`` (hue = direction, brightness = magnitude, opacity = w) or ``"trail"``
            (current contact red, the next frames orange .. violet); see the module docstring.
        camera: camera to project through (default: the clip's), rescaled to (H, W) as needed.
        splat_radius: square splat radius in pixels, so single points are visible.
        trail_length: number of future frames drawn in ``"trail"`` mode.
        flow_scale_px: 2D displacement (pixels per frame step) shown at full brightness.

    Returns:
        (T, H, W, 3) uint8 frames with the contact drawn.
    """
    rgb = check_frames(rgb, "rgb")
    if mode not in MODES:
        raise ValidationError("mode", f"one of {MODES}", repr(mode))
    if rgb.shape[0] != flow.num_frames:
        raise ValidationError("rgb", f"{flow.num_frames} frames (one per contact flow frame)",
                              f"{rgb.shape[0]} frames")
    if int(trail_length) != trail_length or trail_length < 0:
        raise ValidationError("trail_length", "a non-negative integer", repr(trail_length))
    if not flow_scale_px > 0:
        raise ValidationError("flow_scale_px", "a positive number of pixels", repr(flow_scale_px))
    T, H, W, _ = rgb.shape
    out = rgb.copy()
    reach = int(trail_length) if mode == "trail" else 0
    for start in range(0, T, CHUNK_FRAMES):
        stop = min(T, start + CHUNK_FRAMES)
        window = frame_window(flow, start, min(T, stop + reach))
        raster = rasterize(window, H, W, camera, splat_radius)
        # per frame of the window: flat indices of the contact pixels and their 7 channels
        index = [np.flatnonzero(v) for v in raster.valid]
        values = [raster.video[k].reshape(7, -1)[:, idx].T for k, idx in enumerate(index)]
        raster.video = None  # free the dense video early; only the contact pixels are needed
        for t in range(start, stop):
            pixels = out[t].reshape(-1, 3)
            if mode == "flow":
                k = t - start
                if index[k].size:
                    colors = flow_colors(values[k], raster.camera, flow_scale_px) * 255.0
                    _blend(pixels, index[k], colors, values[k][:, 6])
            else:
                for k in range(min(reach, T - 1 - t), -1, -1):  # farthest first, current on top
                    f = t + k - start
                    if index[f].size:
                        color = TRAIL_COLORS[k % len(TRAIL_COLORS)].astype(np.float32)
                        _blend(pixels, index[f], color[None, :], values[f][:, 6])
    return out


def side_by_side(*videos: np.ndarray, labels: list[str] | None = None, gap: int = 4) -> np.ndarray:
    """Tile videos horizontally (top-aligned, black padding) with optional text labels.

    Args:
        videos: each (T, H_i, W_i, 3) uint8, the same T.
        labels: one label per video (drawn top-left on a dark box), or None.
        gap: black columns between tiles.

    Returns:
        (T, max H_i, sum W_i + gap * (n - 1), 3) uint8.
    """
    if not videos:
        raise ValidationError("videos", "at least one video", "none")
    vids = [check_frames(v, f"videos[{i}]") for i, v in enumerate(videos)]
    T = vids[0].shape[0]
    for i, v in enumerate(vids):
        if v.shape[0] != T:
            raise ValidationError(f"videos[{i}]", f"{T} frames like videos[0]", f"{v.shape[0]} frames")
    if labels is not None and len(labels) != len(vids):
        raise ValidationError("labels", f"{len(vids)} labels", f"{len(labels)}")
    H = max(v.shape[1] for v in vids)
    W = sum(v.shape[2] for v in vids) + gap * (len(vids) - 1)
    out = np.zeros((T, H, W, 3), np.uint8)
    x = 0
    lefts = []
    for v in vids:
        out[:, : v.shape[1], x: x + v.shape[2]] = v
        lefts.append(x)
        x += v.shape[2] + gap
    if labels:
        font = ImageFont.load_default()
        # draw each label once on a strip and paste it into every frame
        for left, label, v in zip(lefts, labels, vids):
            probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
            x0, y0, x1, y1 = probe.textbbox((0, 0), str(label), font=font)
            w, h = min(x1 - x0 + 6, v.shape[2]), min(y1 - y0 + 6, v.shape[1])
            strip = Image.new("RGB", (w, h), (0, 0, 0))
            ImageDraw.Draw(strip).text((3 - x0, 3 - y0), str(label), fill=(255, 255, 255), font=font)
            out[:, :h, left: left + w] = np.asarray(strip)[None]
    return out


def export_rerun(path: str | Path, flow: ContactFlow, rgb: np.ndarray | None = None,
                 application_id: str = "contactflow") -> Path:
    """Write a rerun ``.rrd`` recording of the 3D contact points over time (timeline ``frame``).

    Logged entities: ``world/contact/<agent>`` points and ``world/contact/<agent>/flow``
    displacement arrows (world frame when the clip has a camera, else its own frame),
    ``world/camera`` (pose and pinhole) and ``world/camera/image`` (when ``rgb`` is given; a clip
    without camera logs the frames as ``image``).

    Args:
        path: output ``.rrd`` file (written atomically).
        flow: the clip.
        rgb: optional (T, H, W, 3) uint8 frames shown in the camera view.
    """
    rr = require("rerun", "viz", "exporting contact flow to rerun")
    if rgb is not None:
        rgb = check_frames(rgb, "rgb")
        if rgb.shape[0] != flow.num_frames:
            raise ValidationError("rgb", f"{flow.num_frames} frames", f"{rgb.shape[0]} frames")
    world = flow.to_world() if flow.camera is not None else flow
    palette = TRAIL_COLORS[[0, 5, 3, 1, 6, 4, 2]]
    path = Path(path)
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(application_id)
        rec.save(str(tmp))
        if flow.camera is not None:
            cam = flow.camera
            rec.log("world/camera", rr.Transform3D(translation=cam.T_world_cam[:3, 3],
                                                   mat3x3=cam.T_world_cam[:3, :3]), static=True)
            rec.log("world/camera", rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height]),
                    static=True)
        for t in range(flow.num_frames):
            rec.set_time("frame", sequence=t)
            pts = world.frame_points(t)
            aid = world.agent_ids[world.frame_slice(t)]
            for a, agent in enumerate(world.agents):
                sel = pts[aid == a]
                name = "world/contact/" + agent.replace(" ", "_")
                color = palette[a % len(palette)]
                alpha = np.clip(sel[:, 6] * 255, 0, 255).astype(np.uint8)[:, None]
                colors = np.concatenate([np.tile(color, (len(sel), 1)), alpha], axis=1)
                rec.log(name, rr.Points3D(sel[:, :3], colors=colors, radii=0.002))
                rec.log(name + "/flow", rr.Arrows3D(origins=sel[:, :3], vectors=sel[:, 3:6], colors=colors))
            if rgb is not None:
                rec.log("world/camera/image" if flow.camera is not None else "image", rr.Image(rgb[t]))
        rec.flush()
        rec.disconnect()
    return path
