"""The demo's evaluation: masked metrics and the object locator."""

import numpy as np

from contactflow.demo.heldout import evaluate_demo, results_table
from contactflow.model.world_model import ContactFlowWorldModel


def test_evaluation_scores_models_and_the_copy_baseline_on_every_clip(synthetic_dataset):
    model = ContactFlowWorldModel.from_preset("tiny", seed=0)
    result = evaluate_demo({"random": model}, synthetic_dataset, start=0, num_frames=9, steps=1, progress=False,
                           keep_videos=1)
    assert set(result["per_model"]) == {"random [direct]", "copy frame 0"}
    assert len(result["per_clip"]) == 2 and len(result["videos"]) == 1
    copy = result["per_model"]["copy frame 0"]
    # the validated tracker follows the synthetic cube: copying frame 0 shows it in every visible
    # frame (found 1.0), several pixels from where it moved (1-2 px per frame)
    assert copy["object_found"] == 1.0 and copy["centroid_error_px"] > 2.0
    assert "ci95" in copy and "object_iou" in copy
    assert "| copy frame 0 |" in results_table(result)


def test_packaged_model_stores_half_precision_and_refuses_a_vae_with_another_encoder(tmp_path):
    import pytest
    import torch

    from contactflow.core.errors import ValidationError
    from contactflow.model.checkpoint import package_model

    ContactFlowWorldModel.from_preset("tiny", seed=0).save_pretrained(tmp_path / "final")
    ContactFlowWorldModel.from_preset("tiny", seed=9).save_pretrained(tmp_path / "other")
    (tmp_path / "log.jsonl").write_text("{}\n")
    dest = package_model(tmp_path / "final", tmp_path / "pkg", files=(tmp_path / "log.jsonl",))
    back = ContactFlowWorldModel.from_pretrained(dest)
    ref = ContactFlowWorldModel.from_pretrained(tmp_path / "final")
    w, w_ref = back.transformer.proj_out.weight, ref.transformer.proj_out.weight
    assert w.dtype == torch.float32 and torch.equal(w, w_ref.half().float())
    assert (dest / "log.jsonl").is_file()
    with pytest.raises(ValidationError, match="another encoder"):
        package_model(tmp_path / "final", tmp_path / "pkg2", vae_from=tmp_path / "other")


def test_evaluation_can_score_the_vae_round_trip_reference(synthetic_dataset):
    model = ContactFlowWorldModel.from_preset("tiny", seed=0)
    result = evaluate_demo({"random": model}, synthetic_dataset, start=0, num_frames=9, steps=1, progress=False,
                           vae_reference=True)
    assert set(result["per_model"]) == {"random [direct]", "copy frame 0", "VAE round trip"}
    ref = result["per_model"]["VAE round trip"]
    assert np.isfinite(ref["psnr_masked"]) and ref["psnr_masked"] < result["per_model"]["copy frame 0"]["psnr_masked"]
