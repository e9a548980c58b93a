"""End to end on the upstream-written fixtures: extract (+ depth), train tiny 2 steps, imagine, evaluate.

LIBERO (robosuite-recorded, user calibration with depth planes) goes all the way; DROID raw and the
lerobot-written datasets stop where this project cannot go on, with the reason in the record.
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


@pytest.mark.parametrize("path", [LIBERO / "lift_demo.hdf5", DROID, LEROBOT / "lerobot_v30_plain",
                                  LEROBOT / "lerobot_v21_plain", LEROBOT / "lerobot_v30_droid_port"])
def test_info_opens_every_fixture_format(path, capsys):
    assert main(["info", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] >= 1 and summary["reader"] in ("libero", "droid_raw", "lerobot", "droid_lerobot")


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


def test_droid_raw_gets_stereo_depth_then_stops_at_the_unregistered_robotiq_embodiment(tmp_path):
    out = tmp_path / "extract"
    main(["extract", "--dataset", str(DROID), "--out", str(out), "--backends", "geometric", "--no-progress"])
    assert _records(out)[0]["reason"] == "missing_depth" and "--depth sgbm" in _records(out)[0]["detail"]
    out2 = tmp_path / "extract2"
    main(["extract", "--dataset", str(DROID), "--out", str(out2), "--depth", "sgbm", "--backends", "geometric",
          "--no-progress"])
    assert _records(out2)[0]["reason"] == "unknown_embodiment"


def test_lerobot_written_datasets_are_skipped_for_missing_calibration(tmp_path):
    out = tmp_path / "extract"
    main(["extract", "--dataset", str(LEROBOT / "lerobot_v30_plain"), "--out", str(out), "--no-progress"])
    recs = _records(out)
    assert len(recs) == 2 and {r["reason"] for r in recs} == {"missing_calibration"}
