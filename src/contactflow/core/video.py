"""Video files, the one place that talks to PyAV: whole clips (``write_video`` / ``read_video``),
streaming many episodes into one open mp4 (``VideoAppender``, LeRobot v3), decoding a frame range
of a file (``decode_frames``, behind ``data.frames.VideoFrames``), and animated GIFs (Pillow).

**The odd-size rule** (one for every writer): frames are h264 in yuv420p, the pixel format every
player reads. 4:2:0 chroma needs even sizes, so an odd-sized frame is padded by repeating its last
row / column; the true size is stored in the container's ``comment`` tag and every decoder here
crops the padding away again (``video_size`` reports the true size without decoding).

Frame ``i`` of a file is presented at ``i / fps`` (pts ``i`` in ticks of ``1 / fps``, rescaled by
the muxer), which is what LeRobot's ``from_timestamp`` / ``to_timestamp`` index into.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
from PIL import Image

from contactflow.core.atomic import atomic_path
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.validate import check_array

_SIZE_TAG = "contactflow:size={width}x{height}"
_SIZE_RE = re.compile(r"contactflow:size=(\d+)x(\d+)")


def check_frames(frames, field: str = "frames") -> np.ndarray:
    """``frames`` as a (T, H, W, 3) uint8 array (T >= 1), or ValidationError naming ``field``."""
    arr = check_array(field, frames, (None, None, None, 3))
    if arr.dtype != np.uint8:
        raise ValidationError(field, "dtype uint8 (0..255 RGB)", f"dtype {arr.dtype}")
    if arr.shape[0] < 1 or arr.shape[1] < 1 or arr.shape[2] < 1:
        raise ValidationError(field, "at least one non-empty frame", f"shape {arr.shape}")
    return arr


def _check_fps(fps: float) -> float:
    if not (np.isfinite(fps) and fps > 0):
        raise ValidationError("fps", "a positive frame rate", repr(fps))
    return float(fps)


def pad_to_even(frames: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) frames padded to even H and W by repeating the last row / column (the odd-size rule)."""
    pad_h, pad_w = frames.shape[-3] % 2, frames.shape[-2] % 2
    if not (pad_h or pad_w):
        return frames
    pad = [(0, 0)] * (frames.ndim - 3) + [(0, pad_h), (0, pad_w), (0, 0)]
    return np.pad(frames, pad, mode="edge")


def open_video(path: str | Path):
    """Open a video file for reading (a PyAV container with at least one video stream)."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "video file not found")
    try:
        container = av.open(str(path))
    except (av.error.InvalidDataError, av.error.FFmpegError, OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(path, f"cannot open video: {exc}") from exc
    if not container.streams.video:
        container.close()
        raise FileFormatError(path, "no video stream")
    return container


def _true_size(container) -> tuple[int, int] | None:
    """(width, height) stored by the odd-size rule, or None (no padding recorded)."""
    match = _SIZE_RE.search(container.metadata.get("comment", ""))
    return (int(match.group(1)), int(match.group(2))) if match else None


def video_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of the frames the decoders here return, read from the header (no decoding)."""
    with open_video(path) as container:
        size = _true_size(container)
        if size is not None:
            return size
        ctx = container.streams.video[0].codec_context
        return int(ctx.width), int(ctx.height)


def video_frame_count(path: str | Path) -> int | None:
    """Frame count from the container header (None when the header does not say)."""
    with open_video(path) as container:
        return int(container.streams.video[0].frames or 0) or None


def _indexed_frames(container, stream, start: int) -> Iterator[tuple[int, av.VideoFrame]]:
    """Yield (file frame index, frame) from about ``start`` on, seeking when timestamps allow."""
    rate, tb = stream.average_rate or stream.guessed_rate, stream.time_base
    t0 = stream.start_time or 0
    if start > 0 and rate and tb:
        container.seek(int(round(start / rate / tb)) + t0, stream=stream, backward=True, any_frame=False)
        for frame in container.decode(stream):
            if frame.pts is None:  # no timestamps: fall back to counting from the file start
                break
            yield int(round(float((frame.pts - t0) * tb * rate))), frame
        else:
            return
        container.seek(0, stream=stream)
    yield from enumerate(container.decode(stream))


def decode_frames(path: str | Path, start: int = 0, length: int | None = None) -> np.ndarray:
    """Frames ``start .. start + length`` of a video file as (T, H, W, 3) uint8 RGB.

    Seeks to the keyframe before ``start`` (LeRobot v3 stores many episodes per file; frame ``i``
    is the one presented at ``i / fps``), decodes from there and crops the odd-size padding.

    Raises:
        FileFormatError: unreadable file, or fewer frames than ``length`` from ``start`` (or none
            at all when ``length`` is None).
    """
    path = Path(path)
    frames = []
    stop = None if length is None else start + length
    try:
        with open_video(path) as container:
            size = _true_size(container)
            stream = container.streams.video[0]
            for i, frame in _indexed_frames(container, stream, start):
                if stop is not None and i >= stop:
                    break
                if i >= start:
                    frames.append(frame.to_ndarray(format="rgb24"))
    except (av.error.InvalidDataError, av.error.FFmpegError, UnicodeDecodeError) as exc:
        raise FileFormatError(path, f"cannot decode video: {exc}") from exc
    if length is not None and len(frames) != length:
        raise FileFormatError(path, f"expected {length} frames from index {start}, decoded {len(frames)}")
    if not frames:
        if length == 0:
            width, height = video_size(path)
            return np.zeros((0, height, width, 3), np.uint8)
        raise FileFormatError(path, f"no frames decoded from index {start}")
    video = np.stack(frames)
    if size is not None:
        video = video[:, :size[1], :size[0]]
    return np.ascontiguousarray(video)


def write_video(path: str | Path, frames: np.ndarray, fps: float, crf: int = 18) -> Path:
    """Write RGB frames to an h264 mp4 (yuv420p), atomically.

    Args:
        path: output file (``.mp4``).
        frames: (T, H, W, 3) uint8 RGB.
        fps: frames per second.
        crf: x264 constant rate factor (0 lossless .. 51 worst; 18 is visually near-lossless).

    Returns:
        ``path``.
    """
    frames = check_frames(frames)
    fps = _check_fps(fps)
    if int(crf) != crf or not 0 <= crf <= 51:
        raise ValidationError("crf", "an integer in [0, 51]", repr(crf))
    T, H, W, _ = frames.shape
    frames = pad_to_even(frames)
    pad_h, pad_w = H % 2, W % 2
    rate = Fraction(fps).limit_denominator(1001)
    path = Path(path)
    with atomic_path(path) as tmp:
        try:
            with av.open(str(tmp), "w", format="mp4") as container:
                container.metadata["comment"] = _SIZE_TAG.format(width=W, height=H)
                stream = container.add_stream("libx264", rate=rate)
                stream.width, stream.height = W + pad_w, H + pad_h
                stream.pix_fmt = "yuv420p"
                stream.options = {"crf": str(int(crf)), "preset": "fast"}
                for frame in frames:
                    for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                        container.mux(packet)
                for packet in stream.encode():
                    container.mux(packet)
        except (av.error.FFmpegError, ValueError) as exc:
            raise FileFormatError(path, f"cannot encode h264 video: {exc}") from exc
    return path


def read_video(path: str | Path) -> np.ndarray:
    """Decode all frames of a video file to (T, H, W, 3) uint8 RGB (odd-size padding removed)."""
    return decode_frames(path)


def write_gif(path: str | Path, frames: np.ndarray, fps: float, loop: int = 0) -> Path:
    """Write RGB frames as an animated GIF (Pillow), atomically.

    Args:
        path: output file (``.gif``).
        frames: (T, H, W, 3) uint8 RGB.
        fps: frames per second (GIF stores delays in 10 ms units, so it is rounded).
        loop: number of loops, 0 = forever.
    """
    frames = check_frames(frames)
    fps = _check_fps(fps)
    duration_ms = max(10, int(round(100.0 / fps)) * 10)
    images = [Image.fromarray(f) for f in frames]
    path = Path(path)
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=duration_ms,
                       loop=loop, optimize=False, disposal=1)
    return path


@dataclass(frozen=True)
class VideoEncoding:
    """How RGB streams are encoded.

    Attributes:
        codec: FFmpeg encoder name; ``libx264`` gives h264, readable everywhere.
        crf: constant rate factor (0 lossless .. 51 worst; 18 is visually near-lossless).
        preset: x264 speed/size trade-off (``ultrafast`` .. ``veryslow``).
        gop: keyframe interval in frames; small values make seeking to an episode cheap
            (LeRobot uses 2).
        pix_fmt: pixel format; ``yuv420p`` is the compatible choice (odd sizes are padded, the
            odd-size rule of this module).
    """

    codec: str = "libx264"
    crf: int = 18
    preset: str = "fast"
    gop: int = 2
    pix_fmt: str = "yuv420p"

    def __post_init__(self):
        if not 0 <= self.crf <= 51:
            raise ValidationError("VideoEncoding.crf", "an integer in [0, 51]", repr(self.crf))
        if self.gop < 1:
            raise ValidationError("VideoEncoding.gop", "a positive integer", repr(self.gop))


class VideoAppender:
    """An mp4 file open for appending (H, W, 3) uint8 frames.

    Args:
        path: the mp4 to create (its folder must exist).
        fps: frame rate (frames per second; may be fractional, e.g. 29.97).
        width: frame width in pixels.
        height: frame height in pixels.
        encoding: codec settings.
    """

    def __init__(self, path: str | Path, fps: float, width: int, height: int,
                 encoding: VideoEncoding = VideoEncoding()):
        self.path = Path(path)
        self.width, self.height = int(width), int(height)
        self.frames_written = 0
        rate = Fraction(fps).limit_denominator(1001)
        try:
            self._container = av.open(str(self.path), "w", format="mp4")
            self._stream = self._container.add_stream(encoding.codec, rate=rate)
        except (av.error.FFmpegError, ValueError) as exc:
            raise FileFormatError(self.path, f"cannot create a {encoding.codec} video: {exc}") from exc
        if self.width % 2 or self.height % 2:
            self._container.metadata["comment"] = _SIZE_TAG.format(width=self.width, height=self.height)
        self._stream.width, self._stream.height = self.width + self.width % 2, self.height + self.height % 2
        self._stream.pix_fmt = encoding.pix_fmt
        # frames are stamped in ticks of 1 / rate; the mp4 muxer picks its own timescale (it raises
        # small ones, e.g. 8 fps -> 1/16384) and packets are rescaled to it on muxing
        self._time_base = 1 / rate
        options = {"g": str(encoding.gop)}
        if "264" in encoding.codec:
            options.update(crf=str(encoding.crf), preset=encoding.preset, keyint_min=str(encoding.gop))
        self._stream.options = options

    def append(self, frame: np.ndarray) -> None:
        """Encode one (H, W, 3) uint8 frame."""
        frame = np.asarray(frame)
        if frame.shape != (self.height, self.width, 3) or frame.dtype != np.uint8:
            raise ValidationError("frame", f"({self.height}, {self.width}, 3) uint8",
                                  f"shape {frame.shape} dtype {frame.dtype}", self.path)
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(pad_to_even(frame[None])[0]), format="rgb24")
        vf.pts = self.frames_written
        vf.time_base = self._time_base
        for packet in self._stream.encode(vf):
            self._container.mux(packet)
        self.frames_written += 1

    def size_bytes(self) -> int:
        """Bytes on disk so far (the encoder buffers a few frames; the index is written on close)."""
        return self.path.stat().st_size if self.path.exists() else 0

    def close(self) -> None:
        """Flush the encoder and finish the file."""
        if self._container is None:
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None
