"""Confidence modulation of contact points by their spatio-temporal neighbourhood (paper Sec. 3.1).

The base confidence ``w_i`` of a point (closeness of gripper and object for robots, hand-pose x
contact confidence for humans) is modulated by two geometric cues:

- **Neighbourhood.** The neighbours ``N(i)`` of point i in frame t are the (at most
  ``max_neighbors``) nearest other points j of frames ``t - window .. t + window`` with
  ``||p_j - p_i|| <= radius`` (3D, meters, in the clip's coordinate frame; one k-d tree
  per window; ties in distance are broken deterministically).
- **Density** (isolated points lose weight): with ``n_i = |N(i)|``,
  ``D_i = min(1, n_i / min_neighbors)``.
- **Temporal alignment** (coherent motion gains weight): over the *moving* neighbours
  ``M(i) = {j in N(i) : ||d_j|| > min_motion}``, the confidence-weighted mean cosine
  ``c_i = sum_j w_j cos(d_i, d_j) / sum_j w_j``, and
  ``A_i = exp(sharpness * (c_i - agreement_cosine))``. A point that barely moves
  (``||d_i|| <= min_motion``), or that has no moving neighbour (or only neighbours of zero base
  confidence), is neutral: ``A_i = 1``.
- **Result**: ``m_i = max(floor, D_i * min(A_i, g_i))`` with ``g_i = max_gain`` when the point
  has a full neighbourhood (``D_i = 1``) and ``g_i = 1`` otherwise (an isolated point can lose
  but never gain), and ``w'_i = clip(w_i * m_i, 0, 1)``.

So a point in a dense patch that moves with its neighbours keeps (or gains, up to ``max_gain``
and 1) its weight; a point whose direction disagrees with its neighbours (``c_i`` below
``agreement_cosine``) or that has fewer than ``min_neighbors`` neighbours loses weight, at most
down to ``floor * w_i``. The computation is deterministic (k-d tree queries, sums in float64 in a
fixed order) and keeps ``w`` in [0, 1].
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow


@dataclass(frozen=True)
class ConfidenceParams:
    """Parameters of :func:`modulate_confidence` (formulas in the module docstring).

    Attributes:
        radius: neighbourhood radius in meters (a finger pad is ~2 cm across).
        window: temporal half-window in frames; neighbours come from frames t - window .. t + window.
        min_neighbors: neighbour count at and above which a point is not considered isolated
            (density factor 1); below it the factor falls linearly to 0 at no neighbours.
        sharpness: alignment sharpness (per unit of cosine) in ``A = exp(sharpness * (c - c0))``.
        agreement_cosine: mean cosine ``c0`` at which alignment is neutral (0.5 = 60 degrees).
        min_motion: displacements at or below this length (meters per frame step) count as
            "not moving": such a point gets neutral alignment and is not used as a reference.
        floor: smallest multiplier; a point never drops below ``floor * w``.
        max_gain: largest multiplier (the result is further clipped to 1).
        max_neighbors: at most this many nearest neighbours (over all frames of the window) form
            ``N(i)``; bounds the cost in dense patches. Must be >= ``min_neighbors``.
    """

    radius: float = 0.02
    window: int = 1
    min_neighbors: int = 4
    sharpness: float = 2.0
    agreement_cosine: float = 0.5
    min_motion: float = 1e-4
    floor: float = 0.1
    max_gain: float = 1.5
    max_neighbors: int = 16

    def __post_init__(self):
        checks = (
            ("radius", self.radius > 0, "a positive length in meters"),
            ("window", int(self.window) == self.window and self.window >= 0, "a non-negative integer"),
            ("min_neighbors", int(self.min_neighbors) == self.min_neighbors and self.min_neighbors >= 1,
             "a positive integer"),
            ("sharpness", self.sharpness >= 0, "a non-negative number"),
            ("agreement_cosine", -1 <= self.agreement_cosine <= 1, "a cosine in [-1, 1]"),
            ("min_motion", self.min_motion >= 0, "a non-negative length in meters"),
            ("floor", 0 <= self.floor <= 1, "a multiplier in [0, 1]"),
            ("max_gain", self.max_gain >= 1, "a multiplier >= 1"),
            ("max_neighbors", int(self.max_neighbors) == self.max_neighbors
             and self.max_neighbors >= self.min_neighbors, "an integer >= min_neighbors"),
        )
        for name, ok, expected in checks:
            value = getattr(self, name)
            if not (np.isfinite(value) and ok):
                raise ValidationError(f"ConfidenceParams.{name}", expected, repr(value))


def _neighbours(flow: ContactFlow, params: ConfidenceParams) -> np.ndarray:
    """(N, max_neighbors) int64 indices of each point's neighbours, nearest first, -1 padded."""
    k = int(params.max_neighbors)
    out = np.full((flow.num_points, k), -1, np.int64)
    positions = flow.positions.astype(np.float64)
    for t in range(flow.num_frames):
        a, b = int(flow.offsets[t]), int(flow.offsets[t + 1])
        if a == b:
            continue
        # the frames t - window .. t + window are one contiguous slice of the packed points
        lo = int(flow.offsets[max(0, t - int(params.window))])
        hi = int(flow.offsets[min(flow.num_frames, t + int(params.window) + 1)])
        tree = cKDTree(positions[lo:hi])
        kk = min(k + 1, hi - lo)
        # cKDTree's bound is strict (d < bound); the documented neighbourhood is d <= radius
        dist, idx = tree.query(positions[a:b], k=kk, distance_upper_bound=np.nextafter(params.radius, np.inf))
        dist, idx = dist.reshape(b - a, kk), idx.reshape(b - a, kk)
        glob = np.where(idx < hi - lo, idx + lo, -1)
        # drop the point itself (by index, so duplicates at distance 0 stay neighbours)
        glob[glob == np.arange(a, b)[:, None]] = -1
        # compact each row: found neighbours first, nearest first (the query sorted them)
        order = np.argsort(glob < 0, axis=1, kind="stable")[:, :k]
        nearest = np.take_along_axis(glob, order, axis=1)
        out[a:b, : nearest.shape[1]] = nearest
    return out


def confidence_factors(flow: ContactFlow, params: ConfidenceParams | None = None) -> dict[str, np.ndarray]:
    """The per-point terms of the modulation, for inspection and tests.

    Returns:
        dict of (N,) arrays: ``neighbors`` (n_i, int64), ``density`` (D_i), ``mean_cosine`` (c_i,
        NaN where neutral), ``alignment`` (A_i), ``multiplier`` (m_i).
    """
    params = params or ConfidenceParams()
    n = flow.num_points
    nb = _neighbours(flow, params)
    present = nb >= 0
    neighbors = present.sum(axis=1).astype(np.int64)
    density = np.minimum(1.0, neighbors / float(params.min_neighbors))
    d = flow.displacements.astype(np.float64)
    w = flow.weights.astype(np.float64)
    length = np.linalg.norm(d, axis=1)
    moving = length > params.min_motion
    unit = np.zeros_like(d)
    unit[moving] = d[moving] / length[moving, None]
    safe = np.where(present, nb, 0)
    use = present & moving[safe] & moving[:, None]
    cos = np.einsum("nk,nmk->nm", unit, unit[safe])
    wj = np.where(use, w[safe], 0.0)
    num = (wj * cos).sum(axis=1)
    den = wj.sum(axis=1)
    has = den > 0
    mean_cosine = np.full(n, np.nan)
    mean_cosine[has] = num[has] / den[has]
    alignment = np.ones(n)
    alignment[has] = np.exp(params.sharpness * (mean_cosine[has] - params.agreement_cosine))
    # only a point with a full neighbourhood may gain: agreement among too few neighbours is weak
    # evidence and must not cancel the isolation penalty
    cap = np.where(density >= 1.0, params.max_gain, 1.0)
    multiplier = np.maximum(density * np.minimum(alignment, cap), params.floor)
    return {"neighbors": neighbors, "density": density, "mean_cosine": mean_cosine,
            "alignment": alignment, "multiplier": multiplier}


def modulate_confidence(flow: ContactFlow, params: ConfidenceParams | None = None) -> ContactFlow:
    """The clip with ``w`` modulated by neighbourhood density and motion alignment.

    Args:
        flow: the clip; its ``w`` channel is the base confidence.
        params: :class:`ConfidenceParams` (defaults if None).

    Returns:
        A new ContactFlow, identical except for ``w`` (in [0, 1]); the parameters are recorded in
        ``metadata["confidence_modulation"]``.
    """
    params = params or ConfidenceParams()
    if flow.num_points == 0:
        return flow
    factors = confidence_factors(flow, params)
    w = np.clip(flow.weights.astype(np.float64) * factors["multiplier"], 0.0, 1.0).astype(np.float32)
    out = flow.with_weights(w)
    md = dict(out.metadata, confidence_modulation={k: float(v) for k, v in asdict(params).items()})
    return replace(out, metadata=md)
