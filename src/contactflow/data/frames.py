"""Lazy per-frame sources: frames are decoded when asked for, not when an Episode is opened."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.video import decode_frames, video_size


@runtime_checkable
class FrameSource(Protocol):
    """A sequence of equally shaped frames, e.g. (H, W, 3) uint8 RGB or (H, W) float32 depth."""

    def __len__(self) -> int: ...

    def __getitem__(self, t: int) -> np.ndarray: ...

    @property
    def frame_shape(self) -> tuple[int, ...]: ...

    def read_all(self) -> np.ndarray: ...


class ArrayFrames:
    """Frames held in (or memory-mapped from) one (T, ...) array."""

    def __init__(self, array: np.ndarray, name: str = "frames"):
        self.array = np.asarray(array)
        if self.array.ndim < 3:
            raise ValidationError(name, "a (T, H, W[, C]) array", f"shape {self.array.shape}")
        self.name = name

    def __len__(self) -> int:
        return int(self.array.shape[0])

    def __getitem__(self, t: int) -> np.ndarray:
        return self.array[t]

    @property
    def frame_shape(self) -> tuple[int, ...]:
        return tuple(self.array.shape[1:])

    def read_all(self) -> np.ndarray:
        return np.asarray(self.array)


class VideoFrames:
    """RGB frames of a video file (mp4 etc.), decoded on first access (``core.video.decode_frames``) and cached.

    Opening is cheap: ``len`` (when ``length`` is given) and ``frame_shape`` (read from the stream
    header) decode nothing. The first frame access seeks to the keyframe before ``start`` and
    decodes ``length`` frames from there.

    Args:
        path: the video file.
        start: index of the first frame of this episode inside the file (LeRobot v3 stores many
            episodes per file); frame i of the file is the one presented at ``i / fps``.
        length: number of frames (default: to the end of the file).
    """

    def __init__(self, path: str | Path, start: int = 0, length: int | None = None):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileFormatError(self.path, "video file not found")
        if start < 0 or (length is not None and length < 0):
            raise ValidationError("VideoFrames", "start >= 0 and length >= 0", f"start={start}, length={length}",
                                  self.path)
        self.start = int(start)
        self._length = None if length is None else int(length)
        self._cache: np.ndarray | None = None
        self._shape: tuple[int, ...] | None = None

    def _decode(self) -> np.ndarray:
        if self._cache is None:
            self._cache = decode_frames(self.path, self.start, self._length)
        return self._cache

    def __len__(self) -> int:
        if self._length is not None:
            return self._length
        return len(self._decode())

    def __getitem__(self, t: int) -> np.ndarray:
        return self._decode()[t]

    @property
    def frame_shape(self) -> tuple[int, ...]:
        if self._cache is not None:
            return tuple(self._cache.shape[1:])
        if self._shape is None:
            width, height = video_size(self.path)
            self._shape = (height, width, 3)
        return self._shape

    def read_all(self) -> np.ndarray:
        return self._decode()
