"""Training: finite losses, only trainable parameters move, exact resume, the loss mask."""

import json

import pytest
import torch

from contactflow.model.configuration_contactflow import ModelPreset
from contactflow.model.configuration_train import TrainConfig
from contactflow.model.dataset import ClipDataConfig
from contactflow.model.loss import latent_weights, masked_mse, pixel_weights
from contactflow.model.train import train
from contactflow.model.world_model import ContactFlowWorldModel


def _config(root, out, **kw):
    data = ClipDataConfig(source=str(root), num_frames=9, window_stride=2, height=32, width=32)
    base = dict(preset="tiny", data=data, output_dir=str(out), max_steps=2, batch_size=2, checkpoint_every=2,
                log_every=1, warmup_steps=0, learning_rate=1e-3)
    base.update(kw)
    return TrainConfig(**base)


def _state(path):
    from safetensors.torch import load_file

    return load_file(str(path))


def test_two_steps_are_finite_and_change_only_the_branch(synthetic_dataset, tmp_path):
    summary = train(_config(synthetic_dataset, tmp_path / "run"), progress=False)
    assert summary["steps"] == 2
    lines = [json.loads(x) for x in (tmp_path / "run" / "train_log.jsonl").read_text().splitlines()]
    assert len(lines) == 2 and all(torch.isfinite(torch.tensor(x["loss"])) for x in lines)
    init = ContactFlowWorldModel.from_preset("tiny", seed=0)
    trained = ContactFlowWorldModel.from_pretrained(tmp_path / "run" / "final")
    for name in ("transformer", "vae", "text_encoder"):
        a, b = getattr(init, name).state_dict(), getattr(trained, name).state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a), name
    moved = [k for k, v in init.branch.state_dict().items() if not torch.equal(v, trained.branch.state_dict()[k])]
    assert any("proj_outs" in k for k in moved) and any("control_encoder" in k for k in moved)
    assert all(torch.isfinite(p).all() for p in trained.branch.parameters())


def test_resume_from_a_step_checkpoint_is_bit_exact(synthetic_dataset, tmp_path):
    straight = train(_config(synthetic_dataset, tmp_path / "a", max_steps=4, checkpoint_every=0), progress=False)
    train(_config(synthetic_dataset, tmp_path / "b", max_steps=2), progress=False)
    resumed = train(_config(synthetic_dataset, tmp_path / "b", max_steps=4, resume="latest", checkpoint_every=0),
                    progress=False)
    assert straight["steps"] == resumed["steps"] == 4
    a = _state(tmp_path / "a" / "checkpoint-4" / "trainable.safetensors")
    b = _state(tmp_path / "b" / "checkpoint-4" / "trainable.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_lora_trains_adapter_weights_and_keeps_the_base_backbone(synthetic_dataset, tmp_path):
    train(_config(synthetic_dataset, tmp_path / "lora", lora_rank=4), progress=False)
    saved = _state(tmp_path / "lora" / "checkpoint-2" / "trainable.safetensors")
    lora = [k for k in saved if "lora_" in k]
    assert lora and all(k.startswith(("transformer.", "branch.")) for k in saved)
    assert not any(k.startswith("transformer.") and "lora_" not in k for k in saved)


def test_loss_weights_exclude_agent_pixels_and_latent_frame_zero():
    T, H, W = 9, 16, 16
    agent = torch.zeros(1, T, H, W)
    agent[:, :, :4, :4] = 1.0  # one 4x4 block = one latent cell of the tiny VAE (factor 4)
    control = torch.zeros(1, 7, T, H, W)
    control[:, 6, 1:, 8:12, 8:12] = 0.5  # a contact patch with confidence 0.5
    lat = latent_weights(pixel_weights(agent, control), 4, 4)
    assert lat.shape == (1, 1, 3, 4, 4)
    assert torch.all(lat[:, :, 0] == 0)  # z0 never in the loss
    assert torch.all(lat[:, :, 1:, 0, 0] == 0)  # agent cell
    assert torch.allclose(lat[:, :, 1:, 2, 2], torch.tensor(0.5))  # confidence-weighted cell
    assert torch.all(lat[:, :, 1:, 3, 3] == 1)


def test_loss_min_reduction_masks_a_cell_touched_by_any_agent_pixel():
    agent = torch.zeros(1, 5, 8, 8)
    agent[:, 2, 0, 0] = 1.0  # one pixel in one frame of the group
    mean = latent_weights(pixel_weights(agent), 4, 4, "mean")
    low = latent_weights(pixel_weights(agent), 4, 4, "min")
    assert 0 < mean[0, 0, 1, 0, 0] < 1 and low[0, 0, 1, 0, 0] == 0


def test_masked_loss_is_zero_when_errors_lie_only_under_the_agent_and_in_frame_zero():
    T, H, W = 9, 16, 16
    agent = torch.zeros(1, T, H, W)
    agent[:, :, :8] = 1.0  # top half: latent rows 0-1
    weights = latent_weights(pixel_weights(agent), 4, 4)
    target = torch.randn(1, 16, 3, 4, 4)
    pred = target.clone()
    pred[:, :, :, :2] += 3.0  # wrong under the agent
    pred[:, :, 0] -= 2.0  # wrong on the clean first-frame slot
    assert masked_mse(pred, target, weights) == 0
    pred[:, :, 1, 3, 3] += 1.0  # one visible error counts
    assert masked_mse(pred, target, weights) > 0


def test_bad_training_config_values_raise_clear_errors(tmp_path):
    from contactflow.core.errors import ValidationError

    with pytest.raises(ValidationError, match="4k \\+ 1"):
        ClipDataConfig(source="x", num_frames=16)
    with pytest.raises(ValidationError, match="trainable"):
        TrainConfig(trainable="everything")
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps({"preset": "tiny", "max_stepz": 3}))
    with pytest.raises(ValidationError, match="max_stepz"):
        TrainConfig.load(str(path))
    assert TrainConfig.load("tiny").preset == ModelPreset.tiny.name


def test_vae_pretraining_moves_the_vae_and_decoder_only_tuning_keeps_the_encoder():
    import numpy as np

    from contactflow.model.train_vae import set_latent_stats, train_autoencoder

    vae = ContactFlowWorldModel.from_preset("tiny").vae
    clips = np.random.default_rng(0).integers(0, 255, (2, 9, 16, 16, 3), dtype=np.uint8)
    before = {k: v.clone() for k, v in vae.state_dict().items()}
    log = train_autoencoder(vae, clips, steps=2, batch_size=1, crop=16, frames=5, progress=False)
    assert all(np.isfinite(x["loss"]) for x in log)
    assert any(not torch.equal(before["encoder." + k], v) for k, v in vae.encoder.state_dict().items())
    encoder = {k: v.clone() for k, v in vae.encoder.state_dict().items()}
    decoder = {k: v.clone() for k, v in vae.decoder.state_dict().items()}
    train_autoencoder(vae, clips, steps=2, batch_size=1, crop=16, frames=5, progress=False, decoder_only=True)
    assert all(torch.equal(encoder[k], v) for k, v in vae.encoder.state_dict().items())
    assert any(not torch.equal(decoder[k], v) for k, v in vae.decoder.state_dict().items())
    set_latent_stats(vae, clips, frames=9)
    assert len(vae.config.latents_mean) == 16 and min(vae.config.latents_std) > 0


def test_lr_schedules_warm_up_then_hold_or_decay_to_the_floor():
    from contactflow.model.train import lr_factor

    const = lr_factor(TrainConfig(max_steps=100, warmup_steps=9))
    assert const(0) == pytest.approx(0.1) and const(9) == 1.0 and const(99) == 1.0
    cos = lr_factor(TrainConfig(max_steps=100, warmup_steps=10, lr_schedule="cosine", min_lr_ratio=0.2))
    values = [cos(s) for s in range(10, 101)]
    assert values[0] == pytest.approx(1.0) and values[-1] == pytest.approx(0.2)
    assert all(a >= b for a, b in zip(values, values[1:]))
    assert cos(55) == pytest.approx(0.6)  # half way: the mean of peak and floor
    with pytest.raises(Exception, match="lr_schedule"):
        TrainConfig(lr_schedule="linear")


def test_object_weight_scales_only_the_objects_unmasked_pixels():
    agent = torch.zeros(1, 5, 8, 8)
    agent[:, :, 0, :] = 1.0
    obj = torch.zeros(1, 5, 8, 8)
    obj[:, :, :2, :2] = 1.0  # row 0 of it is under the agent
    plain = pixel_weights(agent)
    heavy = pixel_weights(agent, object_mask=obj, object_weight=5.0)
    assert torch.all(heavy[:, :, 1, :2] == 5.0)  # object, not agent
    assert torch.all(heavy[:, :, 0] == 0)  # agent stays out, object or not
    assert torch.equal(heavy[:, :, 2:], plain[:, :, 2:])  # the rest unchanged
    assert torch.equal(pixel_weights(agent, object_mask=obj, object_weight=1.0), plain)
