"""Bootstrap confidence intervals of a statistic of per-item values (clips, frames, scenes).

One place for the idea: every "mean with a 95% CI" in the project's tables comes from
:func:`bootstrap_ci` (percentile bootstrap over the items, NaNs dropped first, so N is the number
of finite values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactflow.core.errors import ValidationError


@dataclass(frozen=True)
class Estimate:
    """A statistic with its percentile-bootstrap CI.

    Attributes:
        value: the statistic on all finite values (NaN when there are none).
        ci_low, ci_high: the central ``level`` interval of the bootstrap (NaN when n < 2).
        n: number of finite values the statistic was computed on.
        level: the interval's level (0.95).
    """

    value: float
    ci_low: float
    ci_high: float
    n: int
    level: float = 0.95

    def to_dict(self) -> dict:
        return {"value": self.value, "ci_low": self.ci_low, "ci_high": self.ci_high, "n": self.n,
                "level": self.level}

    def format(self, digits: int = 2) -> str:
        """``"12.34 [11.90, 12.80] (N=30)"``."""
        if not np.isfinite(self.value):
            return f"n/a (N={self.n})"
        f = f"{{:.{digits}f}}"
        if not np.isfinite(self.ci_low):
            return f"{f.format(self.value)} (N={self.n})"
        return f"{f.format(self.value)} [{f.format(self.ci_low)}, {f.format(self.ci_high)}] (N={self.n})"


def bootstrap_ci(values, statistic=np.mean, resamples: int = 2000, level: float = 0.95,
                 seed: int = 0) -> Estimate:
    """``statistic`` of the finite ``values`` with a percentile-bootstrap CI (items resampled with replacement).

    Args:
        values: 1-D array-like of per-item values; NaNs (items where the quantity is undefined,
            e.g. a centroid error in a frame where the object was not found) are dropped.
        statistic: reduces a 1-D array to a number (vectorized over axis=-1 when it accepts ``axis``).
        resamples: bootstrap resamples.
        level: central interval level.
        seed: RNG seed of the resampling.
    """
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    if not 0.0 < level < 1.0:
        raise ValidationError("level", "a probability in (0, 1)", repr(level))
    if resamples < 1:
        raise ValidationError("resamples", "a positive integer", repr(resamples))
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return Estimate(float("nan"), float("nan"), float("nan"), 0, level)
    value = float(statistic(x))
    if n < 2:
        return Estimate(value, float("nan"), float("nan"), n, level)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(resamples, n))
    try:
        samples = np.asarray(statistic(x[idx], axis=-1), dtype=np.float64)
    except TypeError:
        samples = np.array([statistic(x[i]) for i in idx], dtype=np.float64)
    tail = 50.0 * (1.0 - level)
    lo, hi = np.percentile(samples, [tail, 100.0 - tail])
    return Estimate(value, float(lo), float(hi), n, level)
