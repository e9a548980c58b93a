import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from contactflow.core.errors import ContactFlowError
from contactflow.metrics.masked import (
    PSNR_CAP_DB,
    EmptyValidRegionError,
    SSIMConfig,
    eroded_valid,
    psnr,
    psnr_frames,
    ssim,
    ssim_frames,
    ssim_map,
    valid_from_agent,
)


def _pair(shape=(40, 56, 3), noise=25, seed=0, smooth=False):
    rng = np.random.default_rng(seed)
    if smooth:
        yy, xx = np.mgrid[: shape[0], : shape[1]]
        base = (127 + 100 * np.sin(xx[..., None] / 7.0 + np.arange(3)) * np.cos(yy[..., None] / 5.0)).astype(np.uint8)
    else:
        base = rng.integers(0, 256, shape, dtype=np.uint8)
    other = np.clip(base.astype(int) + rng.integers(-noise, noise + 1, shape), 0, 255).astype(np.uint8)
    return other, base


def _skimage_ssim(a, b):
    return structural_similarity(a, b, channel_axis=-1, data_range=255, gaussian_weights=True, sigma=1.5,
                                 use_sample_covariance=False)


@pytest.mark.parametrize("shape,smooth,seed", [((40, 56, 3), False, 0), ((33, 47, 3), True, 1), ((11, 11, 3), False, 2),
                                               ((64, 48, 3), True, 3)])
def test_unmasked_psnr_and_ssim_agree_with_scikit_image(shape, smooth, seed):
    pred, gt = _pair(shape, smooth=smooth, seed=seed)
    assert psnr(pred, gt) == pytest.approx(peak_signal_noise_ratio(gt, pred, data_range=255), abs=1e-6)
    assert ssim(pred, gt) == pytest.approx(_skimage_ssim(pred, gt), abs=1e-6)


def test_an_all_true_mask_is_the_same_as_no_mask():
    pred, gt = _pair()
    valid = np.ones(gt.shape[:2], bool)
    assert psnr(pred, gt, valid) == psnr(pred, gt)
    assert ssim(pred, gt, valid) == ssim(pred, gt)


def test_prediction_wrong_only_inside_agent_mask_scores_perfect():
    rng = np.random.default_rng(5)
    gt = rng.integers(0, 256, (3, 48, 64, 3), dtype=np.uint8)
    agent = np.zeros(gt.shape[:3], bool)
    agent[:, 12:30, 20:44] = True
    pred = gt.copy()
    pred[agent] = 255 - pred[agent]  # wrong everywhere under the agent, right elsewhere
    valid = valid_from_agent(agent)
    assert np.all(psnr_frames(pred, gt, valid) == PSNR_CAP_DB)
    np.testing.assert_allclose(ssim_frames(pred, gt, valid), 1.0, atol=1e-12)
    # the same prediction is far from perfect without the mask
    assert psnr(pred[0], gt[0]) < 20 and ssim(pred[0], gt[0]) < 0.9


def test_masked_psnr_is_the_psnr_of_the_valid_pixels_only():
    pred, gt = _pair(seed=4)
    valid = np.zeros(gt.shape[:2], bool)
    valid[5:20, 3:40] = True
    mse = np.mean((pred[valid].astype(float) - gt[valid].astype(float)) ** 2)
    assert psnr(pred, gt, valid) == pytest.approx(10 * np.log10(255.0**2 / mse), abs=1e-9)


def test_masked_ssim_averages_the_map_over_the_valid_region_eroded_by_half_the_window():
    pred, gt = _pair(seed=6, smooth=True)
    valid = np.ones(gt.shape[:2], bool)
    valid[:, 30:] = False
    region = eroded_valid(valid, 5)
    # eroded: 5 px from the image border and from the excluded columns
    assert region[5:-5, 5:25].all() and not region[:, 25:].any() and not region[:5].any()
    from contactflow.metrics.masked import ssim_map

    assert ssim(pred, gt, valid) == pytest.approx(ssim_map(pred, gt)[region].mean(), abs=1e-12)


def test_mask_polarity_nonzero_is_agent_and_excluded():
    agent = np.array([[0, 255], [1, 0]], dtype=np.uint8)
    np.testing.assert_array_equal(valid_from_agent(agent), [[True, False], [False, True]])


def test_empty_valid_region_raises_a_project_error_not_nan():
    pred, gt = _pair()
    nothing = np.zeros(gt.shape[:2], bool)
    with pytest.raises(EmptyValidRegionError, match="agent covers the whole frame"):
        psnr(pred, gt, nothing)
    with pytest.raises(EmptyValidRegionError):
        ssim(pred, gt, nothing)
    sliver = nothing.copy()
    sliver[10:14, :] = True  # valid, but no full 11x11 window fits
    assert np.isfinite(psnr(pred, gt, sliver))
    with pytest.raises(EmptyValidRegionError, match="SSIM window"):
        ssim(pred, gt, sliver)
    assert issubclass(EmptyValidRegionError, ContactFlowError)


def test_shape_mismatches_are_validation_errors_naming_the_source():
    pred, gt = _pair()
    with pytest.raises(ContactFlowError, match="clip7"):
        psnr(pred[:-1], gt, source="clip7")
    with pytest.raises(ContactFlowError, match="mask"):
        ssim(pred, gt, np.ones((3, 3), bool))
    with pytest.raises(ContactFlowError, match="mask"):
        psnr_frames(pred[None], gt[None], np.ones((2, *gt.shape[:2]), bool))


def test_ssim_config_rejects_nonsense():
    with pytest.raises(ContactFlowError):
        SSIMConfig(sigma=0)


def test_batched_frames_at_the_protocol_size_equal_scikit_image_to_1e6():
    # 832x480, the paper's evaluation size: the torch path (strips of rows, batched frames)
    pred, gt = _pair((480, 832, 3), smooth=True, seed=7, noise=20)
    pred2, gt2 = _pair((480, 832, 3), seed=8)
    P, G = np.stack([pred, pred2]), np.stack([gt, gt2])
    np.testing.assert_allclose(ssim_frames(P, G), [_skimage_ssim(pred, gt), _skimage_ssim(pred2, gt2)],
                               rtol=0, atol=1e-6)
    np.testing.assert_allclose(psnr_frames(P, G), [peak_signal_noise_ratio(gt, pred, data_range=255),
                                                   peak_signal_noise_ratio(gt2, pred2, data_range=255)],
                               rtol=0, atol=1e-6)


def test_ssim_map_is_scikit_images_full_map_including_the_reflected_border():
    pred, gt = _pair((30, 41, 3), smooth=True, seed=9)
    _, full = structural_similarity(gt, pred, channel_axis=-1, data_range=255, gaussian_weights=True, sigma=1.5,
                                    use_sample_covariance=False, full=True)
    from contactflow.metrics.masked import ssim_map

    np.testing.assert_allclose(ssim_map(pred, gt), full, rtol=0, atol=1e-9)


def test_float_frames_need_an_explicit_data_range():
    pred, gt = _pair(seed=10)
    pf, gf = pred / 255.0, gt / 255.0
    with pytest.raises(ContactFlowError, match="data_range"):
        psnr(pf, gf)
    with pytest.raises(ContactFlowError, match="data_range"):
        ssim(pf, gf)
    assert psnr(pf, gf, data_range=1.0) == pytest.approx(psnr(pred, gt), abs=1e-9)
    assert ssim(pf, gf, config=SSIMConfig(data_range=1.0)) == pytest.approx(
        structural_similarity(gf, pf, channel_axis=-1, data_range=1.0, gaussian_weights=True, sigma=1.5,
                              use_sample_covariance=False), abs=1e-6)


def test_nan_under_the_agent_does_not_poison_the_score_but_nan_in_the_valid_region_is_an_error():
    pred, gt = _pair(seed=11, smooth=True)
    agent = np.zeros(gt.shape[:2], bool)
    agent[8:20, 10:30] = True
    valid = ~agent
    pf, gf = pred.astype(np.float64), gt.astype(np.float64)
    poisoned = pf.copy()
    poisoned[agent] = np.nan
    assert psnr(poisoned, gf, valid, data_range=255.0) == pytest.approx(psnr(pred, gt, valid), abs=1e-9)
    cfg = SSIMConfig(data_range=255.0)
    assert ssim(poisoned, gf, valid, cfg) == pytest.approx(ssim(pred, gt, valid), abs=1e-12)
    poisoned[0, 0, 0] = np.nan  # a valid pixel
    with pytest.raises(ContactFlowError, match="NaN"):
        psnr(poisoned, gf, valid, data_range=255.0)


@pytest.mark.gpu
@pytest.mark.skipif(not __import__("torch").cuda.is_available(), reason="needs a CUDA device")
def test_cuda_values_equal_the_cpu_values():
    pred, gt = _pair((3, 64, 80, 3), seed=12)
    valid = np.ones(gt.shape[:3], bool)
    valid[:, 10:30, 20:50] = False
    np.testing.assert_allclose(ssim_frames(pred, gt, valid, device="cuda"), ssim_frames(pred, gt, valid), atol=1e-12)
    np.testing.assert_allclose(psnr_frames(pred, gt, valid, device="cuda"), psnr_frames(pred, gt, valid), atol=1e-12)


# --- backends: OpenCV (the CPU default) and torch (CUDA's code) against scikit-image ---------------

BACKENDS = ["opencv", "torch", pytest.param("numba", marks=pytest.mark.skipif(
    __import__("importlib").util.find_spec("numba") is None, reason="numba not installed"))]


def _blob_mask(shape, seed):
    """An irregular (H, W) valid mask: a few random discs of agent removed, plus a ragged edge."""
    rng = np.random.default_rng(seed)
    H, W = shape
    yy, xx = np.mgrid[:H, :W]
    agent = np.zeros(shape, bool)
    for _ in range(3):
        cy, cx, rad = rng.integers(0, H), rng.integers(0, W), rng.integers(3, max(4, min(H, W) // 3))
        agent |= (yy - cy) ** 2 + (xx - cx) ** 2 <= rad**2
    agent[:, : rng.integers(0, 4)] = True
    return ~agent


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape,smooth,seed", [((33, 47, 3), True, 20), ((11, 12, 3), False, 21),
                                               ((61, 35, 3), False, 22), ((12, 11, 3), True, 23)])
def test_each_backend_equals_scikit_image_on_odd_sizes(backend, shape, smooth, seed):
    pred, gt = _pair(shape, smooth=smooth, seed=seed)
    assert ssim_frames(pred[None], gt[None], backend=backend)[0] == pytest.approx(_skimage_ssim(pred, gt), abs=1e-12)
    assert psnr_frames(pred[None], gt[None], backend=backend)[0] == pytest.approx(
        peak_signal_noise_ratio(gt, pred, data_range=255), abs=1e-12)
    _, full = structural_similarity(gt, pred, channel_axis=-1, data_range=255, gaussian_weights=True, sigma=1.5,
                                    use_sample_covariance=False, full=True)
    np.testing.assert_allclose(ssim_map(pred, gt, backend=backend), full, rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape,seed", [((41, 57, 3), 30), ((29, 64, 3), 31), ((50, 33, 3), 32)])
def test_masked_ssim_of_each_backend_is_scikit_images_map_over_the_eroded_mask(backend, shape, seed):
    # independent reference: scikit-image's full map, averaged over scipy's erosion of the mask
    pred, gt = _pair(shape, seed=seed, smooth=seed % 2 == 0)
    valid = _blob_mask(shape[:2], seed)
    region = eroded_valid(valid, 5)
    assert region.any() and not region.all()
    _, full = structural_similarity(gt, pred, channel_axis=-1, data_range=255, gaussian_weights=True, sigma=1.5,
                                    use_sample_covariance=False, full=True)
    got = ssim_frames(pred[None], gt[None], valid[None], backend=backend)[0]
    assert got == pytest.approx(full[region].mean(), abs=1e-12)
    mse = np.mean((pred[valid].astype(float) - gt[valid].astype(float)) ** 2)
    assert psnr_frames(pred[None], gt[None], valid[None], backend=backend)[0] == pytest.approx(
        10 * np.log10(255.0**2 / mse), abs=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_nan_under_the_agent_never_reaches_either_backend(backend):
    pred, gt = _pair((37, 45, 3), seed=33, smooth=True)
    valid = _blob_mask(pred.shape[:2], 33)
    poisoned = pred.astype(np.float64)
    poisoned[~valid] = np.nan
    poisoned_gt = gt.astype(np.float64)
    poisoned_gt[~valid] = np.inf
    cfg = SSIMConfig(data_range=255.0)
    clean = ssim_frames(pred[None], gt[None], valid[None], backend=backend)[0]
    assert ssim_frames(poisoned[None], poisoned_gt[None], valid[None], cfg, backend=backend)[0] == pytest.approx(
        clean, abs=1e-12)
    assert psnr_frames(poisoned[None], gt[None].astype(float), valid[None], 255.0, backend=backend)[0] == (
        pytest.approx(psnr_frames(pred[None], gt[None], valid[None], backend=backend)[0], abs=1e-9))


def test_backends_and_threads_agree_on_a_clip():
    rng = np.random.default_rng(34)
    gt = rng.integers(0, 256, (5, 40, 52, 3), dtype=np.uint8)
    pred = np.clip(gt.astype(int) + rng.integers(-30, 31, gt.shape), 0, 255).astype(np.uint8)
    valid = np.stack([_blob_mask(gt.shape[1:3], s) for s in range(5)])
    one = ssim_frames(pred, gt, valid, backend="opencv", threads=1)
    np.testing.assert_array_equal(ssim_frames(pred, gt, valid, backend="opencv", threads=3), one)  # same per-frame code
    np.testing.assert_allclose(ssim_frames(pred, gt, valid, backend="torch"), one, rtol=0, atol=1e-13)
    if __import__("importlib").util.find_spec("numba") is not None:
        fused = ssim_frames(pred, gt, valid, backend="numba", threads=1)
        np.testing.assert_allclose(fused, one, rtol=0, atol=1e-13)
        np.testing.assert_array_equal(ssim_frames(pred, gt, valid, backend="numba", threads=2), fused)
    np.testing.assert_allclose(psnr_frames(pred, gt, valid, backend="torch"), psnr_frames(pred, gt, valid),
                               rtol=0, atol=1e-12)
    # a non-contiguous view (channels reversed) is scored like its copy
    for backend in ["opencv"] + (["numba"] if __import__("importlib").util.find_spec("numba") else []):
        flipped = ssim_frames(pred[..., ::-1], gt[..., ::-1], valid, backend=backend)
        np.testing.assert_array_equal(flipped, ssim_frames(pred[..., ::-1].copy(), gt[..., ::-1].copy(), valid,
                                                           backend=backend))


def test_backend_and_threads_are_checked():
    pred, gt = _pair()
    with pytest.raises(ContactFlowError, match="backend"):
        ssim_frames(pred[None], gt[None], backend="scipy")
    with pytest.raises(ContactFlowError, match="backend"):
        psnr_frames(pred[None], gt[None], backend="cuda")
    with pytest.raises(ContactFlowError, match="threads"):
        ssim_frames(pred[None], gt[None], threads=0)


@pytest.mark.parametrize("shape", [(4, 6, 3), (1, 9, 3), (2, 2, 3), (13, 3, 3)])
def test_ssim_maps_of_frames_smaller_than_the_window_agree_between_backends(shape):
    # the reflected border repeats its reflection when the frame is smaller than the window
    pred, gt = _pair(shape, seed=35)
    np.testing.assert_allclose(ssim_map(pred, gt, backend="opencv"), ssim_map(pred, gt, backend="torch"),
                               rtol=0, atol=1e-12)
