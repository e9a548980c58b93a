"""End to end on an RLBench demonstration with a real grasp: extract, score against the simulator's truth,
train tiny 2 steps, imagine, evaluate.

The fixture (tests/fixtures/upstream/rlbench/rlbench_grasp, make_rlbench_grasp_fixture.py there) is a pybullet
Panda picking a 5 cm cube, written in RLBench's dataset_generator layout with the robot base at (-0.3, 0, 0.752)
in the world; ``fixture_truth.npz`` holds the simulator's contact points and contact patch per frame in that
world. RLBench stores no ground-truth contact, so ``extract --score`` has nothing to score against: the test
scores the extracted flow with ``contactflow.extract.score.score_flow``.
"""

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from contactflow.cli.main import main
from contactflow.core.flow import ContactFlow
from contactflow.core.io import load_flow
from contactflow.extract.score import score_flow
from tests_paths import UPSTREAM

GRASP = UPSTREAM / "rlbench" / "rlbench_grasp"
BASE = "--base-pose=-0.3,0,0.752"  # fixture_truth.json "base_pose_translation"


def _records(out):
    return [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines() if line.strip()]


def _truth_flow(npz, key: str, fps: float) -> ContactFlow:
    offsets, pts = npz[f"{key}_offsets"], npz[f"{key}_world"]
    frames = []
    for t in range(len(offsets) - 1):
        a = np.zeros((offsets[t + 1] - offsets[t], 7), np.float32)
        a[:, :3], a[:, 6] = pts[offsets[t]:offsets[t + 1]], 1.0
        frames.append(a)
    return ContactFlow.from_frames(frames, fps, None, coordinate_frame="world")


def test_info_opens_the_grasp_fixture(capsys):
    assert main(["info", str(GRASP), "--json", BASE]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 1 and summary["reader"] == "rlbench"


@pytest.mark.slow  # ~60 s under load: extraction of 40 frames, 2 training steps, 2 sampling steps
def test_rlbench_grasp_from_files_to_an_imagined_scored_clip(tmp_path, capsys):
    truth = json.loads((GRASP / "fixture_truth.json").read_text())
    assert truth["base_pose_translation"] == [-0.3, 0.0, 0.752]
    npz = np.load(GRASP / "fixture_truth.npz")
    data = str(GRASP)
    ext, run, im = tmp_path / "extract", tmp_path / "run", tmp_path / "imagine"
    # geometric: support plane + clusters + the robot rendered from joints (RLBench's masks are unnamed handles)
    assert main(["extract", "--dataset", data, BASE, "--out", str(ext), "--backends", "geometric",
                 "--camera", "front", "--no-progress"]) == 0
    rec = _records(ext)[0]
    assert rec["status"] == "done" and rec["embodiment"] == "panda", rec
    flow = load_flow(rec["outputs"]["flow"]).to_world()
    # contact frames: the simulator's are 16..35; measured 16..36 (the last, 3 points, as the fingers open)
    held = truth["contact_frames"]
    found = np.nonzero(flow.counts > 0)[0]
    assert abs(int(found[0]) - held[0]) <= 1 and abs(int(found[-1]) - held[-1]) <= 1, found
    assert len(set(found) & set(held)) >= len(held) - 1
    # every frame with two or more true contact points: the extracted points lie on the fingers' pads,
    # within 2 cm (median) of pybullet's contact points (measured 1.0-1.55 cm: the pads are 2 cm long)
    offsets, pts = npz["contact_points_offsets"], npz["contact_points_world"]
    for t in held:
        g = pts[offsets[t]:offsets[t + 1]]
        if len(g) < 2:
            continue
        p = flow.frame_points(t)[:, :3]
        assert len(p) and np.median(cKDTree(g).query(p)[0]) < 0.02, t
    # against the simulator's contact patch (cube surface within 5 mm of a touching finger): measured
    # F1@1cm 0.870, F1@5mm 0.778, Chamfer 5.6 mm (the same as extraction on the simulator's own episode);
    # reading finger 2 from finger 1 (the URDF mimic) instead of the file gave F1@1cm 0.416
    s = score_flow(flow, _truth_flow(npz, "contact_patch", 20.0))
    assert s["f1_at_1cm"] > 0.8 and s["f1_at_5mm"] > 0.7 and s["chamfer_mm"] < 8.0, s
    assert s["frame_recall"] == 1.0 and s["onset_frame_error"] == 0, s

    assert main(["train", "tiny", "--data", data, BASE, "--flow-dir", str(ext), "--max-steps", "2",
                 "--batch-size", "1", "--output", str(run), "--set", "data.window_stride=16",
                 "--set", "data.camera=front", "--json"]) == 0
    out = capsys.readouterr().out
    assert "clips 17x64x64, frame stride 2 (20 fps -> 10 fps)" in out
    # the masks are handles without names: the robot's pixels come from the extraction's render, not from
    # a segmentation without robot labels (all empty)
    assert "agent masks of " in out and ": extraction masks (1 windows)" in out, out
    assert main(["imagine", "--model", str(run / "final"), "--first-frame", data, BASE, "--episode", "0",
                 "--camera", "front", "--flow", rec["outputs"]["flow"], "--start", "4", "--steps", "2",
                 "--out", str(im), "--json"]) == 0
    # the episode id's folders become one file name directly under pred/ (where evaluate reads clips)
    assert (im / "pred" / "episode_pick_and_lift_variation0_episode0_start4.mp4").is_file()
    assert main(["evaluate", "--pred", str(im / "pred"), "--gt", str(im / "gt"), "--metrics", "psnr,ssim",
                 "--out", str(tmp_path / "scores.json")]) == 0
    assert "psnr" in (tmp_path / "scores.json").read_text().lower()
