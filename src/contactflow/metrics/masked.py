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

Backends (``backend=``): on the CPU ``"auto"`` is numba when installed (SSIM: one fused pass per
frame, :func:`_ssim_rows`), else OpenCV when installed (SSIM: four float64 ``cv2.sepFilter2D`` maps
and the formula over cache-resident strips of rows; PSNR of uint8 frames: ``cv2.norm``; PSNR has
no numba code and uses OpenCV), else torch; frames are spread over ``threads`` Python threads
(numba and OpenCV release the GIL). On CUDA (or ``"torch"``) both run in torch, float64 (the CPU
torch SSIM runs over strips of rows; its PSNR is numpy). Every backend equals scikit-image to
round-off. Pixels outside the valid region never enter a sum (``where``/a mask/a branch, not a
multiply), so NaN/inf there cannot poison the value; a non-finite value inside the valid region
is an error naming the frame. SSIM is computed only where
it is scored: an interior pixel's 11x11 window never needs padding.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

from contactflow.core.errors import ValidationError
from contactflow.core.validate import check_array, describe

PSNR_CAP_DB = 100.0
CPU_STRIP_ROWS = 32  # torch SSIM rows per strip on the CPU: 4 maps x 3 channels x 42 rows x W float64 fit in L2
OPENCV_STRIP_ROWS = 16  # OpenCV SSIM formula rows per strip: 4 buffers x 16 x 3W float64 stay in L2
CHUNK_FRAMES = {"cpu": 4, "cuda": 32}  # frames per torch batch (PSNR; SSIM on CUDA)
BACKENDS = ("auto", "numba", "opencv", "torch")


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


def _cv2():
    """OpenCV (imported lazily), or None when it is not installed."""
    try:
        import cv2
    except ImportError:
        return None
    return cv2


def _numba():
    """numba (imported lazily), or None when it is not installed."""
    try:
        import numba
    except ImportError:
        return None
    return numba


_INSTALL = {"numba": "pip install numba, or contactflow[fast]",
            "opencv": "pip install opencv-python-headless, or contactflow[metrics]"}


def _backend(backend: str, dev: torch.device, ssim: bool = True) -> str:
    """``"numba"``, ``"opencv"`` or ``"torch"``.

    ``"auto"``: on the CPU numba when installed (SSIM only; ``ssim=False`` skips it), else OpenCV
    when installed, else torch; on CUDA torch.
    """
    if backend not in BACKENDS:
        raise ValidationError("backend", f"one of {BACKENDS}", repr(backend))
    if backend == "auto":
        if dev.type != "cpu":
            return "torch"
        if ssim and _numba() is not None:
            return "numba"
        return "opencv" if _cv2() is not None else "torch"
    if backend == "torch":
        return "torch"
    if dev.type != "cpu":
        raise ValidationError("backend", f"'torch' or 'auto' on a CUDA device ({backend} runs on the CPU)",
                              f"backend={backend!r} with device {dev}")
    if (_numba() if backend == "numba" else _cv2()) is None:
        raise ValidationError("backend", f"{backend} installed for backend={backend!r} ({_INSTALL[backend]})",
                              f"{backend} not importable")
    return backend


def _threads(threads: int | None) -> int:
    """CPU threads of the numba/OpenCV backends: ``threads``, else torch's setting (``OMP_NUM_THREADS``)."""
    n = torch.get_num_threads() if threads is None else threads
    if not (isinstance(n, int) and n >= 1):
        raise ValidationError("threads", "a positive integer or None", repr(threads))
    return n


def _split(n: int, parts: int) -> list[range]:
    """``range(n)`` in at most ``parts`` contiguous, non-empty pieces."""
    parts = max(1, min(parts, n))
    bounds = [n * i // parts for i in range(parts + 1)]
    return [range(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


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
                source: str | Path | None = None, device: str | torch.device | None = None,
                backend: str = "auto") -> np.ndarray:
    """Per-frame masked PSNR (T,) float64 dB, capped at ``PSNR_CAP_DB``.

    Args:
        pred: (T, H, W, 3) predicted frames (uint8, or float with an explicit ``data_range``).
        gt: (T, H, W, 3) ground-truth frames.
        valid: (T, H, W) bool, True where scored; None scores every pixel.
        data_range: the peak value R (None: 255 for uint8; required otherwise).
        source: named in error messages.
        device: torch device (default CPU).
        backend: ``"auto"`` (OpenCV on the CPU when installed, else numpy; torch on CUDA),
            ``"opencv"`` or ``"torch"`` (on the CPU: numpy); ``"numba"`` is accepted and uses
            OpenCV. All give the same values.
    """
    pred, gt, valid = _frames(pred, gt, valid, source)
    peak = resolve_data_range(data_range, pred, gt, source)
    dev = _device(device)
    exact = pred.dtype == np.uint8 and gt.dtype == np.uint8
    mse = np.empty(len(pred), dtype=np.float64)
    kind = _backend(backend, dev, ssim=False)
    if kind == "numba":  # PSNR has no numba code: OpenCV (else numpy) does it in well under a millisecond
        kind = "opencv" if _cv2() is not None else "torch"
    if kind == "opencv" and exact:
        cv2 = _cv2()
        for t in range(len(pred)):  # sum of squared differences, float64, within ~2 ulp of the exact integer sum
            x, y = np.ascontiguousarray(pred[t]), np.ascontiguousarray(gt[t])
            count = x.shape[0] * x.shape[1] if valid is None else np.count_nonzero(valid[t])
            if count == x.shape[0] * x.shape[1]:  # an all-valid mask takes the unmasked path: same value
                total = cv2.norm(x, y, cv2.NORM_L2SQR)
            else:
                total = cv2.norm(x, y, cv2.NORM_L2SQR, mask=np.ascontiguousarray(valid[t]).view(np.uint8))
            mse[t] = total / (3 * count)
    elif dev.type == "cpu":  # float frames, or torch asked for: numpy (~4x faster than torch on the CPU)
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


def _raise_empty_region(counts: np.ndarray, valid: np.ndarray | None, config: SSIMConfig, source,
                        offset: int = 0) -> None:
    empty = np.flatnonzero(np.asarray(counts) == 0)
    if len(empty):
        t = offset + int(empty[0])
        raise EmptyValidRegionError(
            "mask", f"a valid region containing a full {config.win_size}x{config.win_size} SSIM window",
            f"{int(valid[t].sum())} valid pixels, none {config.radius} px away from the agent and the border",
            f"{source or 'clip'} frame {t}")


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


class _OpenCVSSIM:
    """SSIM sums of (H, W, 3) frame pairs with OpenCV, float64; buffers reused across frames (one per thread).

    Four maps are filtered (``cv2.sepFilter2D``, scipy's 'reflect' border = ``BORDER_REFLECT``):
    x, y, (x - y)^2 and xy (uint8 frames: exact uint16 products), which give every term of the
    formula: sigma_x^2 + sigma_y^2 = E[(x - y)^2] - (mu_x - mu_y)^2 + 2 sigma_xy, and
    mu_x^2 + mu_y^2 = (mu_x - mu_y)^2 + 2 mu_x mu_y. The formula then runs over strips of
    ``OPENCV_STRIP_ROWS`` rows in preallocated buffers (cache-resident, no temporaries).
    """

    def __init__(self, shape: tuple[int, int], taps: list[float], c1: float, c2: float, radius: int):
        self.cv2 = _cv2()
        H, W = shape
        self.kernel = np.asarray(taps, dtype=np.float64)
        self.c1, self.c2, self.r = c1, c2, radius
        self.filtered = [np.empty((H, W, 3), dtype=np.float64) for _ in range(4)]
        self.strip = [np.empty((OPENCV_STRIP_ROWS, 3 * W), dtype=np.float64) for _ in range(4)]
        self.products = {}  # dtype -> the (d, dd, xy) buffers of the unfiltered maps

    def maps(self, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
        """The four filtered maps (H, 3W) float64: mu_x, mu_y, E[(x - y)^2], E[xy] (full frame, reflected border)."""
        cv2 = self.cv2
        exact = x.dtype == np.uint8 and y.dtype == np.uint8
        if not exact:
            x, y = x.astype(np.float64), y.astype(np.float64)
        if x.dtype not in self.products:
            kinds = (np.uint8, np.uint16, np.uint16) if exact else (np.float64,) * 3
            self.products[x.dtype] = [np.empty(x.shape, dtype=k) for k in kinds]
        d, dd, xy = self.products[x.dtype]
        if exact:  # |x - y| and uint16 products (<= 65025): exact
            cv2.absdiff(x, y, dst=d)
            cv2.multiply(d, d, dst=dd, dtype=cv2.CV_16U)
            cv2.multiply(x, y, dst=xy, dtype=cv2.CV_16U)
        else:
            cv2.subtract(x, y, dst=d)
            cv2.multiply(d, d, dst=dd)
            cv2.multiply(x, y, dst=xy)
        H, W = x.shape[:2]
        for src, dst in zip((x, y, dd, xy), self.filtered):
            cv2.sepFilter2D(src, cv2.CV_64F, self.kernel, self.kernel, dst=dst, borderType=cv2.BORDER_REFLECT)
        return [f.reshape(H, 3 * W) for f in self.filtered]

    def formula(self, ux, uy, dd, xy, out: list[np.ndarray]) -> np.ndarray:
        """The SSIM map of one block of the four filtered maps, written into ``out[0]`` (4 buffers of their shape)."""
        cv2, c1, c2 = self.cv2, self.c1, self.c2
        a, b, c, e = out
        cv2.multiply(ux, uy, dst=a, scale=2.0)      # 2 mu_x mu_y
        cv2.addWeighted(xy, 2.0, a, -1.0, c2, dst=b)  # n2 = 2 sigma_xy + C2
        cv2.add(a, c1, dst=a)                       # n1 = 2 mu_x mu_y + C1
        cv2.subtract(ux, uy, dst=c)
        cv2.multiply(c, c, dst=c)                   # (mu_x - mu_y)^2
        cv2.subtract(dd, c, dst=e)                  # var(x - y)
        cv2.add(e, b, dst=e)                        # d2 = sigma_x^2 + sigma_y^2 + C2
        cv2.add(c, a, dst=c)                        # d1 = mu_x^2 + mu_y^2 + C1
        cv2.multiply(a, b, dst=a)
        cv2.multiply(c, e, dst=c)
        return cv2.divide(a, c, dst=a)

    def total(self, x: np.ndarray, y: np.ndarray, region: np.ndarray | None) -> float:
        """Sum of the SSIM map over the interior (H - 2r, W - 2r) pixels and 3 channels where ``region`` (uint8)."""
        cv2, r = self.cv2, self.r
        H, W = x.shape[:2]
        cols = slice(3 * r, 3 * (W - r))
        maps = [m[r:H - r, cols] for m in self.maps(x, y)]
        total = 0.0
        for i0 in range(0, H - 2 * r, OPENCV_STRIP_ROWS):
            i1 = min(i0 + OPENCV_STRIP_ROWS, H - 2 * r)
            n = i1 - i0
            q = self.formula(*(m[i0:i1] for m in maps), [buf[:n, :cols.stop - cols.start] for buf in self.strip])
            m = None if region is None else region[i0:i1]
            count = n * (W - 2 * r) if m is None else cv2.countNonZero(m)
            if count == n * (W - 2 * r):  # every pixel of the strip is scored
                total += cv2.sumElems(q)[0]
            elif count:  # mean over the masked pixels (NaN outside is never read), times their count
                total += sum(cv2.mean(q.reshape(n, W - 2 * r, 3), mask=m)[:3]) * count
        return total


def _ssim_opencv(pred, gt, region: np.ndarray | None, taps, c1, c2, r, threads: int) -> np.ndarray:
    """(T,) sums of the SSIM map over ``region`` ((T, H - 2r, W - 2r) uint8, None = all), OpenCV."""
    H, W = pred.shape[1:3]
    totals = np.empty(len(pred), dtype=np.float64)

    def run(frames: range):
        worker = _OpenCVSSIM((H, W), taps, c1, c2, r)
        for t in frames:
            totals[t] = worker.total(np.ascontiguousarray(pred[t]), np.ascontiguousarray(gt[t]),
                                     None if region is None else region[t])

    _parallel_frames(len(pred), threads, run)  # OpenCV releases the GIL: the frames run in parallel
    return totals


def _eroded_region_opencv(valid: np.ndarray, radius: int) -> np.ndarray:
    """(T, H - 2r, W - 2r) uint8 (1 = scored): like :func:`_eroded_region`, with ``cv2.erode``."""
    cv2 = _cv2()
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    H, W = valid.shape[1:]
    return np.stack([cv2.erode(np.ascontiguousarray(v).view(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
                     [radius:H - radius, radius:W - radius] for v in valid])


def _ssim_rows(x, y, region, use_region, k, c1, c2, r):  # pragma: no cover - compiled by numba
    """Sum of the SSIM map of (H, 3W) frames x, y over the interior, where ``region`` ((H - 2r, W - 2r)).

    Fused: each input row is expanded to x, y, (x - y)^2, xy and filtered along the row into a ring
    of 2r + 1 rows; each interior output row filters the ring down the columns, evaluates the
    formula (the same algebra as :class:`_OpenCVSSIM`) and adds the scored pixels (a branch, not a
    multiply: NaN outside ``region`` is never added). Written for numba (see :func:`_numba_kernel`).
    """
    H, WC = x.shape
    WCo = WC - 6 * r
    ks = 2 * r + 1
    ring = np.zeros((ks, 4, WCo))
    acc = np.empty((4, WCo))
    src = np.empty((4, WC))
    total = 0.0
    for i in range(H):
        for c in range(WC):
            a = np.float64(x[i, c])
            b = np.float64(y[i, c])
            src[0, c] = a
            src[1, c] = b
            src[2, c] = (a - b) * (a - b)
            src[3, c] = a * b
        row = ring[i % ks]
        for m in range(4):
            out = row[m]
            sm = src[m]
            k0 = k[0]
            for c in range(WCo):
                out[c] = k0 * sm[c]
            for j in range(1, ks):
                kj = k[j]
                o = 3 * j
                for c in range(WCo):
                    out[c] += kj * sm[c + o]
        if i >= 2 * r:
            io = i - 2 * r
            for m in range(4):
                am = acc[m]
                first = ring[io % ks, m]
                k0 = k[0]
                for c in range(WCo):
                    am[c] = k0 * first[c]
                for j in range(1, ks):
                    kj = k[j]
                    sj = ring[(io + j) % ks, m]
                    for c in range(WCo):
                        am[c] += kj * sj[c]
            ux = acc[0]
            uy = acc[1]
            vd = acc[2]
            pxy = acc[3]
            s = 0.0
            for c in range(WCo):
                if use_region and region[io, c // 3] == 0:
                    continue
                a2 = 2.0 * ux[c] * uy[c]
                n2 = 2.0 * pxy[c] - a2 + c2
                mm = (ux[c] - uy[c]) * (ux[c] - uy[c])
                n1 = a2 + c1
                s += (n1 * n2) / ((mm + n1) * (vd[c] - mm + n2))
            total += s
    return total


_NUMBA_KERNEL = None


def _numba_kernel():
    """:func:`_ssim_rows` compiled with numba on first use (cached on disk next to this file when writable).

    fastmath allows contraction into FMAs and reassociation (vectorized sums), never 'no NaN/inf'.
    """
    global _NUMBA_KERNEL
    if _NUMBA_KERNEL is None:
        _NUMBA_KERNEL = _numba().njit(fastmath={"contract", "reassoc", "nsz", "arcp"}, nogil=True, cache=True,
                                      boundscheck=False, error_model="numpy")(_ssim_rows)
    return _NUMBA_KERNEL


def _parallel_frames(n: int, threads: int, run) -> None:
    """``run(range)`` over ``range(n)`` split into ``threads`` pieces, in parallel (the kernels release the GIL)."""
    pieces = _split(n, threads)
    if len(pieces) == 1:
        run(pieces[0])
    else:
        with ThreadPoolExecutor(len(pieces)) as pool:
            list(pool.map(run, pieces))


def _ssim_numba(pred, gt, region: np.ndarray | None, taps, c1, c2, r, threads: int) -> np.ndarray:
    """(T,) sums of the SSIM map over ``region`` ((T, H - 2r, W - 2r) uint8, None = all), numba."""
    kernel = _numba_kernel()
    T, H, W = pred.shape[:3]
    k = np.asarray(taps, dtype=np.float64)
    no_region = np.zeros((1, 1), np.uint8)
    totals = np.empty(T, dtype=np.float64)

    def frame(a):
        a = np.ascontiguousarray(a)
        return (a if a.dtype == np.uint8 else a.astype(np.float64)).reshape(H, 3 * W)

    def run(frames: range):
        for t in frames:
            x, y = frame(pred[t]), frame(gt[t])
            if x.dtype != y.dtype:
                x, y = x.astype(np.float64), y.astype(np.float64)
            totals[t] = kernel(x, y, no_region if region is None else region[t], region is not None, k, c1, c2, r)

    _parallel_frames(T, threads, run)
    return totals


def _eroded_region_uint8(valid: np.ndarray, radius: int) -> np.ndarray:
    """(T, H - 2r, W - 2r) uint8 interior of the eroded valid mask (OpenCV when installed, else scipy)."""
    if _cv2() is not None:
        return _eroded_region_opencv(valid, radius)
    H, W = valid.shape[1:]
    return np.stack([eroded_valid(v, radius)[radius:H - radius, radius:W - radius] for v in valid]).astype(np.uint8)


def ssim_frames(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None,
                config: SSIMConfig = SSIMConfig(), source: str | Path | None = None,
                device: str | torch.device | None = None, backend: str = "auto",
                threads: int | None = None) -> np.ndarray:
    """Per-frame masked SSIM (T,) float64: the SSIM map averaged over the valid region eroded by the radius.

    Args:
        pred: (T, H, W, 3) predicted frames (uint8, or float with an explicit ``config.data_range``).
        gt: (T, H, W, 3) ground-truth frames.
        valid: (T, H, W) bool, True where scored; None scores the whole frame (minus scikit-image's
            border crop of r pixels).
        config: window and constants.
        source: named in error messages.
        device: torch device (default CPU).
        backend: ``"auto"`` (on the CPU numba when installed, else OpenCV when installed, else
            torch; torch on CUDA), ``"numba"`` or ``"opencv"`` (CPU only) or ``"torch"``. All give
            the same values (to ~1e-14).
        threads: CPU threads of the numba/OpenCV backends (frames in parallel); None:
            ``torch.get_num_threads()``.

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
    kind = _backend(backend, dev)
    if kind in ("numba", "opencv"):
        n_threads = _threads(threads)
        region = None if valid is None else _eroded_region_uint8(valid, r)
        if region is None:
            counts = np.full(T, 3 * (H - 2 * r) * (W - 2 * r), dtype=np.float64)
        else:
            counts = 3.0 * np.count_nonzero(region.reshape(T, -1), axis=1)
            _raise_empty_region(counts, valid, config, source)
        sums = _ssim_numba if kind == "numba" else _ssim_opencv
        values = sums(pred, gt, region, taps, c1, c2, r, n_threads) / counts
        _raise_not_finite(values, "SSIM", source)
        return values
    values = np.empty(T, dtype=np.float64)
    strip = CPU_STRIP_ROWS if dev.type == "cpu" else H
    with torch.no_grad():
        for sl in _chunks(T, dev):
            v = None if valid is None else torch.from_numpy(np.ascontiguousarray(valid[sl])).to(dev)
            region = _eroded_region(v, (sl.stop - sl.start, H, W), r, dev)
            counts = region.sum(dim=(1, 2))
            _raise_empty_region(counts.cpu().numpy(), valid, config, source, sl.start)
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


def ssim_map(pred: np.ndarray, gt: np.ndarray, config: SSIMConfig = SSIMConfig(), backend: str = "auto"
             ) -> np.ndarray:
    """The per-pixel SSIM map (H, W, 3) float64 of two (H, W, 3) frames (no averaging, no mask).

    Border pixels (within r of the edge) use scipy's 'reflect' extension, as scikit-image does; the
    scored values never depend on it. ``backend``: as in :func:`ssim_frames` (CPU).
    """
    pred, gt = _check_pair(pred, gt)
    peak = resolve_data_range(config.data_range, pred, gt)
    taps, c1, c2 = _constants(config, peak)
    r = config.radius
    H, W = pred.shape[:2]
    kind = _backend(backend, torch.device("cpu"), ssim=False)
    if kind == "numba":  # the numba kernel only sums: the map comes from OpenCV (else torch)
        kind = "opencv" if _cv2() is not None else "torch"
    if kind == "opencv":
        worker = _OpenCVSSIM((H, W), taps, c1, c2, r)
        maps = worker.maps(np.ascontiguousarray(pred), np.ascontiguousarray(gt))
        return worker.formula(*maps, [np.empty_like(maps[0]) for _ in range(4)]).reshape(H, W, 3)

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
