"""The committed demo models (src/contactflow/assets/models) load and reproduce their held-out
numbers on one clip: episode sim_1000 (seed 1000), frames 12-28, each model's own sampler steps (its
manifest's: 1 for the v3-v10 models), seed 0, the simulator's ground-truth contact flow, as in
docs/results/model_demo_heldout/results.json."""

import json
from pathlib import Path

import pytest

from contactflow.demo.heldout import evaluate_demo
from contactflow.demo.run import MODELS_DIR
from contactflow.demo.scenes import generate_demo_data
from contactflow.model.checkpoint import checkpoint_control_source
from contactflow.model.world_model import ContactFlowWorldModel

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "model_demo_heldout" / "results.json"
CHECKPOINTS = {"contact flow": "demo_contactflow", "robot silhouette": "demo_silhouette",
               "no contact flow": "demo_no_control"}
# Re-simulating sim_1000 and re-encoding it gives the same clip up to h264 noise: measured against
# results.json: contact flow +0.005 dB, silhouette -0.004 dB, no control -0.073 dB (SSIM within
# 0.004); a checkpoint that lost its VAE statistics or its branch is off by dBs.
PSNR_TOL_DB, SSIM_TOL = 0.3, 0.01


@pytest.fixture(scope="module")
def heldout_clip(tmp_path_factory):
    return generate_demo_data(tmp_path_factory.mktemp("heldout") / "sim_1000", 1, first_seed=1000, progress=False)


def test_every_committed_demo_model_is_checked_here():
    assert sorted(p.name for p in MODELS_DIR.iterdir() if p.is_dir()) == sorted(CHECKPOINTS.values())


def test_each_committed_demo_model_reproduces_its_heldout_numbers_on_one_clip(heldout_clip):
    reference = next(c for c in json.loads(RESULTS.read_text())["per_clip"] if c["episode_id"] == "sim_1000")
    models = {label: ContactFlowWorldModel.from_pretrained(MODELS_DIR / name) for label, name in CHECKPOINTS.items()}
    sources = {label: checkpoint_control_source(MODELS_DIR / name) for label, name in CHECKPOINTS.items()}
    assert sources == {"contact flow": "contact_flow", "robot silhouette": "robot_silhouette",
                       "no contact flow": "contact_flow"}
    assert {m.default_steps for m in models.values()} == {1}
    result = evaluate_demo(models, heldout_clip, start=12, num_frames=17, seed=0, progress=False,
                           control_sources=sources)
    row = result["per_clip"][0]
    assert row["episode_id"] == "sim_1000"
    for label in CHECKPOINTS:
        got, want = row[f"{label} [direct]"], reference[f"{label} [direct]"]
        assert abs(got["psnr_masked"] - want["psnr_masked"]) < PSNR_TOL_DB, (label, got, want)
        assert abs(got["ssim_masked"] - want["ssim_masked"]) < SSIM_TOL, (label, got, want)
