"""A linear "VAE" for the CPU demo: pixel blocks folded into channels and projected on their
principal components.

The tiny learned demo VAE (``AutoencoderKLWan``, spatial 4, temporal 4, z 16) loses the 5-8 px cube
of the demo scenes: on held-out clips its round trip lets the validated object tracker find the
cube in 64-82% of frames, 6-7 px off (docs/model.md), so no world model decoded by it can carry the
object. This codec keeps the Wan latent grid (frame 0 alone, then frames ``4k-3 .. 4k`` together;
``H/s x W/s`` cells) so every other part of the world model (the ControlNet branch, the loss weights,
the contact-flow encoder's time folding) works unchanged, and replaces the learned networks by the
best linear code of that size:

- each latent cell's ``3 x t x s x s`` pixels (``t = 4`` frames, ``s x s`` pixels; latent frame 0
  holds frame 0 repeated ``t`` times) are one vector ``x``;
- ``z = B (x - m)``, with ``m`` the mean block and ``B`` the top ``z_dim`` principal directions of
  the training clips' blocks (orthonormal rows): the least-squares best linear code of ``z_dim``
  numbers;
- decoding is ``B^T z + m`` unfolded; frame 0 is the mean of latent frame 0's ``t`` copies.

``fit_block_pca`` measures ``m`` and ``B`` (an SVD, seconds); ``latents_mean`` is 0 and every
``latents_std`` entry the same overall RMS of ``z``, so the world model's latent normalization is one
scale: noise and loss are isotropic in pixel space within the code's subspace (as pixel diffusion).
Same interface as ``AutoencoderKLWan`` where the world model uses it (``encode(x).latent_dist.mode()``,
``decode(z).sample``, ``config.latents_mean / latents_std``, ``save_pretrained`` / ``from_pretrained``).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch
from diffusers.configuration_utils import ConfigMixin, register_to_config
from diffusers.models.modeling_utils import ModelMixin

from contactflow.core.errors import ValidationError

KIND = "block_pca"
"""``preset.vae["kind"]`` of this codec (``AutoencoderKLWan`` has no ``kind``)."""


class BlockPCAVAE(ModelMixin, ConfigMixin):
    """Linear code of ``(B, 3, 4k+1, H, W)`` pixels in [-1, 1] as ``(B, z_dim, k+1, H/s, W/s)`` latents."""

    @register_to_config
    def __init__(self, scale_factor_spatial: int = 4, scale_factor_temporal: int = 4, in_channels: int = 3,
                 z_dim: int = 32, latents_mean: list | None = None, latents_std: list | None = None,
                 kind: str = KIND):
        super().__init__()
        s, t = int(scale_factor_spatial), int(scale_factor_temporal)
        block = int(in_channels) * t * s * s
        if not 1 <= int(z_dim) <= block:
            raise ValidationError("vae.z_dim", f"1 .. {block} (3 x {t} x {s}^2 values per block)", repr(z_dim))
        # an untrained codec is the first z_dim coordinates of the block (a valid orthonormal basis)
        self.register_buffer("mean", torch.zeros(block))
        self.register_buffer("basis", torch.eye(block)[: int(z_dim)].clone())
        # the world model reads the VAE's dtype and device from its first parameter; never trained
        self.anchor = torch.nn.Parameter(torch.zeros(1), requires_grad=False)

    @property
    def block_size(self) -> int:
        c = self.config
        return c.in_channels * c.scale_factor_temporal * c.scale_factor_spatial ** 2

    # ------------------------------------------------------------------ folding
    def fold(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, 4k+1, H, W) -> (B, k+1, H/s, W/s, C t s s) blocks (frame 0 repeated t times)."""
        c = self.config
        s, t = c.scale_factor_spatial, c.scale_factor_temporal
        B, C, T, H, W = x.shape
        if (T - 1) % t or H % s or W % s:
            raise ValidationError("vae input", f"(B, {c.in_channels}, {t}k+1, H, W) with H, W multiples of {s}",
                                  f"shape {tuple(x.shape)}")
        x = torch.cat([x[:, :, :1].expand(B, C, t, H, W), x[:, :, 1:]], dim=2)
        k1 = x.shape[2] // t
        x = x.reshape(B, C, k1, t, H // s, s, W // s, s)
        return x.permute(0, 2, 4, 6, 1, 3, 5, 7).reshape(B, k1, H // s, W // s, C * t * s * s)

    def unfold(self, blocks: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`fold`: (B, k+1, h, w, C t s s) -> (B, C, 4k+1, H, W)."""
        c = self.config
        s, t, C = c.scale_factor_spatial, c.scale_factor_temporal, c.in_channels
        B, k1, h, w, _ = blocks.shape
        x = blocks.reshape(B, k1, h, w, C, t, s, s).permute(0, 4, 1, 5, 2, 6, 3, 7)
        x = x.reshape(B, C, k1 * t, h * s, w * s)
        first = x[:, :, :t].mean(dim=2, keepdim=True)
        return torch.cat([first, x[:, :, t:]], dim=2)

    # ------------------------------------------------------------------ codec
    def encode(self, x: torch.Tensor):
        blocks = self.fold(x.to(self.basis.dtype))
        z = (blocks - self.mean) @ self.basis.T  # (B, k+1, h, w, z)
        z = z.permute(0, 4, 1, 2, 3).contiguous()
        return SimpleNamespace(latent_dist=SimpleNamespace(mode=lambda: z, sample=lambda generator=None: z))

    def decode(self, z: torch.Tensor):
        blocks = z.to(self.basis.dtype).permute(0, 2, 3, 4, 1) @ self.basis + self.mean
        return SimpleNamespace(sample=self.unfold(blocks))


@torch.no_grad()
def fit_block_pca(vae: BlockPCAVAE, clips: np.ndarray, max_blocks: int = 400_000, seed: int = 0) -> dict:
    """Fit ``vae``'s mean block and basis to (N, T, H, W, 3) uint8 clips (T = 4k+1) by an SVD.

    Sets ``latents_mean`` (0) and ``latents_std`` (the RMS of the code, one value for all channels).
    Returns the fraction of block variance the code keeps and the number of blocks used.
    """
    clips = np.asarray(clips)
    if clips.ndim != 5 or clips.shape[-1] != vae.config.in_channels:
        raise ValidationError("clips", f"(N, T, H, W, {vae.config.in_channels}) uint8", f"shape {clips.shape}")
    video = torch.from_numpy(clips.astype(np.float32) / 127.5 - 1.0).permute(0, 4, 1, 2, 3)
    blocks = torch.cat([vae.fold(video[i:i + 1]).reshape(-1, vae.block_size) for i in range(len(video))])
    if len(blocks) > max_blocks:
        pick = torch.randperm(len(blocks), generator=torch.Generator().manual_seed(seed))[:max_blocks]
        blocks = blocks[pick]
    x = blocks.double()
    mean = x.mean(0)
    _, S, Vh = torch.linalg.svd(x - mean, full_matrices=False)
    k = vae.config.z_dim
    vae.mean.copy_(mean.float())
    vae.basis.copy_(Vh[:k].float())
    var = S.square()
    rms = float((var[:k].sum() / (len(x) * k)).sqrt())
    vae.register_to_config(latents_mean=[0.0] * k, latents_std=[rms] * k)
    return {"variance_kept": float(var[:k].sum() / var.sum()), "blocks": int(len(x)), "latent_rms": rms}
