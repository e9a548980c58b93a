"""The demo's linear codec (model/block_pca_vae.py): folding, fitting, saving, inside the world model."""

import numpy as np
import pytest
import torch

from contactflow.core.errors import ValidationError
from contactflow.model.block_pca_vae import BlockPCAVAE, fit_block_pca
from contactflow.model.world_model import ContactFlowWorldModel


def _video(B=2, T=9, H=16, W=16, seed=0):
    return torch.rand(B, 3, T, H, W, generator=torch.Generator().manual_seed(seed)) * 2 - 1


def test_full_rank_code_is_lossless_and_keeps_the_wan_latent_grid():
    vae = BlockPCAVAE(scale_factor_spatial=4, scale_factor_temporal=4, z_dim=192)
    x = _video()
    z = vae.encode(x).latent_dist.mode()
    assert z.shape == (2, 192, 3, 4, 4)  # frame 0 alone, then 4 + 4 frames; 16 / 4 cells
    torch.testing.assert_close(vae.decode(z).sample, x, rtol=0, atol=1e-5)


def test_frame_zero_is_coded_alone():
    vae = BlockPCAVAE(z_dim=192)
    x = _video()
    y = x.clone()
    y[:, :, 1:] = -x[:, :, 1:]  # change every later frame
    z, w = vae.encode(x).latent_dist.mode(), vae.encode(y).latent_dist.mode()
    torch.testing.assert_close(z[:, :, 0], w[:, :, 0])
    assert not torch.allclose(z[:, :, 1:], w[:, :, 1:])


def test_fit_gives_an_orthonormal_basis_that_beats_a_coordinate_code():
    rng = np.random.default_rng(0)
    # smooth clips: a colour ramp plus a moving square, so a few components carry most variance
    T, H, W = 9, 16, 16
    clips = np.zeros((6, T, H, W, 3), np.uint8)
    for n in range(6):
        base = rng.integers(40, 200, 3)
        clips[n] = base
        for t in range(T):
            clips[n, t, 4:9, 2 + t:7 + t] = rng.integers(0, 255, 3)
    x = torch.from_numpy(clips.astype(np.float32) / 127.5 - 1).permute(0, 4, 1, 2, 3)
    fitted, plain = BlockPCAVAE(z_dim=8), BlockPCAVAE(z_dim=8)
    info = fit_block_pca(fitted, clips)
    B = fitted.basis
    torch.testing.assert_close(B @ B.T, torch.eye(8), rtol=0, atol=1e-5)
    assert 0.5 < info["variance_kept"] <= 1.0
    assert fitted.config.latents_std == [pytest.approx(info["latent_rms"])] * 8

    def err(vae):
        return float((vae.decode(vae.encode(x).latent_dist.mode()).sample - x).square().mean())

    assert err(fitted) < 0.5 * err(plain)


def test_bad_shapes_are_refused():
    with pytest.raises(ValidationError, match="z_dim"):
        BlockPCAVAE(z_dim=500)
    with pytest.raises(ValidationError, match="4k\\+1"):
        BlockPCAVAE().encode(torch.zeros(1, 3, 8, 16, 16))
    with pytest.raises(ValidationError, match="clips"):
        fit_block_pca(BlockPCAVAE(), np.zeros((2, 9, 16, 16), np.uint8))


def test_world_model_saves_and_loads_the_fitted_codec(tmp_path):
    model = ContactFlowWorldModel.from_preset("tiny_pca", seed=0)
    assert isinstance(model.vae, BlockPCAVAE)
    clips = np.random.default_rng(1).integers(0, 255, (2, 17, 64, 64, 3), dtype=np.uint8)
    fit_block_pca(model.vae, clips)
    model.save_pretrained(tmp_path / "m")
    back = ContactFlowWorldModel.from_pretrained(tmp_path / "m")
    assert isinstance(back.vae, BlockPCAVAE)
    torch.testing.assert_close(back.vae.basis, model.vae.basis)
    v = torch.from_numpy(clips[:1].astype(np.float32) / 127.5 - 1).permute(0, 4, 1, 2, 3)
    z = back.encode_video(v)
    assert z.shape == (1, 32, 5, 16, 16)
    torch.testing.assert_close(back.decode_latents(z), model.decode_latents(model.encode_video(v)))
