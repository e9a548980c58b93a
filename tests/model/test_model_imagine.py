"""imagine: shapes, determinism, candidate batches, bad input."""

import numpy as np
import pytest

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.model.world_model import ContactFlowWorldModel

T, H, W = 9, 32, 32


@pytest.fixture(scope="module")
def model():
    return ContactFlowWorldModel.from_preset("tiny", seed=0)


def _frame(seed=0):
    return np.random.default_rng(seed).integers(0, 255, (H, W, 3), dtype=np.uint8)


def _flow(shift=0.0):
    cam = Camera.from_fov(W, H, 60.0)
    frames = [np.array([[0.05 + shift + 0.01 * t, 0.0, 1.0, 0.01, 0, 0, 1.0]], np.float32) for t in range(T)]
    return ContactFlow.from_frames(frames, fps=8.0, camera=cam)


def test_imagine_returns_uint8_video_of_the_clip_shape_and_repeats_for_a_seed(model):
    a = model.imagine(_frame(), _flow(), steps=2, seed=5)
    b = model.imagine(_frame(), _flow(), steps=2, seed=5)
    assert a.shape == (T, H, W, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)


def test_candidate_flows_share_the_scene_and_give_one_video_each(model):
    out = model.imagine(_frame(), [_flow(), _flow(0.05)], steps=2, seed=1, guidance=2.0)
    assert out.shape == (2, T, H, W, 3)
    single = model.imagine(_frame(), _flow(), steps=2, seed=1, guidance=2.0)
    # the first candidate of a batch draws the same noise slice as a batch of one? no: the noise is
    # drawn for the whole batch; what must hold is that each candidate is a valid video
    assert single.shape == (T, H, W, 3)


def test_imagine_refuses_frame_counts_sizes_and_mismatched_controls(model):
    with pytest.raises(ValidationError, match="4k \\+ 1"):
        model.imagine(_frame(), np.zeros((8, 7, H, W), np.float32), steps=1)
    with pytest.raises(ValidationError, match="multiple of 8"):
        model.imagine(np.zeros((36, 36, 3), np.uint8), np.zeros((T, 7, 36, 36), np.float32), steps=1)
    with pytest.raises(ValidationError, match="32x32"):
        model.imagine(_frame(), np.zeros((T, 7, 16, 16), np.float32), steps=1)
    with pytest.raises(ValidationError, match="H, W, 3"):
        model.imagine(np.zeros((H, W), np.uint8), np.zeros((T, 7, H, W), np.float32), steps=1)


def test_first_frame_residual_decoding_returns_the_real_first_frame_and_bad_modes_fail(model):
    frame = _frame(3)
    out = model.imagine(frame, _flow(), steps=2, seed=0, decode="first_frame_residual")
    assert np.array_equal(out[0], frame)  # the causal VAE decodes frame 0 from z0 alone: the residual is 0
    with pytest.raises(ValidationError, match="decode"):
        model.imagine(frame, _flow(), steps=1, decode="sharpest")


def test_first_frame_residual_decoding_reproduces_a_static_scene_exactly(model):
    import torch

    frame = _frame(4)
    static = torch.from_numpy(frame.astype(np.float32) / 127.5 - 1.0).permute(2, 0, 1)[None, :, None]
    latents = model.encode_video(static.expand(1, -1, T, -1, -1).contiguous())
    out = model.render(latents, frame, "first_frame_residual")[0]
    # whatever the VAE does to a scene that does not move cancels: every frame is the real frame
    assert np.abs(out.astype(int) - frame[None].astype(int)).max() <= 1
    direct = model.render(latents, frame, "direct")[0]
    assert np.abs(direct.astype(int) - frame[None].astype(int)).max() > 10  # a random VAE is far from it
