"""Does a reference-frame model use its reference? (`levers_reference_frame.md`)

Usage: python reference_sensitivity.py MODEL HELDOUT_DATASET

Imagines the 30 held-out carry clips twice, in one step: with the episode's frame 0 as the
reference (the scene before the robot came, what `evaluate-carry` gives) and with the window's
own first frame as the reference (no information beyond the first frame). Prints the mean
absolute difference of the two predictions on the object's truth pixels of frames 1-16 (0-255
scale), for the clips whose first frame hides the object and for the others
(`contactflow.demo.carry.FIRST_FRAME_IN_VIEW`). A model that ignores its reference scores 0.
"""

import sys

import numpy as np
import torch

from contactflow.demo.carry import FIRST_FRAME_IN_VIEW, carry_clips
from contactflow.model.world_model import ContactFlowWorldModel

torch.set_num_threads(1)
model = ContactFlowWorldModel.from_pretrained(sys.argv[1])
clips = carry_clips(sys.argv[2], 64, 64, max_clips=30)
first = np.stack([c["rgb"][0] for c in clips])
control = np.stack([c["control"] for c in clips])
with_reference = model.imagine(first, control, steps=1,
                               reference_frame=np.stack([c["reference"] for c in clips])).astype(float)
first_only = model.imagine(first, control, steps=1, reference_frame=first).astype(float)
for part, keep in (("hidden", lambda f: f < FIRST_FRAME_IN_VIEW), ("in view", lambda f: f >= FIRST_FRAME_IN_VIEW)):
    diffs = [np.abs(with_reference[i, 1:] - first_only[i, 1:])[c["object_masks"][1:]].mean()
             for i, c in enumerate(clips) if keep(c["first_frame_object_fraction"]) and c["object_masks"][1:].any()]
    mean = round(float(np.mean(diffs)), 2) if diffs else None
    print(part, len(diffs), "mean |pred(ref = frame 0) - pred(ref = first frame)| on object pixels:", mean)
