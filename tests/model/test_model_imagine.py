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


def test_first_frame_composite_keeps_the_real_frame_where_nothing_moves(model):
    import torch

    frame = _frame(5)
    static = torch.from_numpy(frame.astype(np.float32) / 127.5 - 1.0).permute(2, 0, 1)[None, :, None]
    latents = model.encode_video(static.expand(1, -1, T, -1, -1).contiguous())
    out = model.render(latents, frame, "first_frame_composite")[0]
    assert np.abs(out.astype(int) - frame[None].astype(int)).max() <= 1  # no change predicted: the real frame
    sampled = model.imagine(frame, _flow(), steps=2, seed=0, decode="first_frame_composite")
    assert sampled.shape == (T, H, W, 3) and sampled.dtype == np.uint8


def test_composite_takes_the_prediction_where_it_changes_and_grows_the_gate():
    import torch

    from contactflow.core.errors import ValidationError
    from contactflow.model.decoding import composite_with_first_frame

    frame = torch.full((1, 3, 1, 16, 16), -0.5)
    static = torch.full((1, 3, 5, 16, 16), -0.45)  # the VAE's own (imperfect) rendering of "nothing moved"
    video = static.clone().repeat(2, 1, 1, 1, 1)
    video[:, :, 2:, 6:10, 6:10] = 0.9  # a moving object in frames 2..4
    out = composite_with_first_frame(video, static, frame, gate=(0.05, 0.15), grow=2)
    assert out.shape == video.shape
    assert torch.allclose(out[:, :, :2], frame.expand(2, 3, 2, 16, 16))  # no change: the real frame, not the VAE's
    assert torch.allclose(out[:, :, 2:, 6:10, 6:10], video[:, :, 2:, 6:10, 6:10])  # the change comes through
    assert torch.allclose(out[:, :, 2:, 7, 5], video[:, :, 2:, 7, 5])  # next to it too (grown gate) ...
    fade = torch.tensor(2 / 3 * -0.45 + 1 / 3 * -0.5)  # 2 px away the 3x3 mean fades the gate to 2/3
    assert torch.allclose(out[:, :, 2:, 7, 4], fade)
    assert torch.allclose(out[:, :, 2:, 0, 0], frame[:, :, 0, 0, 0, None].expand(2, 3, 3))  # far away: the frame
    half = composite_with_first_frame(video.clamp(max=-0.45 + 0.2), static, frame, gate=(0.05, 0.15), grow=0)
    assert torch.allclose(half[:, :, 2:, 8, 8], torch.tensor(0.5 * -0.25 + 0.5 * -0.5))  # change 0.1: gate 0.5
    with pytest.raises(ValidationError, match="low < high"):
        composite_with_first_frame(video, static, frame, gate=(0.2, 0.1))


def test_render_modes_decodes_once_and_matches_render(model):
    frame = _frame(6)
    latents = model.imagine(frame, _flow(), steps=2, seed=1, return_latents=True)
    modes = ("direct", "first_frame_residual", "first_frame_composite")
    static = model.static_reference(frame, T)
    together = model.render_modes(latents, frame, modes, static)
    assert set(together) == set(modes)
    for d in modes:
        assert np.array_equal(together[d], model.render(latents, frame, d))  # same as one at a time
    assert not np.array_equal(together["direct"], together["first_frame_composite"])


def test_a_camera_of_another_aspect_ratio_is_refused_not_stretched(model):
    cam = Camera.from_fov(64, 48, 60.0)  # 4:3 camera, square 32x32 frame
    frames = [np.array([[0.0, 0.0, 1.0, 0.01, 0, 0, 0.9]], np.float32)] * T
    flow = ContactFlow.from_frames(frames, 8.0, camera=cam, coordinate_frame="camera")
    with pytest.raises(ValidationError, match="aspect ratio"):
        model.imagine(_frame(), flow, steps=1)
