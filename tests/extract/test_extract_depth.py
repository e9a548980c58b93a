"""The depth step: stereo estimators, and extraction on a dataset without depth."""

import numpy as np
import pytest

from contactflow.backends.depth import FoundationStereo, SGBMStereo, add_stereo_depth, make_estimator, require_depth
from contactflow.core.errors import MissingWeightsError, ValidationError
from contactflow.data.readers import open_dataset
from contactflow.data.readers.droid import DroidConfig
from tests_paths import UPSTREAM

pytest.importorskip("cv2")
DROID = UPSTREAM / "robosuite" / "droid"


def test_sgbm_recovers_the_depth_of_a_shifted_texture():
    rng = np.random.default_rng(0)
    tex = (rng.random((80, 200)) * 255).astype(np.uint8)
    d = 8  # pixels of disparity everywhere
    left = np.repeat(tex[:, 0:160, None], 3, 2)  # texture column c at x = c in the left image
    right = np.repeat(tex[:, d:d + 160, None], 3, 2)  # ... and at x = c - d in the right one
    K = np.array([[100.0, 0, 80], [0, 100.0, 40], [0, 0, 1]])
    depth = SGBMStereo(max_disparity=32).estimate(left, right, K, 0.1)
    inner = depth[10:-10, 40:-10]
    assert np.isfinite(inner).mean() > 0.9
    np.testing.assert_allclose(np.nanmedian(inner), 100.0 * 0.1 / d, rtol=0.02)  # 1.25 m


def test_droid_stereo_recordings_give_depth_close_to_the_renderers():
    truth = np.load(DROID / "fixture_truth.npz")
    ep = open_dataset(DROID, config=DroidConfig(intrinsics_size=(128, 72))).load_episode(0)
    with pytest.raises(ValidationError, match="--depth sgbm"):
        require_depth(ep, "exterior_1_left")
    assert ep.metadata["droid"]["stereo"]["exterior_1_left"]["baseline_m"] == pytest.approx(0.12)
    add_stereo_depth(ep, SGBMStereo(max_disparity=32), cameras=["exterior_1_left"])
    require_depth(ep, "exterior_1_left")
    est = np.asarray(ep.cameras["exterior_1_left"].depth[5], np.float64)
    gt = truth["depth_ext1_left"][5].astype(np.float64)
    ok = np.isfinite(est) & (gt < 3.0)
    assert ok.mean() > 0.5 and np.median(np.abs(est - gt)[ok]) < 0.03  # measured 0.015 m (benchmarks/bench_stereo)
    assert ep.metadata["depth"]["exterior_1_left"]["estimator"] == "sgbm"


def test_foundationstereo_needs_its_weights_by_path(tmp_path):
    with pytest.raises(MissingWeightsError, match="FoundationStereo"):
        FoundationStereo(tmp_path / "model_best_bp2.pth")
    with pytest.raises(ValidationError):
        make_estimator("monocular")
    assert make_estimator("dataset") is None


def test_simulated_stereo_pair_gives_depth_close_to_the_renderers():
    from contactflow.sim import SimConfig, simulate_episode

    b = 0.06
    cfg = SimConfig(embodiment="panda", objects=("lego",), width=160, height=120, num_frames=3,
                    force_failure_mode="none", distractors=(0, 0), stereo_baseline_m=b)
    ep = simulate_episode(cfg, seed=3)
    left, right = ep.cameras["exterior"], ep.cameras["exterior_right"]
    assert ep.metadata["stereo"] == {"exterior": {"right_camera": "exterior_right", "baseline_m": b}}
    assert right.depth is None and right.segmentation is None  # RGB only
    np.testing.assert_allclose(right.camera.K, left.camera.K)
    rel = np.linalg.inv(left.camera.T_world_cam) @ right.camera.T_world_cam  # rectified: x shift only
    np.testing.assert_allclose(rel, np.eye(4) + np.pad([[b]], ((0, 3), (3, 0))), atol=1e-9)
    gt = np.asarray(left.depth.read_all(), np.float64)
    seg = np.asarray(left.segmentation.read_all())
    add_stereo_depth(ep, SGBMStereo(), cameras=["exterior"])  # the camera has depth: nothing replaced
    assert "exterior" not in ep.metadata["depth"]
    add_stereo_depth(ep, SGBMStereo(), cameras=["exterior"], replace=True)
    assert ep.metadata["depth"]["exterior"] == {"estimator": "sgbm", "baseline_m": b}
    est = np.asarray(ep.cameras["exterior"].depth.read_all(), np.float64)
    ids = [k for k, v in left.segmentation_labels.items() if v.startswith(("object/", "robot/"))]
    fg = np.isin(seg, ids)
    ok = fg & np.isfinite(est)
    err = np.median(np.abs(est - gt)[ok])
    assert ok.sum() > 0.8 * fg.sum() and err < 0.02, (ok.sum() / fg.sum(), err)  # measured 0.99, 0.011 m


def test_simulated_stereo_baseline_is_checked():
    from contactflow.sim import SimConfig

    with pytest.raises(ValidationError, match="stereo_baseline_m"):
        SimConfig(stereo_baseline_m=0.001)
