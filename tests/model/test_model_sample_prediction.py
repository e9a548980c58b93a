"""Sample prediction, latents relative to the first frame's, and the model's own sampler steps."""

import numpy as np
import pytest
import torch

from contactflow.model import flow_matching as fm
from contactflow.model.configuration_contactflow import get_preset
from contactflow.model.world_model import DEFAULT_SAMPLING_STEPS, ContactFlowWorldModel


def test_the_velocity_of_the_true_sample_is_the_velocity_target():
    g = torch.Generator().manual_seed(0)
    z, eps = torch.randn(3, 4, 2, 5, 5, generator=g), torch.randn(3, 4, 2, 5, 5, generator=g)
    s = torch.tensor([0.9, 0.3, 0.06])
    noisy = fm.add_noise(z, eps, s)
    torch.testing.assert_close(fm.velocity_from_sample(noisy, z, s), fm.velocity_target(z, eps))
    # below the floor the division is by the floor, so the loss stays finite as s -> 0
    tiny = torch.tensor([1e-4, 1e-4, 1e-4])
    v = fm.velocity_from_sample(fm.add_noise(z, eps, tiny), z + 1.0, tiny)
    assert torch.isfinite(v).all() and float(v.abs().max()) <= 1.0 / fm.SAMPLE_PREDICTION_MIN_SIGMA + 1.0


def test_a_sample_predicting_network_output_is_turned_into_a_velocity():
    m = ContactFlowWorldModel.from_preset("tiny_pca_sample", seed=0)
    noisy = torch.randn(2, 32, 5, 16, 16, generator=torch.Generator().manual_seed(1))
    sigma = torch.tensor([0.7, 0.2])
    frame = torch.zeros(1, 3, 1, 64, 64)
    cond = {k: v.expand(2, *v.shape[1:]) for k, v in m.first_frame_latents(frame, 17).items()}
    text = m.encode_prompt([""]).expand(2, -1, -1)
    control = torch.zeros(2, 7, 17, 64, 64)
    v = m.velocity(noisy, sigma, cond, text, control)
    raw = m._expert_velocity(m.transformer, m.branch, noisy, sigma, cond, text, control, 1.0).float()
    torch.testing.assert_close(v, (noisy - raw) / sigma.view(2, 1, 1, 1, 1))


def test_residual_latents_make_a_static_clip_zero_and_invert_exactly():
    m = ContactFlowWorldModel.from_preset("tiny_pca_sample_residual", seed=0)
    assert get_preset("tiny_pca_sample_residual").residual_latents
    rng = np.random.default_rng(0)
    frame = torch.from_numpy(rng.uniform(-1, 1, (1, 3, 1, 64, 64)).astype(np.float32))
    static = m.encode_video(frame.expand(1, 3, 17, 64, 64).contiguous())
    z0 = m.first_frame_latents(frame, 17)["z0"]
    r = m.to_model_space(static, z0)
    assert float(r[:, :, 1:].abs().max()) < 1e-5  # a static cell codes the same in every latent frame
    moving = m.encode_video(torch.from_numpy(rng.uniform(-1, 1, (1, 3, 17, 64, 64)).astype(np.float32)))
    back = m.from_model_space(m.to_model_space(moving, z0), z0)
    torch.testing.assert_close(back[:, :, 1:], moving[:, :, 1:])
    torch.testing.assert_close(back[:, :, :1], z0)
    loss = m.training_loss(moving, {"z0": z0}, torch.zeros(1, 7, 17, 64, 64), torch.zeros(1, 17, 64, 64),
                           m.encode_prompt([""]))["loss"]
    assert torch.isfinite(loss)


def test_imagine_uses_the_steps_in_the_model_manifest(tmp_path, monkeypatch):
    m = ContactFlowWorldModel.from_preset("tiny", seed=0)
    assert m.default_steps == DEFAULT_SAMPLING_STEPS
    m.sampling = {"steps": 2}
    m.save_pretrained(tmp_path / "m")
    loaded = ContactFlowWorldModel.from_pretrained(tmp_path / "m")
    assert loaded.default_steps == 2 and loaded.resolve_steps(5) == 5
    calls = []
    orig = loaded.velocity
    monkeypatch.setattr(loaded, "velocity", lambda *a, **k: calls.append(1) or orig(*a, **k))
    first = np.zeros((64, 64, 3), np.uint8)
    loaded.imagine(first, np.zeros((17, 7, 64, 64), np.float32))
    assert len(calls) == 2
    calls.clear()
    loaded.imagine(first, np.zeros((17, 7, 64, 64), np.float32), steps=3)
    assert len(calls) == 3


@pytest.mark.parametrize("bad", ["epsilon", ""])
def test_an_unknown_prediction_is_refused(bad):
    from contactflow.core.errors import ValidationError

    with pytest.raises(ValidationError, match="prediction"):
        get_preset("tiny").replace(prediction=bad)
