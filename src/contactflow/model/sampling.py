"""Sampling: the control video a model is conditioned on, and the flow-matching Euler loop of
``imagine`` (Wan's sign and time convention, ``contactflow.model.flow_matching``) with
classifier-free guidance on the control.
"""

from __future__ import annotations

import numpy as np
import torch

from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.core.raster import rasterize
from contactflow.model import flow_matching as fm
from contactflow.model.decoding import frame_tensor
from contactflow.model.processor_contactflow import frames_to_unit


def control_video(contact_flow, height: int, width: int, camera=None, splat_radius: int = 0) -> torch.Tensor:
    """(K, 7, T, H, W) float32 control from ContactFlow(s) or a control array; checks the size."""
    flows = contact_flow if isinstance(contact_flow, (list, tuple)) else [contact_flow]
    videos = []
    for i, f in enumerate(flows):
        if isinstance(f, ContactFlow):
            cam = camera if camera is not None else f.camera
            if cam is not None and abs(cam.width * height - cam.height * width) > 0.01 * cam.height * width:
                # rasterizing would stretch the camera to the frame; training crops (the processor)
                raise ValidationError(f"contact_flow[{i}].camera", f"a camera with the frame's aspect ratio "
                                      f"({width}x{height}); give raw inputs to WorldModel.imagine "
                                      "(contactflow.load_world_model), whose processor crops as training did",
                                      f"a {cam.width}x{cam.height} camera")
            v = rasterize(f, height, width, camera=camera, splat_radius=splat_radius).video
        else:
            v = f.detach().cpu().numpy() if isinstance(f, torch.Tensor) else np.asarray(f, np.float32)
        v = np.asarray(v, np.float32)
        if v.ndim == 4:
            v = v[None]
        if v.ndim != 5 or v.shape[2] != 7:
            raise ValidationError(f"contact_flow[{i}]", "a ContactFlow or a (T, 7, H, W) control video",
                                  f"shape {v.shape}")
        if v.shape[-2:] != (height, width):
            raise ValidationError(f"contact_flow[{i}]", f"a control video of {height}x{width} (the first frame)",
                                  f"{v.shape[-2]}x{v.shape[-1]}")
        videos.append(v)
    T = {v.shape[1] for v in videos}
    if len(T) != 1:
        raise ValidationError("contact_flow", "candidates with one frame count", f"frame counts {sorted(T)}")
    control = torch.from_numpy(np.concatenate(videos, 0)).permute(0, 2, 1, 3, 4).contiguous()
    return control


@torch.no_grad()
def sample_latents(model, first_frame: np.ndarray, control: torch.Tensor, prompt: str | None = None,
                   steps: int = 30, guidance: float = 1.0, seed: int = 0, control_scale: float = 1.0,
                   reference: np.ndarray | None = None) -> torch.Tensor:
    """Sample (K, z, T', H', W') latents of the clips that follow ``first_frame`` under ``control``.

    Args:
        model: a ContactFlowWorldModel.
        first_frame: (H, W, 3) uint8, sized for the model (``check_clip_size``), or (K, H, W, 3):
            one first frame per candidate.
        control: (K, 7, T, H, W) float32 control video (:func:`control_video`).
        guidance: ``v_uncond + g (v_cond - v_uncond)`` with the control zeroed for ``v_uncond``.
        seed: noise seed (same seed, same result).
        reference: for a model with ``preset.reference_frame``: the reference frame, shaped as
            ``first_frame`` (None: the first frame itself); ignored by other models.

    Returns:
        The final latents; latent frame 0 is the first frame's own (``z0``).
    """
    K, _, T = control.shape[:3]
    H, W = first_frame.shape[-3:-1]
    device = model.device
    if reference is not None and np.shape(reference) != np.shape(first_frame):
        raise ValidationError("reference_frame", f"an image shaped as the first frame {np.shape(first_frame)}",
                              f"shape {np.shape(reference)}")
    if first_frame.ndim == 4:  # one first frame per candidate: (K, H, W, 3)
        def unit(f):
            return frames_to_unit(f).permute(0, 3, 1, 2)[:, :, None].to(device)
        cond = model.first_frame_latents(unit(first_frame), T, None if reference is None else unit(reference))
    else:
        ref = None if reference is None else frame_tensor(reference).to(device)
        cond1 = model.first_frame_latents(frame_tensor(first_frame).to(device), T, ref)
        cond = {k: v.expand(K, *v.shape[1:]) for k, v in cond1.items()}
    text = model.encode_prompt([prompt or ""]).expand(K, -1, -1)
    control = control.to(device)
    shape = (K, *model.preset.latent_shape(T, H, W))
    gen = torch.Generator().manual_seed(int(seed))
    x = torch.randn(shape, generator=gen).to(device)
    model.scheduler.set_timesteps(steps, device=device)
    for t in model.scheduler.timesteps:
        sigma = (t / fm.NUM_TRAIN_TIMESTEPS).expand(K).to(device)
        v = model.velocity(x, sigma, cond, text, control, control_scale)
        if guidance != 1.0:
            v_u = model.velocity(x, sigma, cond, text, torch.zeros_like(control), control_scale)
            v = v_u + guidance * (v - v_u)
        x = model.scheduler.step(v, t, x, return_dict=False)[0]
    return model.from_model_space(x, cond["z0"])
