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


def test_packaging_averages_a_lineage_and_refuses_another_codec_or_control(tmp_path):
    import shutil

    import torch

    from contactflow.cli.main import main
    from contactflow.core.errors import ValidationError
    from contactflow.model.world_model import ContactFlowWorldModel

    first = ContactFlowWorldModel.from_preset("tiny", seed=0)
    first.save_pretrained(tmp_path / "a")
    later = ContactFlowWorldModel.from_pretrained(tmp_path / "a")  # the same codec, other network weights
    with torch.no_grad():
        for net in (later.transformer, later.branch):
            for p in net.parameters():
                p.add_(torch.randn_like(p))
    later.save_pretrained(tmp_path / "b")
    assert main(["demo-model", "package", "--final", str(tmp_path / "b"), "--dest", str(tmp_path / "avg"),
                 "--average", str(tmp_path / "a")]) == 0
    back = ContactFlowWorldModel.from_pretrained(tmp_path / "avg")
    for name in ("transformer", "branch"):
        mean = {k: (v + getattr(later, name).state_dict()[k]) / 2 for k, v in getattr(first, name).state_dict().items()}
        got = getattr(back, name).state_dict()
        assert all(torch.equal(got[k], v.half().float()) for k, v in mean.items())  # stored in float16
    assert not torch.equal(back.transformer.proj_out.weight, later.transformer.proj_out.weight.half().float())
    record = json.loads((tmp_path / "avg" / "contactflow.json").read_text())["packaged"]
    assert record["averaged_with"] == [f"{tmp_path.name}/a"]

    from contactflow.model.checkpoint import package_model
    ContactFlowWorldModel.from_preset("tiny", seed=9).save_pretrained(tmp_path / "other_codec")
    with pytest.raises(ValidationError, match="codec"):
        package_model(tmp_path / "b", tmp_path / "x", average=(tmp_path / "other_codec",))
    shutil.copytree(tmp_path / "a", tmp_path / "silhouette")
    silhouette_config = {"data": {"control_source": "robot_silhouette"}}
    (tmp_path / "silhouette" / "train_config.json").write_text(json.dumps(silhouette_config))
    with pytest.raises(ValidationError, match="control"):
        package_model(tmp_path / "b", tmp_path / "x", average=(tmp_path / "silhouette",))
