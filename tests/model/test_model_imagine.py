"""imagine: shapes, determinism, candidate batches, bad input."""

import numpy as np
import pytest
import torch

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.model.decoding import composite_with_first_frame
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


def _with_random_branch(seed=0):
    """A tiny model whose branch is random (a fresh one is zero-initialized: control has no effect yet)."""
    m = ContactFlowWorldModel.from_preset("tiny", seed=seed)
    gen = torch.Generator().manual_seed(seed)
    for p in m.branch.parameters():
        p.data = torch.randn(p.shape, generator=gen) * 0.05
    return m


@pytest.fixture(scope="module")
def controlled():
    return _with_random_branch()


def test_the_control_changes_what_is_imagined(controlled, model):
    frame = _frame(7)
    dense = np.zeros((T, 7, H, W), np.float32)
    dense[:, :, 8:24, 8:24] = 1.0

    def latents(m, control, **kw):
        return m.imagine(frame, control, steps=2, seed=3, return_latents=True, **kw)[:, :, 1:]

    zero = latents(controlled, np.zeros_like(dense))
    # deterministic sampling: any difference is the control's (a dropped control gives exactly 0)
    assert (latents(controlled, dense) - zero).abs().max() > 1e-3
    assert (latents(controlled, _flow()) - latents(controlled, _flow(0.05))).abs().max() > 1e-4
    # control_scale 0 drops the branch: the backbone alone, whatever the control
    assert torch.equal(latents(controlled, dense, control_scale=0.0), latents(controlled, _flow(), control_scale=0.0))
    # a fresh model's zero-initialized branch leaves the backbone's prediction unchanged
    assert torch.equal(latents(model, dense), latents(model, np.zeros_like(dense)))


def test_each_candidate_of_a_batch_is_imagined_under_its_own_flow(controlled):
    frame = _frame(8)
    out = controlled.imagine(frame, [_flow(), _flow(0.05)], steps=2, seed=1, guidance=2.0)
    assert out.shape == (2, T, H, W, 3)
    # candidate 0 draws the first slice of the batch's noise, which is the noise of a batch of one
    single = controlled.imagine(frame, _flow(), steps=2, seed=1, guidance=2.0)
    assert np.abs(out[0].astype(int) - single.astype(int)).max() <= 1
    pair = controlled.imagine(frame, [_flow(), _flow(0.05)], steps=2, seed=1, guidance=2.0, return_latents=True)
    lone = controlled.imagine(frame, _flow(0.05), steps=2, seed=1, guidance=2.0, return_latents=True)
    assert (pair[1] - pair[0])[:, 1:].abs().max() > 1e-4  # the second candidate follows its own flow ...
    assert not torch.allclose(pair[1], lone[0])  # ... under the second slice of the batch's noise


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
    frame = _frame(4)
    static = torch.from_numpy(frame.astype(np.float32) / 127.5 - 1.0).permute(2, 0, 1)[None, :, None]
    latents = model.encode_video(static.expand(1, -1, T, -1, -1).contiguous())
    out = model.render(latents, frame, "first_frame_residual")[0]
    # whatever the VAE does to a scene that does not move cancels: every frame is the real frame
    assert np.abs(out.astype(int) - frame[None].astype(int)).max() <= 1
    direct = model.render(latents, frame, "direct")[0]
    assert np.abs(direct.astype(int) - frame[None].astype(int)).max() > 10  # a random VAE is far from it


def test_first_frame_composite_keeps_the_real_frame_where_nothing_moves(model):
    frame = _frame(5)
    static = torch.from_numpy(frame.astype(np.float32) / 127.5 - 1.0).permute(2, 0, 1)[None, :, None]
    latents = model.encode_video(static.expand(1, -1, T, -1, -1).contiguous())
    out = model.render(latents, frame, "first_frame_composite")[0]
    assert np.abs(out.astype(int) - frame[None].astype(int)).max() <= 1  # no change predicted: the real frame
    sampled = model.imagine(frame, _flow(), steps=2, seed=0, decode="first_frame_composite")
    assert sampled.shape == (T, H, W, 3) and sampled.dtype == np.uint8


def test_composite_takes_the_prediction_where_it_changes_and_grows_the_gate():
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


def test_render_modes_decodes_once_and_each_mode_is_its_definition(model, monkeypatch):
    frame = _frame(6)
    latents = model.imagine(frame, _flow(), steps=2, seed=1, return_latents=True)
    modes = ("direct", "first_frame_residual", "first_frame_composite")
    static = model.static_reference(frame, T)
    decoded = model.decode_latents(latents)  # (1, 3, T, H, W) in [-1, 1]
    calls = []
    real = model.decode_latents
    monkeypatch.setattr(model, "decode_latents", lambda z: calls.append(1) or real(z))
    together = model.render_modes(latents, frame, modes, static)
    assert len(calls) == 1  # the latents are decoded once for all modes (the static reference was passed)

    def to_uint8(v):
        return ((v + 1.0) * 127.5).round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 4, 1).numpy()

    first = torch.from_numpy(frame.astype(np.float32) / 127.5 - 1.0).permute(2, 0, 1)[None, :, None]
    assert np.array_equal(together["direct"], to_uint8(decoded))
    assert np.array_equal(together["first_frame_residual"], to_uint8((first + decoded - static).clamp(-1, 1)))
    assert np.array_equal(together["first_frame_composite"],
                          to_uint8(composite_with_first_frame(decoded, static, first)))
    assert not np.array_equal(together["direct"], together["first_frame_composite"])


def test_a_camera_of_another_aspect_ratio_is_refused_not_stretched(model):
    cam = Camera.from_fov(64, 48, 60.0)  # 4:3 camera, square 32x32 frame
    frames = [np.array([[0.0, 0.0, 1.0, 0.01, 0, 0, 0.9]], np.float32)] * T
    flow = ContactFlow.from_frames(frames, 8.0, camera=cam, coordinate_frame="camera")
    with pytest.raises(ValidationError, match="aspect ratio"):
        model.imagine(_frame(), flow, steps=1)


def test_per_candidate_first_frames_match_the_shared_frame_call(model):
    """(K, H, W, 3) first frames (chained clips of K candidates in one call): with K copies of one
    frame it is the shared-frame call; each candidate starts from its own frame."""
    flows = [_flow(), _flow(0.05)]
    shared = model.imagine(_frame(), flows, steps=2, seed=4)
    stacked = model.imagine(np.stack([_frame(), _frame()]), flows, steps=2, seed=4)
    assert np.abs(shared.astype(int) - stacked.astype(int)).max() <= 2  # batched VAE encoding: float rounding
    mixed = model.imagine(np.stack([_frame(), _frame(9)]), flows, steps=2, seed=4, decode="first_frame_residual")
    assert np.array_equal(mixed[0, 0], _frame()) and np.array_equal(mixed[1, 0], _frame(9))
    with pytest.raises(ValidationError, match="first frames"):
        model.imagine(np.stack([_frame()] * 3), flows, steps=1)
