"""Flag checks shared by the verbs: each raises a ValidationError naming the flag, what it accepts
and what it got, before any work starts (bad flags never reach the libraries as NaN, -1 or 0)."""

from __future__ import annotations

import math

from contactflow.core.camera import check_same_camera
from contactflow.core.errors import FileFormatError, ValidationError

MAX_SEED = 2**32
STEPS_HELP = "sampling steps (default: the model's own, from its manifest; the demo models' is in their model card)"
GUIDANCE_HELP = "classifier-free guidance on the control (1 = none)"


def int_in(flag: str, value, lo: int, hi: int | None = None, allow_none: bool = False):
    """``value`` when it is an integer in ``[lo, hi]`` (None passes with ``allow_none``)."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < lo or (hi is not None and value > hi):
        rng = f"an integer >= {lo}" if hi is None else f"an integer in [{lo}, {hi:,}]"
        raise ValidationError(flag, rng, repr(value))
    return value


def seed(flag: str, value):
    return int_in(flag, value, 0, MAX_SEED - 1)


def finite(flag: str, value, lo: float | None = None, hi: float | None = None, allow_none: bool = False):
    """``value`` when it is a finite number in ``[lo, hi]``."""
    if value is None and allow_none:
        return None
    ok = isinstance(value, (int, float)) and math.isfinite(value)
    ok = ok and (lo is None or value >= lo) and (hi is None or value <= hi)
    if not ok:
        bounds = "" if lo is None and hi is None else f" in [{lo if lo is not None else '-inf'}, " \
                                                      f"{hi if hi is not None else 'inf'}]"
        raise ValidationError(flag, f"a finite number{bounds}", repr(value))
    return value


def clip_frames(flag: str, value, allow_none: bool = True):
    """A clip length 4k + 1 (1, 5, 9, 17 ...), at most 1,001."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1 or value > 1001 or (value - 1) % 4:
        raise ValidationError(flag, "a clip length 4k + 1 in [1, 1001] (5, 9, 17, 49 ...)", repr(value))
    return value


def episode_key(dataset, text, flag: str = "--episode"):
    """An episode index (in range) or id of ``dataset``, from a flag's text."""
    ids = list(dataset.episode_ids)
    text = "0" if text is None else str(text)
    if text.lstrip("-").isdigit():
        i = int(text)
        if not 0 <= i < len(ids):
            raise ValidationError(flag, f"an episode index in [0, {len(ids) - 1}] or an episode id",
                                  f"{i} (the dataset has {len(ids)} episodes)", getattr(dataset, "root", None))
        return i
    if text not in ids:
        shown = ", ".join(ids[:5]) + (" ..." if len(ids) > 5 else "")
        raise ValidationError(flag, f"an episode index or one of the ids ({shown})", repr(text),
                              getattr(dataset, "root", None))
    return text


def check_bytes(flag: str, nbytes: float, what: str, limit: float = 4 * 2**30) -> None:
    """Refuse to allocate ``nbytes`` (default limit 4 GiB) for ``what``: a clear error instead of MemoryError."""
    if nbytes > limit:
        raise ValidationError(flag, f"{what} of at most {limit / 2**30:.0f} GiB", f"{nbytes / 2**30:.1f} GiB")


def open_image(path, flag: str):
    """An RGB image file as a (H, W, 3) uint8 array; a missing or undecodable file raises FileFormatError."""
    import numpy as np
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            check_bytes(flag, im.width * im.height * 3, "an image")
            return np.asarray(im.convert("RGB"))
    except FileNotFoundError as exc:
        raise FileFormatError(path, f"{flag}: no such image file") from exc
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as exc:
        raise FileFormatError(path, f"{flag}: not a readable image ({type(exc).__name__})") from exc


def same_camera(flow_camera, camera, flow_source, flag: str = "--flow", tol: float = 1e-3) -> None:
    """Refuse a flow recorded with another camera than the first frame's (another scene or view)."""
    check_same_camera(flow_camera, camera, flow_source, flag, tol)
