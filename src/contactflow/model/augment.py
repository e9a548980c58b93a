"""Training-time augmentation of the rasterized control: the contact footprint's extent.

One gripper at one grasp height leaves a footprint of one shape: a model trained on it can read
the footprint's extent as where the object is (measured on the demo models: the Kuka-WSG50's
pads are taller than the Panda's, their contact patch reaches 15 mm further down the cube, and
the imagined cube sits ~2 px low; cutting the Kuka patch to the Panda's extent halves that).
:func:`jitter_footprint` cuts each chosen clip's footprint by a random half-plane or smears it by
1-4 px in a random direction, the same in every frame of the clip, so the footprint's extent stops
being a constant of the training embodiment. Draws use the global torch RNG (resumable, as the
rest of the training draws).
"""

from __future__ import annotations

import math

import torch

from contactflow.core.errors import ValidationError

MIN_KEEP = 0.5
"""A cut keeps at least this fraction of each frame's footprint (a uniform draw in [MIN_KEEP, 1])."""
MAX_GROW_PX = 4
"""A grow smears the footprint by k = 1..MAX_GROW_PX pixels along a random direction (copies shifted
by 1..k px, rounded to the pixel grid); enough to cover the Kuka-WSG50's patch, ~3 px longer."""


def _shifted(x: torch.Tensor, dy: int, dx: int) -> torch.Tensor:
    """(C, T, H, W) moved by (dy, dx) pixels, the uncovered rows / columns empty (no wrap-around)."""
    out = torch.zeros_like(x)
    H, W = x.shape[-2:]
    out[..., max(dy, 0):H + min(dy, 0), max(dx, 0):W + min(dx, 0)] = \
        x[..., max(-dy, 0):H + min(-dy, 0), max(-dx, 0):W + min(-dx, 0)]
    return out


def jitter_footprint(control: torch.Tensor, probability: float) -> torch.Tensor:
    """Cut or grow the footprint of a (B, 7, T, H, W) control video, per clip with ``probability``.

    A cut draws a direction ``u`` in the image plane and a fraction ``q`` in [MIN_KEEP, 1) and,
    in every frame, zeroes the footprint pixels beyond the ``q`` quantile of their projection on
    ``u``. A grow (half of the chosen clips) adds copies of the footprint shifted by 1..k px along
    ``u`` (k drawn in 1..MAX_GROW_PX) where the pixels are empty (the copied values: the nearest
    shift's point). Frames without contact stay empty. Returns a new tensor; ``control`` is not
    modified.
    """
    if control.ndim != 5 or control.shape[1] != 7:
        raise ValidationError("control", "(B, 7, T, H, W)", f"{tuple(control.shape)}")
    if not 0.0 <= probability <= 1.0:
        raise ValidationError("control_augment", "a probability in [0, 1]", repr(probability))
    if probability == 0.0:
        return control
    B, _, T, H, W = control.shape
    out = control.clone()
    chosen = torch.rand(B) < probability
    grow = torch.rand(B) < 0.5
    angle = torch.rand(B) * 2 * math.pi
    keep = MIN_KEEP + (1 - MIN_KEEP) * torch.rand(B)
    shift = torch.randint(1, MAX_GROW_PX + 1, (B,))
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32),
                            indexing="ij")
    for b in torch.nonzero(chosen).flatten().tolist():
        c, s = math.cos(float(angle[b])), math.sin(float(angle[b]))
        if bool(grow[b]):
            for k in range(1, int(shift[b]) + 1):
                dx, dy = round(k * c), round(k * s)
                if dx == 0 and dy == 0:
                    continue
                moved = _shifted(control[b], dy, dx)
                fill = ~out[b].ne(0).any(dim=0) & moved.ne(0).any(dim=0)
                out[b] = torch.where(fill[None], moved, out[b])
            continue
        proj = xs * c + ys * s  # (H, W)
        occupied = control[b].ne(0).any(dim=0)  # (T, H, W)
        for t in range(T):
            here = occupied[t]
            if not bool(here.any()):
                continue
            limit = torch.quantile(proj[here], float(keep[b]))
            out[b, :, t] = out[b, :, t] * ~(here & (proj > limit))
    return out


def hide_first_frame_object(video: torch.Tensor, object_mask: torch.Tensor, probability: float) -> torch.Tensor:
    """For a model with a reference frame: per clip with ``probability``, paint the object out of the
    first frame (its pixels, grown by one, filled with the mean colour of the frame's other pixels),
    as when the robot hides it there, so that the object's look can only come from the reference
    frame. The measured need: the demo model fine-tuned with a reference frame but no such clips
    left its imagined object unchanged by the reference (about 1 grey level of 255).

    Args:
        video: (B, 3, T, H, W) clip in [-1, 1].
        object_mask: (B, T, H, W) the object's pixels (1 = object).
        probability: chance per clip (global torch RNG: resumable).

    Returns:
        (B, 3, 1, H, W) first frames, the chosen ones edited; ``video`` is not modified.
    """
    if not 0.0 <= probability <= 1.0:
        raise ValidationError("first_frame_object_dropout", "a probability in [0, 1]", repr(probability))
    first = video[:, :, :1].clone()
    chosen = torch.rand(video.shape[0]) < probability
    grown = torch.nn.functional.max_pool2d(object_mask[:, :1].float(), 3, stride=1, padding=1) > 0  # (B, 1, H, W)
    for b in torch.nonzero(chosen).flatten().tolist():
        hole = grown[b, 0]
        if not bool(hole.any()) or bool(hole.all()):
            continue
        fill = first[b, :, 0][:, ~hole].mean(dim=1)  # (3,)
        first[b, :, 0][:, hole] = fill[:, None]
    return first
