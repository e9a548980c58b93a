"""Validation rollouts during training: imagine held-out windows, score them, keep the clips.

Every ``validate_every`` steps the model imagines the first window of each held-out episode
(``validation_episodes``; at most ``validation_clips``) with ``validation_steps`` sampler steps and
seed 0, from the window's real first frame and its control (the same processor as training), and
scores frames 1..T-1 against the real ones with the agent-masked PSNR and SSIM of
``contactflow.metrics`` (valid region = NOT the agent mask). Few steps and few clips: a progress
signal to watch, not the benchmark (``contactflow benchmark``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from contactflow.metrics.masked import psnr_frames, ssim_frames, valid_from_agent
from contactflow.model.configuration_train import TrainConfig
from contactflow.model.dataset import ContactFlowClipDataset


@dataclass
class ValidationResult:
    """One validation pass.

    Attributes:
        psnr_masked: mean over clips of the clip-mean agent-masked PSNR (dB), frames 1..T-1.
        ssim_masked: the same for SSIM.
        clips: clip name -> (real, imagined) (T, H, W, 3) uint8.
    """

    psnr_masked: float
    ssim_masked: float
    clips: dict

    def scalars(self) -> dict[str, float]:
        return {"val/psnr_masked": self.psnr_masked, "val/ssim_masked": self.ssim_masked,
                "val/clips": float(len(self.clips))}


def validation_dataset(config: TrainConfig) -> tuple[ContactFlowClipDataset, list[int]] | None:
    """The held-out windows (the first of each validation episode), or None when validation is off."""
    if not config.validate_every:
        return None
    data = ContactFlowClipDataset(replace(config.data, episodes=list(config.validation_episodes),
                                          cache_windows=True, latents_dir=None))
    first: dict[str, int] = {}
    for i, (eid, _) in enumerate(data.windows):
        first.setdefault(eid, i)
    return data, list(first.values())[: max(1, int(config.validation_clips))]


def validate(model, data: ContactFlowClipDataset, indices: list[int], steps: int) -> ValidationResult:
    """Imagine and score the held-out windows ``indices`` of ``data`` (see the module docstring)."""
    psnrs, ssims, clips = [], [], {}
    for i in indices:
        w = data.window(i)
        pred = model.imagine(w["rgb"][0], w["control"], steps=steps, seed=0)
        valid = valid_from_agent(w["agent_mask"][1:])
        psnrs.append(float(np.mean(psnr_frames(pred[1:], w["rgb"][1:], valid))))
        ssims.append(float(np.mean(ssim_frames(pred[1:], w["rgb"][1:], valid))))
        clips[f"{w['episode_id']}@{w['start']}"] = (w["rgb"], pred)
    return ValidationResult(float(np.mean(psnrs)), float(np.mean(ssims)), clips)


def filmstrip(real: np.ndarray, imagined: np.ndarray, frames: int = 5) -> np.ndarray:
    """(2H, frames * W, 3) uint8: real frames on top, imagined below, ``frames`` evenly spaced."""
    picks = np.linspace(0, len(real) - 1, min(frames, len(real))).round().astype(int)
    return np.concatenate([np.concatenate(list(real[picks]), axis=1),
                           np.concatenate(list(imagined[picks]), axis=1)], axis=0)
