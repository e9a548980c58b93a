"""Which control a checkpoint was trained with: packaged models and `contactflow train` outputs."""

import json

import pytest

from contactflow.core.errors import FileFormatError
from contactflow.model.checkpoint import checkpoint_control_source


def test_control_source_from_packaged_config_train_record_or_default(tmp_path):
    packaged = tmp_path / "packaged"
    packaged.mkdir()
    (packaged / "train_config.json").write_text(json.dumps({"data": {"control_source": "robot_silhouette"}}))
    assert checkpoint_control_source(packaged) == "robot_silhouette"

    final = tmp_path / "final"
    final.mkdir()
    record = {"format_version": 1, "train": {"steps": 3, "config": {"data": {"control_source": "robot_silhouette"}}}}
    (final / "contactflow.json").write_text(json.dumps(record))
    assert checkpoint_control_source(final) == "robot_silhouette"

    (final / "contactflow.json").write_text(json.dumps({"format_version": 1}))
    assert checkpoint_control_source(final) == "contact_flow"  # no training record: a fresh contact-flow branch


def test_a_folder_that_is_no_checkpoint_is_refused_not_read_as_contact_flow(tmp_path):
    (tmp_path / "empty").mkdir()
    for path in (tmp_path / "missing", tmp_path / "empty"):
        with pytest.raises(FileFormatError, match="not a contactflow checkpoint"):
            checkpoint_control_source(path)
