"""Resize to cover a target size keeping the aspect ratio, then center-crop: frames, masks, cameras.

The world model's processor (``model/processor_contactflow.py``) cuts every training window and
every inference input with a :class:`ResizePlan`; ``contactflow evaluate --resize`` cuts ground
truth the same way. The camera follows the pixels (``Camera.resized`` then ``Camera.cropped``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError


@dataclass(frozen=True)
class ResizePlan:
    """Resize (keeping aspect) to cover the model size, then center-crop. All sizes in pixels."""

    src_width: int
    src_height: int
    resized_width: int
    resized_height: int
    left: int
    top: int
    width: int
    height: int

    @classmethod
    def cover(cls, src_width: int, src_height: int, width: int, height: int) -> ResizePlan:
        s = max(width / src_width, height / src_height)
        rw, rh = max(width, round(src_width * s)), max(height, round(src_height * s))
        return cls(src_width, src_height, rw, rh, (rw - width) // 2, (rh - height) // 2, width, height)

    @property
    def is_identity(self) -> bool:
        return (self.src_width, self.src_height) == (self.width, self.height)

    def camera(self, camera: Camera) -> Camera:
        """The camera of the model frame; a camera of another image size is first rescaled to the source."""
        if (camera.width, camera.height) != (self.src_width, self.src_height):
            camera = camera.resized(self.src_width, self.src_height)
        return camera.resized(self.resized_width, self.resized_height).cropped(self.left, self.top, self.width,
                                                                                self.height)

    def rgb(self, frame: np.ndarray) -> np.ndarray:
        """(H_src, W_src, 3) uint8 -> (height, width, 3) uint8 (box filter when shrinking, bilinear when growing)."""
        frame = np.asarray(frame)
        if frame.shape[:2] != (self.src_height, self.src_width):
            raise ValidationError("frame", f"{self.src_width}x{self.src_height} (as the clip's first frame)",
                                  f"{frame.shape[1]}x{frame.shape[0]}")
        img = Image.fromarray(frame)
        if img.size != (self.resized_width, self.resized_height):
            shrink = self.resized_width < frame.shape[1]
            img = img.resize((self.resized_width, self.resized_height),
                             Image.Resampling.BOX if shrink else Image.Resampling.BILINEAR)
        return np.asarray(img)[self.top:self.top + self.height, self.left:self.left + self.width]

    def mask(self, mask: np.ndarray) -> np.ndarray:
        """(H_src, W_src) -> (height, width) bool; a pixel is set when any source pixel under it is."""
        img = Image.fromarray(np.asarray(mask).astype(np.float32))
        if img.size != (self.resized_width, self.resized_height):
            img = img.resize((self.resized_width, self.resized_height), Image.Resampling.BOX)
        return np.asarray(img)[self.top:self.top + self.height, self.left:self.left + self.width] > 0.0
