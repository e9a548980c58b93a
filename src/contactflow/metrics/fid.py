"""FID over the frames of a set of clips (full frames, no mask).

Features: Inception-v3 pool3 (2048-d) from the TorchScript port of the 2015-12-05 TF graph used by
StyleGAN2-ADA (registry ``inception_fid``), called on uint8 (N, 3, H, W) frames with
``return_features=True``; it resizes to 299x299 itself. Each frame is one sample, so N = number
of clips x frames per clip. Covariances divide by N (StyleGAN convention). With N below the
feature dimension (2048) the covariance is rank-deficient and FID is strongly biased upwards:
always read it with its N, which :class:`DistributionScore` carries.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from contactflow.core.errors import ValidationError
from contactflow.metrics import weights as W
from contactflow.metrics.features import FeatureExtractor, TorchScriptDetector, chunks, run_extractor
from contactflow.metrics.frechet import DistributionScore, frechet_from_features


def load_inception(root: str | Path | None = None, device: str | torch.device = "cpu") -> TorchScriptDetector:
    """The FID Inception detector from the weights registry (MissingWeightsError when absent)."""
    return TorchScriptDetector(W.resolve("inception_fid", root), {"return_features": True}, device)


def frame_features(clips: Sequence[np.ndarray], extractor: FeatureExtractor, batch_size: int = 32,
                   device: str | torch.device = "cpu") -> np.ndarray:
    """(sum T, D) features of every frame of (T, H, W, 3) uint8 clips, via uint8 (N, 3, H, W) batches."""
    frames = np.concatenate([np.asarray(c) for c in clips], axis=0).transpose(0, 3, 1, 2)
    if frames.dtype != np.uint8:
        raise ValidationError("frames", "uint8 RGB", f"dtype {frames.dtype}")
    return run_extractor(extractor, chunks(frames, batch_size), device, name="FID extractor")


def fid(
    pred_clips: Sequence[np.ndarray],
    gt_clips: Sequence[np.ndarray],
    extractor: FeatureExtractor,
    *,
    batch_size: int = 32,
    bootstrap: int = 0,
    seed: int = 0,
    device: str | torch.device = "cpu",
) -> DistributionScore:
    """FID between the frames of predicted and ground-truth clips.

    Args:
        pred_clips: predicted (T, H, W, 3) uint8 clips.
        gt_clips: ground-truth clips (same number; lengths may differ from pred's only if you mean it).
        extractor: uint8 (N, 3, H, W) -> (N, D); :func:`load_inception` for the real FID.
        batch_size: frames per forward pass.
        bootstrap: resamples for a confidence interval (0: none).
        seed: bootstrap seed.
        device: where to run the extractor.
    """
    if not pred_clips or len(pred_clips) != len(gt_clips):
        raise ValidationError("clips", "the same non-zero number of predicted and ground-truth clips",
                              f"{len(pred_clips)} and {len(gt_clips)}")
    fa = frame_features(pred_clips, extractor, batch_size, device)
    fb = frame_features(gt_clips, extractor, batch_size, device)
    result = frechet_from_features(fa, fb, bootstrap=bootstrap, seed=seed)
    lengths = clip_length_of(list(pred_clips) + list(gt_clips))
    return DistributionScore("fid", result, "frames", len(pred_clips), lengths)


def clip_length_of(clips: Sequence[np.ndarray]) -> int | str:
    """The frames per clip: one int when every clip has the same length, else ``"min-max"``."""
    lengths = sorted({int(np.asarray(c).shape[0]) for c in clips})
    return lengths[0] if len(lengths) == 1 else f"{lengths[0]}-{lengths[-1]}"
