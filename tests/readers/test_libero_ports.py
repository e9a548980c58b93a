"""LIBERO's LeRobot ports: detected from the metadata, and opened only with an explicit image transform."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from contactflow.core.errors import ValidationError
from contactflow.data.readers import open_dataset
from contactflow.data.readers.registry import libero_port_evidence

LEROBOT = Path(__file__).resolve().parents[1] / "fixtures" / "upstream" / "lerobot"


def test_a_lerobot_dataset_named_like_a_libero_port_needs_the_image_transform(tmp_path):
    port = tmp_path / "libero_10_image"  # the Hub's lerobot/libero_10_image
    shutil.copytree(LEROBOT / "lerobot_v30_plain", port)
    with pytest.raises(ValidationError, match="hflip") as exc:
        open_dataset(port)
    msg = str(exc.value)
    assert "libero_10_image" in msg and "--image-transform none" in msg and "info.json" in msg
    plain = open_dataset(port, image_transform="none").load_episode(0)  # an explicit choice opens it
    fixed = open_dataset(port, image_transform="hflip").load_episode(0)
    np.testing.assert_array_equal(np.asarray(fixed.cameras["wrist"].rgb[3]),
                                  np.asarray(plain.cameras["wrist"].rgb[3])[:, ::-1])
    assert libero_port_evidence(LEROBOT / "lerobot_v30_plain") is None  # a lerobot-written dataset is not one
    open_dataset(LEROBOT / "lerobot_v30_plain")


def test_the_openvla_camera_names_mark_a_libero_port(tmp_path):
    root = tmp_path / "my_dataset"
    (root / "meta").mkdir(parents=True)
    info = json.loads((LEROBOT / "lerobot_v30_plain" / "meta" / "info.json").read_text())
    video = next(v for k, v in info["features"].items() if v.get("dtype") == "video")
    for key in ("observation.images.image", "observation.images.wrist_image"):  # physical-intelligence: bare
        info["features"][key] = dict(video)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    assert "'observation.images.image' and 'observation.images.wrist_image'" in libero_port_evidence(root)
    with pytest.raises(ValidationError, match="LIBERO port"):
        open_dataset(root)
    info["features"]["observation.images.wrist_image"]["dtype"] = "float32"  # not an image: no evidence
    (root / "meta" / "info.json").write_text(json.dumps(info))
    assert libero_port_evidence(root) is None
