"""Training data from any source: agent masks reach the loss, clip sizes and strides follow the preset,
the Wan folder's scheduler is the one loaded."""

import dataclasses
import json

import numpy as np
import pytest

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.io import save_flow
from contactflow.data.lerobot import write_dataset
from contactflow.extract.robot.output import encode_agent_masks
from contactflow.model.configuration_contactflow import PRESETS
from contactflow.model.configuration_train import TrainConfig
from contactflow.model.dataset import ClipDataConfig, ContactFlowClipDataset
from synthetic_clips import synthetic_episode


@pytest.fixture(scope="module")
def unsegmented(tmp_path_factory):
    """The synthetic episodes without their segmentation, plus an extraction-style output folder
    holding their contact flow and the agent masks the segmentation gave."""
    root = tmp_path_factory.mktemp("sources")
    eps, masks = [], {}
    for seed in range(2):
        ep = synthetic_episode(seed)
        stream = ep.cameras["exterior"]
        masks[ep.episode_id] = np.stack([stream.agent_mask(t) for t in range(ep.num_frames)])
        ep.cameras["exterior"] = dataclasses.replace(stream, segmentation=None, segmentation_labels={})
        eps.append(ep)
    write_dataset(root / "data", eps, fps=10.0)
    out = root / "extracted"
    (out / "flows").mkdir(parents=True)
    (out / "masks").mkdir()
    for ep in eps:
        save_flow(out / "flows" / f"{ep.episode_id}.cflow.safetensors", ep.ground_truth["contact_patch"])
        (out / "masks" / f"{ep.episode_id}.agentmask.npz").write_bytes(encode_agent_masks(masks[ep.episode_id]))
    return root / "data", out, masks


def test_a_source_without_masks_is_an_error_naming_the_fix(unsegmented):
    data, _, _ = unsegmented
    ds = ContactFlowClipDataset(ClipDataConfig(source=str(data), num_frames=5, window_stride=4))
    with pytest.raises(ValidationError, match="--no-agent-mask"):
        ds[0]


def test_no_agent_mask_trains_unmasked_by_request(unsegmented):
    data, _, _ = unsegmented
    ds = ContactFlowClipDataset(ClipDataConfig(source=str(data), num_frames=5, window_stride=4, no_agent_mask=True))
    assert float(ds[0]["agent_mask"].sum()) == 0.0


def test_extraction_masks_reach_the_clips_like_the_segmentation_did(unsegmented, synthetic_dataset):
    data, out, masks = unsegmented
    cfg = ClipDataConfig(source=str(data), flow_dir=str(out), num_frames=5, window_stride=4)
    from_extraction = ContactFlowClipDataset(cfg)
    from_segmentation = ContactFlowClipDataset(dataclasses.replace(cfg, source=str(synthetic_dataset), flow_dir=None))
    assert from_extraction.windows == from_segmentation.windows
    for i in (0, len(from_extraction) - 1):
        a, b = from_extraction[i]["agent_mask"], from_segmentation[i]["agent_mask"]
        assert float(a.sum()) > 0
        np.testing.assert_array_equal(a.numpy(), b.numpy())


def test_masks_of_another_size_are_refused(unsegmented, tmp_path):
    data, out, masks = unsegmented
    bad = tmp_path / "bad"
    (bad / "flows").mkdir(parents=True)
    (bad / "masks").mkdir()
    for eid, m in masks.items():
        name = f"{eid}.cflow.safetensors"
        (bad / "flows" / name).write_bytes((out / "flows" / name).read_bytes())
        (bad / "masks" / f"{eid}.agentmask.npz").write_bytes(encode_agent_masks(m[:, ::2]))
    ds = ContactFlowClipDataset(ClipDataConfig(source=str(data), flow_dir=str(bad), num_frames=5, window_stride=4))
    with pytest.raises(ValidationError, match="agent masks"):
        ds[0]


def test_frame_stride_follows_the_preset_fps_unless_given(synthetic_dataset):
    auto = ContactFlowClipDataset(ClipDataConfig(source=str(synthetic_dataset), num_frames=5, frame_stride=None,
                                                 target_fps=5.0))
    assert auto.source_fps == 10.0 and auto.config.frame_stride == 2
    given = ContactFlowClipDataset(ClipDataConfig(source=str(synthetic_dataset), num_frames=5, frame_stride=1,
                                                  target_fps=5.0))
    assert given.config.frame_stride == 1


@pytest.mark.parametrize("name", ["wan22_ti2v_5b", "wan22_i2v_a14b", "wan21_vace_14b", "tiny"])
def test_presets_train_at_their_true_size(name):
    p = PRESETS[name]
    d = TrainConfig.load(name).data
    assert (d.num_frames, d.height, d.width, d.target_fps, d.frame_stride) == (p.num_frames, p.height, p.width, p.fps,
                                                                               None)
    yaml_like = TrainConfig.from_dict({"preset": name, "data": {"source": "x", "height": 96}})
    assert yaml_like.data.height == 96 and yaml_like.data.width == p.width  # an override keeps the rest


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_vae_stats_match_the_latent_channels_and_480p_presets_shift_3(name):
    p = PRESETS[name]
    assert len(p.vae["latents_mean"]) == len(p.vae["latents_std"]) == p.z_dim
    if p.height == 480:
        assert p.flow_shift == 3.0


def test_the_scheduler_a_wan_folder_ships_is_loaded_with_its_flow_shift(tmp_path):
    pytest.importorskip("diffusers")
    from diffusers import UniPCMultistepScheduler

    from contactflow.model.building import load_scheduler

    UniPCMultistepScheduler(prediction_type="flow_prediction", use_flow_sigmas=True, flow_shift=3.0,
                            num_train_timesteps=1000).save_config(tmp_path / "scheduler")
    s = load_scheduler(tmp_path / "scheduler", PRESETS["wan22_ti2v_5b"])
    assert type(s).__name__ == "UniPCMultistepScheduler" and s.config.flow_shift == 3.0
    s.set_timesteps(30)
    unshifted = np.linspace(1000, 0, 31)[1]  # 967: the second timestep without a shift
    assert int(s.timesteps[0]) == 999 and int(s.timesteps[3]) == 964 and int(s.timesteps[1]) > unshifted
    cfg = json.loads((tmp_path / "scheduler" / "scheduler_config.json").read_text())
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "scheduler_config.json").write_text(json.dumps({**cfg, "_class_name": "NoSuchScheduler"}))
    with pytest.raises(FileFormatError, match="NoSuchScheduler"):
        load_scheduler(tmp_path / "other", PRESETS["wan22_ti2v_5b"])


def test_weighted_epoch_sampler_draws_sources_by_weight_and_repeats_by_seed():
    from contactflow.model.train import WeightedEpochSampler

    s = WeightedEpochSampler([10, 30], [0.8, 0.2], seed=3)
    draws = []
    for epoch in range(50):
        s.set_epoch(epoch)
        draws += list(s)
    first = np.mean(np.asarray(draws) < 10)
    assert abs(first - 0.8) < 0.03 and len(draws) == 50 * 40 and max(draws) < 40
    s.set_epoch(7)
    again = WeightedEpochSampler([10, 30], [0.8, 0.2], seed=3)
    again.set_epoch(7)
    assert list(s) == list(again)


def test_train_mixes_two_sources_from_the_command_line(unsegmented, synthetic_dataset, tmp_path, capsys):
    from contactflow.cli.main import main

    data, out, _ = unsegmented
    rc = main(["train", "tiny", "--data", str(synthetic_dataset), "--data", str(data), "--flow-dir", "none",
               "--flow-dir", str(out), "--mix", "0.7,0.3", "--max-steps", "2", "--batch-size", "2",
               "--output", str(tmp_path / "run"), "--set", "data.num_frames=5", "--json"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "weight 0.700" in printed and "weight 0.300" in printed
    with pytest.raises(ValidationError, match="mix"):
        TrainConfig.from_dict({"preset": "tiny", "data": {"source": "a"}, "extra_sources": [{"source": "b"}],
                               "mix": [1.0]})
