import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from contactflow.cli.main import main
from contactflow.core.errors import ContactFlowError, FileFormatError, ValidationError
from contactflow.metrics import weights as W
from contactflow.metrics.dreamsim import RandomEmbedder
from contactflow.metrics.evaluate import EvalConfig, Extractors, evaluate_clips, load_clip_dirs
from contactflow.metrics.features import RandomImageEncoder, RandomVideoEncoder
from contactflow.metrics.lpips import LPIPS, TapTrunk
from contactflow.report.media import write_mp4


def _tiny_lpips():
    torch.manual_seed(0)
    return LPIPS(TapTrunk([("conv", 3, 4, 3, 1, 1), ("relu",)], (2,)), (4,))


def _data(n=2, T=16, H=32, W=48, seed=0):
    rng = np.random.default_rng(seed)
    gt = {f"clip{i}": rng.integers(0, 256, (T, H, W, 3), dtype=np.uint8) for i in range(n)}
    pred = {k: np.clip(v.astype(int) + rng.integers(-20, 21, v.shape), 0, 255).astype(np.uint8) for k, v in gt.items()}
    masks = {k: np.zeros((T, H, W), bool) for k in gt}
    for m in masks.values():
        m[:, 8:20, 10:30] = True
    return pred, gt, masks


def test_evaluate_clips_computes_every_metric_with_injected_networks():
    pred, gt, masks = _data()
    ex = Extractors(lpips=_tiny_lpips(), dreamsim=RandomEmbedder(), fid=RandomImageEncoder(dim=8),
                    fvd=RandomVideoEncoder(dim=8))
    r = evaluate_clips(pred, gt, masks, ["psnr", "ssim", "lpips", "dreamsim", "fid", "fvd"], ex)
    assert set(r.mean) == {"psnr", "ssim", "lpips", "dreamsim", "fid", "fvd16", "fvd_all"}
    assert r.masked and [c.name for c in r.clips] == ["clip0", "clip1"]
    assert len(r.clips[0].per_frame["psnr"]) == 16
    assert r.mean["psnr"] == pytest.approx(np.mean([c.mean["psnr"] for c in r.clips]))
    assert r.distribution["fvd16"].frechet.n_a == 2 and r.distribution["fid"].frechet.n_a == 32
    assert r.distribution["fvd_all"].clip_length == 16
    text = r.table_text()
    assert "FVD16" in text and "N = 2 pred / 2 gt clips" in text and "16 frames each" in text
    json.dumps(r.to_dict(), allow_nan=False)


def test_masks_change_only_the_masked_metrics():
    pred, gt, masks = _data(n=1)
    name = "clip0"
    pred[name] = gt[name].copy()
    pred[name][masks[name]] = 0  # wrong only under the agent
    r = evaluate_clips(pred, gt, masks, ["psnr", "ssim", "lpips"], Extractors(lpips=_tiny_lpips()))
    assert r.mean["psnr"] == 100.0 and r.mean["ssim"] == pytest.approx(1.0)
    assert r.mean["lpips"] == pytest.approx(0, abs=1e-7)
    r_full = evaluate_clips(pred, gt, None, ["psnr"])
    assert r_full.mean["psnr"] < 20 and not r_full.masked


def test_network_metric_without_extractor_is_an_error_not_a_silent_skip():
    pred, gt, _ = _data(n=1)
    with pytest.raises(ContactFlowError, match="lpips"):
        evaluate_clips(pred, gt, None, ["psnr", "lpips"])


@pytest.mark.parametrize("mutate,match", [
    (lambda p, g, m: p.pop("clip1"), "unpaired"),
    (lambda p, g, m: p.__setitem__("clip0", p["clip0"][:-1]), "frame count"),
    (lambda p, g, m: p.__setitem__("clip0", p["clip0"][:, :-2]), "frame size"),
    (lambda p, g, m: m.__setitem__("clip0", m["clip0"][:, :-1]), "mask"),
    (lambda p, g, m: m.pop("clip0"), "no mask"),
])
def test_bad_in_memory_input_names_the_clip(mutate, match):
    pred, gt, masks = _data()
    mutate(pred, gt, masks)
    with pytest.raises(ValidationError, match=match):
        evaluate_clips(pred, gt, masks, ["psnr"])


def _write_dirs(root: Path, n=2, T=6, H=32, W=48):
    rng = np.random.default_rng(1)
    for i in range(n):
        name = f"ep{i}"
        yy, xx = np.mgrid[:H, :W]
        base = (np.sin(xx / 5 + i)[..., None] * 80 + 128 + np.arange(3) * 20).astype(np.uint8)
        gt = np.stack([np.roll(base, t, axis=1) for t in range(T)])
        pred = np.clip(gt.astype(int) + rng.integers(-10, 11, gt.shape), 0, 255).astype(np.uint8)
        write_mp4(root / "gt" / f"{name}.mp4", gt)
        (root / "pred" / name).mkdir(parents=True, exist_ok=True)
        (root / "masks" / name).mkdir(parents=True, exist_ok=True)
        for t in range(T):
            Image.fromarray(pred[t]).save(root / "pred" / name / f"frame_{t}.png")
            mask = np.zeros((H, W), np.uint8)
            mask[4:12, 6:20] = 255
            Image.fromarray(mask).save(root / "masks" / name / f"{t:04d}.png")


def test_load_clip_dirs_pairs_mp4_and_png_folders(tmp_path):
    _write_dirs(tmp_path)
    pred, gt, masks, paths = load_clip_dirs(tmp_path / "pred", tmp_path / "gt", tmp_path / "masks")
    assert sorted(pred) == ["ep0", "ep1"] and pred["ep0"].shape == gt["ep0"].shape == (6, 32, 48, 3)
    assert masks["ep0"].dtype == bool and masks["ep0"][0, 5, 7] and not masks["ep0"][0, 20, 30]
    assert paths["ep1"]["gt"].suffix == ".mp4"


def test_load_clip_dirs_errors_name_the_offending_file(tmp_path):
    _write_dirs(tmp_path)
    (tmp_path / "pred" / "ep0" / "frame_5.png").unlink()
    with pytest.raises(FileFormatError, match=r"ep0.*5 frames.*6"):
        load_clip_dirs(tmp_path / "pred", tmp_path / "gt")
    write_mp4(tmp_path / "gt" / "extra.mp4", np.zeros((6, 32, 48, 3), np.uint8))
    with pytest.raises(FileFormatError, match="extra"):
        load_clip_dirs(tmp_path / "pred", tmp_path / "gt")


def test_mask_of_the_wrong_size_is_an_error_naming_the_mask(tmp_path):
    _write_dirs(tmp_path, n=1)
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(tmp_path / "masks" / "ep0" / "0000.png")
    with pytest.raises(FileFormatError, match="masks/ep0"):
        load_clip_dirs(tmp_path / "pred", tmp_path / "gt", tmp_path / "masks")


def test_cli_end_to_end_writes_json_csv_html(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(W.ENV_VAR, str(tmp_path / "no_weights"))
    _write_dirs(tmp_path)
    rc = main(["evaluate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--masks",
               str(tmp_path / "masks"), "--out", str(tmp_path / "r.json"), "--csv", str(tmp_path / "r.csv"),
               "--html", str(tmp_path / "html")])
    out = capsys.readouterr().out
    assert rc == 0 and "PSNR" in out and "skipped lpips" in out and "skipped fvd" in out
    report = json.loads((tmp_path / "r.json").read_text())
    assert set(report["mean"]) == {"psnr", "ssim"} and report["masked"]
    assert len(report["clips"]["ep0"]["per_frame"]["ssim"]) == 6
    assert set(report["skipped"]) == {"lpips", "dreamsim", "fid", "fvd"}
    rows = list(csv.reader(open(tmp_path / "r.csv")))
    assert rows[0] == ["clip", "frame", "psnr", "ssim"] and rows[-1][0] == "ALL"
    html = (tmp_path / "html" / "index.html").read_text()
    assert html.count("<video") == 4 and 'src="assets/' in html and "<svg" in html
    assert not re.search(r'(src|href)="(https?:)?//', html)
    assert all((tmp_path / "html" / "assets" / f"ep{i}__prediction.mp4").is_file() for i in range(2))


def test_cli_json_mode_and_explicit_metric_with_missing_weights(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv(W.ENV_VAR, str(tmp_path / "w"))
    _write_dirs(tmp_path, n=1)
    args = ["evaluate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"),
            "--out", str(tmp_path / "r.json")]
    assert main(args + ["--metrics", "psnr", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["metrics"] == ["psnr"] and "psnr" in summary["mean"]
    assert main(args + ["--metrics", "psnr,fvd"]) == 2
    err = capsys.readouterr().err
    assert "i3d_torchscript.pt" in err and str(tmp_path / "w") in err
    assert main(args + ["--metrics", "psnr,bogus"]) == 2


def test_cli_runs_lpips_when_registry_weights_are_present(tmp_path, capsys, monkeypatch):
    # real-layout random AlexNet + heads placed where the registry looks; checksums disabled for them
    monkeypatch.setitem(W.REGISTRY, "torchvision_alexnet", W.WeightSpec(
        "torchvision_alexnet", "tv/alexnet.pth", None, "https://example.invalid", "test"))
    ref = LPIPS.random("alex")
    (tmp_path / "w" / "tv").mkdir(parents=True)
    (tmp_path / "w" / "lpips" / "v0.1").mkdir(parents=True)
    torch.save({f"features.{k[len('features.'):]}": v for k, v in ref.trunk.state_dict().items()},
               tmp_path / "w" / "tv" / "alexnet.pth")
    torch.save(ref.heads.state_dict(), tmp_path / "w" / "lpips" / "v0.1" / "alex.pth")
    _write_dirs(tmp_path, n=1, H=64, W=64)
    rc = main(["evaluate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--weights",
               str(tmp_path / "w"), "--metrics", "psnr,lpips", "--out", str(tmp_path / "r.json")])
    assert rc == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "r.json").read_text())["mean"]["lpips"] > 0


def test_eval_config_fvd_tile_windows_increase_n():
    pred, gt, _ = _data(n=2, T=32)
    r = evaluate_clips(pred, gt, None, ["fvd"], Extractors(fvd=RandomVideoEncoder(dim=4)),
                       EvalConfig(fvd_windows="tile", fvd_all_frames=False))
    assert r.distribution["fvd16"].frechet.n_a == 4 and "fvd_all" not in r.distribution


def test_cli_html_report_overlays_contact_flow_when_given(tmp_path, monkeypatch):
    from contactflow.core.camera import Camera
    from contactflow.core.flow import ContactFlow
    from contactflow.core.io import save_flow

    monkeypatch.setenv(W.ENV_VAR, str(tmp_path / "w"))
    _write_dirs(tmp_path, n=1)
    cam = Camera.from_fov(48, 32, 60.0)
    points = [np.array([[0.0, 0.0, 1.0, 0.01, 0.0, 0.0, 1.0]], np.float32) for _ in range(6)]
    (tmp_path / "flows").mkdir()
    save_flow(tmp_path / "flows" / "ep0.cflow.safetensors", ContactFlow.from_frames(points, 8.0, cam))
    rc = main(["evaluate", "--pred", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"), "--metrics", "psnr",
               "--out", str(tmp_path / "r.json"), "--html", str(tmp_path / "html"), "--flows", str(tmp_path / "flows")])
    assert rc == 0
    html = (tmp_path / "html" / "index.html").read_text()
    assert html.count("<video") == 3 and "contact flow (on prediction)" in html


def test_mask_videos_are_read_with_a_threshold_and_recorded_settings(tmp_path):
    _write_dirs(tmp_path, n=1)
    agent = np.zeros((6, 32, 48, 3), np.uint8)
    agent[:, 4:12, 6:20] = 255
    (tmp_path / "vmasks").mkdir()
    write_mp4(tmp_path / "vmasks" / "ep0.mp4", agent)
    pred, gt, masks, paths = load_clip_dirs(tmp_path / "pred", tmp_path / "gt", tmp_path / "vmasks")
    m = masks["ep0"]
    assert m.shape == (6, 32, 48) and paths["ep0"]["mask"].suffix == ".mp4"
    assert m[:, 6:10, 8:18].all() and not m[:, 20:, 30:].any()  # lossy edges aside, the box survives
    r = evaluate_clips(pred, gt, masks, ["psnr"])
    assert r.to_dict()["config"]["ssim"]["sigma"] == 1.5 and r.to_dict()["config"]["fvd_frames"] == 16


def test_rgba_mask_pngs_ignore_alpha(tmp_path):
    from PIL import Image

    from contactflow.metrics.evaluate import read_mask

    rgba = np.zeros((12, 16, 4), np.uint8)
    rgba[..., 3] = 255  # opaque everywhere: alpha alone must not mark the frame as agent
    rgba[2:5, 3:9, 0] = 255  # the agent, drawn in red
    (tmp_path / "m").mkdir()
    Image.fromarray(rgba, "RGBA").save(tmp_path / "m" / "0000.png")
    la = np.zeros((12, 16, 2), np.uint8)
    la[..., 1] = 255
    la[6:8, :, 0] = 200
    Image.fromarray(la, "LA").save(tmp_path / "m" / "0001.png")
    mask = read_mask(tmp_path / "m")
    expected0 = np.zeros((12, 16), bool)
    expected0[2:5, 3:9] = True
    expected1 = np.zeros((12, 16), bool)
    expected1[6:8] = True
    np.testing.assert_array_equal(mask, [expected0, expected1])
