"""End to end on the fixture formats tests/cli/test_e2e_fixtures.py leaves out: the RLDS releases and the
DROID LeRobot port (the human sources: tests/human/test_human_e2e.py, which needs the tiny MANO fixtures).

RLDS holds no depth, so extraction stops at ``missing_depth`` (tests/cli/test_e2e_fixtures.py checks the
other formats' stops). The RLDS fixtures were written by tensorflow-datasets from the robosuite recordings
(tests/fixtures/upstream/rlds/fixture_truth.json names the source frames of each episode): the flows the
tests train and imagine with are extracted from those recordings (LIBERO hdf5, DROID raw with SGBM
depth) and cut to the RLDS episodes' frames, a cross-format check: the clips the RLDS readers give
must show the frames the flows were extracted from, through the same camera.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from contactflow.cli.main import main
from contactflow.core.agent_masks import encode_agent_masks, load_agent_masks
from contactflow.core.atomic import atomic_write_bytes
from contactflow.core.io import load_flow, save_flow
from contactflow.core.resize import ResizePlan
from contactflow.core.video import read_video
from contactflow.data.readers.registry import dataset_options, open_dataset
from tests_paths import UPSTREAM

RLDS = UPSTREAM / "rlds"
TRUTH = json.loads((RLDS / "fixture_truth.json").read_text())
LIBERO = UPSTREAM / "robosuite" / "libero"
DROID = UPSTREAM / "robosuite" / "droid"


def _records(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines() if line.strip()]


def _cut_to_episodes(rec: dict, source_frames: list[list[int]], out: Path) -> list[Path]:
    """The extracted flow and agent masks of one source episode, cut to each RLDS episode's frames and
    written as ``out/flows/train_<i>`` / ``out/masks/train_<i>`` (the RLDS episode ids)."""
    flow, masks = load_flow(rec["outputs"]["flow"]), load_agent_masks(rec["outputs"]["agent_masks"])
    paths = []
    for i, frames in enumerate(source_frames):
        assert frames == list(range(frames[0], frames[-1] + 1)), frames  # a contiguous run of source frames
        paths.append(save_flow(out / "flows" / f"train_{i:06d}.cflow.safetensors", flow.crop(frames[0], len(frames))))
        atomic_write_bytes(out / "masks" / f"train_{i:06d}.agentmask.npz",
                           encode_agent_masks(masks[frames[0]:frames[-1] + 1]))
    return paths


def _clip_error(gt_clip: Path, rgb, first: int, size: tuple[int, int]) -> tuple[float, float, float]:
    """Mean absolute difference (gray levels) of the imagined clip's ground truth (frames 1..T-1 of the
    window) to the source recording's frames ``first + 1 ..``, resized as the processor does, to the
    same frames one step later (a clip off by one frame) and to them mirrored left-right."""
    gt = read_video(gt_clip).astype(np.float64)
    plan = ResizePlan.cover(size[0], size[1], gt.shape[2], gt.shape[1])
    src = np.stack([plan.rgb(np.asarray(rgb[t])) for t in range(first + 1, first + len(gt) + 2)]).astype(np.float64)
    return (float(np.abs(gt - src[:-1]).mean()), float(np.abs(gt - src[1:]).mean()),
            float(np.abs(gt - src[:-1, :, ::-1]).mean()))


def _scores(path: Path) -> dict:
    scores = json.loads(path.read_text())
    assert set(scores["mean"]) == {"psnr", "ssim"}, scores["mean"]
    assert all(np.isfinite(v) for v in scores["mean"].values()), scores["mean"]
    return scores


@pytest.mark.slow  # ~90 s under load: LIBERO extraction of 48 frames, 2 training steps, 2 sampling steps
def test_libero_rlds_with_flows_extracted_from_its_hdf5_to_an_imagined_scored_clip(tmp_path, capsys):
    truth = TRUTH["libero_spatial_no_noops"]
    assert truth["source"] == "robosuite/libero/lift_demo.hdf5" and truth["demo"] == "demo_0"
    cal, data = str(LIBERO / "calibration.json"), str(RLDS / "libero_spatial_no_noops")
    ext, flows, run, im = tmp_path / "extract", tmp_path / "flows", tmp_path / "run", tmp_path / "imagine"
    opts = ["--image-transform", "hflip", "--calibration", cal]  # undo OpenVLA's 180-degree rotation
    # the RLDS release itself: no depth
    assert main(["extract", "--dataset", data, *opts, "--camera", "agentview", "--out", str(tmp_path / "x"),
                 "--no-progress"]) == 3  # every episode skipped
    assert {r["reason"] for r in _records(tmp_path / "x")} == {"missing_depth"}
    # the recording it was made from: calibration depth planes
    assert main(["extract", "--dataset", str(LIBERO / "lift_demo.hdf5"), "--calibration", cal, "--out", str(ext),
                 "--backends", "geometric", "--camera", "agentview", "--no-progress"]) == 0
    rec = _records(ext)[0]
    assert rec["status"] == "done" and rec["id"] == truth["demo"], rec
    paths = _cut_to_episodes(rec, truth["source_frames"], flows)
    assert int((load_flow(paths[1]).counts > 0).sum()) >= 3  # RLDS episode 1 (frames 20..31) holds the grasp
    assert main(["train", "tiny", "--data", data, *opts, "--flow-dir", str(flows), "--max-steps", "2",
                 "--batch-size", "1", "--output", str(run), "--set", "data.camera=agentview",
                 "--set", "data.num_frames=9", "--set", "data.frame_stride=1", "--set", "data.window_stride=2",
                 "--json"]) == 0
    out = capsys.readouterr().out
    assert "clips 9x64x64, frame stride 1 (20 fps -> 20 fps), 3 windows from 2 episodes" in out
    assert "extraction masks (3 windows)" in out
    assert json.loads(out.strip().splitlines()[-1])["steps"] == 2
    assert main(["imagine", "--model", str(run / "final"), "--first-frame", data, *opts, "--episode", "train_000001",
                 "--camera", "agentview", "--flow", str(paths[1]), "--frames", "9", "--steps", "2", "--out", str(im),
                 "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["frames"] == 9 and Path(info["pred"]).is_file() and Path(info["gt"]).is_file()
    # the RLDS clip shows the hdf5 frames the flow came from: measured 2.3 gray levels (JPEG + video loss)
    # against 3.05 for the frames one step later and 15.7 for them mirrored (OpenVLA's rotation not undone)
    hdf5 = open_dataset(LIBERO / "lift_demo.hdf5").load_episode(0).cameras["agentview"]
    same, later, mirrored = _clip_error(Path(info["gt"]), hdf5.rgb, truth["source_frames"][1][0], (128, 128))
    assert same < 2.9 and same < later and mirrored > 10, (same, later, mirrored)
    assert main(["evaluate", "--pred", str(im / "pred"), "--gt", str(im / "gt"), "--metrics", "psnr,ssim",
                 "--out", str(tmp_path / "scores.json")]) == 0
    assert list(_scores(tmp_path / "scores.json")["clips"]) == ["episode_train_000001_start0"]


@pytest.mark.slow  # ~90 s under load: SGBM + extraction of 48 frames, 2 training steps, 2 sampling steps
def test_droid_rlds_with_flows_extracted_from_the_raw_recording_to_an_imagined_scored_clip(tmp_path, capsys):
    truth = TRUTH["droid_100"]
    data = str(RLDS / "droid_100")
    ext, flows, run, im = tmp_path / "extract", tmp_path / "flows", tmp_path / "run", tmp_path / "imagine"
    raw_opts = ["--embodiment", "panda", "--intrinsics-size", "128x72"]
    assert main(["extract", "--dataset", str(DROID), *raw_opts, "--depth", "sgbm", "--out", str(ext), "--backends",
                 "geometric", "--no-progress"]) == 0
    rec = _records(ext)[0]
    assert rec["status"] == "done" and rec["contact_frames"] > 5, rec
    paths = _cut_to_episodes(rec, truth["source_steps"], flows)
    # RLDS stores no calibration: the user gives the raw recording's (trajectory.h5 intrinsics,
    # metadata's ext1_cam_extrinsics) in the files DROID RLDS reads, keyed "*" then by camera name
    raw = open_dataset(DROID, **dataset_options(embodiment="panda", intrinsics_size="128x72")).load_episode(0)
    cam = raw.cameras["exterior_1_left"].camera
    meta = json.loads(next(DROID.rglob("metadata_*.json")).read_text())
    (tmp_path / "intrinsics.json").write_text(json.dumps({"*": {"exterior_1_left": {
        "cameraMatrix": [cam.fx, cam.cx, cam.fy, cam.cy], "width": cam.width, "height": cam.height}}}))
    (tmp_path / "extrinsics.json").write_text(json.dumps({"*": {"exterior_1_left": meta["ext1_cam_extrinsics"]}}))
    opts = ["--embodiment", "panda", "--calibration", str(tmp_path / "intrinsics.json"), "--extrinsics",
            str(tmp_path / "extrinsics.json")]
    assert main(["extract", "--dataset", data, *opts, "--out", str(tmp_path / "x"), "--no-progress"]) == 3
    assert {r["reason"] for r in _records(tmp_path / "x")} == {"missing_depth"}
    with pytest.warns(UserWarning, match="exterior_2_left"):  # the cameras the files leave uncalibrated
        rc = main(["train", "tiny", "--data", data, *opts, "--flow-dir", str(flows), "--max-steps", "2",
                   "--batch-size", "1", "--output", str(run), "--set", "data.camera=exterior_1_left",
                   "--set", "data.num_frames=9", "--set", "data.frame_stride=1", "--set", "data.window_stride=2",
                   "--json"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "clips 9x64x64, frame stride 1 (15 fps -> 15 fps), 3 windows from 2 episodes" in out
    assert "extraction masks (3 windows)" in out
    assert main(["imagine", "--model", str(run / "final"), "--first-frame", data, *opts, "--episode", "train_000001",
                 "--camera", "exterior_1_left", "--flow", str(paths[1]), "--frames", "9", "--steps", "2",
                 "--out", str(im), "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["source_size"] == [128, 72] and Path(info["pred"]).is_file()
    # measured 2.3 gray levels to the raw MP4's frames 29..36, 5.4 one frame later, 16 mirrored
    same, later, mirrored = _clip_error(Path(info["gt"]), raw.cameras["exterior_1_left"].rgb,
                                        truth["source_steps"][1][0], (128, 72))
    assert same < 3.5 < later and mirrored > 10, (same, later, mirrored)
    assert main(["evaluate", "--pred", str(im / "pred"), "--gt", str(im / "gt"), "--metrics", "psnr,ssim",
                 "--out", str(tmp_path / "scores.json")]) == 0
    _scores(tmp_path / "scores.json")


PORT = UPSTREAM / "lerobot" / "lerobot_v30_droid_port"
PORT_INPUTS = UPSTREAM / "lerobot" / "droid_port_inputs"  # stand-ins: make_droid_port_inputs.py there


@pytest.mark.slow  # ~60 s under load: 2 training steps, 2 sampling steps
def test_droid_lerobot_port_with_flows_from_a_flow_dir_to_an_imagined_scored_clip(tmp_path, capsys):
    """The port has per-episode extrinsics but no intrinsics, depth or robot masks: the flows (the known
    track of the fixture's white square) come with DROID's intrinsics.json, and must match each
    episode's camera, pose included."""
    data, opts = str(PORT), ["--calibration", str(PORT_INPUTS / "intrinsics.json")]
    flows = [PORT_INPUTS / "flows" / f"episode_00000{i}.cflow.safetensors" for i in (0, 1)]
    run, im = tmp_path / "run", tmp_path / "imagine"
    assert main(["extract", "--dataset", data, *opts, "--camera", "exterior_1_left", "--out", str(tmp_path / "x"),
                 "--no-progress"]) == 3
    assert {r["reason"] for r in _records(tmp_path / "x")} == {"missing_depth"}
    assert main(["train", "tiny", "--data", data, *opts, "--flow-dir", str(PORT_INPUTS), "--no-agent-mask",
                 "--max-steps", "2", "--batch-size", "1", "--output", str(run), "--set", "data.camera=exterior_1_left",
                 "--set", "data.num_frames=9", "--set", "data.frame_stride=1", "--set", "data.window_stride=4",
                 "--json"]) == 0
    assert "clips 9x64x64, frame stride 1 (15 fps -> 15 fps), 2 windows from 2 episodes" in capsys.readouterr().out
    common = ["--model", str(run / "final"), "--first-frame", data, *opts, "--episode", "1", "--camera",
              "exterior_1_left", "--frames", "9", "--steps", "2"]
    # episode 0's flow is in episode 0's camera pose (the port's extrinsics differ per episode): refused
    assert main(["imagine", *common, "--flow", str(flows[0]), "--out", str(tmp_path / "im0")]) != 0
    assert "another camera" in capsys.readouterr().err
    assert main(["imagine", *common, "--flow", str(flows[1]), "--out", str(im), "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["source_size"] == [160, 90]
    # the flow's points, through the clip's camera (160x90 covered to 64x64), land on the white square
    flow, gt = load_flow(flows[1]), read_video(info["gt"])
    plan = ResizePlan.cover(160, 90, 64, 64)
    cam = plan.camera(flow.camera)
    for t in range(1, 9):
        uv, _ = cam.project(flow.frame_points(t)[:, :3].astype(np.float64))
        u, v = np.round(uv).astype(int).T
        inside = (u >= 0) & (u < 64) & (v >= 0) & (v < 64)
        assert inside.sum() > 20, t
        assert np.median(gt[t - 1][v[inside], u[inside]].mean(axis=1)) > 180, t  # white (250), not the grey 100
    assert main(["evaluate", "--pred", str(im / "pred"), "--gt", str(im / "gt"), "--metrics", "psnr,ssim",
                 "--out", str(tmp_path / "scores.json")]) == 0
    _scores(tmp_path / "scores.json")
