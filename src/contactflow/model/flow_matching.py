"""Rectified flow matching in the diffusers/Wan convention.

``x_s = (1 - s) z + s eps`` with ``s`` in [0, 1] (s = 1 pure noise), the network predicts the
velocity ``v = eps - z`` and receives the timestep ``s * 1000``. Sampling integrates
``dx/ds = v`` from s = 1 down to 0 (Euler: ``x <- x + (s_next - s) v``).

The paper (Sec. 3.2) writes the same interpolant with ``tau = 1 - s``
(``u_tau = (1 - tau) eps + tau z``) and the target ``z - eps``: the opposite time direction and
the opposite velocity sign. Both describe the same straight path; we train in Wan's convention so
that pretrained Wan weights keep their meaning.
"""

from __future__ import annotations

import torch

from contactflow.core.errors import ValidationError

NUM_TRAIN_TIMESTEPS = 1000


def shift_sigmas(s: torch.Tensor, shift: float) -> torch.Tensor:
    """The timestep shift of Wan/SD3: ``shift * s / (1 + (shift - 1) * s)`` (shift > 1 -> noisier)."""
    return shift * s / (1.0 + (shift - 1.0) * s)


def sample_sigmas(batch: int, shift: float = 1.0, distribution: str = "uniform", generator=None,
                  device=None) -> torch.Tensor:
    """(B,) noise levels s in (0, 1) for training.

    Args:
        distribution: ``"uniform"`` or ``"logit_normal"`` (SD3's logit-normal(0, 1)).
        shift: applied after sampling (see :func:`shift_sigmas`).
    """
    if distribution == "uniform":
        s = torch.rand(batch, generator=generator, device=device)
    elif distribution == "logit_normal":
        s = torch.sigmoid(torch.randn(batch, generator=generator, device=device))
    else:
        raise ValidationError("sigma_distribution", "'uniform' or 'logit_normal'", repr(distribution))
    return shift_sigmas(s.clamp(1e-4, 1.0 - 1e-4), shift)


def add_noise(z: torch.Tensor, noise: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """``x_s = (1 - s) z + s eps``; ``s`` is (B,) and broadcasts over (B, C, T, H, W)."""
    s = s.view(-1, *([1] * (z.ndim - 1))).to(z.dtype)
    return (1.0 - s) * z + s * noise


def velocity_target(z: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """The regression target ``eps - z`` (Wan convention; the paper's ``z - eps`` with tau = 1 - s)."""
    return noise - z


SAMPLE_PREDICTION_MIN_SIGMA = 0.05
"""Noise level below which a sample prediction's velocity is divided by this instead (``s -> 0``)."""


def velocity_from_sample(noisy: torch.Tensor, sample: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """The velocity implied by a clean-sample estimate: ``x_s - z = s (eps - z)``, so
    ``v = (x_s - z_hat) / s`` (``s`` clamped to :data:`SAMPLE_PREDICTION_MIN_SIGMA`, so the v-loss
    of a sample prediction stays finite as ``s -> 0``: the x-prediction, v-loss scheme)."""
    s = s.view(-1, *([1] * (noisy.ndim - 1))).to(noisy.dtype).clamp(min=SAMPLE_PREDICTION_MIN_SIGMA)
    return (noisy - sample) / s


def timesteps_of(s: torch.Tensor) -> torch.Tensor:
    """Network timestep ``s * 1000``."""
    return s * NUM_TRAIN_TIMESTEPS
