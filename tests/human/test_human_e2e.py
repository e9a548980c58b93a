"""Human sources end to end: a TACO / OakInk2 root -> `extract` (tiny MANO) -> `train tiny` 2 steps ->
`imagine` -> `evaluate` (issue 13; the robot formats: tests/cli/test_e2e_*.py).

Here rather than in tests/cli/test_e2e_more.py because the synthetic grasp and the tiny MANO model are
fixtures of tests/human/conftest.py. The roots are NOT upstream-written files: tests/human_layouts.py
writes the grasp in the layouts the readers document.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from contactflow.cli.main import main
from contactflow.core.io import load_flow
from contactflow.extract.robot.output import safe_name
from human_layouts import second_camera, write_oakink2, write_taco

SERIAL = "22070938"


@pytest.mark.slow  # ~60-90 s each under load: extraction of 2 x 10 frames, 2 training steps, 2 sampling steps
@pytest.mark.parametrize("layout", ["taco", "oakink2"])
def test_human_root_from_files_to_an_imagined_scored_clip(layout, tmp_path, grasp_factory, tiny_mano, capsys):
    episode = grasp_factory(tmp_path, "right")
    cam = episode.cameras["exterior"].camera
    if layout == "taco":
        root = write_taco(tmp_path / "taco", episode, tiny_mano, {SERIAL: cam, "22139905": second_camera(cam)},
                          videos=(SERIAL, "22139905"))
        camera = SERIAL
    else:
        root = write_oakink2(tmp_path / "oakink2", episode, tiny_mano, {"allocentric_top": cam})
        camera = "allocentric_top"
    mano = tmp_path / "mano"
    mano.mkdir()
    tiny_mano.save_npz(mano / "MANO_RIGHT.npz")
    ext, run, im = tmp_path / "extract", tmp_path / "run", tmp_path / "imagine"
    assert main(["extract", "--dataset", str(root), "--out", str(ext), "--mano-dir", str(mano), "--no-progress",
                 "--mesh-samples", "3000"]) == 0
    recs = [json.loads(x) for x in (ext / "manifest.jsonl").read_text().splitlines() if x.strip()]
    assert {r["status"] for r in recs} == {"done"} and {r["embodiment"] for r in recs} == {"human"}, recs
    rec = recs[0]
    flow_path = ext / "flows" / f"{safe_name(rec['id'])}.cflow.safetensors"
    flow = load_flow(flow_path)
    assert (flow.counts[:3] == 0).all() and (flow.counts[3:] > 0).all()  # the hand touches from frame 3
    assert main(["train", "tiny", "--data", str(root), "--flow-dir", str(ext), "--max-steps", "2", "--batch-size",
                 "1", "--output", str(run), "--set", "data.num_frames=5", "--set", "data.frame_stride=1",
                 "--set", "data.window_stride=4", "--set", "log_with=\"none\"", "--json"]) == 0
    out = capsys.readouterr().out
    assert f"windows from {len(recs)} episodes" in out and "extraction masks" in out, out
    assert json.loads(out.strip().splitlines()[-1])["steps"] == 2
    final = json.loads((run / "final" / "processor_config.json").read_text())
    assert "human" in final["train_embodiments"]
    assert main(["imagine", "--model", str(run / "final"), "--first-frame", str(root), "--episode", rec["id"],
                 "--camera", camera, "--flow", str(flow_path), "--start", "3", "--frames", "5", "--steps", "2",
                 "--out", str(im), "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["frames"] == 5 and Path(info["pred"]).is_file() and Path(info["gt"]).is_file()
    assert main(["evaluate", "--pred", str(im / "pred"), "--gt", str(im / "gt"), "--metrics", "psnr,ssim",
                 "--out", str(tmp_path / "scores.json")]) == 0
    scores = json.loads((tmp_path / "scores.json").read_text())
    assert set(scores["mean"]) == {"psnr", "ssim"} and all(np.isfinite(v) for v in scores["mean"].values())
    assert list(scores["clips"]) == [Path(info["pred"]).stem] and scores["clips"][Path(info["pred"]).stem][
        "num_frames"] == 4
