"""Mask cleaning (extract.robot.depth_filter): stray mask pixels and stereo noise on a rendered box.

The scene is rendered with the project's z-buffer: a box (6 x 4 x 5 cm) standing on a table, or
carried 12 cm above it, seen from 0.78 m at 45 degrees, 320x240 (the simulator's scale), so the
true surface is known exactly and the tests can tell kept object points from stray ones.
"""

import numpy as np
import pytest
from scipy.ndimage import binary_dilation, binary_erosion

from contactflow.backends.protocols import Box3D, FrameObservation
from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.transforms import make_pose
from contactflow.extract.robot import RobotExtractionConfig
from contactflow.extract.robot.depth_filter import MaskCleaning, clean_object_points, refit_object_box
from contactflow.geometry.zbuffer import render_depth_ids
from contactflow.sim.noise import noisy_depth

EXTENTS = np.array([0.06, 0.04, 0.05])


def _box_mesh(center, extents):
    c, h = np.asarray(center, float), np.asarray(extents, float) / 2
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * h + c
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def _scene(lift: float = 0.0):
    """(obs, true object mask, true box): the box's bottom ``lift`` above the table (z = 0)."""
    K = np.array([[290.0, 0, 159.5], [0, 290.0, 119.5], [0, 0, 1]])
    cam = Camera.look_at(K, 320, 240, eye=(0.55, 0.1, 0.55), target=(0.0, 0.0, 0.03 + lift))
    center = np.array([0.0, 0.0, lift + EXTENTS[2] / 2])
    vb, fb = _box_mesh(center, EXTENTS)
    vt, ft = _box_mesh((0.0, 0.0, -0.005), (1.5, 1.5, 0.01))
    v = np.concatenate([vb, vt])
    f = np.concatenate([fb, ft + len(vb)])
    ids = np.r_[np.ones(len(fb), np.int32), np.zeros(len(ft), np.int32)]
    r = render_depth_ids(cam.world_to_cam(v), f, ids, cam)
    depth = np.where(np.isfinite(r.depth), r.depth, np.nan).astype(np.float32)
    obs = FrameObservation(0, np.zeros((240, 320, 3), np.uint8), depth, cam.depth_to_pointmap(depth), cam)
    return obs, r.ids == 1, Box3D("box", make_pose(translation=center), EXTENTS)


def _with_depth(obs, depth):
    depth = np.asarray(depth, np.float32)
    return FrameObservation(obs.index, obs.rgb, depth, obs.camera.depth_to_pointmap(depth), obs.camera)


def _noisy_mask(mask, seed=0, dilate=2, flip=0.1):
    """The simulator's mask noise: dilated, then boundary pixels flipped (sim.noise)."""
    rng = np.random.default_rng(seed)
    new = binary_dilation(mask, iterations=dilate)
    edge = binary_dilation(new) & ~binary_erosion(new)
    return new ^ (edge & (rng.uniform(size=mask.shape) < flip))


def _surface_distance(box: Box3D, obs: FrameObservation, mask: np.ndarray) -> np.ndarray:
    """Distance of the mask's points to the true box surface (inside or out), meters."""
    pts = obs.camera.cam_to_world(obs.pointmap[mask].astype(np.float64))
    pts = pts[np.isfinite(pts).all(1)]
    local = pts - box.T_world_box[:3, 3]
    h = box.extents / 2
    outside = np.linalg.norm(np.maximum(np.abs(local) - h, 0), axis=1)
    inside = np.min(h - np.abs(local), axis=1)
    return np.where(outside > 0, outside, np.maximum(inside, 0))


@pytest.mark.parametrize("lift", [0.0, 0.12])
def test_cleaning_removes_boundary_flips_and_keeps_the_surface(lift):
    obs, true_mask, box = _scene(lift)
    noisy = _noisy_mask(true_mask)
    stray = noisy & ~true_mask
    before = _surface_distance(box, obs, noisy)
    assert (before > 0.01).sum() > 50  # the injected flips do land on the table / background
    out = clean_object_points(obs, noisy, None, MaskCleaning())
    after = _surface_distance(box, out.obs, out.mask)
    assert (after > 0.005).sum() <= 3  # what is left lies on the object
    assert (out.mask & stray).sum() <= 0.1 * stray.sum()
    # the true surface stays (only its lowest few millimeters, next to the table, may go)
    assert (out.mask & true_mask).sum() >= 0.85 * true_mask.sum()
    assert out.on_support + out.behind_edge >= 0.8 * stray.sum()


@pytest.mark.parametrize("lift", [0.0, 0.12])
def test_cleaning_under_mask_and_stereo_noise_together(lift):
    """Both noises at the benchmark's default levels: the support is found under noisy heights."""
    obs, true_mask, box = _scene(lift)
    noisy_obs = _with_depth(obs, noisy_depth(obs.depth, obs.camera, 0.1, 0.095, np.random.default_rng(2)))
    noisy = _noisy_mask(true_mask, seed=3)
    stray = noisy & ~true_mask
    out = clean_object_points(noisy_obs, noisy, None, MaskCleaning())
    assert (out.mask & stray).sum() <= 0.15 * stray.sum()
    assert (out.mask & true_mask).sum() >= 0.8 * true_mask.sum()
    before = _surface_distance(box, noisy_obs, noisy)
    after = _surface_distance(box, out.obs, out.mask)
    assert (before > 0.005).mean() > 0.1
    assert (after > 0.005).mean() < 0.02


def test_cleaning_drops_mixed_depth_pixels_behind_the_edge():
    obs, true_mask, box = _scene(0.12)
    rim = binary_dilation(true_mask, iterations=2) & ~true_mask
    depth = obs.depth.copy()
    # mixed pixels: halfway between the object's edge and the table far behind it
    nearest = np.where(true_mask, obs.depth, np.inf)
    from scipy.ndimage import minimum_filter
    edge_depth = minimum_filter(nearest, size=5)
    mixed = rim & np.isfinite(edge_depth)
    depth[mixed] = 0.5 * (edge_depth[mixed] + obs.depth[mixed])
    mixed_obs = _with_depth(obs, depth)
    mask = true_mask | mixed
    assert (_surface_distance(box, mixed_obs, mask) > 0.01).sum() > 30
    out = clean_object_points(mixed_obs, mask, None, MaskCleaning())
    assert (out.mask & mixed).sum() <= 0.1 * mixed.sum()
    assert (_surface_distance(box, out.obs, out.mask) > 0.005).sum() <= 3
    assert (out.mask & true_mask).sum() >= 0.9 * true_mask.sum()


def test_smoothing_reduces_stereo_noise_and_the_refitted_box_is_tight():
    obs, true_mask, box = _scene(0.0)
    rng = np.random.default_rng(1)
    noisy_obs = _with_depth(obs, noisy_depth(obs.depth, obs.camera, 0.1, 0.095, rng))
    out = clean_object_points(noisy_obs, true_mask, None, MaskCleaning())
    raw = _surface_distance(box, noisy_obs, out.mask)  # the same pixels before and after
    smooth = _surface_distance(box, out.obs, out.mask)
    assert np.sqrt(np.mean(raw ** 2)) > 1e-3  # the noise is there (about 2.5 mm per pixel along the ray)
    assert np.sqrt(np.mean(smooth ** 2)) < 0.6 * np.sqrt(np.mean(raw ** 2))
    # a box fitted to the cleaned points is tighter than one fitted to the raw ones
    loose = Box3D("box", box.T_world_box, EXTENTS + np.array([0.02, 0.02, 0.0]))  # same bottom
    tight = refit_object_box(loose, out.obs, out.mask)
    raw_fit = refit_object_box(loose, noisy_obs, true_mask)
    err_tight = np.abs(np.sort(tight.extents) - np.sort(EXTENTS)).max()
    err_raw = np.abs(np.sort(raw_fit.extents) - np.sort(EXTENTS)).max()
    assert err_tight < err_raw
    assert err_tight < 0.006


def test_cleaning_is_a_no_op_on_clean_data():
    for lift in (0.0, 0.12):
        obs, true_mask, box = _scene(lift)
        out = clean_object_points(obs, true_mask, None, MaskCleaning())
        assert (out.mask & ~true_mask).sum() == 0
        assert out.mask.sum() >= 0.9 * true_mask.sum()
        change = np.abs(out.obs.depth[out.mask].astype(np.float64) - obs.depth[out.mask])
        assert np.median(change) < 1e-4
        assert np.percentile(change, 99) < 2e-3
        untouched = ~true_mask
        np.testing.assert_array_equal(out.obs.depth[untouched], obs.depth[untouched])
        # the points stay on the surface
        assert _surface_distance(box, out.obs, out.mask).max() < 2e-3


def test_robot_pixels_in_front_do_not_cut_the_object():
    """Object pixels next to a finger in front of them are not 'behind a depth edge'."""
    obs, true_mask, _ = _scene(0.0)
    rows, cols = np.nonzero(true_mask)
    finger = np.zeros_like(true_mask)
    finger[rows.min():rows.max() + 1, (cols.min() + cols.max()) // 2 - 3:(cols.min() + cols.max()) // 2 + 3] = True
    depth = obs.depth.copy()
    depth[finger] = obs.depth[finger] - 0.05  # the finger, 5 cm in front
    o = _with_depth(obs, depth)
    visible = true_mask & ~finger
    with_robot = clean_object_points(o, visible, finger, MaskCleaning())
    without = clean_object_points(o, visible, None, MaskCleaning())
    assert with_robot.mask.sum() >= 0.85 * visible.sum()
    assert without.behind_edge > with_robot.behind_edge


def test_mask_cleaning_parameters_are_checked():
    with pytest.raises(ValidationError, match="smooth_radius_px"):
        MaskCleaning(smooth_radius_px=-1)
    with pytest.raises(ValidationError, match="edge_jump"):
        MaskCleaning(edge_jump=-0.01)
    assert RobotExtractionConfig().mask_cleaning == MaskCleaning()
    off = MaskCleaning(support_radius_px=0, edge_radius_px=0, smooth_radius_px=0)
    obs, true_mask, _ = _scene(0.0)
    out = clean_object_points(obs, true_mask, None, off)
    assert out.obs is obs and (out.mask == true_mask).all()
