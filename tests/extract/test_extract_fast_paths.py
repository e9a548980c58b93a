"""The extraction's fast paths give what their plain definitions give (issue 15 item 8, speed):
the z-buffer's per-row candidate spans, the coverage-only robot render and its cache across a
re-timing, the alignment search on views, the geometric segmenter's prefilter."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from contactflow.backends.geometric import CroppedCloudSegmenter2D
from contactflow.backends.protocols import Box3D, FrameObservation
from contactflow.core.camera import Camera
from contactflow.core.transforms import invert, make_pose, transform_points
from contactflow.extract.robot.kinematics import episode_kinematics
from contactflow.extract.robot.pipeline import RobotSync
from contactflow.extract.robot.render import RobotMeshes, align_to_mask, mask_iou, shift_image
from contactflow.extract.robot.scene import observe
from contactflow.geometry import zbuffer
from contactflow.geometry.zbuffer import render_coverage, render_depth_ids


def _inside_whole_box(part, tu, tv, area, c0, r0, bw, bh, W):
    """``zbuffer._inside`` by testing every pixel of each bounding box (the plain definition)."""
    n = bw[part] * bh[part]
    total = int(n.sum())
    tri = np.repeat(part, n)
    first = np.repeat(np.cumsum(n) - n, n)
    k = np.arange(total, dtype=np.int64) - first
    wb = bw[tri]
    col = c0[tri] + k % wb
    row = r0[tri] + k // wb
    return zbuffer.edge_test(tri, row, col, tu, tv, area, W)


def align_to_mask_reference(rendered: np.ndarray, detected: np.ndarray, search_px: int) -> tuple[int, int, float]:
    """``align_to_mask`` by shifting a copy of the window for every shift (the plain definition)."""
    best = (0, 0, mask_iou(rendered, detected))
    if search_px <= 0 or not rendered.any():
        return best
    rows, cols = np.nonzero(rendered | detected)
    r0, r1 = max(rows.min() - search_px, 0), rows.max() + search_px + 1
    c0, c1 = max(cols.min() - search_px, 0), cols.max() + search_px + 1
    R, D = rendered[r0:r1, c0:c1], detected[r0:r1, c0:c1]
    shifts = sorted(((dy, dx) for dy in range(-search_px, search_px + 1) for dx in range(-search_px, search_px + 1)),
                    key=lambda s: (abs(s[0]) + abs(s[1]), s))
    for dy, dx in shifts:
        iou = mask_iou(shift_image(R, dy, dx, False), D)
        if iou > best[2] + 1e-12:
            best = (dy, dx, iou)
    return best


def _soup(rng, n, snap):
    """n random triangles in front of the camera; ``snap`` puts vertices on pixel rows / columns
    (and 1e-12 off them): horizontal and vertical edges through pixel centers, slivers."""
    v = np.c_[rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(0.5, 1.5, n)]
    if snap:
        axis = int(rng.integers(0, 2))
        v[:, axis] = (np.round(v[:, axis] * 200 / v[:, 2]) + rng.choice([0, 1e-12, -1e-12], n)) * v[:, 2] / 200
    return v, rng.integers(0, n, (n // 2, 3))


@pytest.mark.parametrize("snap", [False, True])
def test_row_spans_rasterize_the_same_fragments_as_whole_boxes(monkeypatch, snap):
    cam = Camera(np.array([[200.0, 0, 80.0], [0, 200.0, 60.0], [0, 0, 1]]), 160, 120)
    rng = np.random.default_rng(7)
    soups = [_soup(rng, 200, snap) for _ in range(20)]
    fast = [render_depth_ids(v, f, np.arange(len(f)), cam) for v, f in soups]
    monkeypatch.setattr(zbuffer, "_inside", _inside_whole_box)
    plain = [render_depth_ids(v, f, np.arange(len(f)), cam) for v, f in soups]
    assert sum(int(r.mask.sum()) for r in plain) > 10000
    for a, b in zip(fast, plain):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.ids, b.ids)


def test_coverage_render_is_the_depth_render_mask(handmade_episode):
    kin = episode_kinematics(handmade_episode.robot)
    cam = handmade_episode.camera_stream().camera
    meshes = RobotMeshes.of(kin)
    for t in (0, 14, 25):
        full = meshes.render(kin, t, cam)
        assert full.mask.sum() > 100
        np.testing.assert_array_equal(meshes.render_mask(kin, t, cam), full.mask)
        v = meshes._vertices_cam(meshes._link_cam_poses(kin, t, cam))
        np.testing.assert_array_equal(render_coverage(v, meshes.faces, cam), full.mask)


def test_a_retimed_episode_reuses_the_renders_and_keeps_its_camera(handmade_episode):
    kin = episode_kinematics(handmade_episode.robot)
    cam = handmade_episode.camera_stream().camera
    meshes = RobotMeshes.of(kin)
    T = handmade_episode.num_frames
    cache = {}
    first = [meshes.render_mask(kin, t, cam, cache=cache) for t in range(T)]
    rendered = len(cache)
    retimed = RobotSync(time_offset=2).apply(handmade_episode, handmade_episode.camera_stream().name)
    cam2 = retimed.camera_stream().camera
    np.testing.assert_array_equal(cam2.T_world_cam, cam.T_world_cam)
    kin2 = episode_kinematics(retimed.robot)
    again = [meshes.render_mask(kin2, t, cam2, cache=cache) for t in range(T)]
    assert len(cache) == rendered  # every frame of the re-timed episode was a frame seen before
    for t in range(T):
        np.testing.assert_array_equal(again[t], first[max(t - 2, 0)])
        np.testing.assert_array_equal(again[t], meshes.render(kin2, t, cam2).mask)


def test_alignment_on_views_equals_shifting_copies(handmade_episode):
    from scipy.ndimage import binary_dilation

    rng = np.random.default_rng(3)
    seg = handmade_episode.camera_stream().segmentation
    cases = [(seg[14] >= 10, shift_image(seg[14] >= 10, 2, -3, False), 4)]
    for _ in range(200):
        H, W = (int(x) for x in rng.integers(3, 50, 2))
        a = binary_dilation(rng.random((H, W)) < 0.03, iterations=int(rng.integers(0, 4)))
        b = shift_image(a, int(rng.integers(-3, 4)), int(rng.integers(-3, 4)), False) ^ (rng.random((H, W)) < 0.05)
        cases.append((a, b, int(rng.integers(0, 6))))
    for a, b, s in cases:
        assert align_to_mask(a, b, s) == align_to_mask_reference(a, b, s)


def _cropped_cloud_reference(seg: CroppedCloudSegmenter2D, frame: FrameObservation, box: Box3D) -> np.ndarray:
    """The segmenter's definition: every point moved into the box frame and tested."""
    H, W = frame.camera.height, frame.camera.width
    pts = frame.pointmap.reshape(-1, 3).astype(np.float64)
    finite = np.isfinite(pts).all(1)
    local = np.full_like(pts, np.inf)
    local[finite] = transform_points(invert(box.T_world_box) @ frame.camera.T_world_cam, pts[finite])
    half = np.asarray(box.extents) / 2
    inside = (np.abs(local) <= half + seg.margin).all(1) & (local[:, 2] > -half[2] + seg.floor_clearance)
    return inside.reshape(H, W)


def test_cropped_cloud_prefilter_gives_the_full_test(handmade_episode):
    st = handmade_episode.camera_stream()
    seg = CroppedCloudSegmenter2D()
    rng = np.random.default_rng(0)
    boxes = [Box3D("cube", make_pose(translation=(0.5, 0, 0.02)), np.array([0.04] * 3))]
    for _ in range(10):  # moved, grown and turned boxes, some half outside the view
        R = Rotation.from_rotvec(rng.normal(0, 0.5, 3)).as_matrix()
        T = make_pose(rotation=R, translation=rng.normal(0, 0.05, 3) + (0.5, 0, 0.02))
        boxes.append(Box3D("cube", T, rng.uniform(0.02, 0.3, 3)))
    n = 0
    for t in (0, 14, 25):
        obs = observe(st, t, st.camera)
        obs.pointmap[rng.random(obs.pointmap.shape[:2]) < 0.05] = np.nan
        for box in boxes:
            fast, plain = seg.segment(obs, "cube", box), _cropped_cloud_reference(seg, obs, box)
            np.testing.assert_array_equal(fast, plain)
            n += int(plain.sum())
    assert n > 1000
