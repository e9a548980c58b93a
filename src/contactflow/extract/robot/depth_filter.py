"""Cleaning an object mask's points before the pipeline uses them (robustness to sensor noise).

A segmenter's mask bleeds past the object's silhouette (boundary flips, a dilated mask, mixed
pixels), and those pixels see what is behind or under the object: the support it stands on next
to its base, or a background far behind its top edge. Stereo depth adds independent noise to
every pixel (disparity noise: about 2-3 mm at 0.8 m for a 9.5 cm baseline at 320x240). Both
bloat the object's box and scatter its points, and the box is what the back finger's contact
lands on.

:func:`clean_object_points` works on the mask's pixels only (the rest of the frame is left as
it is) and reads nothing but the frame's depth, the mask, the robot mask and the calibration:

1. **Support rejection**: a mask pixel whose world height is within ``support_clearance`` of the
   lowest non-object, non-robot surface within ``support_radius_px`` pixels lies on that
   surface (the table beside the object's base, or below a carried object), not on the object.
2. **Depth-edge rejection**: a mask pixel deeper by more than ``edge_jump`` than the nearest
   non-robot pixel within ``edge_radius_px`` pixels lies on the far side of a depth
   discontinuity (a flip or a mixed pixel behind the object's edge). Robot pixels (dilated by
   one pixel) do not count as the near side: the object next to a finger in front of it stays.
3. **Smoothing**: each kept pixel's depth is replaced by the value of a plane fitted to the kept
   pixels of its ``smooth_radius_px`` window, fitted twice (the second time only to the pixels
   within 2.5 sigma of the first fit, sigma the depth's own noise from median second
   differences, capped at ``smooth_tolerance``); a pixel farther than that from the fit keeps
   its depth. On clean planar faces it changes nothing.

:func:`refit_object_box` fits the object's upright box to the cleaned points, keeping the
detector's floor (the box bottom).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation, minimum_filter, uniform_filter

from contactflow.backends.protocols import Box3D, FrameObservation
from contactflow.core.errors import ValidationError
from contactflow.geometry.meshes import fit_box


@dataclass(frozen=True)
class MaskCleaning:
    """Parameters of :func:`clean_object_points` (see the module docstring); a radius or a
    threshold of 0 turns its step off.

    Attributes:
        support_radius_px: window radius in which the support surface is looked for, pixels.
        support_clearance: mask points less than this above the lowest surrounding surface are
            dropped, meters.
        edge_radius_px: window radius of the depth-discontinuity test, pixels.
        edge_jump: mask pixels this much deeper than the nearest non-robot pixel in the window are
            dropped, meters.
        smooth_radius_px: window radius of the depth smoothing, pixels.
        smooth_tolerance: only kept pixels within this depth of the pixel are averaged, meters.
        min_kept: when fewer pixels than this would remain, the mask is left as it was.
    """

    support_radius_px: int = 4
    support_clearance: float = 0.004
    edge_radius_px: int = 2
    edge_jump: float = 0.03
    smooth_radius_px: int = 2
    smooth_tolerance: float = 0.008
    min_kept: int = 20

    def __post_init__(self):
        for name in ("support_radius_px", "edge_radius_px", "smooth_radius_px", "min_kept"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValidationError(f"MaskCleaning.{name}", "a non-negative integer", repr(v))
        for name in ("support_clearance", "edge_jump", "smooth_tolerance"):
            if not getattr(self, name) >= 0:
                raise ValidationError(f"MaskCleaning.{name}", "a non-negative length in meters",
                                      repr(getattr(self, name)))

    @property
    def active(self) -> bool:
        return bool((self.support_radius_px and self.support_clearance) or (self.edge_radius_px and self.edge_jump)
                    or self.smooth_radius_px)


@dataclass
class CleanedPoints:
    """What :func:`clean_object_points` returns.

    Attributes:
        obs: the frame with the mask's rejected pixels unknown (NaN) and its kept pixels' depth
            smoothed; every other pixel as it was.
        mask: (H, W) bool, the kept mask pixels.
        on_support: number of mask pixels dropped as lying on the support.
        behind_edge: number of mask pixels dropped as behind a depth discontinuity.
    """

    obs: FrameObservation
    mask: np.ndarray
    on_support: int = 0
    behind_edge: int = 0


def _box_sum(a: np.ndarray, r: int) -> np.ndarray:
    return uniform_filter(a, size=2 * r + 1, mode="constant") * float((2 * r + 1) ** 2)


MIN_TOLERANCE = 0.0003
"""The smoothing's consensus tolerance never falls below this, meters (see ``_smoothed``)."""


def depth_noise_sigma(d: np.ndarray, valid: np.ndarray) -> float:
    """Robust per-pixel depth noise sigma of the ``valid`` pixels, meters: the median absolute
    second difference ``d[i-1] - 2 d[i] + d[i+1]`` along rows and columns (three valid pixels in
    a row), scaled for Gaussian noise (its sigma is sqrt(6) times the pixels'); 0 with fewer than
    10 such triples. Smooth surfaces give ~0, creases and steps are too few to move the median."""
    parts = []
    for a in (d, d.T):
        v = (valid if a is d else valid.T)
        ok = v[:, :-2] & v[:, 1:-1] & v[:, 2:]
        parts.append((a[:, :-2] - 2 * a[:, 1:-1] + a[:, 2:])[ok])
    sd = np.abs(np.concatenate(parts))
    return 1.4826 * float(np.median(sd)) / np.sqrt(6.0) if len(sd) >= 10 else 0.0


def _box_sums_at(channels: np.ndarray, r: int, at: np.ndarray) -> np.ndarray:
    """(C, N) sums of each channel of (C, H, W) over the (2r+1)^2 window (zero outside the image)
    around each of the N pixels where ``at``, by one integral image for all channels."""
    C, H, W = channels.shape
    ii = np.zeros((C, H + 1, W + 1))
    np.cumsum(np.cumsum(channels, 1), 2, out=ii[:, 1:, 1:])
    rows, cols = np.nonzero(at)
    y0, y1 = np.clip(rows - r, 0, H), np.clip(rows + r + 1, 0, H)
    x0, x1 = np.clip(cols - r, 0, W), np.clip(cols + r + 1, 0, W)
    return ii[:, y1, x1] - ii[:, y0, x1] - ii[:, y1, x0] + ii[:, y0, x0]


def _plane_fit(d: np.ndarray, w: np.ndarray, r: int, at: np.ndarray) -> np.ndarray:
    """Per pixel of ``at``: the value at that pixel of the plane ``d = a + b u + c v`` fitted by
    least squares to the ``w`` pixels of its (2r+1)^2 window (NaN where the fit is degenerate)."""
    H, W = d.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    v -= H / 2
    u -= W / 2
    wf = w.astype(np.float64)
    dw = np.where(w, d, 0.0)
    S = _box_sums_at(np.stack([wf, wf * u, wf * v, wf * u * u, wf * u * v, wf * v * v, dw, dw * u, dw * v]), r, at)
    n, su, sv, suu, suv, svv, sd, sud, svd = S
    # Cramer's rule on [[n, su, sv], [su, suu, suv], [sv, suv, svv]] (a, b, c) = (sd, sud, svd)
    c00, c01, c02 = suu * svv - suv * suv, sv * suv - su * svv, su * suv - sv * suu
    det = n * c00 + su * c01 + sv * c02
    ok = (n >= 4) & (np.abs(det) > 1e-6 * np.maximum(n, 1) ** 3)
    det = np.where(ok, det, 1.0)
    a = (sd * c00 + sud * c01 + svd * c02) / det
    b = (sd * c01 + sud * (n * svv - sv * sv) + svd * (sv * su - n * suv)) / det
    c = (sd * c02 + sud * (su * sv - n * suv) + svd * (n * suu - su * su)) / det
    return np.where(ok, a + b * u[at] + c * v[at], np.nan)


def _smoothed(d: np.ndarray, keep: np.ndarray, r: int, tolerance: float) -> np.ndarray:
    """The kept pixels' depth replaced by a local plane fitted to the kept pixels of their window
    (first to all of them, then only to those within ``tolerance`` of the first fit, so another
    surface in the window does not pull it); pixels with no good fit, or far from it, keep theirs."""
    out = d.copy()
    at = keep
    first = _plane_fit(d, keep, r, at)
    if tolerance > 0:
        resid = np.full(d.shape, np.inf)
        resid[at] = np.abs(d[at] - first)
        # the tolerance follows the depth's own noise: 2.5 sigma, sigma from the median second
        # difference along rows and columns (zero on clean planar faces, whatever the creases)
        tolerance = float(np.clip(2.5 * depth_noise_sigma(d, keep), MIN_TOLERANCE, tolerance))
        close = keep & (resid <= tolerance)
        second = _plane_fit(d, close, r, at)
    else:
        second = first
    good = np.isfinite(second) & (np.abs(second - d[at]) <= (tolerance if tolerance > 0 else np.inf))
    vals = d[at].copy()
    vals[good] = second[good]
    out[at] = vals
    return out


def clean_object_points(obs: FrameObservation, mask: np.ndarray, robot_mask: np.ndarray | None,
                        params: MaskCleaning) -> CleanedPoints:
    """The frame with the object mask's stray and noisy pixels cleaned (module docstring).

    Args:
        obs: the frame (depth needed; without depth nothing is done).
        mask: (H, W) bool object mask in this frame.
        robot_mask: (H, W) bool robot pixels of this frame, or None.
        params: the cleaning parameters.
    """
    mask = np.asarray(mask, bool)
    if obs.depth is None or not params.active or not mask.any():
        return CleanedPoints(obs, mask)
    cam = obs.camera
    H, W = cam.height, cam.width
    if mask.shape != (H, W):
        raise ValidationError("object mask", f"shape {(H, W)}", f"shape {mask.shape}")
    pad = max(params.support_radius_px, params.edge_radius_px, params.smooth_radius_px) + 1
    rows = np.nonzero(mask.any(1))[0]
    cols = np.nonzero(mask.any(0))[0]
    r0, r1 = max(int(rows[0]) - pad, 0), min(int(rows[-1]) + pad + 1, H)
    c0, c1 = max(int(cols[0]) - pad, 0), min(int(cols[-1]) + pad + 1, W)
    d = np.asarray(obs.depth[r0:r1, c0:c1], np.float64)
    finite = np.isfinite(d) & (d > 0)
    if obs.pointmap is not None:  # a pixel the caller hid (NaN point) stays hidden
        finite &= np.isfinite(obs.pointmap[r0:r1, c0:c1, 2])
    m = mask[r0:r1, c0:c1]
    robot = np.zeros_like(m) if robot_mask is None else binary_dilation(np.asarray(robot_mask, bool)[r0:r1, c0:c1])
    dz = np.where(finite, d, np.nan)
    uu = (np.arange(c0, c1, dtype=np.float64)[None, :] - cam.cx) / cam.fx
    vv = (np.arange(r0, r1, dtype=np.float64)[:, None] - cam.cy) / cam.fy
    T = np.asarray(cam.T_world_cam, np.float64)
    keep = m & finite
    n_support = n_edge = 0
    if params.support_radius_px and params.support_clearance:
        z_world = (T[2, 0] * uu + T[2, 1] * vv + T[2, 2]) * dz + T[2, 3]
        bg = finite & ~m & ~robot
        # the surroundings' height, denoised (a 5x5 mean over surrounding pixels) before its lowest
        # value is taken: the minimum of raw noisy heights would sit several noise sigmas too low
        zb = np.where(bg, z_world, 0.0)
        nb = _box_sum(bg.astype(np.float64), 2)
        mean_bg = np.where(bg & (nb >= 3), _box_sum(zb, 2) / np.maximum(nb, 1.0), np.inf)
        lowest = minimum_filter(mean_bg, size=2 * params.support_radius_px + 1, mode="constant", cval=np.inf)
        # clearance: at least the given one, and 2.5 sigma of the surroundings' own height noise
        resid = np.abs(z_world - mean_bg)[bg & np.isfinite(mean_bg)]
        sigma = 1.4826 * float(np.median(resid)) if len(resid) >= 20 else 0.0
        clearance = max(params.support_clearance, 2.5 * sigma)
        on_support = keep & np.isfinite(lowest) & (z_world < lowest + clearance)
        n_support = int(on_support.sum())
        keep &= ~on_support
    if params.edge_radius_px and params.edge_jump:
        near = np.where(finite & ~robot, d, np.inf)
        nearest = minimum_filter(near, size=2 * params.edge_radius_px + 1, mode="constant", cval=np.inf)
        behind = keep & (d > nearest + params.edge_jump)
        n_edge = int(behind.sum())
        keep &= ~behind
    if int(keep.sum()) < params.min_kept:
        return CleanedPoints(obs, mask)
    kept_depth = _smoothed(d, keep, params.smooth_radius_px, params.smooth_tolerance) if params.smooth_radius_px else d
    new = np.where(keep, kept_depth, np.nan)
    depth = np.array(obs.depth, np.float32, copy=True)
    roi = depth[r0:r1, c0:c1]
    roi[m] = new[m].astype(np.float32)
    pointmap = np.array(obs.pointmap, np.float32, copy=True) if obs.pointmap is not None else \
        cam.depth_to_pointmap(depth)
    if obs.pointmap is not None:
        z = roi.astype(np.float64)
        pm = pointmap[r0:r1, c0:c1]
        pm[m, 0] = (uu * z)[m]
        pm[m, 1] = (vv * z)[m]
        pm[m, 2] = z[m]
    kept = np.zeros((H, W), bool)
    kept[r0:r1, c0:c1] = keep
    return CleanedPoints(FrameObservation(obs.index, obs.rgb, depth, pointmap, cam), kept, n_support, n_edge)


def refit_object_box(box: Box3D, obs: FrameObservation, mask: np.ndarray, min_points: int = 20) -> Box3D:
    """The object's upright box refitted to the cleaned mask's points (``robust_mask_points``'
    largest 3D cluster), its bottom kept at the old box's bottom; the old box when fewer than
    ``min_points`` points remain."""
    from contactflow.backends.oracle import robust_mask_points

    if obs.pointmap is None:
        return box
    pts = robust_mask_points(mask, obs.pointmap)
    if len(pts) < min_points:
        return box
    pts_w = obs.camera.cam_to_world(pts.astype(np.float64))
    R, c, half = np.asarray(box.T_world_box)[:3, :3], np.asarray(box.T_world_box)[:3, 3], np.asarray(box.extents) / 2
    floor = float(c[2] - np.abs(R[2]) @ half)  # the lowest corner's height
    T, ext = fit_box(pts_w, floor=min(floor, float(pts_w[:, 2].min())))
    return Box3D(box.label, T, ext, box.score, box.source)
