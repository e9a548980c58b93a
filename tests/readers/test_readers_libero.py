"""LIBERO HDF5 demonstrations -> Episodes (flipped images, normalized gripper, user calibration)."""

import numpy as np
import pytest

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.data.readers.libero import (
    CALIBRATION_FORMAT,
    LiberoDataset,
    base_pose_from_mjcf,
    gripper_state_from_fingers,
    read_calibration,
)

DOWN = [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 2.0], [0, 0, 0, 1]]  # 2 m up, looking down


def calibration(**agentview):
    return {"format": CALIBRATION_FORMAT, "version": 1, "cameras": {
        "agentview": {"K": [[20.0, 0, 8.0], [0, 20.0, 8.0], [0, 0, 1]], "width": 16, "height": 16,
                      "T_world_cam": DOWN, "pixel_origin": "corner", **agentview},
        "eye_in_hand_rgb": {"K": [[40.0, 0, 15.5], [0, 40.0, 15.5], [0, 0, 1]], "width": 32, "height": 32,
                            "T_ee_cam": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.05], [0, 0, 0, 1]]}}}


def test_images_are_flipped_upright(tmp_path, fx):
    ds = LiberoDataset(fx.write_libero(tmp_path / "task.hdf5"))
    ep = ds.load_episode(1)
    rgb = ep.cameras["agentview"].rgb
    for t in range(fx.LIBERO_T):
        assert rgb[t][0, 0, 0] == 15 * 10 + t  # the stored last row is the top row
        assert rgb[t][15, 0, 0] == t
        assert rgb[t][0, 0, 1] == 2  # demo_1's agentview
    assert ep.metadata["libero"]["images_flipped"] is True


def test_opencv_convention_files_are_not_flipped(tmp_path, fx):
    ep = LiberoDataset(fx.write_libero(tmp_path / "task.hdf5", convention="opencv")).load_episode(0)
    assert ep.cameras["agentview"].rgb[2][0, 0, 0] == 2


def test_gripper_state_normalizes_finger_gap_of_robosuite_panda(tmp_path, fx):
    ep = LiberoDataset(fx.write_libero(tmp_path / "task.hdf5")).load_episode(0)
    np.testing.assert_allclose(ep.robot.gripper_width, [0.08, 0.04, 0.01, 0.0])
    np.testing.assert_allclose(ep.robot.gripper_state, [0.0, 0.5, 0.875, 1.0])
    state, _ = gripper_state_from_fingers(np.array([[0.045, -0.045]]))  # past the range: clipped
    assert state[0] == 0.0


def test_language_fps_success_and_robot_come_from_the_file(tmp_path, fx):
    ds = LiberoDataset(fx.write_libero(tmp_path / "task.hdf5"))
    assert ds.episode_ids == ["demo_0", "demo_1"]
    ep = ds.load_episode("demo_0")
    assert ep.language == "put the bowl on the plate" and ep.fps == 20.0 and ep.success is True
    assert ep.robot.joint_positions.shape == (fx.LIBERO_T, 8)  # 7 arm joints + finger joint 1
    # ee_states: position (0.1 t, 0, 1) and axis-angle (pi, 0, 0), the right_hand body's orientation; the
    # grip site is turned -90 degrees about the body's z (RIGHT_HAND_TO_GRIP_SITE)
    np.testing.assert_allclose(ep.robot.ee_pose[3, :3, 3], [0.3, 0.0, 1.0])
    hand_to_site = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]
    np.testing.assert_allclose(ep.robot.ee_pose[0, :3, :3], np.diag([1.0, -1.0, -1.0]) @ hand_to_site, atol=1e-12)


def test_robot_base_pose_is_taken_from_the_model_file(tmp_path, fx):
    ep = LiberoDataset(fx.write_libero(tmp_path / "task.hdf5")).load_episode(0)
    T = ep.robot.T_world_base
    np.testing.assert_allclose(T[:3, 3], [-0.66, 0.0, 0.912])
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)  # 90 deg about z
    assert base_pose_from_mjcf("<mujoco><worldbody/></mujoco>") is None


def test_without_calibration_cameras_are_uncalibrated(tmp_path, fx):
    ep = LiberoDataset(fx.write_libero(tmp_path / "task.hdf5")).load_episode(0)
    assert not ep.cameras["agentview"].calibrated and ep.metadata["calibrated"] is False
    with pytest.raises(ValidationError, match="nominal"):
        ep.cameras["agentview"].require_calibration("projection")


def test_calibrated_static_camera_projects_a_world_point_by_hand(tmp_path, fx):
    ep = LiberoDataset(fx.write_libero(tmp_path / "task.hdf5"), calibration=calibration()).load_episode(0)
    cam = ep.cameras["agentview"].require_calibration("the test")
    np.testing.assert_allclose(cam.K[:2, 2], [7.5, 7.5])  # robosuite's W/2 principal point, corner origin
    uv, z = cam.project(cam.world_to_cam(np.array([[0.1, 0.2, 1.0]])))
    np.testing.assert_allclose(uv, [[20 * 0.1 + 7.5, 20 * -0.2 + 7.5]])
    np.testing.assert_allclose(z, [1.0])


def test_wrist_camera_moves_with_the_end_effector_and_is_rescaled(tmp_path, fx):
    ep = LiberoDataset(fx.write_libero(tmp_path / "task.hdf5"), calibration=calibration()).load_episode(0)
    wrist = ep.cameras["eye_in_hand"]
    assert wrist.poses.shape == (fx.LIBERO_T, 4, 4)
    # T_ee_cam is 5 cm along the ee z axis, which points down (ee rotation pi about x)
    np.testing.assert_allclose(wrist.poses[:, :3, 3], [[0.1 * t, 0.0, 0.95] for t in range(fx.LIBERO_T)], atol=1e-12)
    np.testing.assert_allclose(wrist.camera.K, [[20, 0, 7.5], [0, 20, 7.5], [0, 0, 1]])  # 32x32 -> 16x16


def test_calibration_must_say_whether_a_camera_is_static_or_on_the_hand(tmp_path):
    bad = calibration(T_ee_cam=np.eye(4).tolist())
    with pytest.raises(ValidationError, match="exactly one of T_world_cam"):
        read_calibration(bad)
    with pytest.raises(FileFormatError, match="not a camera calibration"):
        read_calibration({"cameras": {}})
    with pytest.raises(ValidationError, match=r"cameras\.agentview\.K"):
        read_calibration(calibration(K=[[0, 0, 8], [0, 20, 8], [0, 0, 1]]))


def test_missing_dataset_names_file_and_field(tmp_path, fx):
    path = fx.write_libero(tmp_path / "task.hdf5", drop="obs/gripper_states")
    with pytest.raises(FileFormatError, match=r"task\.hdf5.*/data/demo_0/obs/gripper_states"):
        LiberoDataset(path).load_episode(0)


def test_wrong_length_names_the_field(tmp_path, fx):
    path = fx.write_libero(tmp_path / "task.hdf5", gripper_len=3)
    with pytest.raises(ValidationError, match=r"/data/demo_0/obs/gripper_states.*\(4, 2\)"):
        LiberoDataset(path).load_episode(0)


def test_a_folder_of_task_files_prefixes_ids_with_the_file(tmp_path, fx):
    fx.write_libero(tmp_path / "a_task_demo.hdf5")
    fx.write_libero(tmp_path / "b_task_demo.hdf5")
    ds = LiberoDataset(tmp_path)
    assert ds.episode_ids == ["a_task_demo/demo_0", "a_task_demo/demo_1", "b_task_demo/demo_0", "b_task_demo/demo_1"]
    assert ds.load_episode("b_task_demo/demo_1").episode_id == "b_task_demo/demo_1"
