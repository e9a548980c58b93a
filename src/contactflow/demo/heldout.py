"""The demo models' held-out evaluation: agent-masked PSNR/SSIM and the object as the validated
tracker sees it (found, centroid error, mask IoU), beside the copy-the-first-frame baseline
(docs/model.md has the numbers).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image
from tqdm import tqdm

from contactflow.core.atomic import atomic_write_json
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.demo.carry import json_ready, track_scores, tracker_inputs
from contactflow.metrics.masked import psnr_frames, ssim_frames
from contactflow.metrics.stats import bootstrap_ci
from contactflow.model.dataset import (
    ClipDataConfig,
    ContactFlowClipDataset,
    silhouette_control,
    vae_fingerprint,
)
from contactflow.model.processor_contactflow import frames_to_unit

CLIP_KEYS = ("psnr_masked", "ssim_masked", "object_found", "centroid_error_px", "object_iou")
"""Per-clip scores of every row; higher is better except ``centroid_error_px``."""


def evaluate_demo(models: dict, heldout: str | Path, start: int = 12, num_frames: int = 17, steps: int | None = None,
                  seed: int = 0, guidance: float = 1.0, progress: bool = True, keep_videos: int = 0,
                  decodes: tuple[str, ...] = ("direct",), control_sources: dict | None = None,
                  flow_dir: str | Path | None = None, vae_reference: bool = False) -> dict:
    """Score models on held-out episodes against the ground truth (frames 1 .. T-1 of one window).

    Args:
        models: name -> ContactFlowWorldModel (each imagines from the real first frame and the
            ground-truth contact flow); ``"copy frame 0"`` is always added as a baseline.
        heldout: LeRobot dataset of held-out episodes (targets differ from training).
        start: first frame of the window scored in every episode.
        guidance: classifier-free guidance on the control (1 = none; see ``imagine``).
        decodes: ``imagine`` decode modes to score (each model appears once per mode, named
            ``"<name> [<mode>]"``).
        control_sources: model name -> ``ClipDataConfig.control_source`` it was trained with
            (default ``"contact_flow"``); a ``"robot_silhouette"`` model gets the clip's agent
            mask as its control.
        flow_dir: extraction output (``<episode_id>.cflow.safetensors``) whose contact flow the
            models imagine from; None = the simulator's ground-truth contact patch. A clip whose
            episode has no extracted flow is skipped and listed under ``"skipped"``.
        vae_reference: also score ``"VAE round trip"``: the ground-truth clip encoded and decoded
            by the first model's VAE (``direct`` decoding), the upper bound of what any world model
            on that VAE can show.

    Returns:
        ``{"per_model": {name: {"psnr_masked", "ssim_masked", "object_error_px", ...}},
        "per_clip": [...], "videos": {...}}``. PSNR/SSIM are computed outside the ground-truth
        agent mask (robot pixels); the object is followed by the validated tracker
        (``metrics.object_track`` through :func:`contactflow.demo.carry.track_scores`): the
        fraction of frames where it is found, its centroid error in pixels at the model's
        resolution on the frames where it is found (NaN when never found: never replaced by
        a guess), and the mask IoU.
    """
    reference = next(iter(models.values()))  # its preset sizes the clips, its VAE makes the reference row
    first = reference.preset
    data = ContactFlowClipDataset(ClipDataConfig(source=str(heldout), num_frames=num_frames, window_stride=1,
                                                 height=first.height, width=first.width, cache_windows=False,
                                                 flow_dir=None if flow_dir is None else str(flow_dir),
                                                 reference_frame=True))
    indices = [i for i, (_, s) in enumerate(data.windows) if s == start]
    needs_static = any(d != "direct" for d in decodes)  # models that share a VAE share its static reference
    vae_keys = {name: vae_fingerprint(m.vae) for name, m in models.items()} if needs_static else {}
    names = [f"{n} [{d}]" for n in models for d in decodes] + ["copy frame 0"]
    if vae_reference:
        names.append("VAE round trip")
    per_clip, videos, skipped = [], {}, []
    for n_clip, index in enumerate(tqdm(indices, desc="evaluate", disable=not progress)):
        try:
            w = data.window(index)
        except FileFormatError as exc:  # no extracted flow for this episode (extraction skipped it)
            skipped.append({"episode_id": data.windows[index][0], "reason": str(exc)})
            continue
        gt, agent, control = w["rgb"], w["agent_mask"], w["control"]
        stream = w["episode"].camera_stream(data.config.camera)
        tracked = tracker_inputs(stream, w["start"], num_frames, first.height, first.width)
        preds, statics = {}, {}
        sources = control_sources or {}
        for name, m in models.items():
            ctrl = silhouette_control(agent) if sources.get(name) == "robot_silhouette" else control
            # a model with a reference frame gets the episode's frame 0 (the scene before the robot came)
            latents = m.imagine(gt[0], ctrl, steps=steps, seed=seed, guidance=guidance, return_latents=True,
                                reference_frame=w["reference"])
            static = None
            if needs_static:
                key = vae_keys[name]
                if key not in statics:
                    statics[key] = m.static_reference(gt[0], num_frames)
                static = statics[key]
            for d, frames in m.render_modes(latents, gt[0], tuple(decodes), static).items():
                preds[f"{name} [{d}]"] = frames[0]
        preds["copy frame 0"] = np.repeat(gt[:1], num_frames, axis=0)
        if vae_reference:
            clip = frames_to_unit(gt).permute(3, 0, 1, 2)[None]
            with torch.no_grad():
                preds["VAE round trip"] = reference.render(reference.encode_video(clip.to(reference.device)), gt[0])[0]
        valid = ~agent[1:]
        row = {"episode_id": w["episode_id"], "start": w["start"]}
        for name, pred in preds.items():
            psnr = psnr_frames(pred[1:], gt[1:], valid)
            ssim = ssim_frames(pred[1:], gt[1:], valid)
            nan = float("nan")
            track = track_scores(pred, *tracked) if tracked is not None else \
                {"object_found": nan, "centroid_error_px": nan, "object_iou": nan}
            row[name] = {"psnr_masked": float(np.mean(psnr)), "ssim_masked": float(np.mean(ssim)), **track}
        per_clip.append(row)
        if n_clip < keep_videos:
            videos[w["episode_id"]] = {"gt": gt, "flow": w["flow"], "camera": w["camera"], **preds}
    if not per_clip:
        raise ValidationError(f"{heldout}: clips starting at frame {start}", "at least one clip with contact flow",
                              f"none of {len(indices)} ({skipped[0]['reason'] if skipped else 'no such window'})")
    summary = {}
    for name in names:
        vals = {k: np.array([r[name][k] for r in per_clip], dtype=np.float64) for k in CLIP_KEYS}
        summary[name] = {k: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan") for k, v in vals.items()}
        summary[name]["ci95"] = {k: bootstrap_ci(v[np.isfinite(v)]).to_dict() for k, v in vals.items()
                                 if np.isfinite(v).sum() >= 2}
        summary[name]["clips"] = len(per_clip)
    return {"per_model": summary, "per_clip": per_clip, "videos": videos, "skipped": skipped,
            "settings": {"start": start, "num_frames": num_frames,
                         "steps": {name: m.resolve_steps(steps) for name, m in models.items()}, "seed": seed,
                         "guidance": guidance,
                         "heldout": str(heldout), "contact_flow": "ground truth" if flow_dir is None
                         else f"extracted ({flow_dir})"}}


def results_table(result: dict) -> str:
    """The per-model summary as a markdown table."""
    lines = ["| model | PSNR, agent masked (dB) | SSIM, agent masked | object found (frames) | "
             "centroid error (px, found frames) | object mask IoU |", "|---|---|---|---|---|---|"]
    for name, r in result["per_model"].items():
        lines.append(f"| {name} | {r['psnr_masked']:.2f} | {r['ssim_masked']:.3f} | {r['object_found']:.2f} | "
                     f"{r['centroid_error_px']:.1f} | {r['object_iou']:.2f} |")
    return "\n".join(lines)


def wins(result: dict, a: str, b: str, key: str, higher_is_better: bool = True) -> int:
    """In how many clips model ``a`` beats model ``b`` on ``key``."""
    n = 0
    for row in result["per_clip"]:
        x, y = row[a][key], row[b][key]
        if np.isfinite(x) and np.isfinite(y) and ((x > y) if higher_is_better else (x < y)):
            n += 1
    return n


def save_strip(path: str | Path, videos: dict, frames=(0, 4, 8, 12, 16), scale: int = 3) -> Path:
    """A PNG: one row per video (ground truth first), the given frames side by side."""
    rows = [np.concatenate([v[t] for t in frames], axis=1) for v in videos.values()]
    img = Image.fromarray(np.concatenate(rows, axis=0))
    img = img.resize((img.width * scale, img.height * scale), Image.Resampling.NEAREST)
    img.save(path)
    return Path(path)


def write_heldout_results(result: dict, out: str | Path) -> Path:
    """Write ``evaluate_demo``'s result to ``out``: results.json (every clip, every row, per-pair
    win counts), results.md (the summary table) and one picture strip per kept clip."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for i, (eid, vids) in enumerate(result.pop("videos").items()):
        shown = {"gt": vids["gt"], **{k: v for k, v in vids.items() if k not in ("gt", "flow", "camera")}}
        save_strip(out / f"strip_{i}_{eid}.png", shown)
    names = list(result["per_model"])
    result["wins"] = {f"{a} vs {b}": {k: wins(result, a, b, k, k != "centroid_error_px") for k in CLIP_KEYS}
                      for a in names for b in names if a != b}
    atomic_write_json(out / "results.json", json_ready(result))
    (out / "results.md").write_text(results_table(result) + "\n")
    return out
