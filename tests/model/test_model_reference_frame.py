"""preset.reference_frame: the scene before the actor reached the object, given beside the first frame."""

import dataclasses

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from contactflow.core.errors import ValidationError
from contactflow.model.configuration_contactflow import ModelPreset
from contactflow.model.configuration_train import TrainConfig
from contactflow.model.dataset import ClipDataConfig, ContactFlowClipDataset, precompute_latents
from contactflow.model.train import load_model, train
from contactflow.model.world_model import ContactFlowWorldModel

T, H, W = 9, 32, 32


def _random(model, seed=0):
    """Random weights everywhere in the networks (fresh branches and output layers are zero-initialized)."""
    gen = torch.Generator().manual_seed(seed)
    for net in (model.transformer, model.branch):
        for p in net.parameters():
            p.data = torch.randn(p.shape, generator=gen) * 0.05
    return model


@pytest.fixture(scope="module")
def pair():
    """The same random tiny model without and with the reference frame."""
    plain = _random(ContactFlowWorldModel.from_preset("tiny", seed=0))
    ref = _random(ContactFlowWorldModel.from_preset("tiny", seed=0))
    ref.preset = ref.preset.replace(reference_frame=True)
    return plain, ref


def _frame(seed):
    return np.random.default_rng(seed).integers(0, 255, (H, W, 3), dtype=np.uint8)


def _control(seed=1):
    return np.random.default_rng(seed).random((T, 7, H, W)).astype(np.float32)


def _imagine(m, **kw):
    return m.imagine(_frame(0), _control(), steps=2, seed=3, return_latents=True, **kw)


def test_the_reference_reaches_the_model_and_defaults_to_the_first_frame(pair):
    plain, ref = pair
    default = _imagine(ref)
    assert torch.equal(default, _imagine(ref, reference_frame=_frame(0)))
    other = _imagine(ref, reference_frame=_frame(9))
    assert not torch.allclose(default[:, :, 1:], other[:, :, 1:])
    # a model without the reference frame ignores one it is given
    assert torch.equal(_imagine(plain), _imagine(plain, reference_frame=_frame(9)))
    # and the reference frame's extra tokens change what the same weights imagine
    assert not torch.allclose(_imagine(plain)[:, :, 1:], default[:, :, 1:])


def test_candidate_batches_take_one_reference_per_candidate(pair):
    _, ref = pair
    firsts = np.stack([_frame(0), _frame(0)])

    def batch(a, b):
        return ref.imagine(firsts, np.stack([_control()] * 2), steps=2, seed=3, return_latents=True,
                           reference_frame=np.stack([_frame(a), _frame(b)]))

    same, mixed, other = batch(0, 0), batch(0, 9), batch(9, 9)
    # each candidate is imagined from its own reference only
    assert torch.allclose(same[0], mixed[0], atol=1e-5) and torch.allclose(mixed[1], other[1], atol=1e-5)
    assert not torch.allclose(same[1, :, 1:], mixed[1, :, 1:])
    assert torch.allclose(same[0], _imagine(ref)[0], atol=1e-5)
    with pytest.raises(ValidationError, match="reference_frame"):
        ref.imagine(firsts, np.stack([_control()] * 2), steps=1, reference_frame=_frame(0))


def test_only_ti2v_controlnet_presets_take_a_reference_frame():
    with pytest.raises(ValidationError, match="preset.reference_frame"):
        ModelPreset.tiny_i2v.replace(reference_frame=True)


def test_training_with_a_reference_frame_feeds_the_episodes_frame_0(synthetic_dataset, tmp_path):
    data = ClipDataConfig(source=str(synthetic_dataset), num_frames=9, window_stride=2, height=32, width=32)
    config = TrainConfig(preset="tiny", data=data, output_dir=str(tmp_path / "run"), max_steps=2, batch_size=2,
                         checkpoint_every=0, log_every=1, warmup_steps=0, learning_rate=1e-3, trainable="all",
                         reference_frame=True, first_frame_object_dropout=0.5)
    assert config.data.reference_frame
    dataset = ContactFlowClipDataset(config.data)
    later = next(i for i, (_, start) in enumerate(dataset.windows) if start > 0)
    item, first = dataset[later], dataset[0]
    assert item["reference"].shape == (3, 1, H, W)
    # the reference is the episode's frame 0, not the window's first frame
    assert torch.equal(item["reference"][:, 0], first["video"][:, 0])
    assert not torch.equal(item["reference"][:, 0], item["video"][:, 0])
    train(config, progress=False)
    trained = ContactFlowWorldModel.from_pretrained(tmp_path / "run" / "final")
    assert trained.preset.reference_frame
    # precomputed latents hold the clip's latents only; the reference is encoded from the batch
    latents = precompute_latents(trained, dataset, tmp_path / "lat", progress=False)
    stored = load_file(str(latents / "0000000.safetensors"))
    assert "ref" not in stored and "z0" in stored
    on_latents = dataclasses.replace(config, output_dir=str(tmp_path / "lat_run"),
                                     data=dataclasses.replace(config.data, latents_dir=str(latents)))
    assert train(on_latents, progress=False)["steps"] == 2
    # a reference-frame checkpoint trained further without the reference is refused
    again = TrainConfig(preset="tiny", data=data, output_dir=str(tmp_path / "again"),
                        weights=str(tmp_path / "run" / "final"))
    with pytest.raises(ValidationError, match="reference_frame"):
        load_model(again)


def test_the_user_api_crops_the_reference_as_the_first_frame():
    from contactflow.core.camera import Camera
    from contactflow.core.flow import ContactFlow
    from contactflow.model.predictor import ImagineSettings, load_world_model

    wm = load_world_model("tiny")
    _random(wm.model)
    wm.model.preset = wm.model.preset.replace(reference_frame=True)
    n = wm.num_frames
    cam = Camera.from_fov(96, 72, 60.0)
    flow = ContactFlow.from_frames([np.array([[0.02 * t, 0.0, 1.0, 0.02, 0, 0, 1.0]], np.float32) for t in range(n)],
                                   fps=wm.processor.config.fps, camera=cam)
    rng = np.random.default_rng(4)
    first, before = (rng.integers(0, 255, (72, 96, 3), dtype=np.uint8) for _ in range(2))
    s = ImagineSettings(steps=1)
    plain = wm.imagine(first, flow, settings=s)
    assert np.array_equal(plain, wm.imagine(first, flow, settings=s, reference_frame=first))
    assert not np.array_equal(plain, wm.imagine(first, flow, settings=s, reference_frame=before))
    with pytest.raises(ValidationError, match="reference_frame"):
        wm.imagine(first, flow, settings=s, reference_frame=before[:64])


def test_hiding_the_object_in_the_first_frame_paints_out_its_pixels_only():
    from contactflow.model.augment import hide_first_frame_object

    torch.manual_seed(0)
    video = torch.rand(2, 3, 5, 16, 16) * 2 - 1
    mask = torch.zeros(2, 5, 16, 16)
    mask[:, 0, 6:9, 6:9] = 1.0
    out = hide_first_frame_object(video, mask, 1.0)
    assert out.shape == (2, 3, 1, 16, 16)
    hole = torch.zeros(16, 16, dtype=torch.bool)
    hole[5:10, 5:10] = True  # the object grown by one pixel
    for b in range(2):
        painted = out[b, :, 0][:, hole]
        assert torch.allclose(painted, painted[:, :1].expand_as(painted))  # one fill colour
        assert torch.allclose(painted[:, 0], video[b, :, 0][:, ~hole].mean(dim=1))
        assert torch.equal(out[b, :, 0][:, ~hole], video[b, :, 0][:, ~hole])
    assert torch.equal(hide_first_frame_object(video, mask, 0.0), video[:, :, :1])
    with pytest.raises(ValidationError, match="first_frame_object_dropout"):
        TrainConfig(preset="tiny", first_frame_object_dropout=0.5)  # no reference frame: refused
