"""How sampled latents become frames (``DECODE_MODES``): ``direct`` VAE decoding, and the two
first-frame decodings for weak VAEs (``first_frame_residual``: the decoded change from the static
clip added to the real first frame; ``first_frame_composite``: the real first frame where the
model shows no change). ``ContactFlowWorldModel.imagine`` documents each mode.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from contactflow.core.errors import ValidationError
from contactflow.model.configuration_contactflow import DECODE_MODES
from contactflow.model.processor_contactflow import frames_to_unit, unit_to_uint8

COMPOSITE_GATE = (0.05, 0.15)  # change (fraction of full intensity) where the gate opens / is fully open
COMPOSITE_GROW = 2  # pixels the gate is grown by (max filter), then smoothed (3x3 mean)


def frame_tensor(first_frame: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (1, 3, 1, H, W) float32 in [-1, 1]."""
    return frames_to_unit(first_frame).permute(2, 0, 1)[None, :, None]


def check_decode_mode(decode: str) -> None:
    if decode not in DECODE_MODES:
        raise ValidationError("decode", " or ".join(repr(m) for m in DECODE_MODES), repr(decode))


def composite_with_first_frame(video: torch.Tensor, static: torch.Tensor, frame: torch.Tensor,
                               gate: tuple[float, float] = COMPOSITE_GATE, grow: int = COMPOSITE_GROW) -> torch.Tensor:
    """Blend the real first frame into a decoded video wherever the video shows no change.

    Args:
        video: (K, 3, T, H, W) decoded prediction in [-1, 1].
        static: (1, 3, T, H, W) decoding of the static clip (the first frame repeated), the VAE's
            own rendering of "nothing moved".
        frame: (1, 3, 1, H, W) the real first frame in [-1, 1].
        gate: the change ``max_c |video - static| / 2`` (so 1 = full intensity range) at which the
            gate starts to open and at which it is fully open; linear in between.
        grow: the gate is dilated by this many pixels (so the edges of a moving object, where the
            change fades, come from the prediction) and smoothed with a 3x3 mean.

    Returns:
        (K, 3, T, H, W): ``g * video + (1 - g) * frame``.
    """
    low, high = gate
    if not 0.0 <= low < high:
        raise ValidationError("gate", "0 <= low < high", f"{gate}")
    change = (video - static).abs().amax(1, keepdim=True) / 2.0
    g = ((change - low) / (high - low)).clamp(0.0, 1.0)
    K, _, T, H, W = g.shape
    g = g.permute(0, 2, 1, 3, 4).reshape(K * T, 1, H, W)
    if grow > 0:
        g = F.max_pool2d(g, 2 * grow + 1, stride=1, padding=grow)
    g = F.avg_pool2d(g, 3, stride=1, padding=1, count_include_pad=False)
    g = g.reshape(K, T, 1, H, W).permute(0, 2, 1, 3, 4)
    return g * video + (1.0 - g) * frame


@torch.no_grad()
def static_reference(model, first_frame: np.ndarray, num_frames: int) -> torch.Tensor:
    """``D(E(S))``, (1, 3, T, H, W) in [-1, 1]: the VAE's rendering of the static clip ``S`` that
    repeats ``first_frame`` for ``num_frames`` frames (what "nothing moved" decodes to)."""
    frame = frame_tensor(first_frame).to(model.device)
    return model.decode_latents(model.encode_video(frame.expand(1, -1, num_frames, -1, -1).contiguous()))


@torch.no_grad()
def render_modes(model, latents: torch.Tensor, first_frame: np.ndarray, decodes: tuple[str, ...],
                 static: torch.Tensor | None = None) -> dict:
    """Decode sampled latents (K, z, T', H', W') under several decodings: ``{mode: (K, T, H, W, 3) uint8}``.

    The latents are decoded once; the static reference (``"first_frame_*"`` modes) is computed
    once or passed in (``static``, from :func:`static_reference`).

    Args:
        model: a ContactFlowWorldModel (its VAE decodes).
        first_frame: (H, W, 3) uint8, the real first frame.
        decodes: modes of ``DECODE_MODES`` (see ``ContactFlowWorldModel.imagine``).
    """
    for d in decodes:
        check_decode_mode(d)
    video = model.decode_latents(latents)  # (K, 3, T, H, W)
    if any(d != "direct" for d in decodes):
        frame = frame_tensor(first_frame).to(video.device)
        if static is None:
            static = static_reference(model, first_frame, video.shape[2])
        static = static.to(video.device)
    out = {}
    for d in decodes:
        if d == "direct":
            v = video
        elif d == "first_frame_residual":
            v = (frame + video - static).clamp(-1.0, 1.0)
        else:
            v = composite_with_first_frame(video, static, frame)
        out[d] = unit_to_uint8(v)
    return out
