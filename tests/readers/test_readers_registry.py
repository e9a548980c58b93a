"""open_dataset recognizes each format on disk and returns its reader."""

import numpy as np
import pytest

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.data.lerobot import LeRobotDataset, write_dataset
from contactflow.data.readers.droid import DroidConfig, DroidLeRobotDataset, DroidRawDataset
from contactflow.data.readers.libero import CALIBRATION_FORMAT, LiberoDataset
from contactflow.data.readers.registry import detect_format, open_dataset

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def test_raw_droid_folder_or_its_parent_is_detected(tmp_path, fx):
    folder, cfg = fx.write_droid_episode(tmp_path)
    assert detect_format(folder) == "droid_raw" and detect_format(tmp_path) == "droid_raw"
    ds = open_dataset(tmp_path, config=DroidConfig(**cfg))
    assert isinstance(ds, DroidRawDataset) and ds.episode_ids == [fx.UUID]
    assert ds.load_episode(0).cameras["exterior_1_left"].calibrated


def test_lerobot_port_of_droid_is_told_apart_from_other_lerobot_datasets(tmp_path, fx):
    root, intrinsics = fx.write_droid_port(tmp_path / "port")
    assert detect_format(root) == "droid_lerobot"
    ds = open_dataset(root, config=DroidConfig(intrinsics_path=intrinsics))
    assert isinstance(ds, DroidLeRobotDataset) and len(ds) == 1
    assert ds.load_episode(0).robot.embodiment == "droid_panda_robotiq"
    plain = open_dataset(root, format="lerobot")  # forcing the generic reader still works
    assert isinstance(plain, LeRobotDataset) and plain.load_episode(0).robot is None


def test_libero_file_and_folder_are_detected(tmp_path, fx):
    path = fx.write_libero(tmp_path / "task_demo.hdf5")
    assert detect_format(path) == "libero" and detect_format(tmp_path) == "libero"
    ds = open_dataset(path)
    assert isinstance(ds, LiberoDataset) and ds.episode_ids == ["demo_0", "demo_1"]


def test_our_own_datasets_round_trip_a_libero_episode_with_its_calibration(tmp_path, fx):
    calibration = {"format": CALIBRATION_FORMAT, "version": 1, "cameras": {
        "agentview": {"K": [[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]], "width": 16, "height": 16,
                      "T_world_cam": [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 2.0], [0, 0, 0, 1]]}}}
    ep = open_dataset(fx.write_libero(tmp_path / "task.hdf5"), calibration=calibration).load_episode(0)
    out = write_dataset(tmp_path / "ours", [ep], fps=ep.fps)
    assert detect_format(out) == "contactflow"
    back = open_dataset(out).load_episode(0)
    assert back.cameras["agentview"].calibrated and not back.cameras["eye_in_hand"].calibrated
    np.testing.assert_allclose(back.cameras["agentview"].camera.K, ep.cameras["agentview"].camera.K)
    np.testing.assert_allclose(back.robot.gripper_state, ep.robot.gripper_state)
    assert back.language == "put the bowl on the plate"


def test_unknown_inputs_and_formats_raise(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(FileFormatError, match="not a recognized dataset file"):
        detect_format(tmp_path / "notes.txt")
    with pytest.raises(FileFormatError, match="not a recognized dataset folder"):
        detect_format(tmp_path)
    with pytest.raises(FileFormatError, match="not found"):
        open_dataset(tmp_path / "missing")
    with pytest.raises(ValidationError, match="format"):
        open_dataset(tmp_path, format="tfrecord")
    with pytest.raises(FileFormatError, match="not an RLDS dataset folder"):  # a format that is not this one
        open_dataset(tmp_path, format="rlds")


def test_a_raw_droid_episode_survives_writing_it_in_our_format(tmp_path, fx):
    folder, cfg = fx.write_droid_episode(tmp_path / "raw")
    ep = open_dataset(folder, config=DroidConfig(**cfg)).load_episode(0)
    back = open_dataset(write_dataset(tmp_path / "ours", [ep], fps=ep.fps)).load_episode(0)
    np.testing.assert_allclose(back.cameras["wrist_left"].poses, ep.cameras["wrist_left"].poses)
    np.testing.assert_allclose(back.cameras["exterior_1_left"].camera.K, ep.cameras["exterior_1_left"].camera.K)
    np.testing.assert_allclose(back.robot.ee_pose, ep.robot.ee_pose)
    assert back.episode_id == fx.UUID and back.success is True and back.robot.embodiment == "droid_panda_robotiq"
