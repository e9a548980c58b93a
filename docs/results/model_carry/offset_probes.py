"""Why the imagined cube sits low on the unseen gripper (issue 17, session 11): probes of the
contact-flow demo models on the same 30 held-out clips per embodiment as the transfer table.

Per model, the signed centroid offset (prediction minus truth, px at 64x64, +y = lower in the
image; ``contactflow.metrics.object_track``) and the centroid error, over every frame where the
tracker finds the cube in both, for:

- ``as is``: the held-out clips with their ground-truth contact patch (the table's setting);
- ``robot painted grey``: the conditioning frame's robot pixels set to the table's grey (does the
  model read the robot's appearance?);
- ``patch cut at -9 mm`` / ``at 0 mm`` (Kuka only): the contact patch without its points more
  than 9 mm / 0 mm below the cube's centre (the Panda's patch reaches 9 mm below it, the
  WSG50's 24 mm: does the model read the patch's extent?);
- ``shifted up k px`` (upper bound of removing the offset, not a method): the prediction moved up
  by k pixels after imagining, scored with the same tracker (detection, centroid, IoU);
- Panda clips simulated with the grasp point moved by -16 mm / +8 mm (``demo-model data
  --grasp-height``), when given (the contact patch 8 mm lower / 4 mm higher on the cube).

And, from the simulator, the mean height of the ground-truth contact patch above the cube's
centre while it is touched (6 episodes per embodiment).

usage: python offset_probes.py OUT.json PANDA_HELDOUT KUKA_HELDOUT [PANDA_LOW PANDA_HIGH] --model NAME=DIR ...
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np
import torch

import contactflow.model.dataset as dataset
from contactflow.demo.carry import carry_clips, json_ready, score_clip
from contactflow.demo.scenes import demo_sim_config
from contactflow.metrics.object_track import track_from_masks, track_object
from contactflow.model.world_model import ContactFlowWorldModel
from contactflow.sim.runner import simulate_episode

torch.set_num_threads(2)
TABLE_GREY = 153  # demo_sim_config: table_gray 0.6
args = sys.argv[1:]
split = args.index("--model")
out, data = args[0], args[1:split]
models = dict(s.split("=", 1) for s in args[split + 1:] if s != "--model")
panda, kuka = data[0], data[1]
grasp_sets = {"Panda, grasp -16 mm": data[2], "Panda, grasp +8 mm": data[3]} if len(data) >= 4 else {}

_flow = dataset.ContactFlowClipDataset._flow
CUT: list[float | None] = [None]


def _cut_flow(self, episode):
    """The episode's ground-truth flow without the points more than CUT m below the object's centre."""
    flow = _flow(self, episode)
    if CUT[0] is None:
        return flow
    poses = next(iter(episode.objects.values())).poses
    return flow.select(flow.positions[:, 2] - poses[flow.frame_index, 2, 3] >= -CUT[0])


dataset.ContactFlowClipDataset._flow = _cut_flow


def imagine(model, clips, paint=False):
    preds = []
    for i in range(0, len(clips), 8):
        chunk = clips[i:i + 8]
        first = np.stack([c["rgb"][0].copy() for c in chunk])
        if paint:
            for k, c in enumerate(chunk):
                first[k][c["agent_mask"][0]] = TABLE_GREY
        preds.extend(model.imagine(first, np.stack([c["control"] for c in chunk]), seed=i))
    return preds


def offsets(preds, clips) -> dict:
    d = []
    for c, p in zip(clips, preds):
        tr, gt = track_object(p, c["appearance"], exclude=c["exclude"]), track_from_masks(c["object_masks"])
        ok = tr.found & gt.found
        ok[0] = False  # frame 0 is given
        d.append(tr.centroid[ok] - gt.centroid[ok])
    d = np.concatenate(d)
    return {"frames": len(d), "offset_x_px": float(d[:, 0].mean()), "offset_y_px": float(d[:, 1].mean()),
            "centroid_error_px": float(np.linalg.norm(d, axis=1).mean())}


def clip_scores(preds, clips) -> dict:
    rows = [score_clip(p, c)[0] for p, c in zip(preds, clips)]
    return {k: float(np.nanmean([r[k] for r in rows])) for k in ("detection_rate", "centroid_error_px", "iou",
                                                                  "centroid_offset_y_px")}


def contact_height(embodiment: str, seeds=range(1000, 1006)) -> float:
    cfg = replace(demo_sim_config(), embodiment=embodiment)
    rel = []
    for seed in seeds:
        ep = simulate_episode(cfg, seed)
        gt, poses = ep.ground_truth["contact_patch"], next(iter(ep.objects.values())).poses
        rel += [gt.points[gt.offsets[t]:gt.offsets[t + 1], 2].mean() - poses[t][2, 3]
                for t in range(len(poses)) if gt.offsets[t + 1] > gt.offsets[t]]
    return float(np.mean(rel))


result = {"contact_patch_above_cube_centre_m": {e: contact_height(e) for e in ("panda", "kuka_wsg50")},
          "models": models, "probes": {}}
md = ["contact patch above the cube's centre (simulator, 6 episodes): "
      + ", ".join(f"{e} {1000 * v:.1f} mm" for e, v in result["contact_patch_above_cube_centre_m"].items()), "",
      "| model | probe | frames | offset x (px) | offset y (px, + = lower) | centroid error (px) |",
      "|---|---|---|---|---|---|"]
shift_md = ["| model | Kuka prediction shifted up | object found | centroid error (px) | offset y (px) | mask IoU |",
            "|---|---|---|---|---|---|"]
base = {"Panda": carry_clips(panda, 64, 64, max_clips=30), "Kuka": carry_clips(kuka, 64, 64, max_clips=30)}
grasp = {k: carry_clips(v, 64, 64, max_clips=30) for k, v in grasp_sets.items()}
for name, path in models.items():
    m = ContactFlowWorldModel.from_pretrained(path)
    probes = {}
    for label, clips in {**base, **grasp}.items():
        preds = imagine(m, clips)
        probes[f"{label}, as is"] = offsets(preds, clips)
        if label == "Kuka":
            result.setdefault("shifted", {})[name] = {}
            for k in (0, 1, 2, 3):
                shifted = [np.concatenate([p[:1], np.roll(p[1:], -k, axis=1)]) for p in preds]
                result["shifted"][name][k] = s = clip_scores(shifted, clips)
                shift_md.append(f"| {name} | {k} px | {s['detection_rate']:.2f} | {s['centroid_error_px']:.2f} | "
                                f"{s['centroid_offset_y_px']:+.2f} | {s['iou']:.3f} |")
        if label in base:
            probes[f"{label}, robot painted grey"] = offsets(imagine(m, clips, paint=True), clips)
    for cut in (0.009, 0.0):
        CUT[0] = cut
        clips = carry_clips(kuka, 64, 64, max_clips=30)
        probes[f"Kuka, patch cut at {-round(1000 * cut)} mm"] = offsets(imagine(m, clips), clips)
    CUT[0] = None
    result["probes"][name] = probes
    for probe, o in probes.items():
        md.append(f"| {name} | {probe} | {o['frames']} | {o['offset_x_px']:+.2f} | {o['offset_y_px']:+.2f} | "
                  f"{o['centroid_error_px']:.2f} |")
    print("\n".join(md[-len(probes):]), flush=True)
text = ("\n".join(md) + "\n\nUpper bound of removing the offset (per-clip means, 30 Kuka clips):\n\n"
        + "\n".join(shift_md) + "\n")
json.dump(json_ready(result), open(out, "w"), indent=1)
open(out.replace(".json", ".md"), "w").write(text)
print(text)
