"""Scoring predicted clips against ground truth: loading, pairing, and the in-process entry point.

:func:`evaluate_clips` takes plain arrays (``name -> (T, H, W, 3) uint8``) and is what the
benchmark runner calls; :func:`load_clip_dirs` reads the folders that ``contactflow evaluate``
is pointed at (mp4 files or folders of PNG/JPG frames, paired by name; masks as videos or per-frame
PNG folders where nonzero = agent).
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError
from tqdm import tqdm

from contactflow.core.agent_masks import SUFFIX as AGENT_MASK_SUFFIX
from contactflow.core.agent_masks import load_agent_masks
from contactflow.core.errors import (
    ContactFlowError,
    FileFormatError,
    MissingDependencyError,
    MissingWeightsError,
    ValidationError,
)
from contactflow.core.resize import ResizePlan
from contactflow.core.video import read_video
from contactflow.metrics.dreamsim import Embedder, dreamsim_frames, load_dreamsim
from contactflow.metrics.features import FeatureExtractor
from contactflow.metrics.fid import fid as fid_score
from contactflow.metrics.fid import load_inception
from contactflow.metrics.frechet import DistributionScore
from contactflow.metrics.fvd import fvd as fvd_score
from contactflow.metrics.fvd import load_i3d
from contactflow.metrics.lpips import LPIPS, LPIPSFn, lpips_frames
from contactflow.metrics.masked import PSNR_CAP_DB, SSIMConfig, psnr_frames, ssim_frames, valid_from_agent

METRICS = ("psnr", "ssim", "lpips", "dreamsim", "fid", "fvd")
FRAME_METRICS = ("psnr", "ssim", "lpips", "dreamsim")
NETWORK_METRICS = ("lpips", "dreamsim", "fid", "fvd")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm")
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
MASK_VIDEO_THRESHOLD = 127  # lossy-coded mask videos: a pixel is agent when any channel exceeds this


@dataclass
class Extractors:
    """The networks behind the network metrics; None means "not available" (the metric is skipped).

    Attributes:
        lpips: two (B, 3, H, W) [-1, 1] batches -> (B, 1, H, W) map (an :class:`LPIPS`).
        dreamsim: (B, 3, 224, 224) [0, 1] -> (B, D) embeddings.
        fid: uint8 (N, 3, H, W) -> (N, D) image features.
        fvd: uint8 (N, 3, T, H, W) -> (N, D) video features.
    """

    lpips: LPIPSFn | None = None
    dreamsim: Embedder | None = None
    fid: FeatureExtractor | None = None
    fvd: FeatureExtractor | None = None


@dataclass(frozen=True)
class EvalConfig:
    """How the metrics are computed.

    Attributes:
        ssim: SSIM window and constants.
        fvd_frames: window length of the main FVD variant (StyleGAN-V: 16).
        fvd_windows: ``"first"`` (one window per clip) or ``"tile"`` (all non-overlapping windows).
        fvd_all_frames: also compute the all-frames FVD variant (``fvd_all``).
        bootstrap: resamples for FID/FVD confidence intervals (0: none).
        batch_size: frames per network forward pass.
        device: torch device for the networks.
    """

    ssim: SSIMConfig = field(default_factory=SSIMConfig)
    fvd_frames: int = 16
    fvd_windows: str = "first"
    fvd_all_frames: bool = True
    bootstrap: int = 0
    batch_size: int = 8
    device: str = "cpu"


@dataclass
class ClipScores:
    """Per-frame and per-clip values of one clip.

    Attributes:
        name: the clip's name (its file stem / folder name).
        num_frames: T.
        per_frame: metric -> T values.
        mean: metric -> mean over the clip's frames.
    """

    name: str
    num_frames: int
    per_frame: dict[str, list[float]]
    mean: dict[str, float]


@dataclass
class EvalResult:
    """What :func:`evaluate_clips` returns.

    Attributes:
        clips: one entry per clip, in name order.
        mean: per-frame metric -> mean over clips of the clip means; FID/FVD -> their set-level value.
        distribution: ``fid``, ``fvd16``, ``fvd_all`` -> the value with N and clip length.
        skipped: metric -> why it was not computed.
        masked: whether agent masks were applied.
        metrics: the metrics that were computed, in column order.
        config: the settings used (SSIM window, FVD windows, bootstrap, extractor types).
    """

    clips: list[ClipScores]
    mean: dict[str, float]
    distribution: dict[str, DistributionScore]
    skipped: dict[str, str]
    masked: bool
    metrics: list[str]
    config: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "metrics": self.metrics,
            "config": self.config,
            "masked": self.masked,
            "mask_polarity": "metrics are computed on the valid region = NOT agent mask (nonzero mask = agent)",
            "psnr_cap_db": PSNR_CAP_DB,
            "mean": self.mean,
            "distribution": {k: v.to_dict() for k, v in self.distribution.items()},
            "clips": {c.name: {"num_frames": c.num_frames, "mean": c.mean, "per_frame": c.per_frame}
                      for c in self.clips},
            "skipped": self.skipped,
        }

    def write_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n")
        return path

    def write_csv(self, path: str | Path) -> Path:
        """Long format: one row per (clip, frame) with a column per frame metric, then clip means."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        cols = [m for m in self.metrics if m in FRAME_METRICS]
        with open(path, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["clip", "frame", *cols])
            for c in self.clips:
                for t in range(c.num_frames):
                    writer.writerow([c.name, t, *(f"{c.per_frame[m][t]:.6f}" for m in cols)])
                writer.writerow([c.name, "mean", *(f"{c.mean[m]:.6f}" for m in cols)])
            writer.writerow(["ALL", "mean", *(f"{self.mean[m]:.6f}" for m in cols)])
        return path

    def table_text(self) -> str:
        """A plain-text table: a row per clip, the mean row, then FID/FVD with N and clip length."""
        cols = [m for m in self.metrics if m in FRAME_METRICS]
        width = max([len("clip"), len("mean")] + [len(c.name) for c in self.clips])
        head = f"{'clip':<{width}}  {'frames':>6}" + "".join(f"  {m.upper():>9}" for m in cols)
        lines = [head, "-" * len(head)]
        for c in self.clips:
            lines.append(f"{c.name:<{width}}  {c.num_frames:>6}" + "".join(f"  {_fmt(m, c.mean[m]):>9}" for m in cols))
        lines.append("-" * len(head))
        lines.append(f"{'mean':<{width}}  {'':>6}" + "".join(f"  {_fmt(m, self.mean[m]):>9}" for m in cols))
        for score in self.distribution.values():
            lines.append(score.describe())
        for metric, why in self.skipped.items():
            lines.append(f"skipped {metric}: {why}")
        return "\n".join(lines)


def _fmt(metric: str, value: float) -> str:
    return f"{value:.2f}" if metric == "psnr" else f"{value:.4f}"


def parse_metrics(spec: str | Sequence[str] | None) -> list[str] | None:
    """``"psnr,ssim"`` -> ``["psnr", "ssim"]`` in canonical order; None stays None (= default set)."""
    if spec is None:
        return None
    names = [s.strip().lower() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    unknown = [n for n in names if n not in METRICS]
    if unknown or not names:
        raise ValidationError("--metrics", f"a comma-separated subset of {','.join(METRICS)}", ",".join(names) or "''")
    return [m for m in METRICS if m in names]


def load_extractors(metrics: Sequence[str], root: str | Path | None = None,
                    device: str = "cpu") -> tuple[Extractors, dict[str, str]]:
    """Load the real networks of the requested network metrics from the weights registry.

    Returns:
        The extractors that could be loaded, and metric -> reason for each one that could not
        (missing weights or a missing optional package).
    """
    loaders = {"lpips": lambda: LPIPS.from_pretrained("alex", root).to(device),
               "dreamsim": lambda: load_dreamsim(root, device),
               "fid": lambda: load_inception(root, device),
               "fvd": lambda: load_i3d(root, device)}
    found, missing = Extractors(), {}
    for metric in metrics:
        if metric not in loaders:
            continue
        try:
            setattr(found, metric, loaders[metric]())
        except (MissingWeightsError, MissingDependencyError) as exc:
            missing[metric] = str(exc)
    return found, missing


def _pair(pred: Mapping, gt: Mapping, masks: Mapping | None) -> list[str]:
    only_pred = sorted(set(pred) - set(gt))
    only_gt = sorted(set(gt) - set(pred))
    if only_pred or only_gt:
        raise ValidationError("clips", "every prediction paired with a ground-truth clip of the same name",
                              f"unpaired predictions {only_pred}, unpaired ground truth {only_gt}")
    if not gt:
        raise ValidationError("clips", "at least one clip", "none")
    names = sorted(gt)
    if masks is not None:
        missing = [n for n in names if n not in masks]
        if missing:
            raise ValidationError("masks", "a mask for every clip", f"no mask for {missing}")
    return names


def _check_clip(name: str, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None) -> None:
    for role, arr in (("prediction", pred), ("ground truth", gt)):
        if arr.ndim != 4 or arr.shape[-1] != 3 or arr.dtype != np.uint8:
            raise ValidationError(role, "(T, H, W, 3) uint8 frames", f"shape {arr.shape} dtype {arr.dtype}", name)
    if pred.shape[0] != gt.shape[0]:
        raise ValidationError("frame count", f"{gt.shape[0]} frames (as the ground truth)",
                              f"{pred.shape[0]} predicted frames", name)
    if pred.shape[1:3] != gt.shape[1:3]:
        raise ValidationError("frame size", f"{gt.shape[2]}x{gt.shape[1]} (as the ground truth)",
                              f"{pred.shape[2]}x{pred.shape[1]} predicted", name)
    if mask is not None and mask.shape != gt.shape[:3]:
        raise ValidationError("mask", f"shape (T, H, W) = {gt.shape[:3]}", f"shape {mask.shape}", name)


def evaluate_clips(
    pred: Mapping[str, np.ndarray],
    gt: Mapping[str, np.ndarray],
    masks: Mapping[str, np.ndarray] | None = None,
    metrics: Sequence[str] | None = ("psnr", "ssim"),
    extractors: Extractors | None = None,
    config: EvalConfig = EvalConfig(),
    skipped: Mapping[str, str] | None = None,
    progress: bool = False,
) -> EvalResult:
    """Score predicted clips against ground truth.

    Args:
        pred: name -> (T, H, W, 3) uint8 predicted clip.
        gt: name -> (T, H, W, 3) uint8 ground-truth clip (same names as ``pred``).
        masks: name -> (T, H, W) agent mask (nonzero / True = agent, excluded from PSNR, SSIM, LPIPS,
            DreamSim); None scores full frames. FID and FVD always use full frames.
        metrics: subset of ``METRICS`` (None: psnr, ssim).
        extractors: the networks for the network metrics; a requested network metric without
            one raises MissingWeightsError-like ContactFlowError (call :func:`load_extractors`).
        config: metric settings.
        skipped: metric -> reason, for metrics the caller already dropped (carried into the result).
        progress: show a tqdm bar over clips.

    Raises:
        ValidationError: unpaired clips, mismatched frame counts or sizes, masks of the wrong
            shape, an empty valid region.
    """
    metrics = parse_metrics(list(metrics)) if metrics is not None else ["psnr", "ssim"]
    extractors = extractors or Extractors()
    for m in metrics:
        if m in NETWORK_METRICS and getattr(extractors, m) is None:
            raise ContactFlowError(f"metric '{m}' needs a feature extractor; none was given (its weights may be "
                                   f"missing: see `contactflow evaluate --help` and docs/metrics.md)")
    names = _pair(pred, gt, masks)
    arrays = {}
    for n in names:
        p, g = np.asarray(pred[n]), np.asarray(gt[n])
        m = None if masks is None else np.asarray(masks[n])
        _check_clip(n, p, g, m)
        arrays[n] = (p, g, None if m is None else valid_from_agent(m))

    iterator = names
    if progress:
        iterator = tqdm(names, desc="evaluate", unit="clip")
    clips = []
    for n in iterator:
        p, g, valid = arrays[n]
        per_frame: dict[str, np.ndarray] = {}
        if "psnr" in metrics:
            per_frame["psnr"] = psnr_frames(p, g, valid, source=n, device=config.device)
        if "ssim" in metrics:
            per_frame["ssim"] = ssim_frames(p, g, valid, config.ssim, source=n, device=config.device)
        if "lpips" in metrics:
            per_frame["lpips"] = lpips_frames(p, g, valid, extractors.lpips, config.batch_size, config.device, n)
        if "dreamsim" in metrics:
            per_frame["dreamsim"] = dreamsim_frames(p, g, valid, extractors.dreamsim, config.batch_size,
                                                    config.device, source=n)
        clips.append(ClipScores(n, int(p.shape[0]), {k: [float(x) for x in v] for k, v in per_frame.items()},
                                {k: float(np.mean(v)) for k, v in per_frame.items()}))

    mean = {m: float(np.mean([c.mean[m] for c in clips])) for m in metrics if m in FRAME_METRICS}
    distribution: dict[str, DistributionScore] = {}
    preds = [arrays[n][0] for n in names]
    gts = [arrays[n][1] for n in names]
    if "fid" in metrics:
        distribution["fid"] = fid_score(preds, gts, extractors.fid, batch_size=config.batch_size,
                                        bootstrap=config.bootstrap, device=config.device)
    if "fvd" in metrics:
        distribution[f"fvd{config.fvd_frames}"] = fvd_score(
            preds, gts, extractors.fvd, num_frames=config.fvd_frames, windows=config.fvd_windows, names=names,
            batch_size=max(1, config.batch_size // 4), bootstrap=config.bootstrap, device=config.device)
        if config.fvd_all_frames:
            distribution["fvd_all"] = fvd_score(preds, gts, extractors.fvd, num_frames=None, names=names,
                                                batch_size=1, bootstrap=config.bootstrap, device=config.device)
    for key, score in distribution.items():
        if not math.isfinite(score.value):
            raise ContactFlowError(f"{key} is not finite ({score.value}); the features contain NaN/inf")
        mean[key] = score.value
    settings = {"ssim": asdict(config.ssim), "fvd_frames": config.fvd_frames, "fvd_windows": config.fvd_windows,
                "fvd_all_frames": config.fvd_all_frames, "bootstrap": config.bootstrap,
                "extractors": {m: type(getattr(extractors, m)).__name__ for m in NETWORK_METRICS if m in metrics}}
    return EvalResult(clips, mean, distribution, dict(skipped or {}), masks is not None, metrics, settings)


# --- reading clips from disk ---------------------------------------------------------------------


def _natural_key(path: Path):
    return [int(tok) if tok.isdigit() else tok for tok in re.split(r"(\d+)", path.name)]


def _frame_files(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS), key=_natural_key)


def list_clips(directory: str | Path, what: str = "clips") -> dict[str, Path]:
    """name -> path of every clip in ``directory``: video files (by stem) and folders of frames."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileFormatError(directory, f"{what} directory not found")
    found: dict[str, Path] = {}
    for entry in sorted(directory.iterdir()):
        if what == "masks" and entry.is_file() and entry.name.endswith(AGENT_MASK_SUFFIX):
            name = entry.name[:-len(AGENT_MASK_SUFFIX)]  # extraction's / imagine's mask files
        elif entry.is_file() and entry.suffix.lower() in VIDEO_EXTS:
            name = entry.stem
        elif entry.is_dir() and _frame_files(entry):
            name = entry.name
        else:
            continue
        if name in found:
            raise FileFormatError(entry, f"two {what} named '{name}' ({found[name].name} and {entry.name})")
        found[name] = entry
    if not found:
        extra = f", {AGENT_MASK_SUFFIX} files" if what == "masks" else ""
        raise FileFormatError(directory, f"no {what} found (expected {'/'.join(VIDEO_EXTS)} files{extra} or folders "
                                         f"of {'/'.join(IMAGE_EXTS)} frames)")
    return found


def _read_video(path: Path) -> np.ndarray:
    return np.asarray(read_video(path))


def _read_image(path: Path) -> np.ndarray:
    try:
        with Image.open(path) as im:
            return np.asarray(im)
    except (UnidentifiedImageError, OSError) as exc:
        raise FileFormatError(path, f"cannot read image: {exc}") from exc


def _stack_frames(path: Path, frames: list[np.ndarray], files: list[Path]) -> np.ndarray:
    shapes = {f.shape[:2] for f in frames}
    if len(shapes) != 1:
        sizes = {fp.name: fr.shape[:2] for fp, fr in zip(files, frames)}
        raise FileFormatError(path, f"frames of different sizes: {sizes}")
    return np.stack(frames)


def read_clip(path: str | Path) -> np.ndarray:
    """(T, H, W, 3) uint8 RGB frames of a video file or a folder of PNG/JPG frames (natural order)."""
    path = Path(path)
    if path.is_dir():
        files = _frame_files(path)
        if not files:
            raise FileFormatError(path, "no PNG/JPG frames in folder")
        frames = []
        for f in files:
            img = _read_image(f)
            if img.ndim == 2:
                img = np.repeat(img[..., None], 3, axis=-1)
            if img.dtype != np.uint8:
                raise FileFormatError(f, f"expected 8-bit RGB, found dtype {img.dtype}")
            frames.append(img[..., :3])
        return _stack_frames(path, frames, files)
    frames = _read_video(path)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise FileFormatError(path, f"expected RGB video frames, decoded shape {frames.shape}")
    return frames.astype(np.uint8, copy=False)


def _agent_from_png(img: np.ndarray, path: Path) -> np.ndarray:
    """(H, W) bool agent mask of one decoded mask PNG: any nonzero colour channel = agent.

    The alpha channel of LA/RGBA PNGs is ignored: an opaque mask (alpha 255 everywhere) would
    otherwise mark the whole frame as agent, and a transparent one says nothing about the agent.
    """
    if img.ndim == 2:
        return img != 0
    if img.ndim == 3 and img.shape[-1] in (2, 4):  # LA, RGBA: drop alpha
        return img[..., :-1].any(axis=-1)
    if img.ndim == 3 and img.shape[-1] in (1, 3):
        return img.any(axis=-1)
    raise FileFormatError(path, f"expected a grey, LA, RGB or RGBA mask image, decoded shape {img.shape}")


def read_mask(path: str | Path) -> np.ndarray:
    """(T, H, W) bool agent mask from an ``.agentmask.npz`` file, a mask video (any channel > 127) or a
    PNG folder (nonzero = agent).

    PNG frames may be grey, LA, RGB or RGBA; alpha is ignored (see :func:`_agent_from_png`).
    """
    path = Path(path)
    if path.name.endswith(AGENT_MASK_SUFFIX):
        return load_agent_masks(path)
    if path.is_dir():
        files = _frame_files(path)
        if not files:
            raise FileFormatError(path, "no PNG frames in mask folder")
        frames = []
        for f in files:
            img = _read_image(f)
            frames.append(_agent_from_png(img, f))
        return _stack_frames(path, frames, files).astype(bool)
    frames = _read_video(path)
    return (frames > MASK_VIDEO_THRESHOLD).any(axis=-1)


def load_clip_dirs(pred_dir: str | Path, gt_dir: str | Path, masks_dir: str | Path | None = None,
                   resize: bool = False,
                   ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray] | None,
                              dict[str, dict[str, Path]]]:
    """Read and pair the clips of ``pred_dir`` and ``gt_dir`` (and masks) by name.

    Args:
        resize: when a prediction's frames are smaller or larger than its ground truth's, cut the
            ground truth (and its mask) to the prediction's size the way the world model's processor
            cuts its inputs (resize to cover, keeping the aspect ratio, then center-crop;
            :class:`ResizePlan`); the mask is agent wherever any source pixel under it is. Without
            it, a size mismatch is an error. Each resized clip gets ``paths[name]["resized"]``.

    Returns:
        (pred, gt, masks or None, paths) with ``paths[name] = {"pred": .., "gt": .., "mask": ..}``.

    Raises:
        ValidationError / FileFormatError naming the file: unpaired names, different frame counts
        or sizes, masks of the wrong size, unreadable files.
    """
    pred_paths = list_clips(pred_dir, "predicted clips")
    gt_paths = list_clips(gt_dir, "ground-truth clips")
    mask_paths = list_clips(masks_dir, "masks") if masks_dir is not None else None
    only_pred = sorted(set(pred_paths) - set(gt_paths))
    only_gt = sorted(set(gt_paths) - set(pred_paths))
    if only_pred:
        raise FileFormatError(pred_paths[only_pred[0]], f"no ground-truth clip named '{only_pred[0]}' in {gt_dir}"
                              + (f" (also unpaired: {only_pred[1:]})" if len(only_pred) > 1 else ""))
    if only_gt:
        raise FileFormatError(gt_paths[only_gt[0]], f"no predicted clip named '{only_gt[0]}' in {pred_dir}"
                              + (f" (also unpaired: {only_gt[1:]})" if len(only_gt) > 1 else ""))
    pred, gt, masks, paths = {}, {}, ({} if mask_paths is not None else None), {}
    for name in sorted(gt_paths):
        p, g = read_clip(pred_paths[name]), read_clip(gt_paths[name])
        if p.shape[0] != g.shape[0]:
            raise FileFormatError(pred_paths[name], f"{p.shape[0]} frames, but the ground truth "
                                                    f"{gt_paths[name]} has {g.shape[0]}")
        plan = None
        if p.shape[1:3] != g.shape[1:3]:
            if not resize:
                raise FileFormatError(pred_paths[name], f"frames are {p.shape[2]}x{p.shape[1]}, but the ground truth "
                                                        f"{gt_paths[name]} is {g.shape[2]}x{g.shape[1]} (pass "
                                                        f"--resize to cut the ground truth to the prediction's size)")
            plan = ResizePlan.cover(g.shape[2], g.shape[1], p.shape[2], p.shape[1])
            g = np.stack([plan.rgb(f) for f in g])
        pred[name], gt[name] = p, g
        paths[name] = {"pred": pred_paths[name], "gt": gt_paths[name]}
        if plan is not None:
            paths[name]["resized"] = (f"ground truth {plan.src_width}x{plan.src_height} -> {plan.width}x{plan.height}"
                                      f" (resized to {plan.resized_width}x{plan.resized_height}, center-cropped)")
        if mask_paths is not None:
            if name not in mask_paths:
                raise FileFormatError(Path(masks_dir) / name, f"no mask for clip '{name}' (expected {name}.mp4 or "
                                                              f"a folder {name}/ of PNG frames)")
            m = read_mask(mask_paths[name])
            if plan is not None and m.shape[1:] == (plan.src_height, plan.src_width):
                m = np.stack([plan.mask(f) for f in m])
            if m.shape != g.shape[:3]:
                raise FileFormatError(
                    mask_paths[name], f"mask has {m.shape[0]} frames of {m.shape[2]}x{m.shape[1]}, "
                                      f"the clip has {g.shape[0]} frames of {g.shape[2]}x{g.shape[1]}")
            masks[name] = m
            paths[name]["mask"] = mask_paths[name]
    return pred, gt, masks, paths
