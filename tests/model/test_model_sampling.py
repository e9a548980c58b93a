"""Training and sampling agree on the flow-matching convention (Wan's: ``x_s = (1 - s) z + s eps``,
target ``eps - z``, network time ``1000 s``, integrated from s = 1 down to 0)."""

import numpy as np
import pytest
import torch

from contactflow.model import flow_matching as fm
from contactflow.model.sampling import sample_latents
from contactflow.model.world_model import ContactFlowWorldModel

T, H, W = 9, 32, 32


@pytest.fixture(scope="module")
def model():
    return ContactFlowWorldModel.from_preset("tiny", seed=0)


def _ideal_velocity(z_star, seen):
    """What a network that has learned the training target for one clip predicts: the expected
    ``eps - z`` given ``x_s``, i.e. ``(x_s - z*) / s``."""

    def velocity(noisy, sigma, cond, text, control, control_scale=1.0):
        seen.append(sigma.clone())
        return (noisy - z_star) / sigma.view(-1, 1, 1, 1, 1)

    return velocity


def test_the_ideal_velocity_predicts_exactly_the_training_target():
    gen = torch.Generator().manual_seed(0)
    z, eps = torch.randn(2, 16, 3, 4, 4, generator=gen), torch.randn(2, 16, 3, 4, 4, generator=gen)
    s = torch.tensor([0.3, 0.8])
    target = fm.velocity_target(z, eps)
    predicted = _ideal_velocity(z, [])(fm.add_noise(z, eps, s), s, None, None, None)
    torch.testing.assert_close(predicted, target)
    torch.testing.assert_close(fm.add_noise(z, eps, torch.ones(2)), eps)  # s = 1 is pure noise
    torch.testing.assert_close(fm.add_noise(z, eps, torch.zeros(2)), z)  # s = 0 is the clip


@pytest.mark.parametrize("steps", [4, 12])
def test_sampling_with_the_trained_velocity_lands_on_the_clip(model, monkeypatch, steps):
    frame = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    control = torch.zeros(1, 7, T, H, W)
    z_star = torch.randn(1, *model.preset.latent_shape(T, H, W), generator=torch.Generator().manual_seed(1))
    seen = []
    monkeypatch.setattr(model, "velocity", _ideal_velocity(z_star, seen))
    x = sample_latents(model, frame, control, steps=steps, seed=2)
    # Euler on a straight path is exact: a sign flip or s <-> 1 - s would land far from z*
    torch.testing.assert_close(x[:, :, 1:], z_star[:, :, 1:], atol=1e-4, rtol=1e-4)
    sigmas = torch.stack([s[0] for s in seen])
    assert len(sigmas) == steps and sigmas[0] > 0.99 and bool((sigmas[1:] < sigmas[:-1]).all()) and sigmas[-1] > 0
    # the network is asked at time 1000 s, the training convention (timesteps_of)
    torch.testing.assert_close(fm.timesteps_of(sigmas), model.scheduler.timesteps.float().cpu())
