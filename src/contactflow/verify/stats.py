"""Scene-clustered bootstrap confidence intervals for the verifier's figures.

Candidates of one scene share the scene (object, tray, first frame), so resampling is by scene:
each bootstrap draw picks scenes with replacement and pools all of their candidates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np


def bootstrap_ci(groups: Sequence, statistic: Callable[[list], float | None], n: int = 2000, level: float = 0.95,
                 seed: int = 0) -> dict:
    """``{"value", "ci": [lo, hi], "n_groups", "n_bootstrap"}`` of ``statistic`` over the pooled
    groups; draws where the statistic is undefined (None) are dropped (their count is reported)."""
    groups = list(groups)
    value = statistic(groups) if groups else None
    out = {"value": value, "ci": [None, None], "n_groups": len(groups), "n_bootstrap": n, "undefined_draws": 0}
    if not groups or value is None:
        return out
    rng = np.random.default_rng(seed)
    vals = []
    for _ in range(n):
        idx = rng.integers(len(groups), size=len(groups))
        v = statistic([groups[i] for i in idx])
        if v is None or not np.isfinite(v):
            out["undefined_draws"] += 1
            continue
        vals.append(v)
    if vals:
        a = (1 - level) / 2
        out["ci"] = [float(np.quantile(vals, a)), float(np.quantile(vals, 1 - a))]
    return out


def pearson(x: Sequence[float], y: Sequence[float]) -> float | None:
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 3 or x.std() == 0 or y.std() == 0:
        return None
    return float(np.corrcoef(x, y)[0, 1])


def spearman(x: Sequence[float], y: Sequence[float]) -> float | None:
    from scipy.stats import rankdata

    if len(x) < 3:
        return None
    return pearson(rankdata(x), rankdata(y))
