"""End to end on the upstream-written fixtures: extract (+ depth), train tiny 2 steps, imagine, evaluate.

LIBERO (robosuite-recorded, user calibration with depth planes) and DROID raw (stereo depth by SGBM, the
recording robot named with --embodiment) go all the way; the lerobot-written datasets hold no depth and no
robot description, so extraction stops with what to provide, and training, imagining and scoring run on
them with contact flows from a flow folder.
"""

import json

import pytest

from contactflow.cli.main import main
from tests_paths import UPSTREAM

LIBERO = UPSTREAM / "robosuite" / "libero"
DROID = UPSTREAM / "robosuite" / "droid"
LEROBOT = UPSTREAM / "lerobot"


def _records(out):
    return [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines() if line.strip()]


@pytest.mark.parametrize("path, flags", [
    (LIBERO / "lift_demo.hdf5", []), (DROID, []), (LEROBOT / "lerobot_v30_plain", []),
    (LEROBOT / "lerobot_v21_plain", []), (LEROBOT / "lerobot_v30_droid_port", []),
    (UPSTREAM / "rlds" / "libero_spatial_no_noops", ["--image-transform", "hflip"]),  # refused without it
    (UPSTREAM / "rlds" / "droid_100", [])])
def test_info_opens_every_fixture_format(path, flags, capsys):
    assert main(["info", str(path), "--json", *flags]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] >= 1 and summary["reader"] in ("libero", "droid_raw", "lerobot", "droid_lerobot",
                                                              "rlds_libero", "rlds_droid")


@pytest.mark.slow  # ~40 s: extraction of 48 frames, 2 training steps, 2 sampling steps
def test_libero_from_files_to_an_imagined_scored_clip(tmp_path, capsys):
    cal = str(LIBERO / "calibration.json")
    data = str(LIBERO / "lift_demo.hdf5")
    ext, run, im = tmp_path / "extract", tmp_path / "run", tmp_path / "imagine"
    assert main(["extract", "--dataset", data, "--calibration", cal, "--out", str(ext), "--backends", "geometric",
                 "--camera", "agentview", "--no-progress"]) == 0
    rec = _records(ext)[0]
    assert rec["status"] == "done" and rec["contact_frames"] > 5, rec  # the gripper holds the cube for ~20 frames
    assert main(["train", "tiny", "--data", data, "--calibration", cal, "--flow-dir", str(ext), "--max-steps", "2",
                 "--batch-size", "1", "--output", str(run), "--set", "data.window_stride=16",
                 "--set", "data.camera=agentview", "--json"]) == 0
    out = capsys.readouterr().out
    assert "clips 17x64x64, frame stride 2 (20 fps -> 10 fps)" in out  # tiny preset: 8 fps target
    assert main(["imagine", "--model", str(run / "final"), "--first-frame", data, "--calibration", cal,
                 "--episode", "0", "--camera", "agentview", "--flow", rec["outputs"]["flow"], "--start", "10",
                 "--steps", "2", "--out", str(im), "--json"]) == 0
    assert main(["evaluate", "--pred", str(im / "pred"), "--gt", str(im / "gt"), "--metrics", "psnr,ssim",
                 "--out", str(tmp_path / "scores.json")]) == 0
    scores = json.loads((tmp_path / "scores.json").read_text())
    assert "psnr" in json.dumps(scores).lower()


def test_droid_raw_needs_stereo_depth_and_the_intrinsics_size_said(tmp_path):
    out = tmp_path / "extract"
    main(["extract", "--dataset", str(DROID), "--out", str(out), "--backends", "geometric", "--no-progress",
          "--intrinsics-size", "128x72"])
    assert _records(out)[0]["reason"] == "missing_depth" and "--depth sgbm" in _records(out)[0]["detail"]
    # the trajectory's intrinsics are for 128x72 frames; read as 1280x720 ones (DROID's HD default) the
    # principal point lands at (6, 3): an error naming the flag, not a silently wrong camera
    out2 = tmp_path / "extract2"
    main(["extract", "--dataset", str(DROID), "--out", str(out2), "--depth", "sgbm", "--no-progress"])
    rec = _records(out2)[0]
    assert rec["status"] == "skipped" and "--intrinsics-size" in rec["detail"] and "trajectory.h5" in rec["detail"]


def test_droid_raw_with_droids_robotiq_goes_past_kinematics_but_the_fixtures_panda_hand_does_not_match(
        tmp_path, monkeypatch):
    """DROID's files do not name the gripper; the default is DROID's Franka + Robotiq 2F-85. The fixture was
    recorded by robosuite's Panda with the Franka hand: with the 2F-85's fingers the contact found disagrees
    with the gripper's closing (rejected), with the true embodiment (--embodiment panda) it is done."""
    monkeypatch.setenv("CONTACTFLOW_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "extract"
    main(["extract", "--dataset", str(DROID), "--out", str(out), "--depth", "sgbm", "--intrinsics-size", "128x72",
          "--backends", "geometric", "--no-progress"])
    rec = _records(out)[0]
    assert rec["embodiment"] == "droid_panda_robotiq" and rec["status"] == "rejected", rec


@pytest.mark.slow  # ~13 s: SGBM + extraction of 48 frames, 2 training steps, 2 sampling steps
def test_droid_raw_from_files_to_an_imagined_scored_clip(tmp_path, capsys):
    import numpy as np

    from contactflow.core.io import load_flow

    opts = ["--embodiment", "panda", "--intrinsics-size", "128x72"]
    data = str(DROID)
    ext, run, im = tmp_path / "extract", tmp_path / "run", tmp_path / "imagine"
    assert main(["extract", "--dataset", data, *opts, "--depth", "sgbm", "--out", str(ext), "--backends",
                 "geometric", "--no-progress"]) == 0
    rec = _records(ext)[0]
    assert rec["status"] == "done" and rec["embodiment"] == "panda" and rec["contact_frames"] > 5, rec
    # the contact points lie at the fingers: within 6 cm of robosuite's grip site (fixture truth) in every
    # frame the cube is held (the cube is 4 cm wide; SGBM depth errs by ~1.5 cm)
    flow = load_flow(rec["outputs"]["flow"])
    site = np.load(DROID / "fixture_truth.npz")["T_base_grip_site"][:, :3, 3]
    for t in range(30, 48):
        pts = flow.camera.cam_to_world(flow.points[flow.offsets[t]:flow.offsets[t + 1], :3].astype(float))
        assert len(pts) and np.median(np.linalg.norm(pts - site[t], axis=1)) < 0.06, t
    assert main(["train", "tiny", "--data", data, *opts, "--flow-dir", str(ext), "--max-steps", "2",
                 "--batch-size", "1", "--output", str(run), "--set", "data.window_stride=16",
                 "--set", "data.camera=exterior_1_left", "--json"]) == 0
    assert "frame stride 2 (15 fps -> 7.5 fps)" in capsys.readouterr().out
    assert main(["imagine", "--model", str(run / "final"), "--first-frame", data, *opts, "--episode", "0",
                 "--camera", "exterior_1_left", "--flow", rec["outputs"]["flow"], "--start", "10", "--steps", "2",
                 "--out", str(im), "--json"]) == 0
    assert main(["evaluate", "--pred", str(im / "pred"), "--gt", str(im / "gt"), "--metrics", "psnr,ssim",
                 "--out", str(tmp_path / "scores.json")]) == 0
    assert "psnr" in (tmp_path / "scores.json").read_text().lower()


USER = LEROBOT / "user_inputs"  # what a user supplies next to lerobot_v30_plain (make_user_inputs.py there)


def test_lerobot_written_dataset_stops_at_what_to_provide_calibration_then_depth(tmp_path):
    data = str(LEROBOT / "lerobot_v30_plain")
    out = tmp_path / "extract"
    main(["extract", "--dataset", data, "--out", str(out), "--no-progress"])
    recs = _records(out)
    assert len(recs) == 2 and {r["reason"] for r in recs} == {"missing_calibration"}
    assert "--calibration" in recs[0]["detail"]
    out2 = tmp_path / "extract2"  # calibrated: no depth, and LeRobot has no stereo pair to estimate it from
    main(["extract", "--dataset", data, "--calibration", str(USER / "calibration.json"), "--camera", "front",
          "--out", str(out2), "--no-progress", "--depth", "sgbm"])
    recs = _records(out2)
    assert {r["reason"] for r in recs} == {"missing_depth"}
    assert "LeRobot holds RGB only" in recs[0]["detail"] and data in recs[0]["detail"]


def test_lerobot_flows_from_a_flow_dir_need_the_camera_they_were_made_with(tmp_path, capsys):
    """Without --calibration the dataset's camera is a nominal guess: train refuses to rasterize the flows
    through it, naming the flow file."""
    rc = main(["train", "tiny", "--data", str(LEROBOT / "lerobot_v30_plain"), "--flow-dir", str(USER),
               "--no-agent-mask", "--max-steps", "1", "--output", str(tmp_path / "run"), "--set", "data.camera=front",
               "--set", "data.num_frames=9"])
    err = capsys.readouterr().err
    assert rc != 0 and "episode_000000.cflow.safetensors" in err and "--calibration" in err, err


@pytest.mark.slow  # ~8 s with the imports: 2 training steps, 2 sampling steps
@pytest.mark.parametrize("version", ["lerobot_v30_plain", "lerobot_v21_plain"])  # same frames, both layouts
def test_lerobot_written_dataset_with_flows_from_a_flow_dir_to_an_imagined_scored_clip(version, tmp_path, capsys):
    data, cal = str(LEROBOT / version), str(USER / "calibration.json")
    flow1 = str(USER / "flows" / "episode_000001.cflow.safetensors")
    run, im = tmp_path / "run", tmp_path / "imagine"
    assert main(["train", "tiny", "--data", data, "--calibration", cal, "--flow-dir", str(USER), "--no-agent-mask",
                 "--max-steps", "2", "--batch-size", "1", "--output", str(run), "--set", "data.camera=front",
                 "--set", "data.num_frames=9", "--set", "data.window_stride=4", "--json"]) == 0
    assert "clips 9x64x64, frame stride 1 (10 fps -> 10 fps), 2 windows from 2 episodes" in capsys.readouterr().out
    assert main(["imagine", "--model", str(run / "final"), "--first-frame", data, "--calibration", cal,
                 "--episode", "1", "--camera", "front", "--flow", flow1,
                 "--frames", "9", "--steps", "2", "--out", str(im), "--json"]) == 0
    assert main(["evaluate", "--pred", str(im / "pred"), "--gt", str(im / "gt"), "--metrics", "psnr,ssim",
                 "--out", str(tmp_path / "scores.json")]) == 0
    assert "psnr" in (tmp_path / "scores.json").read_text().lower()
    # the same flow through a camera with other intrinsics (a wrong calibration) is refused by imagine too
    bad = tmp_path / "bad_cal.json"
    c = json.loads((USER / "calibration.json").read_text())
    c["cameras"]["front"]["K"][0][0] = 90.0
    bad.write_text(json.dumps(c))
    assert main(["imagine", "--model", str(run / "final"), "--first-frame", data, "--calibration", str(bad),
                 "--episode", "1", "--camera", "front", "--flow", flow1,
                 "--frames", "9", "--steps", "2", "--out", str(tmp_path / "im2")]) != 0
