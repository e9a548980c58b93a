"""Masked PSNR and SSIM: pixel metrics restricted to the *valid* region of each frame.

Mask polarity: the paper removes the agent (robot arm, hand) from prediction and ground truth, so
the valid region is ``~agent_mask``. Every function here takes ``valid`` (True = scored); use
:func:`valid_from_agent` to turn an agent mask into it. An empty valid region raises
:class:`EmptyValidRegionError`, never returns NaN.

Definitions (per frame; a clip's value is the mean over its frames):

* PSNR = 10 log10(R^2 / MSE), MSE averaged over the valid pixels and the 3 channels. An MSE of 0
  (identical valid regions) would be +inf; it is reported as ``PSNR_CAP_DB`` (100 dB), and so is
  any larger value, so that means over frames and clips stay finite.
* SSIM: the SSIM map of Wang et al. 2004 with a Gaussian window (sigma 1.5, 11 taps, i.e.
  scikit-image's ``gaussian_weights=True, sigma=1.5, use_sample_covariance=False``), K1 = 0.01,
  K2 = 0.03, per channel, averaged over the channels and over the valid region eroded by half the
  window (5 px): a pixel counts only if its whole 11x11 window lies in the valid region and in the
  image. Without a mask this is scikit-image's value (its border crop) to round-off.

The peak value R (``data_range``) is 255 for uint8 frames; any other dtype needs it explicitly
(a float frame may be in [0, 1] or [0, 255], and guessing changes the score).

SSIM runs in torch, float64, on the CPU or a CUDA device (``device=``); PSNR in torch on CUDA and in
numpy on the CPU (same arithmetic; numpy makes fewer passes). Pixels outside the valid region never
enter a sum (``where``, not a multiply), so NaN/inf there cannot poison the value; a non-finite
value inside the valid region is an error naming the frame. SSIM is computed only where it is
scored: an interior pixel's 11x11 window never needs padding, and on the CPU the
separable filter runs over strips of rows that stay in cache.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

from contactflow.core.errors import ValidationError
from contactflow.core.validate import check_array, describe

PSNR_CAP_DB = 100.0
CPU_STRIP_ROWS = 32  # SSIM rows per strip on the CPU: 4 maps x 3 channels x 42 rows x W float64 fit in L2
CHUNK_FRAMES = {"cpu": 4, "cuda": 32}  # frames per torch batch (PSNR; SSIM on CUDA)


class EmptyValidRegionError(ValidationError):
    """No pixel is left to score (the mask covers the whole frame, or the erosion removed it all)."""


@dataclass(frozen=True)
class SSIMConfig:
    """Settings of the SSIM map.

    Attributes:
        sigma: standard deviation of the Gaussian window, pixels.
        radius: window half-size in pixels; 5 gives the 11-tap window of Wang et al.
            (scikit-image: ``int(3.5 * sigma + 0.5)``).
        k1: constant of the luminance term.
        k2: constant of the contrast-structure term.
        data_range: dynamic range of the pixel values; None means 255 for uint8 frames and is an
            error for any other dtype.
    """

    sigma: float = 1.5
    radius: int = 5
    k1: float = 0.01
    k2: float = 0.03
    data_range: float | None = None

    def __post_init__(self):
        if self.sigma <= 0 or self.radius < 1 or (self.data_range is not None and not self.data_range > 0):
            raise ValidationError("SSIMConfig", "sigma > 0, radius >= 1, data_range > 0 or None",
                                  f"sigma={self.sigma}, radius={self.radius}, data_range={self.data_range}")

    @property
    def win_size(self) -> int:
        return 2 * self.radius + 1


def valid_from_agent(agent_mask: np.ndarray) -> np.ndarray:
    """The scored region: every pixel that is not the agent. (..., H, W) any dtype, nonzero = agent."""
    return ~np.asarray(agent_mask).astype(bool)


def resolve_data_range(data_range: float | None, pred: np.ndarray, gt: np.ndarray, source=None) -> float:
    """The peak value R: ``data_range`` when given, 255 for two uint8 frames, otherwise an error."""
    if data_range is not None:
        if not (math.isfinite(data_range) and data_range > 0):
            raise ValidationError("data_range", "a positive finite peak value", repr(data_range), source)
        return float(data_range)
    if pred.dtype == np.uint8 and gt.dtype == np.uint8:
        return 255.0
    raise ValidationError("data_range", "an explicit data_range for non-uint8 frames (e.g. 1.0 for [0, 1] floats, "
                                        "255.0 for [0, 255] floats)",
                          f"dtypes {pred.dtype} / {gt.dtype} with data_range=None", source)


def _check_pair(pred, gt, source=None) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.shape != gt.shape:
        raise ValidationError("pred", f"the ground truth's shape {gt.shape}", f"shape {pred.shape}", source)
    if pred.ndim != 3 or pred.shape[-1] != 3:
        raise ValidationError("frame", "an (H, W, 3) RGB frame", describe(pred), source)
    return pred, gt


def check_valid(valid, hw: tuple[int, int], source=None) -> np.ndarray:
    """(H, W) bool valid mask (all True for None); raises if misshaped or empty (EmptyValidRegionError)."""
    if valid is None:
        return np.ones(hw, dtype=bool)
    valid = np.asarray(valid)
    if valid.shape != hw:
        raise ValidationError("mask", f"shape {hw} (the frame's height, width)", f"shape {valid.shape}", source)
    valid = valid.astype(bool, copy=False)
    if not valid.any():
        raise EmptyValidRegionError("mask", "at least one valid (non-agent) pixel", "the agent covers the whole frame",
                                    source)
    return valid


def _frames(pred, gt, valid, source):
    # finite=False: NaN/inf outside the valid region are allowed (they are never read)
    pred = check_array("pred", pred, (None, None, None, 3), finite=False, source=source)
    gt = check_array("gt", gt, (None, None, None, 3), finite=False, source=source)
    if pred.shape != gt.shape:
        raise ValidationError("pred", f"the ground truth's shape {gt.shape} (T, H, W, 3)", f"shape {pred.shape}",
                              source)
    if valid is not None:
        valid = np.asarray(valid)
        if valid.shape != pred.shape[:3]:
            raise ValidationError("mask", f"shape {pred.shape[:3]} (T, H, W)", f"shape {valid.shape}", source)
        valid = valid.astype(bool, copy=False)
        empty = np.flatnonzero(~valid.reshape(len(valid), -1).any(axis=1))
        if len(empty):
            raise EmptyValidRegionError("mask", "at least one valid (non-agent) pixel",
                                        "the agent covers the whole frame", f"{source or 'clip'} frame {empty[0]}")
    return pred, gt, valid


def _device(device) -> torch.device:
    return torch.device(device if device is not None else "cpu")


def _to_torch(frames: np.ndarray, device: torch.device) -> torch.Tensor:
    """(T, H, W, 3) numpy -> (T, 3, H, W) tensor on ``device`` (dtype kept; converted per use)."""
    return torch.from_numpy(np.ascontiguousarray(frames)).to(device).permute(0, 3, 1, 2)


def _chunks(n: int, device: torch.device):
    step = CHUNK_FRAMES.get(device.type, CHUNK_FRAMES["cuda"])
    for start in range(0, n, step):
        yield slice(start, min(n, start + step))


def _raise_not_finite(values: np.ndarray, what: str, source) -> None:
    bad = np.flatnonzero(~np.isfinite(values))
    if len(bad):
        raise ValidationError("frame", f"finite pixel values inside the valid region ({what})",
                              f"NaN/inf (value {values[bad[0]]})", f"{source or 'clip'} frame {bad[0]}")


# --- PSNR ----------------------------------------------------------------------------------------


def psnr_frames(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None, data_range: float | None = None,
                source: str | Path | None = None, device: str | torch.device | None = None) -> np.ndarray:
    """Per-frame masked PSNR (T,) float64 dB, capped at ``PSNR_CAP_DB``.

    Args:
        pred: (T, H, W, 3) predicted frames (uint8, or float with an explicit ``data_range``).
        gt: (T, H, W, 3) ground-truth frames.
        valid: (T, H, W) bool, True where scored; None scores every pixel.
        data_range: the peak value R (None: 255 for uint8; required otherwise).
        source: named in error messages.
        device: torch device (default CPU).
    """
    pred, gt, valid = _frames(pred, gt, valid, source)
    peak = resolve_data_range(data_range, pred, gt, source)
    dev = _device(device)
    exact = pred.dtype == np.uint8 and gt.dtype == np.uint8
    mse = np.empty(len(pred), dtype=np.float64)
    if dev.type == "cpu":  # numpy is ~4x faster than torch here (fewer passes over the frame)
        for t in range(len(pred)):
            if exact:  # exact integer arithmetic: int16 differences, int32 squares, float64 sums
                diff = np.subtract(pred[t], gt[t], dtype=np.int16)
                sq = np.multiply(diff, diff, dtype=np.int32)
            else:
                diff = pred[t].astype(np.float64) - gt[t].astype(np.float64)
                sq = np.multiply(diff, diff, out=diff)
            if valid is None:
                mse[t] = sq.sum(dtype=np.float64) / sq.size
            else:
                mse[t] = np.where(valid[t][..., None], sq, 0).sum(dtype=np.float64) / (3 * np.count_nonzero(valid[t]))
    with torch.no_grad():
        for sl in _chunks(len(pred), dev) if dev.type != "cpu" else ():
            p, g = _to_torch(pred[sl], dev), _to_torch(gt[sl], dev)
            if exact:  # exact integer arithmetic: int32 differences, squares and per-pixel sums
                diff = p.to(torch.int32) - g.to(torch.int32)
            else:
                diff = p.to(torch.float64) - g.to(torch.float64)
            sq = (diff * diff).sum(dim=1)  # (N, H, W): summed over the 3 channels
            if valid is None:
                total = sq.sum(dim=(1, 2), dtype=torch.float64)
                count = torch.full_like(total, 3 * sq[0].numel())
            else:
                v = torch.from_numpy(np.ascontiguousarray(valid[sl])).to(dev)
                total = torch.where(v, sq, torch.zeros((), dtype=sq.dtype, device=dev)).sum(
                    dim=(1, 2), dtype=torch.float64)
                count = v.sum(dim=(1, 2), dtype=torch.float64) * 3
            mse[sl] = (total / count).cpu().numpy()
    _raise_not_finite(mse, "PSNR", source)
    with np.errstate(divide="ignore"):
        db = 10.0 * np.log10(peak**2 / mse)
    return np.minimum(db, PSNR_CAP_DB)


def psnr(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None, data_range: float | None = None,
         source: str | Path | None = None) -> float:
    """Masked PSNR of one frame, dB, capped at ``PSNR_CAP_DB``.

    Args:
        pred: (H, W, 3) predicted frame (uint8, or float with an explicit ``data_range``).
        gt: (H, W, 3) ground-truth frame.
        valid: (H, W) bool, True where scored; None scores every pixel.
        data_range: the peak value R (None: 255 for uint8; required otherwise).
        source: named in error messages.
    """
    pred, gt = _check_pair(pred, gt, source)
    if valid is not None:
        valid = check_valid(valid, pred.shape[:2], source)[None]
    return float(psnr_frames(pred[None], gt[None], valid, data_range, source)[0])


# --- SSIM ----------------------------------------------------------------------------------------


def gaussian_kernel(config: SSIMConfig) -> np.ndarray:
    """(2r+1,) float64 normalized Gaussian taps (scikit-image's / scipy's ``gaussian_filter`` window)."""
    x = np.arange(-config.radius, config.radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / config.sigma) ** 2)
    return k / k.sum()


def _filter_valid(x: torch.Tensor, dim: int, taps: list[float]) -> torch.Tensor:
    """'Valid' correlation of ``x`` with the symmetric taps along ``dim`` (length shrinks by 2r).

    Written as r + 1 shifted adds (symmetric pairs share a multiply) over float64 slices.
    """
    r = len(taps) // 2
    n = x.shape[dim] - 2 * r
    out = x.narrow(dim, r, n) * taps[r]
    for j in range(1, r + 1):
        out.add_(x.narrow(dim, r + j, n) + x.narrow(dim, r - j, n), alpha=taps[r + j])
    return out


def _ssim_interior(x: torch.Tensor, y: torch.Tensor, taps: list[float], c1: float, c2: float) -> torch.Tensor:
    """SSIM map (N, 3, h - 2r, w - 2r) of (N, 3, h, w) float64 tiles: every output pixel's window lies in the tile.

    Only the four filtered maps the formula needs are computed: mu_x, mu_y, E[x^2 + y^2], E[xy]
    (sigma_x^2 + sigma_y^2 and sigma_xy enter SSIM only through these).
    """
    maps = torch.stack([x, y, x * x + y * y, x * y])  # (4, N, 3, h, w)
    f = _filter_valid(_filter_valid(maps, 3, taps), 4, taps)
    ux, uy, sq, xy = f.unbind(0)
    uxy = ux * uy
    u2 = ux * ux + uy * uy
    num = (2 * uxy + c1).mul_((xy - uxy).mul_(2).add_(c2))
    den = (u2 + c1).mul_((sq - u2).add_(c2))
    return num.div_(den)


def _constants(config: SSIMConfig, peak: float) -> tuple[list[float], float, float]:
    return ([float(t) for t in gaussian_kernel(config)], (config.k1 * peak) ** 2, (config.k2 * peak) ** 2)


def _eroded_region(valid: torch.Tensor | None, shape: tuple[int, int, int], radius: int,
                   device: torch.device) -> torch.Tensor:
    """(T, H - 2r, W - 2r) bool: interior pixels whose (2r+1)^2 window lies inside ``valid`` (T, H, W)."""
    T, H, W = shape
    if valid is None:
        return torch.ones((T, H - 2 * radius, W - 2 * radius), dtype=torch.bool, device=device)
    invalid = (~valid).to(torch.float32)[:, None]
    k = 2 * radius + 1  # separable max filter of the invalid pixels, 'valid' size (the border is out anyway)
    grown = torch.nn.functional.max_pool2d(invalid, (k, 1), stride=1)
    grown = torch.nn.functional.max_pool2d(grown, (1, k), stride=1)
    return grown[:, 0] == 0


def ssim_frames(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None,
                config: SSIMConfig = SSIMConfig(), source: str | Path | None = None,
                device: str | torch.device | None = None) -> np.ndarray:
    """Per-frame masked SSIM (T,) float64: the SSIM map averaged over the valid region eroded by the radius.

    Args:
        pred: (T, H, W, 3) predicted frames (uint8, or float with an explicit ``config.data_range``).
        gt: (T, H, W, 3) ground-truth frames.
        valid: (T, H, W) bool, True where scored; None scores the whole frame (minus scikit-image's
            border crop of r pixels).
        config: window and constants.
        source: named in error messages.
        device: torch device (default CPU).

    Raises:
        EmptyValidRegionError: nothing valid in a frame, or nothing left after the erosion.
    """
    pred, gt, valid = _frames(pred, gt, valid, source)
    peak = resolve_data_range(config.data_range, pred, gt, source)
    T, H, W = pred.shape[:3]
    r = config.radius
    if min(H, W) < config.win_size:
        raise ValidationError("frame", f"at least {config.win_size}x{config.win_size} pixels for SSIM", f"{H}x{W}",
                              source)
    dev = _device(device)
    taps, c1, c2 = _constants(config, peak)
    values = np.empty(T, dtype=np.float64)
    strip = CPU_STRIP_ROWS if dev.type == "cpu" else H
    with torch.no_grad():
        for sl in _chunks(T, dev):
            v = None if valid is None else torch.from_numpy(np.ascontiguousarray(valid[sl])).to(dev)
            region = _eroded_region(v, (sl.stop - sl.start, H, W), r, dev)
            counts = region.sum(dim=(1, 2))
            empty = torch.nonzero(counts == 0).flatten()
            if len(empty):
                t = sl.start + int(empty[0])
                raise EmptyValidRegionError(
                    "mask", f"a valid region containing a full {config.win_size}x{config.win_size} SSIM window",
                    f"{int(valid[t].sum())} valid pixels, none {r} px away from the agent and the border",
                    f"{source or 'clip'} frame {t}")
            p, g = _to_torch(pred[sl], dev), _to_torch(gt[sl], dev)
            total = torch.zeros(len(region), dtype=torch.float64, device=dev)
            zero = torch.zeros((), dtype=torch.float64, device=dev)
            for i0 in range(0, H - 2 * r, strip):  # i0 indexes interior rows (image row i0 + r)
                i1 = min(i0 + strip, H - 2 * r)
                x = p[:, :, i0:i1 + 2 * r].to(torch.float64)
                y = g[:, :, i0:i1 + 2 * r].to(torch.float64)
                s = _ssim_interior(x, y, taps, c1, c2).mean(dim=1)  # (N, rows, W - 2r)
                total += torch.where(region[:, i0:i1], s, zero).sum(dim=(1, 2))
            values[sl] = (total / counts).cpu().numpy()
    _raise_not_finite(values, "SSIM", source)
    return values


def ssim(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None, config: SSIMConfig = SSIMConfig(),
         source: str | Path | None = None) -> float:
    """Masked SSIM of one frame: the SSIM map averaged over the valid region eroded by the window radius.

    Args:
        pred: (H, W, 3) predicted frame.
        gt: (H, W, 3) ground-truth frame.
        valid: (H, W) bool, True where scored; None scores the whole frame.
        config: window and constants.
        source: named in error messages.

    Raises:
        EmptyValidRegionError: nothing valid, or nothing left after the erosion.
    """
    pred, gt = _check_pair(pred, gt, source)
    if valid is not None:
        valid = check_valid(valid, pred.shape[:2], source)[None]
    return float(ssim_frames(pred[None], gt[None], valid, config, source)[0])


def ssim_map(pred: np.ndarray, gt: np.ndarray, config: SSIMConfig = SSIMConfig()) -> np.ndarray:
    """The per-pixel SSIM map (H, W, 3) float64 of two (H, W, 3) frames (no averaging, no mask).

    Border pixels (within r of the edge) use scipy's 'reflect' extension, as scikit-image does; the
    scored values never depend on it.
    """
    pred, gt = _check_pair(pred, gt)
    peak = resolve_data_range(config.data_range, pred, gt)
    taps, c1, c2 = _constants(config, peak)
    r = config.radius
    H, W = pred.shape[:2]

    def reflect(n):  # scipy 'reflect' = half-sample symmetric (d c b a | a b c d | d c b a)
        i = np.arange(-r, n + r) % (2 * n)
        return torch.from_numpy(np.where(i >= n, 2 * n - 1 - i, i))

    def padded(frame):
        t = _to_torch(frame[None], torch.device("cpu")).to(torch.float64)
        return t.index_select(2, reflect(H)).index_select(3, reflect(W))

    with torch.no_grad():
        out = _ssim_interior(padded(pred), padded(gt), taps, c1, c2)[0]
    return out.permute(1, 2, 0).numpy()


def eroded_valid(valid: np.ndarray, radius: int) -> np.ndarray:
    """Pixels whose (2r+1)^2 window lies entirely inside ``valid`` and inside the image. (H, W) bool."""
    return ndimage.minimum_filter(valid.astype(np.uint8), size=2 * radius + 1, mode="constant", cval=0).astype(bool)
