"""The processor: one geometry and one normalization for training, imagine and evaluation."""

import json
import warnings

import numpy as np
import pytest
import torch

from contactflow.core.errors import ValidationError
from contactflow.model.dataset import ClipDataConfig, ContactFlowClipDataset
from contactflow.model.processor_contactflow import (
    PROCESSOR_CONFIG,
    ContactFlowProcessor,
    OutOfDistributionWarning,
    ProcessorConfig,
)


def _dataset(root, **kw):
    cfg = dict(source=str(root), num_frames=9, height=32, width=32, window_stride=2, cache_windows=False)
    cfg.update(kw)
    return ContactFlowClipDataset(ClipDataConfig(**cfg))


def test_training_and_imagine_give_the_same_control_tensor_for_the_same_window(synthetic_dataset):
    from contactflow.data.lerobot import LeRobotDataset

    data = _dataset(synthetic_dataset, frame_stride=1)
    index = 1
    eid, start = data.windows[index]
    item = data[index]
    # the imagine path: raw first frame at source size (64x48), the raw camera, the episode's flow
    episode = LeRobotDataset(synthetic_dataset).load_episode(eid)
    stream = episode.camera_stream(None)
    flow = episode.ground_truth["contact_patch"].crop(start, 9)
    inputs = data.processor.prepare(np.asarray(stream.rgb[start]), [flow], stream.camera, warn=False)
    control = torch.from_numpy(inputs.control[0]).permute(1, 0, 2, 3)  # (7, T, H, W) as the dataset's
    assert control.abs().sum() > 0
    torch.testing.assert_close(control, item["control"], rtol=0, atol=0)
    # and the same first frame, normalized the same way
    torch.testing.assert_close(data.processor.to_model(inputs.first_frame)[0, :, 0], item["video"][:, 0],
                               rtol=0, atol=0)


def test_a_non_square_frame_is_cropped_not_stretched():
    proc = ContactFlowProcessor(ProcessorConfig(height=32, width=32, num_frames=5))
    plan = proc.plan(64, 48)
    assert (plan.resized_width, plan.resized_height, plan.left, plan.top) == (43, 32, 5, 0)
    frame = np.zeros((48, 64, 3), np.uint8)
    frame[:, :8] = 255  # a bright band at the left edge: the crop removes most of it
    out = plan.rgb(frame)
    assert out.shape == (32, 32, 3) and out[:, 2:].max() < 255


def test_normalization_round_trips_uint8():
    proc = ContactFlowProcessor(ProcessorConfig(height=8, width=8, num_frames=5))
    frames = np.random.default_rng(0).integers(0, 256, (5, 8, 8, 3), dtype=np.uint8)
    x = proc.to_model(frames)
    assert x.shape == (3, 5, 8, 8) and x.min() >= -1 and x.max() <= 1
    np.testing.assert_array_equal(proc.to_uint8(x[None])[0], frames)


def test_config_is_saved_and_loaded_with_a_checkpoint(tmp_path):
    proc = ContactFlowProcessor(ProcessorConfig(height=32, width=48, num_frames=9, frame_stride=2, fps=7.5,
                                                splat_radius=1, train_source_size=(320, 240),
                                                train_embodiments=("panda",)))
    path = proc.save_pretrained(tmp_path)
    assert path.name == PROCESSOR_CONFIG and json.loads(path.read_text())["frame_stride"] == 2
    assert ContactFlowProcessor.from_pretrained(tmp_path).config == proc.config


def test_bad_config_is_refused():
    with pytest.raises(ValidationError, match="num_frames"):
        ProcessorConfig(height=32, width=32, num_frames=8)
    with pytest.raises(ValidationError, match="control_source"):
        ProcessorConfig(height=32, width=32, num_frames=9, control_source="joints")
    with pytest.raises(ValidationError, match="unknown"):
        ProcessorConfig.from_dict({"height": 32, "width": 32, "num_frames": 9, "hieght": 1})


def test_inputs_unlike_the_training_inputs_warn():
    proc = ContactFlowProcessor(ProcessorConfig(height=32, width=32, num_frames=5, train_source_size=(64, 48),
                                                train_embodiments=("panda",)))
    assert proc.out_of_distribution(64, 48, embodiment="panda") == []
    reasons = proc.out_of_distribution(320, 240, embodiment="human_hand")
    assert any("320x240" in r for r in reasons) and any("human_hand" in r for r in reasons)
    from contactflow.core.camera import Camera
    from contactflow.core.flow import ContactFlow

    cam = Camera.from_fov(320, 240, 60.0)
    flow = ContactFlow.from_frames([np.array([[0, 0, 1, 0, 0, 0, 1.0]], np.float32)] * 5, 8.0, camera=cam,
                                   coordinate_frame="camera")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        proc.prepare(np.zeros((240, 320, 3), np.uint8), [flow], cam)
    assert any(issubclass(w.category, OutOfDistributionWarning) for w in caught)
