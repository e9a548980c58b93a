"""Stage 9: correspondences of contact points across frames, displacements, Hough smoothing.

Track identity: a front-finger point is the object surface point seen at a pixel of the static
object, so its id is (grasp phase, pixel); a carried point keeps the id it had at the lock frame;
a back-finger point (rendered, no identity) takes the id of the nearest point of the same finger
in the previous frame within ``match_radius`` (each previous id used once), else a new id. The
displacement of a point to the next frame is exact where its id is in the next frame (or, while
carried, the wrist's rigid motion); elsewhere the nearest next-frame point of the same finger
within ``match_radius`` gives it, and such displacements do not vote in the Hough smoothing.
Frames carried by a known rigid motion whose neighbouring frames are too keep their exact
displacements (the vote could only blur them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from contactflow.core.transforms import transform_points
from contactflow.extract.hough import HoughParams, hough_smooth


@dataclass
class FramePoints:
    """Contact points of one frame before packing (world frame).

    Attributes:
        points: (n, 3) meters.
        agents: (n,) finger index.
        keys: (n,) int64 identity key (>= 0) or -1 (none yet).
        weights: (n,) base confidence.
        motion: (4, 4) rigid motion of these points to the next frame when known (carried), else None.
        carried_from: the lock frame whose points these are, moved rigidly (-1: computed here).
    """

    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    agents: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))
    keys: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    motion: np.ndarray | None = None
    carried_from: int = -1

    def __len__(self) -> int:
        return len(self.points)


def _nearest_same_agent(src_pts, src_ag, dst_pts, dst_ag, radius):
    """(n,) index into dst of the nearest point of the same agent within radius, -1 if none."""
    out = np.full(len(src_pts), -1, np.int64)
    for a in np.unique(src_ag):
        s = np.nonzero(src_ag == a)[0]
        d = np.nonzero(dst_ag == a)[0]
        if len(s) == 0 or len(d) == 0:
            continue
        dist, j = cKDTree(dst_pts[d]).query(src_pts[s], k=1, distance_upper_bound=radius)
        ok = np.isfinite(dist)
        out[s[ok]] = d[j[ok]]
    return out


def assign_track_ids(frames: list[FramePoints], match_radius: float) -> list[np.ndarray]:
    """Per frame, (n_t,) int64 track ids (see the module docstring)."""
    all_keys = np.unique(np.concatenate([f.keys[f.keys >= 0] for f in frames] or [np.zeros(0, np.int64)]))
    next_id = len(all_keys)
    out: list[np.ndarray] = []
    for t, fp in enumerate(frames):
        if fp.carried_from >= 0:
            out.append(out[fp.carried_from].copy())
            continue
        ids = np.full(len(fp), -1, np.int64)
        has = fp.keys >= 0
        ids[has] = np.searchsorted(all_keys, fp.keys[has])
        free = np.nonzero(~has)[0]
        if len(free) and t > 0 and len(frames[t - 1]):
            prev = frames[t - 1]
            j = _nearest_same_agent(fp.points[free], fp.agents[free], prev.points, prev.agents, match_radius)
            cand = np.where(j >= 0, out[t - 1][np.maximum(j, 0)], -1)
            used = set(ids[has].tolist())
            _, first = np.unique(cand, return_index=True)
            unique_first = np.zeros(len(cand), bool)
            unique_first[first] = True
            ok = (cand >= 0) & unique_first & ~np.isin(cand, list(used))
            ids[free[ok]] = cand[ok]
        new = ids < 0
        ids[new] = np.arange(next_id, next_id + int(new.sum()))
        next_id += int(new.sum())
        out.append(ids)
    return out


def displacements(frames: list[FramePoints], ids: list[np.ndarray], match_radius: float,
                  hough: HoughParams) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per frame, (n_t, 3) displacements to the next frame (Hough-smoothed) and (n_t,) bool
    "exact correspondence" flags."""
    T = len(frames)
    raw, exact = [], []
    for t, fp in enumerate(frames):
        d = np.zeros((len(fp), 3))
        ok = np.zeros(len(fp), bool)
        if len(fp) and t + 1 < T:
            if fp.motion is not None:
                d = transform_points(fp.motion, fp.points) - fp.points
                ok[:] = True
            elif len(frames[t + 1]):
                nxt, nid = frames[t + 1], ids[t + 1]
                order = np.argsort(nid)
                pos = np.searchsorted(nid[order], ids[t])
                pos = np.minimum(pos, len(order) - 1)
                has = nid[order][pos] == ids[t]
                j = order[pos]
                d[has] = nxt.points[j[has]] - fp.points[has]
                ok[has] = True
                rest = np.nonzero(~has)[0]
                if len(rest):
                    jj = _nearest_same_agent(fp.points[rest], fp.agents[rest], nxt.points, nxt.agents, match_radius)
                    good = jj >= 0
                    d[rest[good]] = nxt.points[jj[good]] - fp.points[rest[good]]
        raw.append(d)
        exact.append(ok)
    # frames carried by a known rigid motion, with rigid (or no) neighbours: exact already
    rigid = [f.motion is not None for f in frames]
    fixed = [rigid[t] and all(rigid[s] or not len(frames[s]) for s in (t - 1, t + 1) if 0 <= s < T)
             for t in range(T)]
    smoothed = hough_smooth([f.points for f in frames], raw, exact, [f.weights for f in frames], hough, fixed)
    return smoothed, exact
