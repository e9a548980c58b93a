"""How much of the ground-truth contact patch a depth pointmap can show at all, on sim_hand sets:
the ceiling of any extraction that takes its contact points from the object's visible pixels
(``object_points="pointmap"``, the human pipeline's default for the simulated hand).

Per episode and frame with ground-truth contact: the fraction of patch points within 5 mm of a
point of the (noise-free) depth pointmap inside the object's mask, pooled over frames; then the
mean over episodes with a 95% bootstrap CI.

Usage: python -m benchmarks.sim_hand_visibility DATA_DIR [--limit N]   (DATA_DIR/sim_hand_<task>/)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from contactflow.core.transforms import transform_points
from contactflow.data.lerobot import LeRobotDataset


def visible_fraction(episode, radius: float = 0.005) -> float | None:
    """Pooled fraction of the episode's patch points that the pointmap shows (None: no contact)."""
    gt = episode.ground_truth["contact_patch"]
    if gt.coordinate_frame != "world":
        gt = gt.to_world()
    st = episode.camera_stream(None)
    ids = st.label_ids(f"object/{episode.metadata['object']}")
    seen, total = 0, 0
    for t in np.flatnonzero(gt.counts > 0):
        g = gt.frame_points(int(t))[:, :3]
        pm = st.camera.depth_to_pointmap(np.asarray(st.depth[t], np.float32))[np.isin(st.segmentation[t], ids)]
        pm = transform_points(st.camera.T_world_cam, pm[np.isfinite(pm).all(1)].astype(np.float64))
        total += len(g)
        if len(pm):
            seen += int((cKDTree(pm).query(g, k=1)[0] <= radius).sum())
    return None if total == 0 else seen / total


def main(data: Path, limit: int | None) -> dict:
    rng = np.random.default_rng(0)
    out = {}
    for task_dir in sorted(data.glob("sim_hand_*")):
        if not (task_dir / "meta" / "info.json").is_file():  # not a (finished) dataset
            continue
        ds = LeRobotDataset(str(task_dir))
        n = len(ds.episode_ids) if limit is None else min(limit, len(ds.episode_ids))
        fr = [f for f in (visible_fraction(ds.load_episode(i)) for i in range(n)) if f is not None]
        if not fr:
            out[task_dir.name] = {"episodes_with_contact": 0}
            continue
        boot = [np.mean(rng.choice(fr, len(fr))) for _ in range(1000)]
        out[task_dir.name] = {"episodes_with_contact": len(fr), "visible_fraction_at_5mm": float(np.mean(fr)),
                              "ci95": [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))]}
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    lim = int(args[args.index("--limit") + 1]) if "--limit" in args else None
    print(json.dumps(main(Path(args[0]), lim), indent=2))
