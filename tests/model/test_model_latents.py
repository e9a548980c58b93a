"""Precomputed latents: reused when up to date, resumed after a crash, refused for another VAE."""

import json

import pytest
import torch

from contactflow.core.errors import FileFormatError
from contactflow.model.dataset import (
    ClipDataConfig,
    ContactFlowClipDataset,
    check_latents_vae,
    precompute_latents,
    vae_fingerprint,
)
from contactflow.model.world_model import ContactFlowWorldModel


@pytest.fixture(scope="module")
def model():
    return ContactFlowWorldModel.from_preset("tiny", seed=0)


def _data(root):
    return ContactFlowClipDataset(ClipDataConfig(source=str(root), num_frames=9, window_stride=2, height=32, width=32))


def test_latents_are_reused_and_an_interrupted_run_resumes_with_the_files_it_finished(model, synthetic_dataset,
                                                                                      tmp_path):
    data = _data(synthetic_dataset)
    out = precompute_latents(model, data, tmp_path / "lat", progress=False)
    files = sorted(out.glob("0*.safetensors"))
    assert len(files) == len(data) > 1
    assert json.loads((out / "manifest.json").read_text())["vae"] == vae_fingerprint(model.vae)
    stamps = [f.stat().st_mtime_ns for f in files]
    precompute_latents(model, _data(synthetic_dataset), out, progress=False)  # up to date: nothing rewritten
    assert [f.stat().st_mtime_ns for f in files] == stamps
    # a crash before the last file: the partial manifest is there, the final one and the last file are not
    manifest = (out / "manifest.json").read_text()
    (out / "manifest.json").unlink()
    files[-1].unlink()
    (out / "manifest.partial.json").write_text(manifest)
    precompute_latents(model, _data(synthetic_dataset), out, progress=False)
    assert [f.stat().st_mtime_ns for f in files[:-1]] == stamps[:-1] and files[-1].is_file()
    assert (out / "manifest.json").is_file() and not (out / "manifest.partial.json").exists()
    assert not list(out.glob("*.tmp*"))


def test_latents_of_another_vae_are_refused(model, synthetic_dataset, tmp_path):
    out = precompute_latents(model, _data(synthetic_dataset), tmp_path / "lat", progress=False)
    check_latents_vae(out, model.vae)  # the VAE that made them
    other = ContactFlowWorldModel.from_preset("tiny", seed=1)
    with torch.no_grad():
        next(other.vae.parameters()).add_(0.01)
    with pytest.raises(FileFormatError, match="another VAE"):
        check_latents_vae(out, other.vae)
    with pytest.raises(FileFormatError, match="another VAE"):
        precompute_latents(other, _data(synthetic_dataset), out, progress=False)
