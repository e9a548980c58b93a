"""A picture of a simulated frame with its ground-truth contact drawn on it (docs/sim.md).

``contactflow preview contact OUT.png [--embodiment panda] [--object duck] [--seed 0]``
"""

from __future__ import annotations

import numpy as np

from contactflow.data.episode import Episode

FINGER_COLORS = np.array([[255, 40, 40], [40, 220, 255], [255, 220, 0], [120, 255, 80]], np.uint8)


def contact_picture(episode: Episode, t: int, camera: str = "exterior", zoom: int = 3) -> np.ndarray:
    """(H, 2W, 3) uint8: the RGB frame t, and a ``zoom``-times enlarged window of the same frame
    around the contact, with the contact patch drawn (one color per finger, nearest point on top)
    and pybullet's contact points (white)."""
    cam = episode.cameras[camera]
    C = cam.camera if cam.poses is None else cam.camera.with_pose(cam.poses[t])
    rgb = cam.rgb[t].copy()
    H, W = rgb.shape[:2]
    drawn = np.repeat(np.repeat((rgb * 0.7).astype(np.uint8), zoom, 0), zoom, 1)
    patch = episode.ground_truth["contact_patch"]
    pts = patch.frame_points(t)
    agents = patch.agent_ids[patch.frame_slice(t)]
    if len(pts):
        p_cam = C.world_to_cam(pts[:, :3].astype(np.float64))
        uv, z = C.project(p_cam)
        row, col, inside = C.pixel_of(uv)
        order = np.argsort(-z[inside])  # far first, near drawn last
        colors = FINGER_COLORS[agents[inside][order] % len(FINGER_COLORS)]
        # draw at the enlarged resolution: each point as one zoomed pixel at its sub-pixel spot
        zr = np.clip(np.floor(uv[inside][order, 1] * zoom + zoom / 2).astype(int), 0, H * zoom - 1)
        zc = np.clip(np.floor(uv[inside][order, 0] * zoom + zoom / 2).astype(int), 0, W * zoom - 1)
        for dr in (0, 1):
            for dc in (0, 1):
                drawn[np.minimum(zr + dr, H * zoom - 1), np.minimum(zc + dc, W * zoom - 1)] = colors
        center = np.array([np.median(zr), np.median(zc)])
    else:
        center = np.array([H * zoom / 2, W * zoom / 2])
    cps = episode.ground_truth["contact_points"].frame_points(t)
    if len(cps):
        uv, _ = C.project(C.world_to_cam(cps[:, :3].astype(np.float64)))
        row, col, inside = C.pixel_of(uv)
        for u, v in uv[inside]:
            r, c = int(v * zoom + zoom / 2), int(u * zoom + zoom / 2)
            drawn[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2] = 255
    top = int(np.clip(center[0] - H / 2, 0, H * zoom - H))
    left = int(np.clip(center[1] - W / 2, 0, W * zoom - W))
    return np.concatenate([rgb, drawn[top:top + H, left:left + W]], axis=1)


def contact_frame(episode: Episode) -> int:
    """The frame a contact picture shows: the last lifting frame with contact, else the frame with
    the most contact points."""
    counts = episode.ground_truth["contact_patch"].counts
    lifting = [t for t, ph in enumerate(episode.metadata["phase"]) if ph == "lift" and counts[t]]
    return lifting[-1] if lifting else int(np.argmax(counts))
