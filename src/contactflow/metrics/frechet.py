"""Frechet distance between Gaussians fitted to two feature sets (the core of FID and FVD).

    d^2 = |mu1 - mu2|^2 + tr(S1) + tr(S2) - 2 tr((S1 S2)^{1/2})

``tr((S1 S2)^{1/2})`` is computed as the sum of square roots of the eigenvalues of the symmetric
positive semi-definite matrix ``S1^{1/2} S2 S1^{1/2}`` (same spectrum as ``S1 S2``), both via
``eigh``: no ``scipy.linalg.sqrtm`` (whose round-off yields complex parts and negative distances
for the rank-deficient covariances that small N gives). Eigenvalues below zero from round-off are
clipped, and the result is clipped at zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactflow.core.errors import ValidationError
from contactflow.core.validate import check_array


@dataclass(frozen=True)
class FrechetResult:
    """A Frechet distance with the sample sizes it was computed from.

    Attributes:
        value: the distance (>= 0).
        n_a: number of feature vectors in set a (e.g. predicted frames or clips).
        n_b: number of feature vectors in set b (ground truth).
        dim: feature dimension.
        ci_low: lower bound of the bootstrap confidence interval (None without bootstrap).
        ci_high: upper bound of the bootstrap confidence interval.
        ci_level: confidence level of the interval, e.g. 0.95.
        n_bootstrap: number of bootstrap resamples (0: none).
    """

    value: float
    n_a: int
    n_b: int
    dim: int
    ci_low: float | None = None
    ci_high: float | None = None
    ci_level: float = 0.95
    n_bootstrap: int = 0

    def to_dict(self) -> dict:
        return {"value": self.value, "n_a": self.n_a, "n_b": self.n_b, "dim": self.dim,
                "ci_low": self.ci_low, "ci_high": self.ci_high, "ci_level": self.ci_level,
                "n_bootstrap": self.n_bootstrap}


def _psd_sqrt(S: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh((S + S.T) / 2)
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def trace_sqrt_product(S1: np.ndarray, S2: np.ndarray) -> float:
    """``tr((S1 S2)^{1/2})`` for symmetric PSD ``S1, S2`` (D, D), via eigenvalues of S1^½ S2 S1^½."""
    r1 = _psd_sqrt(S1)
    M = r1 @ S2 @ r1
    w = np.linalg.eigvalsh((M + M.T) / 2)
    return float(np.sqrt(np.clip(w, 0.0, None)).sum())


def frechet_distance(mu1: np.ndarray, S1: np.ndarray, mu2: np.ndarray, S2: np.ndarray) -> float:
    """Frechet (2-Wasserstein squared) distance between N(mu1, S1) and N(mu2, S2).

    Args:
        mu1, mu2: (D,) means.
        S1, S2: (D, D) symmetric positive semi-definite covariances.

    Returns:
        The squared distance, >= 0.
    """
    mu1 = check_array("mu1", mu1, (None,), dtype=np.float64)
    D = mu1.shape[0]
    mu2 = check_array("mu2", mu2, (D,), dtype=np.float64)
    S1 = check_array("S1", S1, (D, D), dtype=np.float64)
    S2 = check_array("S2", S2, (D, D), dtype=np.float64)
    diff = mu1 - mu2
    d = float(diff @ diff + np.trace(S1) + np.trace(S2) - 2.0 * trace_sqrt_product(S1, S2))
    return max(d, 0.0)


def gaussian_stats(features: np.ndarray, ddof: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean (D,) and covariance (D, D) of (N, D) features, in float64.

    ``ddof=0`` (divide by N) is the StyleGAN / StyleGAN-V convention used for our FID and FVD;
    pytorch-fid and the TF FID use ``ddof=1``.
    """
    x = check_array("features", features, (None, None), dtype=np.float64)
    if x.shape[0] < 2:
        raise ValidationError("features", "at least 2 feature vectors for a covariance", f"{x.shape[0]}")
    mu = x.mean(axis=0)
    xc = x - mu
    return mu, (xc.T @ xc) / (x.shape[0] - ddof)


def frechet_from_features(
    features_a: np.ndarray,
    features_b: np.ndarray,
    *,
    bootstrap: int = 0,
    ci_level: float = 0.95,
    seed: int = 0,
    ddof: int = 0,
) -> FrechetResult:
    """Frechet distance between Gaussians fitted to two feature sets, with an optional bootstrap CI.

    Args:
        features_a: (N_a, D) features, e.g. of predicted frames.
        features_b: (N_b, D) features of ground-truth frames.
        bootstrap: number of resamples (each set resampled with replacement independently); 0 = none.
        ci_level: central interval level of the percentile bootstrap.
        seed: RNG seed of the resampling.
        ddof: covariance normalization (0: divide by N, the StyleGAN convention).
    """
    a = check_array("features_a", features_a, (None, None), dtype=np.float64)
    b = check_array("features_b", features_b, (None, a.shape[1]), dtype=np.float64)
    value = frechet_distance(*gaussian_stats(a, ddof), *gaussian_stats(b, ddof))
    lo = hi = None
    if bootstrap > 0:
        rng = np.random.default_rng(seed)
        samples = np.empty(bootstrap)
        for i in range(bootstrap):
            ra = a[rng.integers(0, len(a), len(a))]
            rb = b[rng.integers(0, len(b), len(b))]
            samples[i] = frechet_distance(*gaussian_stats(ra, ddof), *gaussian_stats(rb, ddof))
        tail = (1.0 - ci_level) / 2 * 100
        lo, hi = (float(v) for v in np.percentile(samples, [tail, 100 - tail]))
    return FrechetResult(value=value, n_a=len(a), n_b=len(b), dim=a.shape[1], ci_low=lo, ci_high=hi,
                         ci_level=ci_level, n_bootstrap=int(bootstrap))


@dataclass(frozen=True)
class DistributionScore:
    """FID or FVD with what it was computed on, so that N and clip length travel with the number.

    Attributes:
        metric: e.g. ``"fid"``, ``"fvd16"``, ``"fvd_all"``.
        frechet: the distance and its sample sizes.
        items: what one feature vector stands for: ``"frames"`` (FID) or ``"clips"`` (FVD windows).
        n_clips: number of clips (pairs) the items were drawn from.
        clip_length: frames per FVD window, or frames per clip for FID (``"min-max"`` when the
            clips' lengths differ).
    """

    metric: str
    frechet: FrechetResult
    items: str
    n_clips: int
    clip_length: int | str

    @property
    def value(self) -> float:
        return self.frechet.value

    def describe(self) -> str:
        ci = ""
        if self.frechet.ci_low is not None:
            ci = f" [{self.frechet.ci_level:.0%} CI {self.frechet.ci_low:.2f}, {self.frechet.ci_high:.2f}]"
        return (f"{self.metric.upper()} = {self.value:.2f}{ci} (N = {self.frechet.n_a} pred / {self.frechet.n_b} gt "
                f"{self.items} from {self.n_clips} clips, {self.clip_length} frames each, {self.frechet.dim}-d)")

    def to_dict(self) -> dict:
        return {"metric": self.metric, **self.frechet.to_dict(), "items": self.items, "n_clips": self.n_clips,
                "clip_length": self.clip_length, "summary": self.describe()}
