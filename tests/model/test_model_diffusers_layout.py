"""Checkpoints a diffusers user can open: model_index.json, stock components, no machine paths."""

import json

import pytest

from contactflow.model.checkpoint import strip_machine_paths, write_diffusers_index
from contactflow.model.model_names import DEMO_MODELS_DIR, demo_model_names
from contactflow.model.world_model import ContactFlowWorldModel


def test_a_saved_model_opens_with_a_stock_diffusion_pipeline(tmp_path):
    from diffusers import DiffusionPipeline, WanPipeline, WanTransformer3DModel

    model = ContactFlowWorldModel.from_preset("tiny", seed=0)
    model.save_pretrained(tmp_path / "m")
    write_diffusers_index(tmp_path / "m", model)
    pipe = DiffusionPipeline.from_pretrained(tmp_path / "m")
    assert isinstance(pipe, WanPipeline) and isinstance(pipe.transformer, WanTransformer3DModel)
    assert WanTransformer3DModel.from_pretrained(tmp_path / "m" / "transformer").config.num_layers == \
        model.transformer.config.num_layers
    # and ours still loads it, branch included
    assert ContactFlowWorldModel.from_pretrained(tmp_path / "m").branch is not None


def test_machine_paths_are_stripped(tmp_path):
    (tmp_path / "vae").mkdir()
    (tmp_path / "vae" / "config.json").write_text(json.dumps({"_name_or_path": "/work/x/vae", "z_dim": 16}))
    (tmp_path / "contactflow.json").write_text(json.dumps({"train": {"config": {"data": {"source": "/work/d/sim"},
                                                                               "output_dir": "/work/run"}}}))
    changed = strip_machine_paths(tmp_path)
    assert len(changed) == 2
    assert json.loads((tmp_path / "vae" / "config.json").read_text()) == {"z_dim": 16}
    meta = json.loads((tmp_path / "contactflow.json").read_text())
    assert meta["train"]["config"] == {"data": {"source": "sim"}, "output_dir": "run"}


@pytest.mark.parametrize("name", demo_model_names())
def test_committed_demo_models_have_the_diffusers_layout_and_no_machine_paths(name):
    folder = DEMO_MODELS_DIR / name
    index = json.loads((folder / "model_index.json").read_text())
    assert index["_class_name"] == "WanPipeline" and (folder / "tokenizer").is_dir()
    for f in folder.rglob("*.json"):
        assert "/work/" not in f.read_text() and "_name_or_path" not in f.read_text(), f
    card = (folder / "README.md").read_text()
    for section in ("## Intended use", "## Training data", "## Recipe", "## Results", "## Limits"):
        assert section in card
