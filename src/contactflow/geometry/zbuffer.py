"""A vectorized numpy z-buffer rasterizer of triangle meshes into a pinhole camera.

Every triangle is expanded into the pixels of its bounding box (one flat fragment array for the
whole mesh, no Python loop over triangles), fragments are tested with edge functions at pixel
centers (pixel (i, j) is at (u = j, v = i), DESIGN.md), depth is interpolated perspective-correctly
(1/z is linear in the image), and the nearest fragment of each pixel wins. Triangles are not
culled by winding (mesh files disagree on it); triangles with a vertex closer than ``near`` are
dropped rather than clipped (a robot is never that close to an exocentric camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactflow.core.camera import Camera

EDGE_EPS = -1e-9  # a fragment is inside when its three barycentric weights are all >= this


@dataclass(frozen=True)
class DepthRender:
    """What a render returns.

    Attributes:
        depth: (H, W) float32 depth along z, meters; ``inf`` where nothing was drawn.
        ids: (H, W) int32 id of the drawn triangle's part (e.g. link index); -1 where nothing.
    """

    depth: np.ndarray
    ids: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        return self.ids >= 0


def render_depth_ids(
    vertices_cam: np.ndarray,
    faces: np.ndarray,
    face_ids: np.ndarray,
    camera: Camera,
    near: float = 0.02,
    max_fragments: int = 20_000_000,
    cull_backfaces: bool = False,
) -> DepthRender:
    """Rasterize triangles given in the camera frame.

    Args:
        vertices_cam: (V, 3) vertices, meters, camera frame (OpenCV axes).
        faces: (F, 3) int vertex indices.
        face_ids: (F,) int id written for each face (e.g. its link index), >= 0.
        camera: intrinsics and image size (its pose is not used).
        near: triangles with a vertex at z < near are dropped, meters.
        max_fragments: bounding-box pixels beyond which the render is done in chunks of faces.
        cull_backfaces: skip triangles facing away from the camera (counter-clockwise vertex
            order seen from outside = front, the OBJ/STL convention); only for closed meshes
            with consistent winding.

    Returns:
        DepthRender with (H, W) depth and ids.
    """
    H, W = camera.height, camera.width
    depth = np.full(H * W, np.inf, np.float32)
    ids = np.full(H * W, -1, np.int32)
    for tri, b0, b1, b2, pix, tz, fid in _fragments(vertices_cam, faces, face_ids, camera, near, max_fragments,
                                                     cull_backfaces):
        zinv = b0 / tz[tri, 0] + b1 / tz[tri, 1] + b2 / tz[tri, 2]
        zf = (1.0 / zinv).astype(np.float32)
        # nearest fragment per pixel: a minimum scatter, then the id of the fragment that attained it
        np.minimum.at(depth, pix, zf)
        win = zf <= depth[pix]
        ids[pix[win]] = fid[tri[win]]
    return DepthRender(depth.reshape(H, W), ids.reshape(H, W))


def render_coverage(
    vertices_cam: np.ndarray,
    faces: np.ndarray,
    camera: Camera,
    near: float = 0.02,
    max_fragments: int = 20_000_000,
    cull_backfaces: bool = False,
) -> np.ndarray:
    """(H, W) bool: the pixels any triangle covers, equal to ``render_depth_ids(...).mask`` (the
    same fragments; no depth test, which a mask does not need). Arguments as there."""
    H, W = camera.height, camera.width
    cover = np.zeros(H * W, bool)
    for _tri, _b0, _b1, _b2, pix, _tz, _fid in _fragments(vertices_cam, faces, np.zeros(len(faces), np.int32), camera,
                                                          near, max_fragments, cull_backfaces):
        cover[pix] = True
    return cover.reshape(H, W)


def _fragments(vertices_cam, faces, face_ids, camera, near, max_fragments, cull_backfaces):
    """Yields, per chunk of faces, the fragments inside their triangle: (triangle index, the three
    barycentric weights, flat pixel index) and the kept triangles' vertex depths and ids."""
    H, W = camera.height, camera.width
    v = np.asarray(vertices_cam, np.float64)
    f = np.asarray(faces, np.int64)
    fid = np.asarray(face_ids, np.int32)
    if len(f) == 0:
        return
    z = v[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = camera.fx * v[:, 0] / z + camera.cx
        w = camera.fy * v[:, 1] / z + camera.cy
    tz = z[f]
    keep = (tz[:, 0] >= near) & (tz[:, 1] >= near) & (tz[:, 2] >= near)
    tu, tv = u[f][keep], w[f][keep]
    tz, fid = tz[keep], fid[keep]
    # pixel-center bounding boxes, clipped to the image (three-way minimum / maximum by columns:
    # the same values as .min(1) / .max(1), without numpy's slow short-axis reduction)
    c0 = np.maximum(np.ceil(np.minimum(np.minimum(tu[:, 0], tu[:, 1]), tu[:, 2])), 0).astype(np.int64)
    c1 = np.minimum(np.floor(np.maximum(np.maximum(tu[:, 0], tu[:, 1]), tu[:, 2])), W - 1).astype(np.int64)
    r0 = np.maximum(np.ceil(np.minimum(np.minimum(tv[:, 0], tv[:, 1]), tv[:, 2])), 0).astype(np.int64)
    r1 = np.minimum(np.floor(np.maximum(np.maximum(tv[:, 0], tv[:, 1]), tv[:, 2])), H - 1).astype(np.int64)
    bw, bh = c1 - c0 + 1, r1 - r0 + 1
    ok = (bw > 0) & (bh > 0)
    area = (tu[:, 1] - tu[:, 0]) * (tv[:, 2] - tv[:, 0]) - (tu[:, 2] - tu[:, 0]) * (tv[:, 1] - tv[:, 0])
    ok &= np.abs(area) > 1e-12
    if cull_backfaces:
        ok &= area < 0  # image y points down: a front face (CCW seen from outside) has negative area here
    sel = np.nonzero(ok)[0]
    n_pix = bw[sel] * bh[sel]
    # chunk so that the fragment arrays stay bounded
    bounds = np.searchsorted(np.cumsum(n_pix), np.arange(max_fragments, n_pix.sum() + max_fragments, max_fragments))
    start = 0
    for stop in np.unique(np.append(bounds, len(sel))):
        part = sel[start:stop + 1] if stop < len(sel) else sel[start:]
        start = stop + 1
        if len(part) == 0:
            continue
        frag = _inside(part, tu, tv, area, c0, r0, bw, bh, W)
        if frag is not None:
            yield frag + (tz, fid)
        if start >= len(sel):
            break


def _inside(part, tu, tv, area, c0, r0, bw, bh, W):
    """The fragments of the triangles ``part`` that pass the edge-function test: (triangle index,
    b0, b1, b2, flat pixel index), or None when none does.

    The test runs on each row's span of candidate pixels, not the whole bounding box: along a
    pixel row each barycentric weight is linear in the column, so each edge bounds the columns
    where its weight can pass; the bound is widened by a rounding margin far above the rounding
    of either computation (and not applied where it is not finite: an edge parallel to the row),
    so every pixel the test would pass stays a candidate, and the fragments and their order are
    those of testing every pixel of the boxes (tests/extract/test_extract_fast_paths.py)."""
    # rows: one entry per (triangle, bounding-box row)
    nrow = bh[part]
    rtri = np.repeat(part, nrow)
    rfirst = np.repeat(np.cumsum(nrow) - nrow, nrow)
    row = r0[rtri] + (np.arange(len(rtri), dtype=np.int64) - rfirst)
    py = row.astype(np.float64)
    u0, u1, u2 = tu[rtri, 0], tu[rtri, 1], tu[rtri, 2]
    v0, v1, v2 = tv[rtri, 0], tv[rtri, 1], tv[rtri, 2]
    ia = 1.0 / area[rtri]
    size = (bw[rtri] + bh[rtri] + 2).astype(np.float64) ** 2
    lo = c0[rtri].astype(np.float64)
    hi = (c0[rtri] + bw[rtri] - 1).astype(np.float64)
    a0 = (u1 * (v2 - py) - u2 * (v1 - py)) * ia
    a1 = (u2 * (v0 - py) - u0 * (v2 - py)) * ia
    edges = ((a0, v1 - v2), (a1, v2 - v0), (1.0 - a0 - a1, v0 - v1))
    with np.errstate(divide="ignore", invalid="ignore"):
        for alpha, dv in edges:  # weight = alpha + (dv * ia) * column, exactly in real arithmetic
            beta = dv * ia
            x = (EDGE_EPS - alpha) / beta
            margin = 1e-6 + 1e-11 * size / np.abs(dv)
            trusted = np.isfinite(x) & np.isfinite(margin)
            lo = np.where(trusted & (beta > 0), np.maximum(lo, np.ceil(x - margin)), lo)
            hi = np.where(trusted & (beta < 0), np.minimum(hi, np.floor(x + margin)), hi)
    span = np.maximum(hi - lo + 1, 0).astype(np.int64)
    total = int(span.sum())
    if total == 0:
        return None
    keep = span > 0
    rtri, row, span, lo = rtri[keep], row[keep], span[keep], lo[keep].astype(np.int64)
    tri = np.repeat(rtri, span)
    first = np.repeat(np.cumsum(span) - span, span)
    col = np.repeat(lo, span) + (np.arange(total, dtype=np.int64) - first)
    return edge_test(tri, np.repeat(row, span), col, tu, tv, area, W)


def edge_test(tri, row, col, tu, tv, area, W):
    """The candidate fragments (triangle ``tri`` at pixel ``row``, ``col``) inside their triangle:
    (triangle index, b0, b1, b2, flat pixel index) of those whose three barycentric weights are
    all >= :data:`EDGE_EPS`, or None when none is."""
    px, py = col.astype(np.float64), row.astype(np.float64)
    u0, u1, u2 = tu[tri, 0], tu[tri, 1], tu[tri, 2]
    v0, v1, v2 = tv[tri, 0], tv[tri, 1], tv[tri, 2]
    inv_area = 1.0 / area[tri]
    b0 = ((u1 - px) * (v2 - py) - (u2 - px) * (v1 - py)) * inv_area
    b1 = ((u2 - px) * (v0 - py) - (u0 - px) * (v2 - py)) * inv_area
    b2 = 1.0 - b0 - b1
    inside = (b0 >= EDGE_EPS) & (b1 >= EDGE_EPS) & (b2 >= EDGE_EPS)
    if not inside.any():
        return None
    return tri[inside], b0[inside], b1[inside], b2[inside], row[inside] * W + col[inside]
