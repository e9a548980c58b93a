"""Stage 5: the robot rendered into the camera (depth and link id per pixel), and its alignment
to a detected robot mask by a small image-space search."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactflow.core.camera import Camera
from contactflow.extract.robot.kinematics import EpisodeKinematics
from contactflow.geometry.zbuffer import DepthRender, render_coverage, render_depth_ids


@dataclass
class RobotMeshes:
    """All link triangles of a robot concatenated once, so a frame is one transform + one render.

    Attributes:
        links: link names in id order (a pixel's id indexes this).
        vertices: (V, 3) link-frame vertices.
        faces: (F, 3) indices into ``vertices``.
        face_link: (F,) link id of each face.
        vertex_link: (V,) link id of each vertex.
    """

    links: tuple[str, ...]
    vertices: np.ndarray
    faces: np.ndarray
    face_link: np.ndarray
    vertex_link: np.ndarray

    @classmethod
    def of(cls, kin: EpisodeKinematics, links: tuple[str, ...] | None = None) -> RobotMeshes:
        links = tuple(lk for lk in (links or kin.model.mesh_links()) if lk in kin.model.meshes)
        vs, fs, fl, vl, n = [], [], [], [], 0
        for i, lk in enumerate(links):
            m = kin.model.meshes[lk]
            vs.append(m.vertices)
            fs.append(m.faces + n)
            fl.append(np.full(len(m.faces), i, np.int32))
            vl.append(np.full(len(m.vertices), i, np.int32))
            n += len(m.vertices)
        if not vs:
            return cls(links, np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int32),
                       np.zeros(0, np.int32))
        return cls(links, np.concatenate(vs), np.concatenate(fs), np.concatenate(fl), np.concatenate(vl))

    def render(self, kin: EpisodeKinematics, t: int, camera: Camera, cull_backfaces: bool = False) -> DepthRender:
        """Render frame ``t`` (ids index ``links``)."""
        if len(self.faces) == 0:
            H, W = camera.height, camera.width
            return DepthRender(np.full((H, W), np.inf, np.float32), np.full((H, W), -1, np.int32))
        v_cam = self._vertices_cam(self._link_cam_poses(kin, t, camera))
        return render_depth_ids(v_cam, self.faces, self.face_link, camera, cull_backfaces=cull_backfaces)

    def render_mask(self, kin: EpisodeKinematics, t: int, camera: Camera, cull_backfaces: bool = False,
                    cache: dict | None = None) -> np.ndarray:
        """(H, W) bool robot pixels of frame ``t``: equal to ``render(...).mask``, without the depth
        test. With ``cache`` (a dict kept by the caller for one robot), a frame whose link poses in
        the camera (and intrinsics) equal, bit for bit, those of a frame rendered before reuses that
        render (read-only): a re-timed episode shows the same poses at other frames."""
        H, W = camera.height, camera.width
        if len(self.faces) == 0:
            return np.zeros((H, W), bool)
        T_cam = self._link_cam_poses(kin, t, camera)
        key = None
        if cache is not None:
            key = (T_cam.tobytes(), (camera.fx, camera.fy, camera.cx, camera.cy, H, W), bool(cull_backfaces))
            hit = cache.get(key)
            if hit is not None:
                return hit
        mask = render_coverage(self._vertices_cam(T_cam), self.faces, camera, cull_backfaces=cull_backfaces)
        if key is not None:
            mask.flags.writeable = False
            cache[key] = mask
        return mask

    def _link_cam_poses(self, kin: EpisodeKinematics, t: int, camera: Camera) -> np.ndarray:
        T_cam_world = camera.T_cam_world
        return np.stack([T_cam_world @ kin.link_poses[lk][t] for lk in self.links])  # (L, 4, 4)

    def _vertices_cam(self, T_cam: np.ndarray) -> np.ndarray:
        R, p = T_cam[self.vertex_link, :3, :3], T_cam[self.vertex_link, :3, 3]
        return np.einsum("vij,vj->vi", R, self.vertices) + p


def shift_image(img: np.ndarray, dy: int, dx: int, fill) -> np.ndarray:
    """``img`` moved by (dy, dx) pixels (content at (r, c) goes to (r + dy, c + dx))."""
    out = np.full_like(img, fill)
    H, W = img.shape[:2]
    if abs(dy) >= H or abs(dx) >= W:
        return out  # moved entirely off the image
    ys, yd = (slice(0, H - dy), slice(dy, H)) if dy >= 0 else (slice(-dy, H), slice(0, H + dy))
    xs, xd = (slice(0, W - dx), slice(dx, W)) if dx >= 0 else (slice(-dx, W), slice(0, W + dx))
    out[yd, xd] = img[ys, xs]
    return out


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.count_nonzero(a | b))
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


def align_to_mask(rendered: np.ndarray, detected: np.ndarray, search_px: int) -> tuple[int, int, float]:
    """The integer shift (dy, dx), |dy|, |dx| <= search_px, of the rendered mask that maximizes
    its IoU with the detected mask (ties: the smallest shift).

    Each shift's IoU is counted on overlapping views of the two masks (no shifted copy): the
    intersection of the overlap, and the union as the rendered pixels that stay in the searched
    window plus the detected ones minus the intersection; the same numbers as
    ``mask_iou(shift_image(...), ...)`` on the window.

    Returns:
        (dy, dx, iou) of the best shift.
    """
    best = (0, 0, mask_iou(rendered, detected))
    if search_px <= 0 or not rendered.any():
        return best
    both = rendered | detected
    rows, cols = np.flatnonzero(both.any(1)), np.flatnonzero(both.any(0))
    r0, r1 = max(int(rows[0]) - search_px, 0), int(rows[-1]) + search_px + 1
    c0, c1 = max(int(cols[0]) - search_px, 0), int(cols[-1]) + search_px + 1
    R, D = rendered[r0:r1, c0:c1], detected[r0:r1, c0:c1]
    h, w = R.shape
    n_det = int(np.count_nonzero(D))
    ii = np.zeros((h + 1, w + 1), np.int64)  # integral image of R: the rendered pixels that stay in the window
    np.cumsum(np.cumsum(R, 0), 1, out=ii[1:, 1:])
    shifts = sorted(((dy, dx) for dy in range(-search_px, search_px + 1) for dx in range(-search_px, search_px + 1)),
                    key=lambda s: (abs(s[0]) + abs(s[1]), s))
    for dy, dx in shifts:
        if abs(dy) >= h or abs(dx) >= w:
            inter = kept = 0
        else:
            ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
            xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
            inter = int(np.count_nonzero(R[ys, xs] & D[yd, xd]))
            kept = int(ii[ys.stop, xs.stop] - ii[ys.start, xs.stop] - ii[ys.stop, xs.start] + ii[ys.start, xs.start])
        union = kept + n_det - inter
        iou = 1.0 if union == 0 else float(inter / union)
        if iou > best[2] + 1e-12:
            best = (dy, dx, iou)
    return best
