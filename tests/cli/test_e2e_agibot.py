"""AgiBot World end to end on the fixture in the release layout (tests/fixtures/upstream/agibot: our
script, pybullet-rendered grasp episode 327/648649): extract with the gripper-only ``agibot_g1``
embodiment driven by the recorded end pose, train tiny 2 steps, imagine, evaluate."""

import json

import numpy as np
import pytest

from contactflow.cli.main import main
from contactflow.core.io import load_flow
from tests_paths import UPSTREAM

ROOT = UPSTREAM / "agibot" / "agibot_world"
TRUTH = json.loads((ROOT / "fixture_truth.json").read_text())["grasp"]


def _records(out):
    return {r["id"]: r for r in (json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()
                                 if line.strip())}


@pytest.mark.slow  # ~30 s: extraction of 2 episodes (38 frames), 2 training steps, 2 sampling steps
def test_agibot_grasp_from_files_to_an_imagined_scored_clip(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CONTACTFLOW_CACHE", str(tmp_path / "cache"))
    data = str(ROOT)
    ext, run, im = tmp_path / "extract", tmp_path / "run", tmp_path / "imagine"
    main(["extract", "--dataset", data, "--out", str(ext), "--backends", "geometric", "--camera", "head",
          "--no-progress", "--allow-skips"])
    assert "note (1 episode(s), e.g. 327/648649): agent masks cover the gripper only" in capsys.readouterr().out
    recs = _records(ext)
    rec = recs[TRUTH["episode"]]
    assert rec["status"] == "done" and rec["embodiment"] == "agibot_g1", rec
    assert "gripper only" in rec["note"]  # the arm is not described, so not masked
    qc = json.loads((ext / "qc" / "327_648649.qc.json").read_text())
    assert qc["agent_masks"]["cover"] == "gripper" and qc["embodiment"] == "agibot_g1"
    # the old episode (the gripper closes in the air): read, kinematics run, and no contact is claimed
    assert recs["327/648642"]["status"] == "skipped", recs["327/648642"]
    # contact from the frame the pads reach the cube (15) or one frame before (pads within 7 mm), to the end
    flow = load_flow(rec["outputs"]["flow"])
    active = np.nonzero(flow.counts > 0)[0]
    first = TRUTH["first_contact_frame"]
    assert first - 1 <= active[0] <= first and active[-1] == len(TRUTH["tcp_world"]) - 1, active
    for t in range(first, len(TRUTH["tcp_world"])):
        truth = np.array([p for pts in TRUTH["contact_points_world"][t].values() for p in pts])
        pts = flow.camera.cam_to_world(flow.points[flow.offsets[t]:flow.offsets[t + 1], :3].astype(float))
        d = np.linalg.norm(pts[:, None] - truth[None], axis=2)
        assert np.median(d.min(1)) < 0.01 and np.percentile(d.min(1), 95) < 0.03, t  # points on the pads' patch
        assert np.median(d.min(0)) < 0.01, t  # and the patch covered
    assert main(["train", "tiny", "--data", data, "--flow-dir", str(ext), "--max-steps", "2", "--batch-size", "1",
                 "--output", str(run), "--allow-skips", "--set", "data.camera=head", "--set", "data.num_frames=9",
                 "--set", "data.frame_stride=2", "--set", "data.window_stride=8", "--json"]) == 0
    capsys.readouterr()
    assert main(["imagine", "--model", str(run / "final"), "--first-frame", data, "--episode", TRUTH["episode"],
                 "--camera", "head", "--flow", rec["outputs"]["flow"], "--start", "10", "--steps", "2",
                 "--out", str(im), "--json"]) == 0
    assert main(["evaluate", "--pred", str(im / "pred"), "--gt", str(im / "gt"), "--metrics", "psnr,ssim",
                 "--out", str(tmp_path / "scores.json")]) == 0
    assert "psnr" in (tmp_path / "scores.json").read_text().lower()
