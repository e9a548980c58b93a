"""The masked flow-matching loss on the latent grid.

Per-pixel weight (DESIGN.md, paper Sec. 3.1): ``(1 - agent_mask) * c`` where ``c`` is the contact
confidence ``w`` on pixels that hold a contact point and 1 elsewhere, so the actor's pixels never
count and low-confidence contact regions count less. The map is reduced to the latent grid as the
Wan VAE groups frames: latent frame 0 from pixel frame 0 alone, latent frame k from pixel frames
4k-3 .. 4k; inside a group and over each s x s pixel block the weights are averaged
(``reduce="mean"``, a latent cell counts in proportion to its unmasked pixels) or the minimum is
taken (``reduce="min"``: any agent pixel masks the whole cell). Latent frame 0 is the clean
conditioning latent z0 and always gets weight 0.
"""

from __future__ import annotations

import torch

from contactflow.core.errors import ValidationError
from contactflow.model.configuration_contactflow import check_clip_frames

REDUCTIONS = ("mean", "min")


def pixel_weights(agent_mask: torch.Tensor, control: torch.Tensor | None = None,
                  object_mask: torch.Tensor | None = None, object_weight: float = 1.0) -> torch.Tensor:
    """(B, T, H, W) weights ``(1 - agent) * (w where a contact point exists else 1)``, times
    ``object_weight`` on the manipulated object's pixels.

    Args:
        agent_mask: (B, T, H, W) bool/float, 1 on the actor.
        control: optional (B, 7, T, H, W) control video; channel 6 is the confidence w (0 = no point).
        object_mask: optional (B, T, H, W) bool/float, 1 on the manipulated object.
        object_weight: loss weight of the object's pixels relative to the rest of the scene (1 = plain).
    """
    weights = 1.0 - agent_mask.float()
    if object_mask is not None and object_weight != 1.0:
        weights = weights * (1.0 + (float(object_weight) - 1.0) * object_mask.float())
    if control is not None:
        w = control[:, 6].float()
        weights = weights * torch.where(w > 0, w, torch.ones_like(w))
    return weights


def latent_weights(weights: torch.Tensor, temporal_factor: int, spatial_factor: int,
                   reduce: str = "mean") -> torch.Tensor:
    """Reduce (B, T, H, W) pixel weights to (B, 1, T', H/s, W/s) latent weights, frame 0 zeroed."""
    if reduce not in REDUCTIONS:
        raise ValidationError("loss_reduce", f"one of {REDUCTIONS}", repr(reduce))
    B, T, H, W = weights.shape
    f, s = temporal_factor, spatial_factor
    check_clip_frames(T, f, "loss weights frames")
    if H % s or W % s:
        raise ValidationError("loss weights", f"height and width multiples of {s}", f"{H}x{W}")
    groups = torch.cat([weights[:, :1].repeat(1, f, 1, 1), weights[:, 1:]], dim=1)  # (B, f T', H, W)
    groups = groups.reshape(B, -1, f, H // s, s, W // s, s)
    if reduce == "mean":
        lat = groups.mean(dim=(2, 4, 6))
    else:
        lat = groups.amin(dim=(2, 4, 6))
    lat = lat.clone()
    lat[:, 0] = 0.0
    return lat.unsqueeze(1)


def masked_mse(prediction: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted mean squared error.

    Args:
        prediction, target: (B, C, T', H', W').
        weights: (B, 1, T', H', W') latent weights (see :func:`latent_weights`).

    Returns:
        scalar: ``sum(w (pred - target)^2) / (C sum(w))``.
    """
    err = (prediction.float() - target.float()).pow(2) * weights
    denom = weights.sum() * prediction.shape[1]
    return err.sum() / denom.clamp_min(1e-8)
