"""The human pipeline's distance gate (``ContactConfig.delta_contact_dist``) on sim_hand sets: F1
of the ``oracle_hand_mesh`` pipeline (object from mask + depth) per gate, with and without the
default noise, pooled with 95% bootstrap CIs (``extract.score.aggregate_scores``), episodes and
noise seeds as ``contactflow extract`` uses them (noise seeded by the episode index).

Usage: python -m benchmarks.sim_hand_gate DATA_DIR --gates 0.005,0.01,0.02 [--limit N] [--tasks pick,push]
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from contactflow.data.lerobot import LeRobotDataset
from contactflow.extract.human.contact import ContactConfig
from contactflow.extract.human.pipeline import HumanExtractionConfig, extract_human_episode
from contactflow.extract.score import aggregate_scores, score_flow
from contactflow.sim.noise import DEFAULT_NOISE, apply_sensor_noise


def run(data: Path, gates: list[float], tasks: list[str], limit: int) -> list[dict]:
    rows = []
    for task in tasks:
        ds = LeRobotDataset(str(data / f"sim_hand_{task}"))
        n = min(limit, len(ds.episode_ids))
        scores: dict = {}
        for i in range(n):
            clean = ds.load_episode(i)
            for noise in (None, DEFAULT_NOISE):
                ep = clean if noise is None else apply_sensor_noise(clean, noise, seed=i)
                for g in gates:
                    cfg = HumanExtractionConfig(hand_source="mesh", object_points="pointmap",
                                                objects=(ep.metadata["object"],),
                                                contact=dataclasses.replace(ContactConfig(), delta_contact_dist=g))
                    flow = extract_human_episode(ep, cfg, seed=i).flow
                    key = (g, "default" if noise else "none")
                    scores.setdefault(key, []).append(score_flow(flow, ep.ground_truth["contact_patch"]))
        for (g, noise), sc in sorted(scores.items()):
            s = aggregate_scores(sc)
            rows.append({"task": task, "gate_m": g, "noise": noise, "episodes": len(sc),
                         "f1_at_5mm": s["f1_at_5mm"], "ci95_f1_at_5mm": s["ci95"]["f1_at_5mm"],
                         "f1_at_1cm": s["f1_at_1cm"], "frame_precision": s["frame_precision"],
                         "frame_recall": s["frame_recall"]})
    return rows


if __name__ == "__main__":
    args = sys.argv[1:]

    def opt(name, default):
        return args[args.index(name) + 1] if name in args else default

    out = run(Path(args[0]), [float(x) for x in opt("--gates", "0.005,0.01,0.02").split(",")],
              opt("--tasks", "pick,push").split(","), int(opt("--limit", "30")))
    print(json.dumps(out, indent=1))
