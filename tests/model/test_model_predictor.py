"""The predictor API: names, shapes, and the same names in every command."""

import numpy as np
import pytest

import contactflow
from contactflow.core.camera import Camera
from contactflow.core.errors import MissingWeightsError, ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.model.model_names import DEMO_MODELS_DIR, demo_model_names, resolve_model
from contactflow.model.predictor import ImagineSettings, WorldModel, load_world_model


def _flow(T, cam):
    frames = [np.array([[0.01 * t, 0.0, 1.0, 0.01, 0, 0, 0.9], [0.0, 0.01, 1.0, 0.01, 0, 0, 0.9]], np.float32)
              for t in range(T)]
    return ContactFlow.from_frames(frames, 8.0, camera=cam, coordinate_frame="camera")


def test_demo_names_are_listed_from_the_assets_folder(tmp_path):
    names = demo_model_names()
    assert "demo_contactflow" in names
    assert names == sorted(p.name for p in DEMO_MODELS_DIR.iterdir() if (p / "contactflow.json").is_file())
    # any folder with a manifest is a demo model; nothing is hard-coded
    (tmp_path / "another_demo").mkdir()
    (tmp_path / "another_demo" / "contactflow.json").write_text("{}")
    (tmp_path / "not_a_model").mkdir()
    assert demo_model_names(tmp_path) == ["another_demo"]
    assert resolve_model("another_demo", models_dir=tmp_path).path == tmp_path / "another_demo"


def test_unknown_names_list_what_is_accepted():
    with pytest.raises(ValidationError, match="demo_contactflow"):
        resolve_model("no_such_model")


def test_a_hugging_face_id_absent_from_the_local_cache_says_how_to_download(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(MissingWeightsError, match="hf download someone/some-model"):
        resolve_model("someone/some-model")


def test_imagine_and_imagine_batch_shapes_from_a_raw_frame():
    wm = load_world_model("tiny")  # random weights
    assert isinstance(wm, WorldModel)
    c = wm.processor.config
    cam = Camera.from_fov(96, 72, 60.0)  # another size than the model's: the processor cuts it
    frame = np.random.default_rng(0).integers(0, 256, (72, 96, 3), dtype=np.uint8)
    settings = ImagineSettings(steps=1)
    one = wm.imagine(frame, _flow(c.num_frames, cam), cam, settings)
    assert one.shape == (c.num_frames, c.height, c.width, 3) and one.dtype == np.uint8
    many = wm.imagine_batch(frame, [_flow(c.num_frames, cam)] * 2, cam, settings)
    assert many.shape == (2, c.num_frames, c.height, c.width, 3)
    # same seed, same flow: equal up to one uint8 level (batched matmuls round differently)
    assert np.abs(many[0].astype(int) - one).max() <= 1
    with pytest.raises(ValidationError, match="num_frames"):
        wm.imagine(frame, _flow(c.num_frames - 4, cam), cam, settings)


def test_the_package_exports_the_user_functions_lazily():
    assert contactflow.load_world_model is load_world_model
    assert contactflow.ContactFlow is ContactFlow
    assert {"load_world_model", "load_flow", "evaluate_clips", "Camera"} <= set(contactflow.__all__)


def test_demo_model_loads_by_name():
    wm = load_world_model("demo_contactflow")
    assert wm.name == "demo_contactflow" and wm.processor.config.height == wm.preset.height
