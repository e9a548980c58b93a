"""The object tracker pinned on a synthetic scene (truth masks known exactly)."""

import numpy as np
import pytest

from contactflow.core.errors import ValidationError
from contactflow.metrics.object_track import (
    appearance_from_frame,
    score_track,
    summarize_tracks,
    track_from_masks,
    track_object,
    truth_object_masks,
)
from contactflow.metrics.stats import bootstrap_ci


def _scene(T=6, H=64, W=64, size=7, color=(30, 40, 210), hide=None):
    rng = np.random.default_rng(0)
    frames = np.empty((T, H, W, 3), np.uint8)
    frames[:] = (170, 150, 170)
    frames[:, 40:56, 30:50] = (90, 60, 30)  # a brown tray
    frames = np.clip(frames + rng.normal(0, 3, frames.shape), 0, 255).astype(np.uint8)
    masks = np.zeros((T, H, W), bool)
    for t in range(T):
        r, c = 10 + 4 * t, 8 + 6 * t
        if hide is not None and t == hide:
            continue
        masks[t, r:r + size, c:c + size] = True
        frames[t, r:r + size, c:c + size] = color
        frames[t, r:r + 2, c:c + size] = (np.array(color) * 0.6).astype(np.uint8)  # a darker face
    return frames, masks


def test_tracker_on_truth_is_exact():
    frames, masks = _scene()
    app = appearance_from_frame(frames[0], masks[0])
    track = track_object(frames, app)
    score = score_track(track, masks)
    assert track.found.all()
    assert score.detection_rate == 1.0
    assert score.centroid_error_mean_px < 0.5
    assert score.iou_mean > 0.9
    truth = track_from_masks(masks)
    np.testing.assert_allclose(track.centroid, truth.centroid, atol=0.5)


def test_moved_and_blurred_object_is_found_and_copy_is_wrong():
    frames, masks = _scene()
    blurred = frames.astype(np.float32)
    blurred = (blurred + np.roll(blurred, 1, 1) + np.roll(blurred, 1, 2) + np.roll(blurred, -1, 1)
               + np.roll(blurred, -1, 2)) / 5
    app = appearance_from_frame(frames[0], masks[0])
    score = score_track(track_object(blurred.astype(np.uint8), app), masks)
    assert score.detection_rate == 1.0 and score.centroid_error_mean_px < 1.0
    copy = np.repeat(frames[:1], len(frames), axis=0)
    cscore = score_track(track_object(copy, app), masks, frames=slice(1, None))
    assert cscore.centroid_error_mean_px > 10  # the object moved ~7 px per frame
    assert np.isnan(cscore.detection[0])  # frame 0 not scored


def test_signed_offset_separates_a_shift_from_scatter():
    frames, masks = _scene()
    app = appearance_from_frame(frames[0], masks[0])
    shifted = np.roll(frames, 3, axis=1)  # the whole picture 3 px lower
    score = score_track(track_object(shifted, app), masks)
    np.testing.assert_allclose(score.centroid_offset_mean_px, [0.0, 3.0], atol=0.3)
    assert score.centroid_error_mean_px == pytest.approx(3.0, abs=0.3)
    s = summarize_tracks([score] * 2)
    assert s["per_clip"]["centroid_offset_y_px"]["value"] == pytest.approx(3.0, abs=0.3)
    assert abs(s["per_clip"]["centroid_offset_x_px"]["value"]) < 0.3
    exact = score_track(track_object(frames, app), masks)
    assert np.abs(exact.centroid_offset_mean_px).max() < 0.5


def test_missing_object_is_reported_not_found():
    frames, masks = _scene()
    gone = frames.copy()
    gone[3] = gone[3][masks[3].argmax() * 0]  # nothing there: frame 3 becomes background only
    gone[3] = (170, 150, 170)
    app = appearance_from_frame(frames[0], masks[0])
    track = track_object(gone, app)
    assert not track.found[3] and np.isnan(track.centroid[3]).all() and not track.mask[3].any()
    score = score_track(track, masks)
    assert score.detection[3] == 0.0 and np.isnan(score.centroid_error_px[3]) and score.iou[3] == 0.0
    assert np.isnan(score.centroid_offset_px[3]).all()
    assert score.n_found == len(frames) - 1


def test_invisible_truth_frames_are_not_scored_and_exclusion_hides_pixels():
    frames, masks = _scene(hide=2)
    app = appearance_from_frame(frames[0], masks[0])
    score = score_track(track_object(frames, app), masks)
    assert not score.visible[2] and np.isnan(score.detection[2]) and score.n_visible == len(frames) - 1
    track = track_object(frames, app, exclude=masks)
    assert not track.found.any()


def test_summary_and_truth_masks_and_errors():
    frames, masks = _scene()
    app = appearance_from_frame(frames[0], masks[0])
    s = summarize_tracks([score_track(track_object(frames, app), masks)] * 3)
    assert s["clips"] == 3 and s["per_frame"]["detection_rate"]["n"] == 18
    small = truth_object_masks(masks, 32, 32)
    assert small.shape == (6, 32, 32) and 9 <= small[0].sum() <= 16  # a 7x7 square is 3.5x3.5 at half size
    with pytest.raises(ValidationError):
        appearance_from_frame(frames[0], np.zeros((64, 64), bool))
    with pytest.raises(ValidationError):
        track_object(frames[:, :32], app)


def test_bootstrap_ci():
    e = bootstrap_ci([1.0, 2.0, 3.0, np.nan, 4.0])
    assert e.n == 4 and e.value == 2.5 and 1.0 <= e.ci_low < 2.5 < e.ci_high <= 4.0
    assert bootstrap_ci([np.nan]).n == 0
