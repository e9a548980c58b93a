"""ContactFlow: per-frame sets of contact points ``(x, y, z, dx, dy, dz, w)``.

Storage is packed: all points of the clip in one ``(N, 7)`` float32 array, frame ``t`` owning
rows ``offsets[t]:offsets[t + 1]``. Channel order is exactly ``x, y, z, dx, dy, dz, w``
(DESIGN.md); ``d*`` is the displacement to the next frame *of this sequence* (recomputed when
the clip is resampled or cropped) and the last frame has ``d = 0``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.transforms import transform_points, transform_vectors
from contactflow.core.validate import check_array

CHANNELS = ("x", "y", "z", "dx", "dy", "dz", "w")
FRAMES = ("camera", "world")
NO_TRACK = -1


@dataclass(frozen=True)
class ContactFlow:
    """A clip of contact flow.

    Attributes:
        points: (N, 7) float32 ``(x, y, z, dx, dy, dz, w)``, meters, in ``coordinate_frame``.
        offsets: (T + 1,) int64, monotone, ``offsets[0] = 0`` and ``offsets[-1] = N``.
        fps: frames per second of the clip.
        camera: the camera the points are expressed in / project through (None if unknown).
        track_ids: (N,) int64 correspondence ids across frames, ``-1`` for none.
        agent_ids: (N,) int16 indices into ``agents``.
        agents: agent labels, e.g. ``("gripper/left_finger", "gripper/right_finger")``.
        coordinate_frame: ``"camera"`` (the default, what the model consumes) or ``"world"``.
        metadata: JSON-serializable provenance (source episode, extractor, parameters ...).
    """

    points: np.ndarray
    offsets: np.ndarray
    fps: float
    camera: Camera | None = None
    track_ids: np.ndarray | None = None
    agent_ids: np.ndarray | None = None
    agents: tuple[str, ...] = ("agent",)
    coordinate_frame: str = "camera"
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self._validate(source=self.metadata.get("_source") if isinstance(self.metadata, dict) else None)

    def _validate(self, source=None):
        pts = check_array("points", self.points, (None, 7), dtype=np.float32, source=source)
        offs = check_array("offsets", self.offsets, (None,), source=source)
        if offs.dtype.kind not in "iu":
            raise ValidationError("offsets", "integer offsets", f"dtype {offs.dtype}", source)
        offs = offs.astype(np.int64)
        n = pts.shape[0]
        if offs.size < 1 or offs[0] != 0 or offs[-1] != n:
            raise ValidationError(
                "offsets", f"offsets[0] == 0 and offsets[-1] == N == {n}",
                f"{offs[:1].tolist()} ... {offs[-1:].tolist()} (length {offs.size})", source,
            )
        if np.any(np.diff(offs) < 0):
            bad = int(np.argmax(np.diff(offs) < 0))
            raise ValidationError("offsets", "monotone non-decreasing offsets",
                                  f"offsets[{bad}]={offs[bad]} > offsets[{bad + 1}]={offs[bad + 1]}", source)
        w = pts[:, 6]
        if w.size and (w.min() < 0 or w.max() > 1):
            raise ValidationError("points[:, 6] (w)", "confidence in [0, 1]",
                                  f"range [{w.min():.4g}, {w.max():.4g}]", source)
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValidationError("fps", "a positive finite number", repr(self.fps), source)
        if self.coordinate_frame not in FRAMES:
            raise ValidationError("coordinate_frame", f"one of {FRAMES}", repr(self.coordinate_frame), source)
        agents = tuple(str(a) for a in self.agents)
        if not agents:
            raise ValidationError("agents", "at least one agent label", "()", source)
        tid = np.full(n, NO_TRACK, np.int64) if self.track_ids is None else check_array(
            "track_ids", self.track_ids, (n,), source=source).astype(np.int64)
        aid = np.zeros(n, np.int16) if self.agent_ids is None else check_array(
            "agent_ids", self.agent_ids, (n,), source=source).astype(np.int16)
        if aid.size and (aid.min() < 0 or aid.max() >= len(agents)):
            raise ValidationError("agent_ids", f"indices in [0, {len(agents)})",
                                  f"range [{aid.min()}, {aid.max()}]", source)
        if self.camera is not None and not isinstance(self.camera, Camera):
            raise ValidationError("camera", "a Camera or None", type(self.camera).__name__, source)
        try:
            json.dumps(self.metadata)
        except TypeError as exc:
            raise ValidationError("metadata", "JSON-serializable values", str(exc), source) from exc
        for name, value in (("points", pts), ("offsets", offs), ("track_ids", tid),
                            ("agent_ids", aid), ("agents", agents), ("fps", float(self.fps))):
            object.__setattr__(self, name, value)
        pts.setflags(write=False)
        offs.setflags(write=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(cls, num_frames: int, fps: float, camera: Camera | None = None, **kw) -> ContactFlow:
        return cls(np.zeros((0, 7), np.float32), np.zeros(num_frames + 1, np.int64), fps, camera, **kw)

    @classmethod
    def from_frames(
        cls,
        frames: Sequence[np.ndarray],
        fps: float,
        camera: Camera | None = None,
        track_ids: Sequence[np.ndarray] | None = None,
        agent_ids: Sequence[np.ndarray] | None = None,
        **kw,
    ) -> ContactFlow:
        """Pack a list of per-frame (n_t, 7) arrays (and optional per-frame ids)."""
        frames = [check_array(f"frames[{t}]", f, (None, 7), dtype=np.float32) for t, f in enumerate(frames)]
        offsets = np.concatenate([[0], np.cumsum([len(f) for f in frames])]).astype(np.int64)
        pts = np.concatenate(frames, 0) if frames else np.zeros((0, 7), np.float32)
        tid = None if track_ids is None else np.concatenate([np.asarray(x, np.int64) for x in track_ids] or [[]])
        aid = None if agent_ids is None else np.concatenate([np.asarray(x, np.int16) for x in agent_ids] or [[]])
        return cls(pts, offsets, fps, camera, tid, aid, **kw)

    @classmethod
    def from_tracks(
        cls,
        positions: np.ndarray,
        visible: np.ndarray,
        fps: float,
        camera: Camera | None = None,
        weights: np.ndarray | None = None,
        track_agents: np.ndarray | None = None,
        agents: tuple[str, ...] = ("agent",),
        coordinate_frame: str = "camera",
        metadata: dict | None = None,
    ) -> ContactFlow:
        """Build from M tracked 3D points over T frames.

        Args:
            positions: (T, M, 3) positions in ``coordinate_frame``; may be NaN where unknown.
            visible: (T, M) bool, which tracks are in contact (emitted) at each frame.
            weights: (T, M) confidence in [0, 1] (default 1).
            track_agents: (M,) agent index of each track (default 0).

        The displacement of track m at frame t is ``positions[t + 1, m] - positions[t, m]`` when
        the track is emitted at t + 1 too, else 0 (no known correspondence); the last frame has 0.
        Track ids are the column index m.
        """
        pos = check_array("positions", positions, (None, None, 3), finite=False).astype(np.float32)
        T, M = pos.shape[:2]
        vis = check_array("visible", visible, (T, M)).astype(bool)
        if np.any(vis & ~np.isfinite(pos).all(-1)):
            raise ValidationError("positions", "finite positions wherever visible", "NaN/inf at a visible entry")
        w = (np.ones((T, M), np.float32) if weights is None
             else check_array("weights", weights, (T, M)).astype(np.float32))
        disp = np.zeros_like(pos)
        if T > 1:
            nxt = vis[1:] & vis[:-1]
            disp[:-1] = np.where(nxt[..., None], pos[1:] - pos[:-1], 0.0)
        t_idx, m_idx = np.nonzero(vis)  # row-major: sorted by frame, then track
        pts = np.concatenate([pos[t_idx, m_idx], disp[t_idx, m_idx], w[t_idx, m_idx, None]], axis=1)
        offsets = np.concatenate([[0], np.cumsum(vis.sum(1))]).astype(np.int64)
        ta = np.zeros(M, np.int16) if track_agents is None else np.asarray(track_agents, np.int16)
        return cls(pts, offsets, fps, camera, m_idx.astype(np.int64), ta[m_idx], tuple(agents),
                   coordinate_frame, dict(metadata or {}))

    # ------------------------------------------------------------------ access
    @property
    def num_frames(self) -> int:
        return int(self.offsets.size - 1)

    @property
    def num_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def counts(self) -> np.ndarray:
        """(T,) number of points per frame."""
        return np.diff(self.offsets)

    @property
    def frame_index(self) -> np.ndarray:
        """(N,) frame of each point."""
        return np.repeat(np.arange(self.num_frames), self.counts)

    @property
    def positions(self) -> np.ndarray:
        return self.points[:, 0:3]

    @property
    def displacements(self) -> np.ndarray:
        return self.points[:, 3:6]

    @property
    def weights(self) -> np.ndarray:
        return self.points[:, 6]

    def frame_slice(self, t: int) -> slice:
        if not -self.num_frames <= t < self.num_frames:
            raise IndexError(f"frame {t} out of range for a clip of {self.num_frames} frames")
        t %= self.num_frames
        return slice(int(self.offsets[t]), int(self.offsets[t + 1]))

    def frame_points(self, t: int) -> np.ndarray:
        """(n_t, 7) points of frame t (a read-only view)."""
        return self.points[self.frame_slice(t)]

    def _rebuild(self, points, offsets, track_ids, agent_ids, **changes) -> ContactFlow:
        return replace(self, points=points, offsets=offsets, track_ids=track_ids, agent_ids=agent_ids, **changes)

    def with_weights(self, weights: np.ndarray) -> ContactFlow:
        """The same clip with new (N,) confidences."""
        w = check_array("weights", weights, (self.num_points,)).astype(np.float32)
        pts = self.points.copy()
        pts[:, 6] = w
        return self._rebuild(pts, self.offsets, self.track_ids, self.agent_ids)

    def select(self, keep: np.ndarray) -> ContactFlow:
        """Keep the points where the (N,) boolean ``keep`` is true (frames stay)."""
        keep = check_array("keep", keep, (self.num_points,)).astype(bool)
        counts = np.bincount(self.frame_index[keep], minlength=self.num_frames)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        return self._rebuild(self.points[keep], offsets, self.track_ids[keep], self.agent_ids[keep])

    # ------------------------------------------------------------------ temporal ops
    def crop(self, start: int, length: int) -> ContactFlow:
        """Frames ``start .. start + length - 1``; the new last frame gets d = 0."""
        if start < 0 or length < 1 or start + length > self.num_frames:
            raise ValidationError("crop", f"a window inside [0, {self.num_frames})",
                                  f"start={start}, length={length}")
        a, b = int(self.offsets[start]), int(self.offsets[start + length])
        pts = self.points[a:b].copy()
        last = int(self.offsets[start + length - 1]) - a
        pts[last:, 3:6] = 0.0
        offsets = self.offsets[start:start + length + 1] - a
        md = dict(self.metadata, crop_start=int(self.metadata.get("crop_start", 0)) + start)
        return self._rebuild(pts, offsets, self.track_ids[a:b].copy(), self.agent_ids[a:b].copy(), metadata=md)

    def resample(self, stride: int, match_radius: float = 0.02) -> ContactFlow:
        """Keep frames 0, stride, 2 * stride, ... and recompute displacements over the new step.

        A point's new displacement is the motion accumulated over the ``stride`` original frames:
        it is advected frame by frame, at each frame taking the displacement of the point with
        the same track id (when ids exist and the id is present) or else of the nearest point
        of the same agent within ``match_radius`` meters; where no match exists the chain stops
        (the motion after that is unknown and counted as zero). ``fps`` becomes ``fps / stride``.
        """
        if int(stride) != stride or stride < 1:
            raise ValidationError("stride", "a positive integer", repr(stride))
        stride = int(stride)
        if stride == 1:
            return self
        kept = np.arange(0, self.num_frames, stride)
        trees: dict[int, cKDTree | None] = {}

        def tree(t):
            if t not in trees:
                p = self.frame_points(t)
                trees[t] = cKDTree(p[:, :3]) if len(p) else None
            return trees[t]

        frames, tids, aids = [], [], []
        for i, t in enumerate(kept):
            sl = self.frame_slice(int(t))
            pts = self.points[sl].copy()
            tid, aid = self.track_ids[sl], self.agent_ids[sl]
            if i + 1 < len(kept):
                end = int(kept[i + 1])
                q = pts[:, :3].astype(np.float64).copy()
                alive = np.ones(len(pts), bool)
                for k in range(int(t), end):
                    sk = self.frame_slice(k)
                    kp, ktid, kaid = self.points[sk], self.track_ids[sk], self.agent_ids[sk]
                    if len(kp) == 0:
                        alive[:] = False
                        break
                    match = np.full(len(q), -1, np.int64)
                    if np.any(tid >= 0):
                        lut = {int(x): j for j, x in enumerate(ktid) if x >= 0}
                        match = np.array([lut.get(int(x), -1) if x >= 0 else -1 for x in tid], np.int64)
                    need = alive & (match < 0)
                    if need.any():
                        dist, j = tree(k).query(q[need], k=1)
                        ok = (dist <= match_radius) & (kaid[j] == aid[need])
                        idx = np.nonzero(need)[0]
                        match[idx[ok]] = j[ok]
                    alive &= match >= 0
                    q[alive] += kp[match[alive], 3:6]
                # a point whose chain stopped keeps the motion accumulated until then
                disp = q - pts[:, :3]
                pts[:, 3:6] = disp
            else:
                pts[:, 3:6] = 0.0
            frames.append(pts)
            tids.append(tid)
            aids.append(aid)
        md = dict(self.metadata, stride=int(self.metadata.get("stride", 1)) * stride)
        out = ContactFlow.from_frames(frames, self.fps / stride, self.camera, tids, aids, agents=self.agents,
                                      coordinate_frame=self.coordinate_frame, metadata=md)
        return out

    # ------------------------------------------------------------------ spatial ops
    def transformed(self, T_new_old: np.ndarray, coordinate_frame: str, camera: Camera | None = None) -> ContactFlow:
        """Apply a rigid transform to positions and displacements."""
        pts = self.points.copy()
        if len(pts):
            pts[:, 0:3] = transform_points(T_new_old, pts[:, 0:3].astype(np.float64))
            pts[:, 3:6] = transform_vectors(T_new_old, pts[:, 3:6].astype(np.float64))
        return replace(self, points=pts, coordinate_frame=coordinate_frame,
                       camera=self.camera if camera is None else camera)

    def to_world(self) -> ContactFlow:
        """Express the points in the world frame (needs ``camera``)."""
        if self.coordinate_frame == "world":
            return self
        if self.camera is None:
            raise ValidationError("camera", "a camera with T_world_cam to go to the world frame", "None")
        return self.transformed(self.camera.T_world_cam, "world")

    def to_camera(self, camera: Camera | None = None) -> ContactFlow:
        """Express the points in ``camera``'s frame (default: the clip's own camera)."""
        cam = camera or self.camera
        if cam is None:
            raise ValidationError("camera", "a Camera to express the points in", "None")
        world = self.to_world() if self.coordinate_frame == "camera" else self
        return world.transformed(cam.T_cam_world, "camera", camera=cam)

    # ------------------------------------------------------------------ combination
    @staticmethod
    def concat(flows: Sequence[ContactFlow]) -> ContactFlow:
        """Merge flows of several agents (same frame count, fps and coordinate frame) per frame.

        Agent labels are unioned in order of appearance; track ids are made disjoint.
        """
        if not flows:
            raise ValidationError("flows", "at least one ContactFlow", "an empty list")
        first = flows[0]
        for i, f in enumerate(flows[1:], 1):
            for attr in ("num_frames", "fps", "coordinate_frame"):
                if getattr(f, attr) != getattr(first, attr):
                    raise ValidationError(f"flows[{i}].{attr}", repr(getattr(first, attr)), repr(getattr(f, attr)))
        agents: list[str] = []
        for f in flows:
            agents += [a for a in f.agents if a not in agents]
        frames, tids, aids = [[] for _ in range(first.num_frames)], [[] for _ in range(first.num_frames)], \
            [[] for _ in range(first.num_frames)]
        tid_base = 0
        for f in flows:
            remap = np.array([agents.index(a) for a in f.agents], np.int16)
            shifted = np.where(f.track_ids >= 0, f.track_ids + tid_base, NO_TRACK)
            for t in range(f.num_frames):
                sl = f.frame_slice(t)
                frames[t].append(f.points[sl])
                tids[t].append(shifted[sl])
                aids[t].append(remap[f.agent_ids[sl]])
            tid_base += int(f.track_ids.max()) + 1 if f.num_points and f.track_ids.max() >= 0 else 0
        cat = lambda parts, dt, w: np.concatenate(parts) if parts else np.zeros((0, w) if w else 0, dt)  # noqa: E731
        return ContactFlow.from_frames(
            [cat(p, np.float32, 7) for p in frames], first.fps, first.camera,
            [cat(p, np.int64, 0) for p in tids], [cat(p, np.int16, 0) for p in aids],
            agents=tuple(agents), coordinate_frame=first.coordinate_frame, metadata=dict(first.metadata),
        )

    # ------------------------------------------------------------------ summaries
    def stats(self) -> dict:
        """Summary numbers of the clip (JSON-serializable)."""
        c = self.counts
        speed = np.linalg.norm(self.displacements, axis=1) * self.fps if self.num_points else np.zeros(0)
        per_agent = {a: int((self.agent_ids == i).sum()) for i, a in enumerate(self.agents)}
        active = np.nonzero(c > 0)[0]
        return {
            "frames": self.num_frames,
            "fps": self.fps,
            "points": self.num_points,
            "frames_with_contact": int((c > 0).sum()),
            "first_contact_frame": int(active[0]) if active.size else None,
            "last_contact_frame": int(active[-1]) if active.size else None,
            "points_per_frame": {"min": int(c.min()) if c.size else 0, "mean": float(c.mean()) if c.size else 0.0,
                                 "max": int(c.max()) if c.size else 0},
            "mean_speed_m_per_s": float(speed.mean()) if speed.size else 0.0,
            "mean_weight": float(self.weights.mean()) if self.num_points else 0.0,
            "points_per_agent": per_agent,
            "coordinate_frame": self.coordinate_frame,
            "tracks": int(np.unique(self.track_ids[self.track_ids >= 0]).size),
        }

    def __repr__(self) -> str:
        return (f"ContactFlow(frames={self.num_frames}, points={self.num_points}, fps={self.fps:g}, "
                f"agents={self.agents}, frame={self.coordinate_frame!r})")
