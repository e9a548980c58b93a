"""Damaged datasets raise FileFormatError naming the file; the writer never clobbers data."""

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from contactflow.core.atomic import OutputError
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.data.lerobot import DatasetExistsError, LeRobotDataset, LeRobotWriter, write_dataset

EPISODES = "meta/episodes/chunk-000/file-000.parquet"


@pytest.fixture(scope="module")
def pristine(tmp_path_factory, make_episode):
    root = tmp_path_factory.mktemp("pristine") / "ds"
    write_dataset(root, [make_episode(T=5, seed=0), make_episode(T=6, seed=1)], fps=10)
    return root


@pytest.fixture
def dataset(pristine, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(pristine, root)
    return root


def _truncate(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def test_truncated_info_json_names_the_file(dataset):
    _truncate(dataset / "meta/info.json")
    with pytest.raises(FileFormatError, match="malformed JSON") as err:
        LeRobotDataset(dataset)
    assert err.value.path.endswith("meta/info.json")


def test_missing_info_json_names_the_file(dataset):
    (dataset / "meta/info.json").unlink()
    with pytest.raises(FileFormatError, match="not found") as err:
        LeRobotDataset(dataset)
    assert err.value.path.endswith("meta/info.json")


def test_unknown_codebase_version_is_refused(dataset):
    info = json.loads((dataset / "meta/info.json").read_text())
    info["codebase_version"] = "v1.6"
    (dataset / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(FileFormatError, match="unsupported codebase_version 'v1.6'"):
        LeRobotDataset(dataset)


def test_truncated_episodes_parquet_names_the_file(dataset):
    _truncate(dataset / EPISODES)
    with pytest.raises(FileFormatError) as err:
        LeRobotDataset(dataset)
    assert err.value.path.endswith(EPISODES)


def test_truncated_data_parquet_fails_when_the_episode_is_loaded(dataset):
    _truncate(dataset / "data/chunk-000/file-000.parquet", 0.7)
    ds = LeRobotDataset(dataset)  # metadata alone is intact
    with pytest.raises(FileFormatError) as err:
        ds.load_episode(0)
    assert err.value.path.endswith("data/chunk-000/file-000.parquet")


def test_foreign_bytes_as_tasks_parquet_name_the_file(dataset):
    (dataset / "meta/tasks.parquet").write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(FileFormatError) as err:
        LeRobotDataset(dataset)
    assert err.value.path.endswith("meta/tasks.parquet")


def test_missing_video_file_names_it(dataset):
    shutil.rmtree(dataset / "videos/observation.images.wrist")
    with pytest.raises(FileFormatError, match="video file not found") as err:
        LeRobotDataset(dataset).load_episode(0)
    assert "observation.images.wrist" in err.value.path


def test_malformed_sidecar_json_names_the_file(dataset):
    (dataset / "contactflow/episode_000001/episode.json").write_text("{")
    ds = LeRobotDataset(dataset)
    ds.load_episode(0)
    with pytest.raises(FileFormatError) as err:
        ds.load_episode(1)
    assert err.value.path.endswith("episode_000001/episode.json")


def test_truncated_depth_sidecar_fails_on_frame_access(dataset):
    _truncate(dataset / "contactflow/episode_000000/depth/exterior.npz", 0.6)
    depth = LeRobotDataset(dataset).load_episode(0).cameras["exterior"].depth
    with pytest.raises(FileFormatError) as err:
        depth.read_all()
    assert err.value.path.endswith("depth/exterior.npz")


def _rewrite_episodes(root, change):
    table = pq.read_table(root / EPISODES)
    rows = table.to_pylist()
    change(rows)
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), root / EPISODES)


def test_index_range_disagreeing_with_length_is_a_validation_error(dataset):
    _rewrite_episodes(dataset, lambda rows: rows[1].update(dataset_to_index=rows[1]["dataset_to_index"] + 2))
    with pytest.raises(ValidationError) as err:
        LeRobotDataset(dataset)
    assert err.value.field == "dataset_to_index - dataset_from_index"


def test_parquet_rows_disagreeing_with_the_episode_length_is_a_validation_error(dataset):
    def longer(rows):
        r = rows[1]
        r.update(length=7, dataset_to_index=r["dataset_to_index"] + 1)
        for key in [k for k in r if k.endswith("/to_timestamp")]:
            r[key] += 0.1

    _rewrite_episodes(dataset, longer)
    with pytest.raises(ValidationError) as err:
        LeRobotDataset(dataset).load_episode(1)
    assert err.value.field == "rows of episode 1"


def test_existing_dataset_is_not_overwritten_without_permission(pristine, tmp_path, make_episode):
    root = tmp_path / "ds"
    shutil.copytree(pristine, root)
    with pytest.raises(DatasetExistsError, match="overwrite=True"):
        LeRobotWriter(root, fps=10)
    assert len(LeRobotDataset(root)) == 2
    write_dataset(root, [make_episode(T=5, seed=7)], fps=10, overwrite=True)
    assert LeRobotDataset(root).episode_ids == ["synthetic_007"]
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_folder_that_is_not_a_dataset_is_never_replaced(tmp_path):
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "thesis.tex").write_text("precious")
    with pytest.raises(DatasetExistsError, match="not a LeRobot dataset"):
        LeRobotWriter(tmp_path / "home", fps=10, overwrite=True)
    assert (tmp_path / "home" / "thesis.tex").read_text() == "precious"


def test_unwritable_output_location_is_a_clear_error(tmp_path):
    (tmp_path / "a_file").write_text("")
    with pytest.raises(OutputError, match="a file is in the way"):
        LeRobotWriter(tmp_path / "a_file" / "ds", fps=10)


def test_exception_while_writing_leaves_the_old_dataset_and_no_debris(pristine, tmp_path, make_episode):
    root = tmp_path / "ds"
    shutil.copytree(pristine, root)
    with pytest.raises(RuntimeError), LeRobotWriter(root, fps=10, overwrite=True) as writer:
        writer.add_episode(make_episode(T=5, seed=3))
        raise RuntimeError("simulated crash")
    assert LeRobotDataset(root).episode_ids == ["synthetic_000", "synthetic_001"]
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_episode_that_does_not_match_the_dataset_is_refused(tmp_path, make_episode):
    with LeRobotWriter(tmp_path / "ds", fps=10) as writer:
        writer.add_episode(make_episode(T=5, seed=0))
        with pytest.raises(ValidationError) as err:
            writer.add_episode(make_episode(T=5, seed=1, fps=15.0))
        assert err.value.field == "fps"
        with pytest.raises(ValidationError) as err:
            writer.add_episode(make_episode(T=5, seed=0))
        assert err.value.field == "episode_id"
        other = make_episode(T=5, seed=2)
        del other.cameras["wrist"]
        with pytest.raises(ValidationError) as err:
            writer.add_episode(other)
        assert err.value.field == "cameras"
        assert writer.add_episode(make_episode(T=6, seed=3)) == 1  # refusals wrote nothing
    assert LeRobotDataset(tmp_path / "ds").episode_ids == ["synthetic_000", "synthetic_003"]


def test_camera_name_that_cannot_be_a_feature_key_is_refused(tmp_path, make_episode):
    ep = make_episode(T=5, seed=0)
    ep.cameras["wrist/left"] = ep.cameras.pop("wrist")
    with pytest.raises(ValidationError, match="wrist/left"), LeRobotWriter(tmp_path / "ds", fps=10) as w:
        w.add_episode(ep)
    assert not (tmp_path / "ds").exists()


def test_unknown_episode_id_is_a_validation_error(pristine):
    with pytest.raises(ValidationError, match="'nope'"):
        LeRobotDataset(pristine).load_episode("nope")
    with pytest.raises(IndexError):
        LeRobotDataset(pristine).load_episode(5)
    assert np.isfinite(LeRobotDataset(pristine).load_episode(-1).timestamps).all()


def test_bad_frames_or_metadata_are_refused_before_anything_is_written(tmp_path, make_episode):
    with LeRobotWriter(tmp_path / "ds", fps=10) as writer:
        ep = make_episode(T=5, seed=0)
        ep.cameras["wrist"].rgb = ep.cameras["wrist"].rgb.read_all().astype(np.float32)
        with pytest.raises(ValidationError, match="uint8"):
            writer.add_episode(ep)
        ep = make_episode(T=5, seed=0)
        ep.metadata["when"] = object()
        with pytest.raises(ValidationError) as err:
            writer.add_episode(ep)
        assert err.value.field == "metadata"
        assert writer.add_episode(make_episode(T=5, seed=0)) == 0  # the writer is still usable
    assert len(LeRobotDataset(tmp_path / "ds")) == 1
