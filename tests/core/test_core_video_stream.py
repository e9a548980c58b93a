"""Streaming mp4 encoder and lazy, seeking video frames."""

import numpy as np
import pytest

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.video import VideoAppender, VideoEncoding, read_video
from contactflow.data.frames import VideoFrames


def _flat(i, h=32, w=48):
    return np.full((h, w, 3), 10 * i, np.uint8)


@pytest.fixture(scope="module")
def twenty_frames(tmp_path_factory):
    path = tmp_path_factory.mktemp("v") / "f.mp4"
    video = VideoAppender(path, 10, 48, 32)
    for i in range(20):
        video.append(_flat(i))
    video.close()
    return path


def test_episode_in_the_middle_of_a_file_starts_at_its_own_first_frame(twenty_frames):
    frames = VideoFrames(twenty_frames, start=7, length=5)
    np.testing.assert_allclose(frames.read_all().mean(axis=(1, 2, 3)), [70, 80, 90, 100, 110], atol=2)


def test_opening_and_shape_decode_nothing(twenty_frames):
    frames = VideoFrames(twenty_frames, start=3, length=4)
    assert len(frames) == 4 and frames.frame_shape == (32, 48, 3)
    assert frames._cache is None


def test_asking_for_more_frames_than_the_file_has_is_a_file_format_error(twenty_frames):
    with pytest.raises(FileFormatError, match="expected 5 frames"):
        VideoFrames(twenty_frames, start=18, length=5).read_all()


def test_odd_frame_sizes_follow_the_one_odd_size_rule_of_whole_clips(tmp_path):
    # the same rule as write_video: padded to even for yuv420p, true size in the tag, cropped on reading
    video = VideoAppender(tmp_path / "odd.mp4", 5, 33, 17, VideoEncoding(crf=10))
    frames = np.zeros((3, 17, 33, 3), np.uint8)
    frames[:, :, 16:] = 200  # right half bright: a crop at the wrong side would show up in the means
    for f in frames:
        video.append(f)
    video.close()
    lazy = VideoFrames(tmp_path / "odd.mp4")
    assert lazy.frame_shape == (17, 33, 3)
    got = lazy.read_all()
    assert got.shape == (3, 17, 33, 3)
    np.testing.assert_allclose(got[:, :, 20:].mean(), 200, atol=3)
    np.testing.assert_allclose(got[:, :, :12].mean(), 0, atol=3)
    assert read_video(tmp_path / "odd.mp4").shape == (3, 17, 33, 3)


def test_frame_of_the_wrong_size_is_refused(tmp_path):
    video = VideoAppender(tmp_path / "a.mp4", 10, 48, 32)
    with pytest.raises(ValidationError, match="frame"):
        video.append(np.zeros((32, 40, 3), np.uint8))
    video.close()


@pytest.mark.parametrize("fps", [8.0, 29.97, 12.5])
def test_frame_rates_whose_timescale_the_muxer_changes_still_index_frames_by_time(tmp_path, fps):
    video = VideoAppender(tmp_path / "a.mp4", fps, 48, 32)
    for i in range(12):
        video.append(_flat(i))
    video.close()
    frames = VideoFrames(tmp_path / "a.mp4", start=9, length=3)
    np.testing.assert_allclose(frames.read_all().mean(axis=(1, 2, 3)), [90, 100, 110], atol=2)
