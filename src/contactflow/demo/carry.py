"""Does the world model carry the object? Held-out evaluation with the validated object tracker.

For every held-out episode, the window of frames ``start .. start + 16`` (grasp, lift, transit,
lowering) is imagined from its real first frame and a control (the ground-truth contact flow, or
the robot silhouette for a silhouette-trained model), and scored on frames 1-16 with

- the object tracker (``contactflow.metrics.object_track``): appearance from the episode's frame 0
  and its segmentation mask (before the robot reaches the object), truth masks = pixels at least
  half object, robot pixels (at least 3/4 robot) excluded in truth and prediction alike;
  detection rate, centroid error (found frames only) and mask IoU, per frame and per clip;
- agent-masked PSNR and SSIM (``contactflow.metrics.masked``, outside the robot's pixels).

Rows: every model (``direct`` decoding), ``copy frame 0`` and the round trip of the truth through
each model's VAE (the upper bound of a model on that VAE). Every summary is a mean with a 95%
percentile-bootstrap CI over clips (``contactflow.metrics.stats``).

A world model sees only the window's first frame (and the control), and the control carries no
colour: where the robot hides most of the object in that frame, no model can know what it looks
like. So every clip records the fraction of the object's reference pixels visible in its first
frame, and the detection rate and IoU are also split by it (``by_first_frame``; the headline
figures stay over all clips).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from contactflow.core.errors import ValidationError
from contactflow.metrics.masked import psnr_frames, ssim_frames
from contactflow.metrics.object_track import (
    appearance_from_frame,
    score_track,
    summarize_tracks,
    track_object,
    truth_object_masks,
)
from contactflow.metrics.stats import bootstrap_ci
from contactflow.model.dataset import (
    ClipDataConfig,
    ContactFlowClipDataset,
    resize_crop_rgb,
    resize_plan,
    silhouette_control,
    vae_fingerprint,
)

AGENT_EXCLUDE_COVERAGE = 0.75
"""A pixel is left out of the object search when at least this fraction of it is robot."""
FIRST_FRAME_IN_VIEW = 0.25
"""A clip's first frame shows the object when at least this fraction of its reference pixels (the
episode's frame 0, before the robot reaches it) are visible there."""
SPLIT_METRICS = ("detection_rate", "iou")
CLIP_METRICS = ("detection_rate", "centroid_error_px", "iou", "psnr_masked", "ssim_masked")


def tracker_inputs(stream, start: int, num_frames: int, height: int, width: int):
    """What the tracker needs for one window of a simulated camera stream, at the model's
    (height, width): truth object masks (pixels at least half object), robot pixels to exclude (at
    least 3/4 robot) and the object's appearance from the episode's frame 0 and its mask (the SAM3
    stand-in); None when the object is not in view at frame 0."""
    cam = stream.camera
    plan = resize_plan(cam.width, cam.height, width, height)
    ids = stream.label_ids("object/")
    span = range(start, start + num_frames)
    obj = truth_object_masks(np.stack([np.isin(stream.segmentation[t], ids) for t in span]), height, width, plan)
    exclude = truth_object_masks(np.stack([stream.agent_mask(t) for t in span]), height, width, plan,
                                 coverage=AGENT_EXCLUDE_COVERAGE)
    ref_mask = truth_object_masks(np.isin(stream.segmentation[0], ids)[None], height, width, plan)[0]
    if not ref_mask.any():
        return None
    ref = resize_crop_rgb(np.asarray(stream.rgb[0]), *plan, width, height)
    return obj, exclude, appearance_from_frame(ref, ref_mask)


def track_scores(pred: np.ndarray, object_masks: np.ndarray, exclude: np.ndarray, appearance) -> dict:
    """Tracker scores of one predicted (T, H, W, 3) clip on frames 1..T-1: detection rate, centroid
    error (found frames only; NaN when never found) and mask IoU (0 where not found)."""
    ts = score_track(track_object(pred, appearance, exclude=exclude), object_masks, frames=slice(1, None))
    return {"object_found": ts.detection_rate, "centroid_error_px": ts.centroid_error_mean_px,
            "object_iou": ts.iou_mean}


def carry_clips(heldout: str | Path, height: int, width: int, start: int = 12, num_frames: int = 17,
                max_clips: int | None = None) -> list[dict]:
    """The held-out windows with everything the evaluation needs (truth masks, appearance, controls)."""
    data = ContactFlowClipDataset(ClipDataConfig(source=str(heldout), num_frames=num_frames, window_stride=1,
                                                 height=height, width=width, cache_windows=False,
                                                 reference_frame=True))
    clips = []
    for index, (eid, s) in enumerate(data.windows):
        if s != start:
            continue
        w = data.window(index)
        stream = w["episode"].camera_stream(data.config.camera)
        tracked = tracker_inputs(stream, start, num_frames, height, width)
        if tracked is None:
            continue  # the object is not in view at the episode's start: no appearance to track
        obj, exclude, appearance = tracked
        clips.append({"episode_id": eid, "rgb": w["rgb"], "control": w["control"],
                      "silhouette": silhouette_control(w["agent_mask"]), "agent_mask": w["agent_mask"],
                      "object_masks": obj, "exclude": exclude, "appearance": appearance,
                      "first_frame_object_fraction": float(obj[0].sum()) / appearance.area_px,
                      "reference": w["reference"]})
        if max_clips is not None and len(clips) >= max_clips:
            break
    if not clips:
        raise ValidationError(f"{heldout}: windows starting at frame {start}", "at least one clip", "none")
    return clips


def score_clip(pred: np.ndarray, clip: dict) -> tuple[dict, object]:
    """Per-clip scores of one predicted (T, H, W, 3) clip, and its TrackScore."""
    gt = clip["rgb"]
    track = track_object(pred, clip["appearance"], exclude=clip["exclude"])
    ts = score_track(track, clip["object_masks"], frames=slice(1, None))
    valid = ~clip["agent_mask"][1:]
    row = {"detection_rate": ts.detection_rate, "centroid_error_px": ts.centroid_error_mean_px, "iou": ts.iou_mean,
           "centroid_offset_x_px": float(ts.centroid_offset_mean_px[0]),
           "centroid_offset_y_px": float(ts.centroid_offset_mean_px[1]),
           "n_visible": ts.n_visible, "n_found": ts.n_found,
           "psnr_masked": float(np.mean(psnr_frames(pred[1:], gt[1:], valid))),
           "ssim_masked": float(np.mean(ssim_frames(pred[1:], gt[1:], valid)))}
    return row, ts


def evaluate_carry(models: dict, clips: list[dict], control_sources: dict | None = None, steps: int | None = None,
                   seed: int = 0, batch: int = 8, vae_reference: bool = True, progress: bool = True,
                   guidance: float = 1.0) -> dict:
    """Score models (name -> ContactFlowWorldModel) on prepared clips (:func:`carry_clips`); ``guidance`` is
    classifier-free guidance on the control (1 = none; see ``ContactFlowWorldModel.imagine``).

    Returns:
        ``{"summary": {row: {"per_clip": {metric: Estimate}, "per_frame": {...}}}, "per_clip": [...],
        "settings": {...}}``; rows are the model names, ``"copy frame 0"`` and
        ``"VAE round trip (<model>)"`` per model with a distinct VAE.
    """
    sources = control_sources or {}
    preds: dict[str, list[np.ndarray]] = {}
    for name, m in models.items():
        key = "silhouette" if sources.get(name) == "robot_silhouette" else "control"
        out = []
        for i in tqdm(range(0, len(clips), batch), desc=f"imagine {name}", disable=not progress):
            chunk = clips[i:i + batch]
            # one batched call: one first frame and one control video per clip
            # a model with a reference frame gets the episode's frame 0 (the scene before the robot came)
            out.extend(m.imagine(np.stack([c["rgb"][0] for c in chunk]), np.stack([c[key] for c in chunk]),
                                 steps=steps, seed=seed + i, guidance=guidance,
                                 reference_frame=np.stack([c["reference"] for c in chunk])))
        preds[name] = out
    preds["copy frame 0"] = [np.repeat(c["rgb"][:1], len(c["rgb"]), axis=0) for c in clips]
    if vae_reference:
        seen = set()
        for name, m in models.items():
            fp = vae_fingerprint(m.vae)
            if fp in seen:
                continue
            seen.add(fp)
            rt = []
            for c in clips:
                v = torch.from_numpy(c["rgb"].astype(np.float32) / 127.5 - 1.0).permute(3, 0, 1, 2)[None]
                rt.append(m.render(m.encode_video(v.to(m.device)), c["rgb"][0])[0])
            preds[f"VAE round trip ({name})"] = rt
    per_clip = [{"episode_id": c["episode_id"], "first_frame_object_fraction": c["first_frame_object_fraction"]}
                for c in clips]
    summary = {}
    for name, videos in preds.items():
        tracks = []
        for row, pred, clip in zip(per_clip, videos, clips):
            row[name], ts = score_clip(pred, clip)
            tracks.append(ts)
        s = summarize_tracks(tracks)
        for k in ("psnr_masked", "ssim_masked"):
            s["per_clip"][k] = bootstrap_ci([r[name][k] for r in per_clip]).to_dict()
        summary[name] = s
    return {"summary": summary, "by_first_frame": by_first_frame(per_clip, list(preds)), "per_clip": per_clip,
            "videos": preds,
            "settings": {"steps": {name: m.resolve_steps(steps) for name, m in models.items()}, "seed": seed,
                         "guidance": guidance,
                         "clips": len(clips), "decode": "direct",
                         "contact_flow": "simulator ground truth (contact_patch)"}}


def by_first_frame(per_clip: list[dict], rows: list[str]) -> dict:
    """Per-clip detection rate and IoU of every row, split by whether the clip's first frame shows the
    object (:data:`FIRST_FRAME_IN_VIEW`): ``{"in view": {"clips": n, row: {metric: Estimate}}, "hidden": ...}``."""
    out = {}
    for part, in_view in (("in view", True), ("hidden", False)):
        sub = [r for r in per_clip if (r["first_frame_object_fraction"] >= FIRST_FRAME_IN_VIEW) == in_view]
        out[part] = {"clips": len(sub)}
        if sub:
            for row in rows:
                out[part][row] = {k: bootstrap_ci([r[row][k] for r in sub]).to_dict() for k in SPLIT_METRICS}
    return out


def first_frame_table(result: dict, rows: list[str] | None = None) -> str:
    """Markdown: detection rate and IoU per row on the clips whose first frame shows the object and on
    those where the robot hides it (:func:`by_first_frame`)."""
    split = result["by_first_frame"]
    parts = [p for p in ("in view", "hidden") if split[p]["clips"]]
    head = " | ".join(f"{p}: object found | {p}: mask IoU" for p in parts)
    lines = [f"| row | {head} |", "|---|" + "---|" * (2 * len(parts))]
    for name in rows or list(result["summary"]):
        cells = []
        for p in parts:
            for k in SPLIT_METRICS:
                e = split[p][name][k]
                cells.append(f"{e['value']:.2f} [{e['ci_low']:.2f}, {e['ci_high']:.2f}]")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    counts = ", ".join(f"{split[p]['clips']} {p}" for p in ("in view", "hidden"))
    return (f"By the first frame ({counts}; in view = at least {FIRST_FRAME_IN_VIEW:g} of the object's "
            "reference pixels visible in the frame the model is given):\n\n" + "\n".join(lines))


def goals(result: dict, model: str, no_control: str, vae_row: str) -> dict:
    """Issue 17's bars for ``model`` (per-clip means): each ``{"value", "bar", "met"}``."""
    s = result["summary"]

    def v(row, k):
        return s[row]["per_clip"][k]["value"]

    copy = "copy frame 0"
    err, err_copy, err_vae = (v(r, "centroid_error_px") for r in (model, copy, vae_row))
    out = {
        "detection_rate >= 0.9": (v(model, "detection_rate"), 0.9, v(model, "detection_rate") >= 0.9),
        "centroid error <= copy / 3": (err, err_copy / 3, err <= err_copy / 3),
        "centroid error <= 1.5 x VAE round trip": (err, 1.5 * err_vae, err <= 1.5 * err_vae),
        "iou >= 0.5": (v(model, "iou"), 0.5, v(model, "iou") >= 0.5),
    }
    for k in ("psnr_masked", "ssim_masked"):
        for other in (copy, no_control):
            out[f"{k} > {other}"] = (v(model, k), v(other, k), v(model, k) > v(other, k))
    return {k: {"value": a, "bar": b, "met": bool(c)} for k, (a, b, c) in out.items()}


def carry_table(result: dict, rows: list[str] | None = None) -> str:
    """Markdown: one row per model, per-clip means with 95% CIs."""
    s = result["summary"]
    lines = ["| row | object found (frames) | centroid error (px) | vertical offset (px, + = lower) | mask IoU | "
             "PSNR, agent masked (dB) | SSIM, agent masked |", "|---|---|---|---|---|---|---|"]
    for name in rows or list(s):
        pc = s[name]["per_clip"]

        def f(k, d=2, pc=pc):
            e = pc[k]
            return f"{e['value']:.{d}f} [{e['ci_low']:.{d}f}, {e['ci_high']:.{d}f}]"
        lines.append(f"| {name} | {f('detection_rate')} | {f('centroid_error_px', 1)} | "
                     f"{f('centroid_offset_y_px', 1)} | {f('iou')} | "
                     f"{f('psnr_masked')} | {f('ssim_masked', 3)} |")
    return "\n".join(lines)


def steps_label(models: dict, steps: int | None, noun: str = "step") -> str:
    """"1 step" / "20 steps" / "1, 20 steps": the sampler steps the models use (``steps`` or each one's own)."""
    used = sorted({m.resolve_steps(steps) for m in models.values()})
    return ", ".join(str(u) for u in used) + f" {noun}" + ("" if used == [1] else "s")


def json_ready(obj):
    """``obj`` with every NaN/inf float replaced by None (a frame where the object was not found has
    no centroid: ``null`` in the results JSON, never a made-up number)."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
