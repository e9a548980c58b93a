import numpy as np
import pytest
import torch
from torch import nn

from contactflow.core.errors import ContactFlowError, FileFormatError, MissingWeightsError
from contactflow.metrics.dreamsim import RandomEmbedder, dreamsim_frames, load_dreamsim
from contactflow.metrics.features import RandomImageEncoder, RandomVideoEncoder
from contactflow.metrics.fid import fid, load_inception
from contactflow.metrics.fvd import I3D_KWARGS, clip_windows, fvd, load_i3d
from contactflow.metrics.lpips import LPIPS, TapTrunk, lpips_frames
from contactflow.metrics.masked import EmptyValidRegionError


def tiny_lpips(seed=0) -> LPIPS:
    torch.manual_seed(seed)
    trunk = TapTrunk([("conv", 3, 4, 3, 1, 1), ("relu",), ("pool", 2, 2), ("conv", 4, 6, 3, 1, 1), ("relu",)], (2, 5))
    net = LPIPS(trunk, (4, 6))
    with torch.no_grad():
        net.heads.lin0.model[1].weight.uniform_(0, 1)
        net.heads.lin1.model[1].weight.uniform_(0, 1)
    return net


def clips(n=3, T=4, H=32, W=40, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, T, H, W, 3), dtype=np.uint8)


def test_lpips_is_zero_for_identical_and_positive_for_different_frames():
    net = tiny_lpips()
    gt = clips(1)[0]
    assert np.allclose(lpips_frames(gt, gt, None, net), 0.0)
    other = clips(1, seed=1)[0]
    assert np.all(lpips_frames(other, gt, None, net) > 0)


def test_lpips_map_matches_the_official_formula_on_one_layer():
    # one stage, identity trunk: LPIPS = sum_c w_c (x0n - x1n)^2 with unit-normalized channels
    class Identity(nn.Module):
        def forward(self, x):
            return [x]

    net = LPIPS(Identity(), (3,))
    with torch.no_grad():
        net.heads.lin0.model[1].weight.copy_(torch.tensor([0.2, 0.3, 0.5]).view(1, 3, 1, 1))
    x0, x1 = torch.rand(1, 3, 5, 6) * 2 - 1, torch.rand(1, 3, 5, 6) * 2 - 1
    s0 = (x0 - net.shift) / net.scale
    s1 = (x1 - net.shift) / net.scale
    n0 = s0 / (s0.norm(dim=1, keepdim=True) + 1e-10)
    n1 = s1 / (s1.norm(dim=1, keepdim=True) + 1e-10)
    expected = ((n0 - n1) ** 2 * torch.tensor([0.2, 0.3, 0.5]).view(1, 3, 1, 1)).sum(1, keepdim=True)
    torch.testing.assert_close(net(x0, x1), expected)


def test_lpips_ignores_errors_under_the_agent_mask():
    net = tiny_lpips()
    gt = clips(1, T=2)[0]
    agent = np.zeros(gt.shape[:3], bool)
    agent[:, 8:20, 10:30] = True
    pred = gt.copy()
    pred[agent] = 0
    np.testing.assert_allclose(lpips_frames(pred, gt, ~agent, net), 0.0, atol=1e-7)
    assert np.all(lpips_frames(pred, gt, None, net) > 0)
    with pytest.raises(EmptyValidRegionError):
        lpips_frames(pred, gt, np.zeros_like(agent), net)


def test_real_size_alexnet_lpips_loads_torchvision_and_lpips_state_dicts(tmp_path):
    ref = LPIPS.random("alex", seed=3)
    trunk_state = {f"features.{k.split('features.', 1)[1]}": v for k, v in ref.trunk.state_dict().items()}
    trunk_state["classifier.1.weight"] = torch.zeros(2, 2)  # torchvision files also hold the classifier
    torch.save(trunk_state, tmp_path / "alexnet.pth")
    heads = ref.heads.state_dict()
    assert sorted(heads) == [f"lin{i}.model.1.weight" for i in range(5)]  # lpips v0.1 key names
    torch.save(heads, tmp_path / "alex.pth")
    loaded = LPIPS.from_files("alex", tmp_path / "alexnet.pth", tmp_path / "alex.pth")
    x0, x1 = torch.rand(2, 3, 64, 64) * 2 - 1, torch.rand(2, 3, 64, 64) * 2 - 1
    torch.testing.assert_close(loaded(x0, x1), ref(x0, x1))
    assert loaded(x0, x1).shape == (2, 1, 64, 64)
    torch.save({"features.0.weight": torch.zeros(1)}, tmp_path / "bad.pth")
    with pytest.raises(FileFormatError, match="bad.pth"):
        LPIPS.from_files("alex", tmp_path / "bad.pth", tmp_path / "alex.pth")


def test_lpips_from_pretrained_without_weights_names_the_expected_path(tmp_path):
    with pytest.raises(MissingWeightsError) as err:
        LPIPS.from_pretrained("alex", root=tmp_path)
    assert str(tmp_path) in str(err.value) and "download.pytorch.org" in str(err.value)


def test_dreamsim_is_zero_when_only_the_agent_region_differs():
    emb = RandomEmbedder()
    gt = clips(1, T=3)[0]
    agent = np.zeros(gt.shape[:3], bool)
    agent[:, 4:16, 4:20] = True
    pred = gt.copy()
    pred[agent] = 255
    np.testing.assert_allclose(dreamsim_frames(pred, gt, ~agent, emb), 0.0, atol=1e-6)
    full = dreamsim_frames(pred, gt, None, emb)
    assert full.shape == (3,) and np.all(full > 0) and np.all(full <= 2)


def test_dreamsim_passes_224px_unit_range_images_to_the_embedder():
    seen = {}

    def spy(x):
        seen["shape"], seen["lo"], seen["hi"] = tuple(x.shape), float(x.min()), float(x.max())
        return x.mean(dim=(2, 3))

    gt = clips(1, T=2)[0]
    dreamsim_frames(gt, gt, None, spy)
    assert seen["shape"] == (2, 3, 224, 224) and 0.0 <= seen["lo"] and seen["hi"] <= 1.0


def test_dreamsim_adapter_without_checkpoint_folder_raises_missing_weights(tmp_path):
    with pytest.raises(MissingWeightsError, match="dreamsim"):
        load_dreamsim(root=tmp_path)


def test_fid_and_fvd_are_zero_for_identical_sets_and_report_n():
    gt = clips(4, T=16)
    enc = RandomImageEncoder(dim=8)
    score = fid(list(gt), list(gt), enc)
    assert score.value < 1e-6 and score.frechet.n_a == 64 and score.items == "frames" and score.clip_length == 16
    v = fvd(list(gt), list(gt), RandomVideoEncoder(dim=8))
    assert v.value < 1e-6 and v.frechet.n_a == 4 and v.clip_length == 16 and v.metric == "fvd16"


def test_fid_and_fvd_grow_when_predictions_differ():
    gt, pred = clips(4, T=16), clips(4, T=16, seed=9) // 4
    assert fid(list(pred), list(gt), RandomImageEncoder(dim=8)).value > 0.01
    assert fvd(list(pred), list(gt), RandomVideoEncoder(dim=8)).value > 0.01


def test_fvd_feeds_raw_uint8_16_frame_clips_channels_first():
    seen = []

    def spy(x):
        seen.append((x.dtype, tuple(x.shape)))
        return x.float().mean(dim=(2, 3, 4))

    gt = clips(3, T=20, H=24, W=28)
    fvd(list(gt), list(gt), spy)
    assert all(dtype == torch.uint8 and shape[1:] == (3, 16, 24, 28) for dtype, shape in seen)
    seen.clear()
    r = fvd(list(gt), list(gt), spy, num_frames=None)
    assert r.metric == "fvd_all" and r.clip_length == 20 and seen[0][1][2] == 20
    assert I3D_KWARGS == {"rescale": True, "resize": True, "return_features": True}


def test_fvd_windows_and_short_clips():
    clip = clips(1, T=40)[0]
    assert len(clip_windows(clip, 16, "first")) == 1
    assert [w.shape[0] for w in clip_windows(clip, 16, "tile")] == [16, 16]
    with pytest.raises(ContactFlowError, match="short_clip"):
        fvd([clip[:10]], [clip[:10]], RandomVideoEncoder(), names=["short_clip"])
    with pytest.raises(ContactFlowError, match="one common length"):
        fvd([clip, clip[:20]], [clip, clip[:20]], RandomVideoEncoder(), num_frames=None)


def test_fid_and_fvd_loaders_raise_missing_weights_with_path_and_source(tmp_path):
    with pytest.raises(MissingWeightsError, match="inception-2015-12-05.pt"):
        load_inception(root=tmp_path)
    with pytest.raises(MissingWeightsError, match="i3d_torchscript.pt"):
        load_i3d(root=tmp_path)


def test_torchscript_detector_is_called_with_the_protocol_kwargs(tmp_path):
    class Detector(nn.Module):
        def forward(self, x: torch.Tensor, rescale: bool = False, resize: bool = False,
                    return_features: bool = False) -> torch.Tensor:
            assert rescale and resize and return_features
            return x.float().mean(dim=(2, 3, 4)) / 255.0

    torch.jit.script(Detector()).save(str(tmp_path / "i3d_torchscript.pt"))
    det = load_i3d(root=tmp_path)
    out = det(torch.zeros(2, 3, 4, 8, 8, dtype=torch.uint8))
    assert out.shape == (2, 3)
    (tmp_path / "inception-2015-12-05.pt").write_bytes(b"not torchscript")
    with pytest.raises(FileFormatError, match="TorchScript"):
        load_inception(root=tmp_path)


def test_lpips_values_do_not_depend_on_the_batch_size():
    net = tiny_lpips(3)
    pred, gt = clips(n=2, T=5, seed=4)
    valid = np.ones(gt.shape[:3], bool)
    valid[:, 4:12, 6:20] = False
    one = lpips_frames(pred, gt, valid, net, batch_size=1)
    all_ = lpips_frames(pred, gt, valid, net, batch_size=5)
    np.testing.assert_allclose(all_, one, rtol=1e-5, atol=1e-7)


def test_fid_reports_the_clip_lengths_it_was_given():
    enc = RandomImageEncoder(dim=4)
    same = fid([np.zeros((6, 16, 16, 3), np.uint8)] * 2, [np.zeros((6, 16, 16, 3), np.uint8)] * 2, enc)
    assert same.clip_length == 6
    rng = np.random.default_rng(0)
    mixed = fid([rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8) for n in (4, 9)],
                [rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8) for n in (4, 9)], enc)
    assert mixed.clip_length == "4-9" and "4-9 frames each" in mixed.describe()
