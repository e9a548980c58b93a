"""The demo pipeline: simulate held-out scenes on every embodiment, extract their contact flow and
score it against the simulator's ground truth, imagine every clip with the committed demo models
from the *extracted* contact flow (and the copy-the-first-frame baseline), score the rollouts with
agent-masked metrics, and write one HTML report plus ``report.json``.

The demo models were trained on Panda episodes only, so the rollouts on the other embodiments
measure embodiment transfer (the paper's central claim) in simulation.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from contactflow.core.atomic import atomic_write_json
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.viz import overlay
from contactflow.data.lerobot import LeRobotWriter
from contactflow.demo.carry import json_ready, steps_label
from contactflow.demo.config import DemoConfig
from contactflow.demo.heldout import evaluate_demo
from contactflow.demo.scenes import demo_sim_config
from contactflow.extract.runner import ExtractJob, run_extraction
from contactflow.metrics.masked import psnr_frames
from contactflow.model.checkpoint import checkpoint_control_source
from contactflow.model.world_model import ContactFlowWorldModel
from contactflow.report.html import ClipEntry, SimpleTable, write_report
from contactflow.sim.runner import simulate_episode

logger = logging.getLogger(__name__)

MARKER = ".contactflow-demo"
MODELS_DIR = Path(__file__).resolve().parent.parent / "assets" / "models"


def _prepare_out(out: Path) -> None:
    """Create ``out``; refuse a non-empty folder that a previous demo did not write."""
    if out.exists() and any(out.iterdir()) and not (out / MARKER).exists():
        raise ValidationError("--out", "an empty folder or one written by a previous `contactflow demo`",
                              f"{out} holds other files")
    out.mkdir(parents=True, exist_ok=True)
    for sub in ("data", "extraction", "report", "verify"):
        shutil.rmtree(out / sub, ignore_errors=True)
    (out / MARKER).write_text("written by contactflow demo\n")


def load_demo_models(config: DemoConfig) -> tuple[dict, dict]:
    """name -> ContactFlowWorldModel from the committed checkpoints, and name -> control source."""
    models, sources = {}, {}
    for label, name in config.model_names.items():
        path = Path(config.models_dir or MODELS_DIR) / name
        if not path.is_dir():
            raise FileFormatError(path, f"the committed demo model '{name}' is missing (see docs/model.md for the "
                                        "command that trains it)")
        models[label] = ContactFlowWorldModel.from_pretrained(path)
        sources[label] = checkpoint_control_source(path)
    return models, sources


def simulate_heldout(config: DemoConfig, embodiment: str, width: int, height: int, root: Path) -> Path:
    """Simulate the held-out scenes of one embodiment at one resolution into a LeRobot dataset."""

    sim = replace(demo_sim_config(width=width, height=height), embodiment=embodiment)
    with LeRobotWriter(root, fps=sim.fps, robot_type=embodiment, overwrite=True) as writer:
        for i in tqdm(range(config.episodes_per_embodiment), desc=f"simulate {embodiment} {width}x{height}",
                      disable=not config.progress):
            seed = config.heldout_seed(i)
            writer.add_episode(simulate_episode(sim, seed, episode_id=f"{embodiment}_{seed}"))
    return root


def _fmt(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def extraction_table(scores: dict):
    cols = [("episodes", "episodes", 0), ("precision_at_1cm", "P@1cm", 3), ("recall_at_1cm", "R@1cm", 3),
            ("f1_at_1cm", "F1@1cm", 3), ("f1_at_5mm", "F1@5mm", 3),
            ("onset_frame_error_abs_mean", "onset err (frames)", 2),
            ("release_frame_error_abs_mean", "release err (frames)", 2),
            ("displacement_error_mm", "disp. err (mm)", 2)]
    rows = []
    for emb, s in scores.items():
        rows.append([emb] + [_fmt(s.get(k), d) if not isinstance(s.get(k), int) else str(s.get(k))
                             for k, _, d in cols])
    return SimpleTable("Contact-flow extraction vs. simulator ground truth (oracle masks)",
                       ["embodiment"] + [c[1] for c in cols], rows,
                       "Scored against the dense ground-truth contact patch; precision/recall at a distance "
                       "threshold, onset/release = first/last contact frame error.")


def rollout_table(title: str, result: dict, note: str):
    def with_ci(r, k, d):
        ci = (r.get("ci95") or {}).get(k)
        return _fmt(r[k], d) + (f" [{ci['ci_low']:.{d}f}, {ci['ci_high']:.{d}f}]" if ci else "")

    rows = [[name, with_ci(r, "psnr_masked", 2), with_ci(r, "ssim_masked", 3), with_ci(r, "object_found", 2),
             with_ci(r, "centroid_error_px", 1), with_ci(r, "object_iou", 2), str(r["clips"])]
            for name, r in result["per_model"].items()]
    return SimpleTable(title, ["model", "PSNR, agent masked (dB)", "SSIM, agent masked", "object found (frames)",
                               "centroid error (px, found frames)", "object mask IoU", "clips"], rows,
                       note + " Object columns: the validated tracker (metrics.object_track; appearance from "
                              "the real frame 0 and its mask): the fraction of frames where the object is found, "
                              "its centroid error where found, and the mask IoU (0 where not found); [95% CI] "
                              "over clips. The robot is absent from rollouts by design: the model imagines the "
                              "scene, and every score leaves the robot's pixels out.")


def _clip_entries(embodiment: str, result: dict, fps: float) -> list:

    entries = []
    for eid, vids in result.get("videos", {}).items():
        gt = vids["gt"]
        videos = {"ground truth": gt}
        per_frame = {}
        for name, pred in vids.items():
            if name in ("gt", "flow", "camera"):
                continue
            videos[name] = pred
            per_frame[f"psnr {name}"] = [float(v) for v in psnr_frames(pred[1:], gt[1:], None)]
        videos["contact flow (trail)"] = overlay(gt, vids["flow"], mode="trail", camera=vids["camera"])
        row = next(r for r in result["per_clip"] if r["episode_id"] == eid)
        caption = "; ".join(f"{n}: {v['psnr_masked']:.2f} dB" for n, v in row.items()
                            if isinstance(v, dict))
        entries.append(ClipEntry(f"{embodiment}: {eid}", videos, per_frame, caption, fps))
    return entries


def run_demo(config: DemoConfig, extra_sections: Callable[[Path], tuple[list[str], dict]] | None = None) -> dict:
    """Run the demo; returns the content of ``report.json``.

    ``extra_sections(out)``, when given, runs after the rollouts and returns HTML sections for the
    report (images under ``out/report/assets``) and entries for ``report.json``: how the command
    adds the propose-imagine-verify-act section, which lives in a layer the demo does not import.
    """

    torch.set_num_threads(max(1, min(2, torch.get_num_threads())))
    t_start = time.perf_counter()
    out = config.out
    _prepare_out(out)
    models, sources = load_demo_models(config)
    preset = next(iter(models.values())).preset
    timings, extraction, rollouts, clips = {}, {}, {}, []
    window = {"start": 12, "num_frames": 17}
    for emb in config.embodiments:
        t0 = time.perf_counter()
        model_data = simulate_heldout(config, emb, preset.width, preset.height, out / "data" / f"{emb}_{preset.width}")
        ext_w, ext_h = config.extraction_size
        ext_data = simulate_heldout(config, emb, ext_w, ext_h, out / "data" / f"{emb}_{ext_w}")
        timings[f"simulate_{emb}_s"] = time.perf_counter() - t0
        logger.info("%s: simulated in %.0f s", emb, timings[f"simulate_{emb}_s"])

        t0 = time.perf_counter()
        summary = run_extraction(ExtractJob(dataset=str(ext_data), out=str(out / "extraction" / emb), score=True),
                                 workers=1, progress=config.progress).to_dict()
        extraction[emb] = {**summary.get("score", {}).get(emb, {}), "status": summary["status"],
                           "not_done": summary["not_done"]}
        timings[f"extract_{emb}_s"] = time.perf_counter() - t0
        logger.info("%s: extracted in %.0f s", emb, timings[f"extract_{emb}_s"])

        t0 = time.perf_counter()
        result = evaluate_demo(models, model_data, start=window["start"], num_frames=window["num_frames"],
                               steps=config.imagine_steps, seed=config.seed, progress=config.progress,
                               keep_videos=config.videos, control_sources=sources, decodes=tuple(config.decodes),
                               flow_dir=out / "extraction" / emb / "flows")
        clips += _clip_entries(emb, result, 8.0)
        result.pop("videos", None)
        rollouts[emb] = result
        timings[f"imagine_evaluate_{emb}_s"] = time.perf_counter() - t0
        logger.info("%s: imagined and scored in %.0f s", emb, timings[f"imagine_evaluate_{emb}_s"])

    train_emb = config.embodiments[0]
    steps = steps_label(models, config.imagine_steps, "sampling step")
    tables = [extraction_table(extraction),
              rollout_table(f"Rollouts on held-out {train_emb} scenes (the training embodiment)", rollouts[train_emb],
                            f"frames {window['start'] + 1}..{window['start'] + window['num_frames'] - 1} of each clip, "
                            f"{steps}, imagined from the extracted contact flow; "
                            "metrics outside the robot mask.")]
    for emb in config.embodiments[1:]:
        tables.append(rollout_table(f"Embodiment transfer: models trained on {train_emb} only, evaluated on {emb}",
                                    rollouts[emb], "Same models, same protocol; the contact flow comes from the "
                                                   "other embodiment's gripper."))
    timings["total_s"] = time.perf_counter() - t_start
    report = {
        "settings": {"quick": config.quick, "seed": config.seed, "episodes_per_embodiment":
                     config.episodes_per_embodiment, "embodiments": list(config.embodiments),
                     "imagine_steps": {n: m.resolve_steps(config.imagine_steps) for n, m in models.items()},
                     "decodes": list(config.decodes),
                     "model_resolution": [preset.width, preset.height],
                     "extraction_resolution": list(config.extraction_size), "window": window,
                     "seeds": [config.heldout_seed(i) for i in range(config.episodes_per_embodiment)]},
        "extraction": extraction,
        "rollouts": rollouts,
        "timings": timings,
    }
    sections, extra = [], {}
    if extra_sections is not None:
        t_extra = time.perf_counter()
        sections, extra = extra_sections(out)
        timings["extra_sections_s"] = time.perf_counter() - t_extra
        timings["total_s"] = time.perf_counter() - t_start
    report.update(extra)
    html = write_report(out / "report", "contactflow demo: contact flow in simulation", tables, clips,
                        sections=sections,
                        notes=[f"Held-out scenes (seeds {report['settings']['seeds']}) on "
                               f"{', '.join(config.embodiments)}; demo models trained on {train_emb} only. "
                               f"Total time {timings['total_s']:.0f} s."])

    report = json_ready(report)  # an object never found has no centroid: null, not NaN
    atomic_write_json(out / "report.json", report)
    report["report_html"] = str(html)
    return report
