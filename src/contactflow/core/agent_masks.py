"""The ``.agentmask.npz`` file: (T, H, W) bool agent masks (True = the actor, robot or hand).

Layout: ``packed`` = ``np.packbits(masks, axis=-1)`` (uint8), ``shape`` = (T, H, W) int64,
``np.savez_compressed``. Written by extraction (``<out>/masks/<id>.agentmask.npz``) and by
``contactflow imagine`` (the ground truth's masks at model resolution); read by ``contactflow
evaluate --masks``.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from contactflow.core.errors import FileFormatError, ValidationError

SUFFIX = ".agentmask.npz"


def encode_agent_masks(masks: np.ndarray) -> bytes:
    """The file's bytes for (T, H, W) masks (anything nonzero = agent)."""
    masks = np.asarray(masks, bool)
    if masks.ndim != 3:
        raise ValidationError("agent_masks", "(T, H, W) masks", f"shape {masks.shape}")
    buf = io.BytesIO()
    np.savez_compressed(buf, packed=np.packbits(masks, axis=-1), shape=np.asarray(masks.shape, np.int64))
    return buf.getvalue()


def load_agent_masks(path: str | Path) -> np.ndarray:
    """(T, H, W) bool agent masks from an ``.agentmask.npz`` file."""
    try:
        with np.load(path) as z:
            shape = tuple(int(x) for x in z["shape"])
            return np.unpackbits(z["packed"], axis=-1, count=shape[-1]).astype(bool).reshape(shape)
    except (OSError, KeyError, ValueError) as exc:
        raise FileFormatError(path, f"not an agent-mask file: {exc}") from exc
