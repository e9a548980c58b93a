"""The benchmark runner: world-model checkpoints + a dataset -> predictions -> the paper's table.

For every held-out window (one per episode, starting at ``start``), each model imagines the clip
from the real first frame and the clip's contact flow (the dataset's ground truth, or an
extraction output folder); the copy-the-first-frame baseline is added. Predictions are scored on
frames 1..T-1 with the agent-masked metrics of ``contactflow.metrics`` (PSNR/SSIM always; LPIPS,
DreamSim, FID, FVD when their weights are in the weights cache), and written as the paper-style
table (markdown + JSON), per-model results, and an HTML report with side-by-side videos.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from tqdm import tqdm

from contactflow.core.atomic import atomic_write_json
from contactflow.core.errors import ValidationError
from contactflow.core.viz import overlay
from contactflow.metrics.evaluate import METRICS, evaluate_clips, load_extractors
from contactflow.metrics.table import Table, TableRow
from contactflow.model.checkpoint import checkpoint_control_source
from contactflow.model.dataset import ClipDataConfig, ContactFlowClipDataset, silhouette_control
from contactflow.model.world_model import ContactFlowWorldModel
from contactflow.report.html import ClipEntry, write_report

logger = logging.getLogger(__name__)

BASELINE = "copy frame 0"


def run_benchmark(models: dict[str, str | Path], dataset: str | Path, out: str | Path, steps: int = 20,
                  seed: int = 0, metrics: list[str] | None = None, start: int | None = 0, num_frames: int = 17,
                  episodes: list | None = None, flow_dir: str | None = None, weights_root: str | None = None,
                  videos: int = 3, progress: bool = True, frame_stride: int = 1, clips: int | None = None) -> dict:
    """Run the benchmark; returns ``{"table": ..., "results": {model: EvalResult dict}, ...}``.

    Args:
        models: label -> checkpoint folder (``ContactFlowWorldModel.from_pretrained``).
        dataset: LeRobot dataset of held-out episodes.
        out: output folder (table.md, table.json, results.json, report/index.html).
        metrics: metrics to compute (default: psnr, ssim and every network metric whose weights
            are present; the others are listed as skipped with the reason).
        start: first frame of the scored window in each episode; None: any window start.
        num_frames: window length (4k + 1) in model frames (paper: 49).
        frame_stride: every n-th source frame is one model frame (e.g. 15 FPS DROID -> ~8 FPS with 2).
        clips: how many windows to score, drawn without replacement with ``seed`` from the
            candidates (default: every candidate); the selection is recorded in results.json.
        episodes: episode ids or indices to use (default all).
        flow_dir: contact flows from an extraction run instead of the dataset's ground truth.
    """
    if not models:
        raise ValidationError("models", "at least one NAME=CHECKPOINT", "none")
    loaded = {name: ContactFlowWorldModel.from_pretrained(path) for name, path in models.items()}
    sources = {name: checkpoint_control_source(path) for name, path in models.items()}
    preset = next(iter(loaded.values())).preset
    for name, m in loaded.items():
        if (m.preset.width, m.preset.height) != (preset.width, preset.height):
            raise ValidationError(f"models[{name}]", f"resolution {preset.width}x{preset.height} like the others",
                                  f"{m.preset.width}x{m.preset.height}")
    data = ContactFlowClipDataset(ClipDataConfig(source=str(dataset), flow_dir=flow_dir, num_frames=num_frames,
                                                 frame_stride=frame_stride, window_stride=1, height=preset.height,
                                                 width=preset.width, cache_windows=False, episodes=episodes))
    indices = [i for i, (_, s) in enumerate(data.windows) if start is None or s == start]
    if not indices:
        raise ValidationError("start", f"a frame where a {num_frames}-frame window (stride {frame_stride}) fits in "
                                       "the episodes", f"{start} (no window starts there)")
    if clips is not None:
        if clips < 1:
            raise ValidationError("clips", "a positive number of clips", str(clips))
        if clips > len(indices):
            raise ValidationError("clips", f"at most {len(indices)} (the candidate windows)", str(clips))
        pick = np.random.default_rng(seed).choice(len(indices), size=clips, replace=False)
        indices = [indices[i] for i in sorted(pick)]
    requested_clips = clips  # (the name is reused for each model's predictions below)
    selection = [{"episode_id": data.windows[i][0], "start": int(data.windows[i][1]), "frame_stride": frame_stride,
                  "frames": num_frames} for i in indices]
    wanted = list(metrics) if metrics is not None else list(METRICS)
    extractors, missing = load_extractors(wanted, weights_root)
    if metrics is None:
        wanted = [m for m in wanted if m not in missing]
        for m, why in missing.items():
            logger.warning("metric %s skipped: %s", m, why)
    elif missing:
        raise ValidationError("metrics", "metrics whose weights are present",
                              "; ".join(f"{m}: {why}" for m, why in missing.items()))
    gt, masks, flows, cams = {}, {}, {}, {}
    preds: dict[str, dict[str, np.ndarray]] = {name: {} for name in [*loaded, BASELINE]}
    for index in tqdm(indices, desc="imagine", disable=not progress):
        w = data.window(index)
        clip = f"{w['episode_id']}@{w['start']}"
        gt[clip], masks[clip], flows[clip], cams[clip] = w["rgb"][1:], w["agent_mask"][1:], w["flow"], w["camera"]
        for name, model in loaded.items():
            control = silhouette_control(w["agent_mask"]) if sources[name] == "robot_silhouette" else w["control"]
            preds[name][clip] = model.imagine(w["rgb"][0], control, steps=steps, seed=seed)[1:]
        preds[BASELINE][clip] = np.repeat(w["rgb"][:1], num_frames - 1, axis=0)
    results, rows = {}, []
    for name, clips in preds.items():
        res = evaluate_clips(clips, gt, masks, wanted, extractors, skipped=missing if metrics is None else None)
        results[name] = res.to_dict()
        encoding = ("none" if name not in models or not _uses_control(models[name])
                    else "robot silhouette" if sources[name] == "robot_silhouette" else "7ch contact flow")
        rows.append(TableRow.from_result(res, approach=name, backbone=preset.name, action_encoding=encoding))
    note = (f"{len(gt)} held-out clips of {num_frames} frames at frame stride {frame_stride} (scored: frames "
            f"1..{num_frames - 1}; FID/FVD N and clip length beside each value) at "
            f"{preset.width}x{preset.height}, {steps} sampling steps, seed {seed}; PSNR/SSIM/LPIPS/DreamSim outside "
            f"the agent mask. Skipped: {', '.join(f'{m} ({why})' for m, why in missing.items()) or 'none'}.")
    table = Table(f"World-model rollouts on {Path(dataset).name}", rows, note=note)
    out = Path(out)
    table.write(out / "table.md", out / "table.json")
    atomic_write_json(out / "results.json", {"settings": {"models": {k: str(v) for k, v in models.items()},
                                                          "dataset": str(dataset), "steps": steps, "seed": seed,
                                                          "start": start, "num_frames": num_frames,
                                                          "frame_stride": frame_stride, "clips": requested_clips,
                                                          "flow_dir": flow_dir}, "clip_selection": selection,
                                              "results": results})
    entries = []
    for clip in list(gt)[:videos]:
        vids = {"ground truth": gt[clip], **{name: preds[name][clip] for name in preds},
                "contact flow": overlay(gt[clip], flows[clip].crop(1, num_frames - 1), mode="trail", camera=cams[clip])}
        per = {f"psnr {name}": results[name]["clips"][clip]["per_frame"]["psnr"] for name in preds}
        entries.append(ClipEntry(clip, vids, per, fps=float(flows[clip].fps)))
    html = write_report(out / "report", table.title, [table], entries, notes=[note])
    return {"table": table.to_dict(), "markdown": table.to_markdown(), "report_html": str(html),
            "clips": len(gt), "clip_selection": selection, "skipped": missing}


def _uses_control(checkpoint: str | Path) -> bool:
    """Whether a checkpoint was trained with its control (its ``train_config.json`` says so)."""
    path = Path(checkpoint) / "train_config.json"
    if not path.is_file():
        return True
    return bool(json.loads(path.read_text()).get("use_control", True))
