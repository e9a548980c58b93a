"""Per-feature statistics of a LeRobot dataset (``meta/stats.json``: min, max, mean, std, count),
computed while writing and aggregated over episodes as LeRobot does."""

from __future__ import annotations

import numpy as np


def feature_stats(values: np.ndarray) -> dict:
    """LeRobot per-feature statistics of (T, d) values over the frame axis."""
    x = np.asarray(values, np.float64).reshape(len(values), -1)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [int(len(x))]}


class ImageStats:
    """Running per-channel statistics of RGB frames in [0, 1], LeRobot's (3, 1, 1) shape."""

    def __init__(self, step: int):
        self.step = step
        self.n = 0
        self.sum = np.zeros(3)
        self.sumsq = np.zeros(3)
        self.min = np.full(3, np.inf)
        self.max = np.full(3, -np.inf)
        self.frames = 0

    def add(self, frame: np.ndarray) -> None:
        px = frame[:: self.step, :: self.step].reshape(-1, 3).astype(np.float64) / 255.0
        self.n += len(px)
        self.sum += px.sum(0)
        self.sumsq += (px**2).sum(0)
        self.min = np.minimum(self.min, px.min(0))
        self.max = np.maximum(self.max, px.max(0))
        self.frames += 1

    def result(self) -> dict:
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sumsq / self.n - mean**2, 0.0))
        shape = lambda v: np.asarray(v).reshape(3, 1, 1).tolist()  # noqa: E731
        return {"min": shape(self.min), "max": shape(self.max), "mean": shape(mean), "std": shape(std),
                "count": [self.frames]}


def aggregate_stats(per_episode: list[dict]) -> dict:
    """Combine per-episode statistics (count-weighted mean, pooled variance, global min/max)."""
    out = {}
    for key in per_episode[0] if per_episode else []:
        parts = [s[key] for s in per_episode if key in s]
        counts = np.array([p["count"][0] for p in parts], np.float64)
        means = np.array([p["mean"] for p in parts], np.float64)
        stds = np.array([p["std"] for p in parts], np.float64)
        w = (counts / counts.sum()).reshape(-1, *([1] * (means.ndim - 1)))
        mean = (w * means).sum(0)
        var = (w * (stds**2 + (means - mean) ** 2)).sum(0)
        out[key] = {"min": np.min([p["min"] for p in parts], 0).tolist(),
                    "max": np.max([p["max"] for p in parts], 0).tolist(),
                    "mean": mean.tolist(), "std": np.sqrt(var).tolist(), "count": [int(counts.sum())]}
    return out
