"""Pretraining the tiny AutoencoderKLWan of the CPU demo (real presets use Wan's own VAE).

Wan's VAE weights cannot be used at 64x64 on a CPU, and a random VAE decodes noise, so the demo
trains the tiny preset's VAE first as a plain autoencoder: L1 + MSE reconstruction of random
(1 + 4)-frame crops (one latent frame for the causal first frame, one for the next 4 frames, so
both the spatial and the temporal compression are trained) plus a small KL term; afterwards the
per-channel latent mean/std are measured on full clips and stored in the VAE config
(``latents_mean`` / ``latents_std``, what Wan uses to normalize latents). The result is a full
tiny world-model checkpoint (random transformer and branch, trained VAE) to start
``contactflow train`` from.

    contactflow demo-model vae --data DIR --out DIR [--steps 600] [--time-limit 600]
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from contactflow.core.errors import ValidationError
from contactflow.data.lerobot import LeRobotDataset
from contactflow.model.processor_contactflow import frames_to_unit


def load_clips(source: str, camera: str | None = None, max_episodes: int | None = None,
               with_regions: bool = False):
    """(N, T, H, W, 3) uint8 RGB of a LeRobot dataset's episodes (all the same size).

    With ``with_regions`` also returns (N, T, H, W) uint8 region codes from the segmentation:
    0 = scene, 1 = manipulated object (labels ``object/``), 2 = agent (robot or hand).
    """
    ds = LeRobotDataset(source)
    clips, regions = [], []
    for i in range(len(ds) if max_episodes is None else min(len(ds), max_episodes)):
        stream = ds.load_episode(i).camera_stream(camera)
        clips.append(np.stack([np.asarray(stream.rgb[t]) for t in range(len(stream.rgb))]))
        if with_regions:
            if stream.segmentation is None:
                raise ValidationError(f"{source}: episode {i} segmentation", "a segmentation for region weights",
                                      "None")
            objects = stream.label_ids("object/")
            codes = np.zeros(clips[-1].shape[:3], np.uint8)
            for t in range(len(codes)):
                codes[t][np.isin(stream.segmentation[t], objects)] = OBJECT
                codes[t][stream.agent_mask(t)] = AGENT
            regions.append(codes)
    return (np.stack(clips), np.stack(regions)) if with_regions else np.stack(clips)


SCENE, OBJECT, AGENT = 0, 1, 2


def region_weights(regions: np.ndarray, object_weight: float, agent_weight: float) -> np.ndarray:
    """Per-pixel loss weights from region codes, normalized to mean 1 over the batch."""
    w = np.ones(regions.shape, np.float32)
    w[regions == OBJECT] = object_weight
    w[regions == AGENT] = agent_weight
    return w / max(float(w.mean()), 1e-6)


def train_autoencoder(vae, clips: np.ndarray, steps: int = 600, batch_size: int = 8, crop: int = 32,
                      frames: int = 5, learning_rate: float = 1e-3, kl_weight: float = 1e-6, seed: int = 0,
                      time_limit_s: float = 0.0, log_path: Path | None = None, progress: bool = True,
                      decoder_only: bool = False, regions: np.ndarray | None = None, object_weight: float = 1.0,
                      agent_weight: float = 1.0, deterministic: bool = False) -> list[dict]:
    """Train ``vae`` in place on random crops of ``clips`` (N, T, H, W, 3) uint8; returns the log.

    ``decoder_only`` freezes the encoder (so latents, and models trained on them, stay valid) and
    trains the decoder on the posterior mode: it repairs reconstructions without touching latents.
    ``regions`` (N, T, H, W) codes from :func:`load_clips` weight the reconstruction loss per pixel
    (``object_weight`` on the manipulated object, ``agent_weight`` on the robot or hand): the world
    model's loss and the agent-masked metrics ignore the agent and hinge on the small object, so
    the VAE's capacity goes where it is scored. ``deterministic`` decodes the posterior mean
    (a plain autoencoder; the KL term still keeps the latent scale in check).
    """
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    N, T, H, W, _ = clips.shape
    vae.train().requires_grad_(True)
    params = list(vae.parameters())
    if decoder_only:
        vae.requires_grad_(False)
        params = list(vae.decoder.parameters()) + list(vae.post_quant_conv.parameters())
        for q in params:
            q.requires_grad_(True)
    opt = torch.optim.AdamW(params, lr=learning_rate)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=learning_rate * 0.1)
    log, t0 = [], time.time()
    for step in tqdm(range(1, steps + 1), desc="vae", disable=not progress):
        idx = rng.integers(0, N, batch_size)
        t = rng.integers(0, T - frames + 1, batch_size)
        y = rng.integers(0, H - crop + 1, batch_size)
        x = rng.integers(0, W - crop + 1, batch_size)
        batch = np.stack([clips[i, a:a + frames, b:b + crop, c:c + crop] for i, a, b, c in zip(idx, t, y, x)])
        video = frames_to_unit(batch).permute(0, 4, 1, 2, 3)
        weight = torch.ones(())
        if regions is not None:
            codes = np.stack([regions[i, a:a + frames, b:b + crop, c:c + crop] for i, a, b, c in zip(idx, t, y, x)])
            weight = torch.from_numpy(region_weights(codes, object_weight, agent_weight))[:, None]
        if decoder_only:
            with torch.no_grad():
                latent = vae.encode(video).latent_dist.mode()
            recon = vae.decode(latent).sample
            err = recon - video
            loss = (weight * (err.abs() + err.pow(2))).mean()
        else:
            posterior = vae.encode(video).latent_dist
            recon = vae.decode(posterior.mode() if deterministic else posterior.sample()).sample
            err = recon - video
            rec = (weight * (err.abs() + err.pow(2))).mean()
            kl = posterior.kl().mean() / np.prod(video.shape[1:])
            loss = rec + kl_weight * kl
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        if step % 20 == 0 or step == steps:
            mse = (recon.detach().clamp(-1, 1) - video).pow(2).mean().item() / 4.0  # in [0, 1] units
            line = {"step": step, "loss": loss.item(), "psnr": float(10 * np.log10(1.0 / max(mse, 1e-10))),
                    "elapsed_s": time.time() - t0}
            log.append(line)
            if log_path is not None:
                with open(log_path, "a") as f:
                    f.write(json.dumps(line) + "\n")
        if time_limit_s and time.time() - t0 > time_limit_s:
            break
    vae.eval().requires_grad_(False)
    return log


@torch.no_grad()
def set_latent_stats(vae, clips: np.ndarray, frames: int = 17, max_clips: int = 16) -> None:
    """Measure per-channel latent mean/std on full-size clips and store them in ``vae.config``."""
    z = []
    for clip in clips[:max_clips]:
        video = frames_to_unit(clip[:frames]).permute(3, 0, 1, 2)[None]
        z.append(vae.encode(video).latent_dist.mode())
    z = torch.cat(z, 0).transpose(0, 1).flatten(1)
    vae.register_to_config(latents_mean=z.mean(1).tolist(), latents_std=z.std(1).clamp_min(1e-3).tolist())
