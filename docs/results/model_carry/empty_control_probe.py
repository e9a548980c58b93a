"""With an empty control (what a missed grasp's anticipated contact flow looks like), does a
contact-flow demo model still move the cube? (issue 17, session 11)

On the 30 held-out Panda clips of the transfer table, each model imagines from the real first
frame with an all-zero control video; the tracker (``contactflow.metrics.object_track``) finds the
cube in the last 5 frames, and the distance (px at 64x64) of its mean position there from the
cube's true position in the first frame is reported (clips where it is found at least once).

usage: python empty_control_probe.py PANDA_HELDOUT OUT.md NAME=DIR ...
"""

import sys

import numpy as np
import torch

from contactflow.demo.carry import carry_clips
from contactflow.metrics.object_track import track_from_masks, track_object
from contactflow.model.world_model import ContactFlowWorldModel

torch.set_num_threads(2)
heldout, out = sys.argv[1:3]
clips = carry_clips(heldout, 64, 64, max_clips=30)
lines = ["| model | cube found, last 5 frames | moved from its start (px), mean | median | clips |",
         "|---|---|---|---|---|"]
for spec in sys.argv[3:]:
    name, path = spec.split("=", 1)
    m = ContactFlowWorldModel.from_pretrained(path)
    moved, found = [], []
    for i in range(0, len(clips), 8):
        chunk = clips[i:i + 8]
        empty = np.zeros_like(np.stack([c["control"] for c in chunk]))
        for c, p in zip(chunk, m.imagine(np.stack([c["rgb"][0] for c in chunk]), empty, seed=i)):
            track = track_object(p, c["appearance"], exclude=c["exclude"])
            start = track_from_masks(c["object_masks"][:1]).centroid[0]
            last = [t for t in range(len(p) - 5, len(p)) if track.found[t]]
            found.append(len(last) / 5)
            if last and np.isfinite(start).all():
                moved.append(float(np.linalg.norm(track.centroid[last].mean(0) - start)))
    lines.append(f"| {name} | {np.mean(found):.2f} | {np.mean(moved):.1f} | {np.median(moved):.1f} | {len(moved)} |")
    print(lines[-1], flush=True)
open(out, "w").write("\n".join(lines) + "\n")
