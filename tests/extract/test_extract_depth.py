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
