"""Embodiment invariance: the same object motion executed by two embodiments should give nearly
the same contact flow. Pairs the episodes of two extraction runs by position (datasets simulated
with the same seed: same scene, object and motion) and reports the object-frame distance of
their flows (``contactflow.extract.score.object_frame_flow_distance``).

``contactflow study invariance --dataset-a DS_A --out-a OUT_A --dataset-b DS_B --out-b OUT_B [--json]``
"""

from __future__ import annotations

import numpy as np

from contactflow.core.io import load_flow
from contactflow.data.lerobot import LeRobotDataset
from contactflow.extract.robot.output import output_paths
from contactflow.extract.score import object_frame_flow_distance


def invariance(dataset_a: str, out_a: str, dataset_b: str, out_b: str, source: str = "extracted") -> dict:
    """Per-pair and mean object-frame distances between the flows of two runs.

    Args:
        source: ``"extracted"`` (the runs' flow files) or ``"ground_truth"`` (the datasets' own
            contact patches, the floor the extraction is compared with).
    """
    da, db = LeRobotDataset(dataset_a), LeRobotDataset(dataset_b)
    pairs = []
    for i in range(min(len(da), len(db))):
        ea, eb = da.load_episode(i), db.load_episode(i)
        if source == "ground_truth":
            fa, fb = ea.ground_truth.get("contact_patch"), eb.ground_truth.get("contact_patch")
        else:
            pa, pb = output_paths(out_a, ea.episode_id)["flow"], output_paths(out_b, eb.episode_id)["flow"]
            fa = load_flow(pa) if pa.is_file() else None
            fb = load_flow(pb) if pb.is_file() else None
        if fa is None or fb is None or not ea.objects or not eb.objects:
            continue
        oa, ob = next(iter(ea.objects.values())), next(iter(eb.objects.values()))
        if oa.name != ob.name:
            continue
        d = object_frame_flow_distance(fa, oa.poses, fb, ob.poses)
        pairs.append({"index": i, "object": oa.name, **d})
    vals = [p["per_frame_chamfer_mm"] for p in pairs if p["per_frame_chamfer_mm"] is not None]
    patch = [p["patch_chamfer_mm"] for p in pairs if p["patch_chamfer_mm"] is not None]
    return {"pairs": pairs, "source": source, "per_frame_chamfer_mm_mean": float(np.mean(vals)) if vals else None,
            "patch_chamfer_mm_mean": float(np.mean(patch)) if patch else None, "pairs_compared": len(vals)}
