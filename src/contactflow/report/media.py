"""Writing the report's media: H.264 mp4 clips (browser-playable) and PNG posters."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from contactflow.core.errors import ValidationError
from contactflow.core.video import write_video


def write_mp4(path: str | Path, frames: np.ndarray, fps: float = 8.0) -> Path:
    """Encode (T, H, W, 3) uint8 frames as browser-playable H.264/yuv420p mp4.

    ``contactflow.core.video.write_video`` does the encoding (odd sizes padded by one pixel,
    atomic write); this only checks the frames and names the report file in errors.
    """
    path = Path(path)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValidationError("frames", "(T, H, W, 3) uint8", f"shape {frames.shape} dtype {frames.dtype}", path)
    return write_video(path, frames, fps)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write one (H, W, 3) uint8 image as PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(path)
    return path
