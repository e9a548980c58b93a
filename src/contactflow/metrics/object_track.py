"""Where is the object? A colour tracker that works on predicted frames, and its score against the truth.

The instrument behind "the world model carries the object" (issue 17): the object's appearance is
taken from the real first frame and its mask (the simulator's segmentation here, SAM3's mask on
real data), and every frame of a clip, real or imagined, is searched for it.

Appearance (:func:`appearance_from_frame`): k-means RGB prototypes of the object's pixels in a
reference frame (its faces under different shading) and of every other pixel (table, tray,
robot, shadows). Tracking (:func:`track_object`): every pixel is explained as the best mixture
``alpha o + (1 - alpha) b`` of an object and a background prototype (the partial-volume model of a
small object's edge pixels); a pixel is an object candidate when ``alpha >= 0.5`` (the truth
masks' "at least half object" rule) and the mixture explains it within ``MAX_RESIDUAL``; the
candidates' largest 4-connected component is the object when it holds at least
``min_area_fraction`` of the reference area (and ``min_pixels``); otherwise the frame is reported
**not found** (``found`` False, centroid NaN, empty mask), never replaced by a guess.

Scoring (:func:`score_track`): the object is *visible* in a truth frame when its mask holds at
least ``visible_fraction`` of the clip's largest truth area (and ``min_visible_px``); on visible
frames: detection (found or not), centroid error in pixels (only where found; the misses are the
detection rate's business) and mask IoU (0 where not found). Per-clip summaries average those
over the clip's visible frames; :func:`summarize_tracks` pools clips with bootstrap CIs
(``contactflow.metrics.stats``). Validated (docs/model.md, tests/metrics/test_object_track.py) on
ground-truth frames against the segmentation and on VAE round trips of the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactflow.core.errors import ValidationError
from contactflow.metrics.stats import Estimate, bootstrap_ci

OBJECT_PROTOTYPES = 3
"""k-means colours of the object's frame-0 pixels (its faces under different shading)."""
BACKGROUND_PROTOTYPES = 10
"""k-means colours of every other pixel of frame 0 (table, tray, robot, shadows)."""
MAX_RESIDUAL = 40.0
"""RGB units: a pixel farther than this from every object/background mixture is not object."""
MIN_ALPHA = 0.5
"""A pixel is object when at least half of it is (the truth masks' coverage rule)."""


def _check_frames(frames: np.ndarray, name: str) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValidationError(name, "(T, H, W, 3) uint8 frames", f"{frames.shape} {frames.dtype}")
    return frames


def _check_masks(masks: np.ndarray, shape: tuple, name: str) -> np.ndarray:
    masks = np.asarray(masks)
    if masks.shape != tuple(shape):
        raise ValidationError(name, f"masks of shape {tuple(shape)}", f"{masks.shape}")
    return masks.astype(bool)


@dataclass(frozen=True)
class ObjectAppearance:
    """Reference colour statistics of the object, from a real frame and its mask.

    Attributes:
        object_colors: (Ko, 3) float32 RGB k-means prototypes of the object's pixels.
        background_colors: (Kb, 3) float32 RGB k-means prototypes of the other pixels.
        area_px: object pixels in the reference frame.
        mean_rgb: (3,) mean colour of the object's pixels.
        shape: (H, W) of the reference frame.
    """

    object_colors: np.ndarray
    background_colors: np.ndarray
    area_px: int
    mean_rgb: np.ndarray
    shape: tuple


def _kmeans(x: np.ndarray, k: int, iters: int = 12, seed: int = 0) -> np.ndarray:
    """Plain k-means (k-means++ seeding) of (N, D) points -> (k', D) centres (k' <= k, no empty ones)."""
    rng = np.random.default_rng(seed)
    if x.shape[0] <= k:
        return x.copy()
    centres = [x[rng.integers(x.shape[0])]]
    for _ in range(1, k):
        d = np.min(((x[:, None] - np.asarray(centres)[None]) ** 2).sum(-1), axis=1)
        if d.sum() <= 0:
            break
        centres.append(x[rng.choice(x.shape[0], p=d / d.sum())])
    c = np.asarray(centres)
    for _ in range(iters):
        lab = np.argmin(((x[:, None] - c[None]) ** 2).sum(-1), axis=1)
        c = np.stack([x[lab == j].mean(0) for j in range(c.shape[0]) if np.any(lab == j)])
    return c


def appearance_from_frame(frame: np.ndarray, object_mask: np.ndarray,
                          object_prototypes: int = OBJECT_PROTOTYPES,
                          background_prototypes: int = BACKGROUND_PROTOTYPES) -> ObjectAppearance:
    """The object's appearance from a real frame and its mask (simulator segmentation / SAM3).

    Args:
        frame: (H, W, 3) uint8.
        object_mask: (H, W) bool, the object's visible pixels.
        object_prototypes, background_prototypes: k of the two k-means.
    """
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[-1] != 3 or frame.dtype != np.uint8:
        raise ValidationError("frame", "(H, W, 3) uint8", f"{frame.shape} {frame.dtype}")
    mask = _check_masks(object_mask, frame.shape[:2], "object_mask")
    if mask.sum() < 1:
        raise ValidationError("object_mask", "at least one object pixel in the reference frame", "an empty mask")
    rgb = frame.astype(np.float32)
    rng = np.random.default_rng(0)
    obj, bg = rgb[mask], rgb[~mask]
    if bg.shape[0] > 4000:
        bg = bg[rng.choice(bg.shape[0], 4000, replace=False)]
    background = _kmeans(bg, background_prototypes) if bg.shape[0] else np.zeros((0, 3), np.float32)
    return ObjectAppearance(object_colors=_kmeans(obj, object_prototypes).astype(np.float32),
                            background_colors=background.astype(np.float32), area_px=int(mask.sum()),
                            mean_rgb=obj.mean(0), shape=tuple(frame.shape[:2]))


@dataclass(frozen=True)
class ObjectTrack:
    """The object in every frame of a clip.

    Attributes:
        found: (T,) bool; False where the object was not found (centroid NaN, mask empty).
        centroid: (T, 2) float32 (u, v) pixels (column, row), NaN where not found.
        mask: (T, H, W) bool, the object's pixels (the chosen connected component).
        area_px: (T,) int pixels in ``mask``.
    """

    found: np.ndarray
    centroid: np.ndarray
    mask: np.ndarray
    area_px: np.ndarray


def _largest_component(cand: np.ndarray) -> np.ndarray:
    """The largest 4-connected component of a (H, W) bool image (min-label propagation, numpy only)."""
    if not cand.any():
        return cand
    H, W = cand.shape
    big = H * W + 1
    lab = np.where(cand, np.arange(H * W).reshape(H, W), big)
    while True:
        p = np.pad(lab, 1, constant_values=big)
        m = np.minimum.reduce([lab, p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]])
        m = np.where(cand, m, big)
        # pointer jumping: follow the label's own label (labels are pixel indices), speeds up long chains
        flat = m.reshape(-1)
        inside = flat < big
        flat[inside] = np.minimum(flat[inside], flat[flat[inside]])
        m = flat.reshape(H, W)
        if np.array_equal(m, lab):
            break
        lab = m
    ids, counts = np.unique(lab[cand], return_counts=True)
    return lab == ids[np.argmax(counts)]


def object_fraction(frames: np.ndarray, appearance: ObjectAppearance) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the object's share ``alpha`` of the best object/background colour mixture, and its residual.

    Every pixel is explained as ``alpha o + (1 - alpha) b`` for each pair of an object prototype
    ``o`` and a background prototype ``b`` (``alpha`` clipped to [0, 1], least squares in RGB); the
    pair with the smallest residual wins (a pure object colour is the pair's ``alpha = 1``). This is
    the partial-volume model of a small object's edge pixels, so ``alpha >= 0.5`` is the truth
    masks' "at least half object" rule.

    Returns:
        ``alpha`` and ``residual`` (RGB units), both (T, H, W) float32.
    """
    frames = _check_frames(frames, "frames")
    p = frames.astype(np.float32).reshape(-1, 3)
    best_res = np.full(p.shape[0], np.inf, np.float32)
    best_alpha = np.zeros(p.shape[0], np.float32)
    bgs = appearance.background_colors if appearance.background_colors.shape[0] else appearance.object_colors[:1] * 0
    for o in appearance.object_colors:
        for b in bgs:
            d = o - b
            dd = float(d @ d)
            alpha = np.clip(((p - b) @ d) / dd, 0.0, 1.0) if dd > 0 else np.ones(p.shape[0], np.float32)
            res = np.linalg.norm(p - (b + alpha[:, None] * d), axis=1)
            better = res < best_res
            best_res[better] = res[better]
            best_alpha[better] = alpha[better]
    return best_alpha.reshape(frames.shape[:3]), best_res.reshape(frames.shape[:3])


def object_candidates(frames: np.ndarray, appearance: ObjectAppearance, min_alpha: float = MIN_ALPHA,
                      max_residual: float = MAX_RESIDUAL) -> np.ndarray:
    """(T, H, W) bool pixels that are at least ``min_alpha`` object (before connected components)."""
    alpha, res = object_fraction(frames, appearance)
    return (alpha >= min_alpha) & (res <= max_residual)


def track_object(frames: np.ndarray, appearance: ObjectAppearance, exclude: np.ndarray | None = None,
                 min_area_fraction: float = 0.1, min_pixels: int = 3, min_alpha: float = MIN_ALPHA,
                 max_residual: float = MAX_RESIDUAL) -> ObjectTrack:
    """Find the object in every frame.

    Args:
        frames: (T, H, W, 3) uint8, real or imagined.
        appearance: from :func:`appearance_from_frame` on the real first frame.
        exclude: optional (T, H, W) or (H, W) bool pixels never counted as object (the actor's
            mask, so that a real gripper and an imagined one are treated alike).
        min_area_fraction: the component must hold this fraction of the frame-0 area ...
        min_pixels: ... and at least this many pixels, else the frame is "not found".
        min_alpha, max_residual: see :func:`object_candidates`.
    """
    frames = _check_frames(frames, "frames")
    T, H, W = frames.shape[:3]
    if (H, W) != tuple(appearance.shape):
        raise ValidationError("frames", f"frames of {appearance.shape} (the appearance's frame)", f"{(H, W)}")
    cand = object_candidates(frames, appearance, min_alpha=min_alpha, max_residual=max_residual)
    if exclude is not None:
        ex = np.asarray(exclude).astype(bool)
        if ex.shape == (H, W):
            ex = np.broadcast_to(ex, (T, H, W))
        cand &= ~_check_masks(ex, (T, H, W), "exclude")
    need = max(int(min_pixels), int(np.ceil(min_area_fraction * appearance.area_px)))
    masks = np.zeros((T, H, W), bool)
    found = np.zeros(T, bool)
    centroid = np.full((T, 2), np.nan, np.float32)
    for t in range(T):
        comp = _largest_component(cand[t])
        if comp.sum() >= need:
            masks[t] = comp
            found[t] = True
            rows, cols = np.nonzero(comp)
            centroid[t] = (cols.mean(), rows.mean())
    return ObjectTrack(found=found, centroid=centroid, mask=masks, area_px=masks.sum(axis=(1, 2)))


def track_from_masks(masks: np.ndarray, min_pixels: int = 1) -> ObjectTrack:
    """An ObjectTrack read off given masks (e.g. the segmentation itself)."""
    masks = np.asarray(masks).astype(bool)
    if masks.ndim != 3:
        raise ValidationError("masks", "(T, H, W) bool", f"{masks.shape}")
    area = masks.sum(axis=(1, 2))
    found = area >= max(1, min_pixels)
    centroid = np.full((masks.shape[0], 2), np.nan, np.float32)
    for t in np.flatnonzero(found):
        rows, cols = np.nonzero(masks[t])
        centroid[t] = (cols.mean(), rows.mean())
    return ObjectTrack(found=found, centroid=centroid, mask=masks & found[:, None, None], area_px=area * found)


@dataclass(frozen=True)
class TrackScore:
    """A predicted track against the truth's masks, per frame and for the clip.

    Per-frame arrays are NaN on frames where the object is not visible in the truth.

    Attributes:
        visible: (T,) bool, object visible in the truth.
        detection: (T,) float 1 (found) / 0 (not found) on visible frames.
        centroid_error_px: (T,) float distance of the centroids on visible frames where found.
        centroid_offset_px: (T, 2) float signed (x, y) offset, prediction minus truth (image axes:
            +y is down), on visible frames where found: its mean separates a systematic shift
            from scatter.
        iou: (T,) float mask IoU on visible frames (0 where not found).
        detection_rate: clip mean of ``detection``.
        centroid_error_mean_px: clip mean of ``centroid_error_px`` over found frames (NaN if none).
        centroid_offset_mean_px: (2,) clip mean of ``centroid_offset_px`` over found frames (NaN if none).
        iou_mean: clip mean of ``iou``.
        n_visible: visible frames.
        n_found: visible frames where the object was found.
        n_found_not_visible: frames where the object was "found" though the truth does not show it.
    """

    visible: np.ndarray
    detection: np.ndarray
    centroid_error_px: np.ndarray
    centroid_offset_px: np.ndarray
    iou: np.ndarray
    detection_rate: float
    centroid_error_mean_px: float
    centroid_offset_mean_px: np.ndarray
    iou_mean: float
    n_visible: int
    n_found: int
    n_found_not_visible: int

    def summary(self) -> dict:
        return {"detection_rate": self.detection_rate, "centroid_error_px": self.centroid_error_mean_px,
                "iou": self.iou_mean, "n_visible": self.n_visible, "n_found": self.n_found,
                "n_found_not_visible": self.n_found_not_visible}


def score_track(pred: ObjectTrack, truth_masks: np.ndarray, visible_fraction: float = 0.25,
                min_visible_px: int = 3, frames: slice | None = None) -> TrackScore:
    """Score a predicted track against the truth's object masks.

    Args:
        pred: the track on the predicted (or any) frames.
        truth_masks: (T, H, W) bool, the object's visible pixels in the truth (segmentation).
        visible_fraction: a truth frame shows the object when its mask holds at least this
            fraction of the clip's largest truth mask ...
        min_visible_px: ... and at least this many pixels.
        frames: optional slice of frames scored (e.g. ``slice(1, None)``: the given frame 0 left out).
    """
    truth = _check_masks(truth_masks, pred.mask.shape, "truth_masks")
    area = truth.sum(axis=(1, 2))
    visible = area >= max(int(min_visible_px), visible_fraction * float(area.max(initial=0)))
    if frames is not None:
        keep = np.zeros_like(visible)
        keep[frames] = True
        visible = visible & keep
    else:
        keep = np.ones_like(visible)
    T = truth.shape[0]
    det = np.full(T, np.nan)
    err = np.full(T, np.nan)
    offset = np.full((T, 2), np.nan)
    iou = np.full(T, np.nan)
    for t in np.flatnonzero(visible):
        det[t] = float(pred.found[t])
        rows, cols = np.nonzero(truth[t])
        if pred.found[t]:
            offset[t] = pred.centroid[t, 0] - cols.mean(), pred.centroid[t, 1] - rows.mean()
            err[t] = float(np.hypot(*offset[t]))
        inter = np.logical_and(pred.mask[t], truth[t]).sum()
        union = np.logical_or(pred.mask[t], truth[t]).sum()
        iou[t] = inter / union if union else 0.0
    n_vis = int(visible.sum())

    def _mean(x):
        x = x[np.isfinite(x)]
        return float(x.mean()) if x.size else float("nan")

    return TrackScore(visible=visible, detection=det, centroid_error_px=err, centroid_offset_px=offset, iou=iou,
                      detection_rate=_mean(det), centroid_error_mean_px=_mean(err),
                      centroid_offset_mean_px=np.array([_mean(offset[:, 0]), _mean(offset[:, 1])]),
                      iou_mean=_mean(iou),
                      n_visible=n_vis, n_found=int(np.nansum(det)),
                      n_found_not_visible=int((pred.found & ~visible & keep).sum()))


def summarize_tracks(scores: list[TrackScore], resamples: int = 2000, seed: int = 0) -> dict:
    """Pool clips: per-frame (all visible frames of all clips) and per-clip (clip means) estimates with CIs.

    Returns:
        ``{"per_frame": {metric: Estimate.to_dict()}, "per_clip": {...}, "clips": n}`` for the
        metrics ``detection_rate``, ``centroid_error_px``, ``iou`` and the signed
        ``centroid_offset_x_px`` / ``centroid_offset_y_px``. Per-frame CIs resample frames (they
        are correlated within a clip: the per-clip CI is the honest one).
    """
    out = {"per_frame": {}, "per_clip": {}, "clips": len(scores)}
    pairs = (("detection_rate", lambda s: s.detection, lambda s: s.detection_rate),
             ("centroid_error_px", lambda s: s.centroid_error_px, lambda s: s.centroid_error_mean_px),
             ("iou", lambda s: s.iou, lambda s: s.iou_mean),
             ("centroid_offset_x_px", lambda s: s.centroid_offset_px[:, 0], lambda s: s.centroid_offset_mean_px[0]),
             ("centroid_offset_y_px", lambda s: s.centroid_offset_px[:, 1], lambda s: s.centroid_offset_mean_px[1]))
    for key, frame_of, clip_of in pairs:
        frame_vals = np.concatenate([frame_of(s) for s in scores]) if scores else np.zeros(0)
        clip_vals = np.array([clip_of(s) for s in scores], dtype=np.float64)
        out["per_frame"][key] = bootstrap_ci(frame_vals, resamples=resamples, seed=seed).to_dict()
        out["per_clip"][key] = bootstrap_ci(clip_vals, resamples=resamples, seed=seed).to_dict()
    return out




def truth_object_masks(masks: np.ndarray, height: int, width: int, plan: tuple | None = None,
                       coverage: float = 0.5) -> np.ndarray:
    """Full-resolution truth masks (T, H0, W0) -> (T, height, width): pixels at least ``coverage`` object.

    Args:
        masks: (T, H0, W0) bool, e.g. the segmentation's object pixels.
        height, width: the clip's size.
        plan: ``(resized_width, resized_height, crop_left, crop_top)`` of the clip's resize-to-cover
            and center crop (``model.dataset.resize_plan``); None = a plain resize to (width, height).
        coverage: a low-res pixel is object when at least this fraction of it is (a ``> 0`` rule
            would dilate the small object by a pixel on every side, which no colour tracker matches).
    """
    from PIL import Image

    masks = np.asarray(masks).astype(bool)
    if masks.ndim != 3:
        raise ValidationError("masks", "(T, H, W) bool", f"{masks.shape}")
    rw, rh, left, top = plan if plan is not None else (width, height, 0, 0)
    out = np.zeros((masks.shape[0], height, width), bool)
    for t in range(masks.shape[0]):
        img = Image.fromarray(masks[t].astype(np.float32))
        if img.size != (rw, rh):
            img = img.resize((rw, rh), Image.Resampling.BOX)
        out[t] = np.asarray(img)[top:top + height, left:left + width] >= coverage
    return out


__all__ = ["Estimate", "ObjectAppearance", "ObjectTrack", "TrackScore", "appearance_from_frame",
           "object_candidates", "object_fraction", "score_track", "summarize_tracks", "track_from_masks",
           "track_object", "truth_object_masks"]
