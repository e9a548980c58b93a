"""ModelImaginer: a whole plan imagined as a chain of model-length clips, each clip starting from
the last frame imagined before it, every candidate from its own frames."""

import numpy as np
import pytest

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.model.world_model import ContactFlowWorldModel
from contactflow.verify.sim import ModelImaginer

H = W = 32


def _flow(T, shift=0.0):
    cam = Camera.from_fov(W, H, 60.0)
    frames = [np.array([[0.02 + shift + 0.002 * t, 0.0, 1.0, 0.002, 0, 0, 1.0]], np.float32) for t in range(T)]
    return ContactFlow.from_frames(frames, fps=8.0, camera=cam)


class CountingModel:
    """Imagines frame t of a clip as its first frame + t (so the chaining shows in the pixels); all
    K candidates of a clip arrive in one call (one first frame, or one per candidate)."""

    def __init__(self):
        self.calls = []

    def imagine(self, first_frame, contact_flows, steps, seed, decode="direct", guidance=1.0):
        firsts = np.asarray(first_frame)
        firsts = np.broadcast_to(firsts, (len(contact_flows), *firsts.shape)) if firsts.ndim == 3 else firsts
        n = contact_flows[0].num_frames
        self.calls.append({"first": [int(f[0, 0, 0]) for f in firsts],
                           "start": contact_flows[0].metadata.get("crop_start", 0), "K": len(contact_flows),
                           "frames": n, "steps": steps, "seed": seed})
        return np.stack([np.stack([np.clip(f.astype(int) + t, 0, 255).astype(np.uint8) for t in range(n)])
                         for f in firsts])


def test_a_plan_of_three_clips_is_imagined_as_one_continuous_video():
    model = CountingModel()
    first = np.full((H, W, 3), 10, np.uint8)
    flows = [_flow(33), _flow(33, 0.01)]
    videos = ModelImaginer(model, clip_frames=17, steps=3).imagine_batch(first, flows, None, seed=5)
    assert [v.shape for v in videos] == [(33, H, W, 3)] * 2
    # frame t of the plan is first + t: clip 2 started from clip 1's last frame (10 + 16), not from frame 0
    np.testing.assert_array_equal(videos[0][:, 0, 0, 0], 10 + np.arange(33))
    # one batched call per clip with both candidates; clip 2 from each candidate's own last frame
    assert [(c["start"], c["first"], c["K"], c["frames"], c["seed"]) for c in model.calls] == [
        (0, [10, 10], 2, 17, 5), (16, [26, 26], 2, 17, 21)]
    assert all(c["steps"] == 3 for c in model.calls)


def test_a_plan_shorter_than_one_clip_is_refused():
    with pytest.raises(ValidationError, match="crop"):
        ModelImaginer(CountingModel(), clip_frames=17).imagine_batch(np.zeros((H, W, 3), np.uint8), [_flow(9)],
                                                                     None, seed=0)


def test_with_a_world_model_the_chain_is_as_long_as_the_plan_and_repeats_for_a_seed():
    model = ContactFlowWorldModel.from_preset("tiny", seed=0)
    first = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    imaginer = ModelImaginer(model, clip_frames=5, steps=1)
    a = imaginer.imagine_batch(first, [_flow(9)], "", seed=1)[0]
    b = imaginer.imagine_batch(first, [_flow(9)], "", seed=1)[0]
    assert a.shape == (9, H, W, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and np.array_equal(a[0], first)  # the real first frame starts the plan
    second_clip = model.imagine(a[4], _flow(9).crop(4, 5), steps=1, seed=1 + 4)
    np.testing.assert_array_equal(a[5:], second_clip[1:])
