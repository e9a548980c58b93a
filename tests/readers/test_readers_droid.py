"""Raw DROID episode folders -> calibrated Episodes."""

import json

import numpy as np
import pytest

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.data.readers.droid import (
    EMBODIMENT,
    PANDA_JOINT_NAMES,
    ROBOTIQ_2F85_MAX_WIDTH,
    DroidConfig,
    DroidRawDataset,
    intrinsics_from_droid,
    read_droid_episode,
)


def load(tmp_path, fx, **kwargs):
    config_kw = kwargs.pop("config", {})
    folder, cfg = fx.write_droid_episode(tmp_path, **kwargs)
    return read_droid_episode(folder, DroidConfig(**{**cfg, **config_kw})), folder


def test_known_base_point_projects_where_computed_by_hand(tmp_path, fx):
    ep, _ = load(tmp_path, fx)
    cam = ep.cameras["exterior_1_left"].require_calibration("the test")
    # camera 1 m above (0.5, 0, 0) looking down: (0.6, 0.1, 0) is at x=0.1, y=-0.1, z=1 in the camera
    p_cam = cam.world_to_cam(np.array([[0.6, 0.1, 0.0]]))
    np.testing.assert_allclose(p_cam, [[0.1, -0.1, 1.0]], atol=1e-12)
    uv, z = cam.project(p_cam)
    np.testing.assert_allclose(uv, [[100 * 0.1 + 16, 80 * -0.1 + 12]], atol=1e-9)  # (26, 4)
    assert ep.cameras["exterior_1_left"].is_static


def test_intrinsics_json_order_is_fx_cx_fy_cy():
    K = intrinsics_from_droid([100.0, 16.0, 80.0, 12.0])
    np.testing.assert_array_equal(K, [[100, 0, 16], [0, 80, 12], [0, 0, 1]])
    np.testing.assert_array_equal(intrinsics_from_droid(K), K)


def test_intrinsics_given_at_another_resolution_are_rescaled_with_pixel_centers(tmp_path, fx):
    ep, _ = load(tmp_path, fx)
    K = ep.cameras["exterior_2_left"].camera.K  # [200, 32, 160, 24] at 64x48 -> frames of 32x24
    np.testing.assert_allclose(K, [[100, 0, (32 + 0.5) * 0.5 - 0.5], [0, 80, (24 + 0.5) * 0.5 - 0.5], [0, 0, 1]])


def test_stereo_recording_gives_its_left_half(tmp_path, fx):
    ep, _ = load(tmp_path, fx)
    stream = ep.cameras["exterior_2_left"]
    assert stream.rgb.frame_shape == (fx.H, fx.W, 3)
    frame = stream.rgb[2].astype(int)
    assert frame[..., 0].mean() > 180 and frame[..., 2].mean() < 60  # red left view, not the blue right


def test_wrist_camera_follows_the_per_step_extrinsics(tmp_path, fx):
    ep, _ = load(tmp_path, fx)
    wrist = ep.cameras["wrist_left"]
    assert wrist.poses.shape == (fx.T, 4, 4) and not wrist.is_static
    np.testing.assert_allclose(wrist.poses[:, :3, 3][:, 2], 0.35 - 0.01 * np.arange(fx.T))
    np.testing.assert_allclose(wrist.camera.K, [[20, 0, 7.5], [0, 20, 5.5], [0, 0, 1]])  # bare list at 64x48


def test_wrist_pose_is_composed_from_the_recorded_gripper_offset_when_per_step_poses_are_absent(tmp_path, fx):
    wrist_key = f"observation/camera_extrinsics/{fx.SERIALS['wrist']}_left"
    ep, _ = load(tmp_path, fx, drop=wrist_key, extra={f"{wrist_key}_gripper_offset": np.tile(
        [0.0, 0.0, 0.05, 0.0, 0.0, 0.0], (fx.T, 1))})
    wrist = ep.cameras["wrist_left"]
    assert wrist.calibrated
    # flange at z = 0.3 - 0.01 t pointing down: 5 cm along its z axis is 5 cm lower
    np.testing.assert_allclose(wrist.poses[:, 2, 3], 0.3 - 0.01 * np.arange(fx.T) - 0.05, atol=1e-12)
    with pytest.warns(UserWarning, match="wrist_left"):
        bare, _ = load(tmp_path / "b", fx, drop=wrist_key)
    assert not bare.cameras["wrist_left"].calibrated


def test_zero_filled_raw_extrinsics_leave_the_camera_uncalibrated(tmp_path, fx):
    override = tmp_path / "cam2base_extrinsics.json"
    override.write_text(json.dumps({fx.UUID: {fx.SERIALS["ext2"]: [0.0] * 6}}))
    with pytest.warns(UserWarning, match=r"exterior_2_left.*uncalibrated"):
        ep, _ = load(tmp_path, fx, config={"extrinsics_path": override})
    assert not ep.cameras["exterior_2_left"].calibrated and ep.cameras["exterior_1_left"].calibrated
    assert ep.metadata["calibrated"] is False


def test_ee_pose_is_the_flange_moved_to_the_robotiq_tcp(tmp_path, fx):
    ep, _ = load(tmp_path, fx)
    # flange at (0.4, 0, 0.3) pointing down (rotation pi about x): the TCP is 0.1493 m lower
    np.testing.assert_allclose(ep.robot.ee_pose[0, :3, 3], [0.4, 0.0, 0.3 - 0.1493], atol=1e-12)
    ep2, _ = load(tmp_path / "b", fx, config={"tcp_offset": (0.0, 0.0, 0.0)})
    np.testing.assert_allclose(ep2.robot.ee_pose[0, :3, 3], [0.4, 0.0, 0.3], atol=1e-12)


def test_robot_track_gripper_joints_and_embodiment(tmp_path, fx):
    ep, _ = load(tmp_path, fx)
    r = ep.robot
    np.testing.assert_allclose(r.gripper_state, [0.0, 0.25, 0.5, 1.0, 1.0])  # 1.004 is encoder noise
    np.testing.assert_allclose(r.gripper_width, (1 - r.gripper_state) * ROBOTIQ_2F85_MAX_WIDTH)
    # the 7 arm joints, then the 2F-85's finger_joint set from gripper_position through the linkage
    assert r.joint_names == PANDA_JOINT_NAMES + ("finger_joint",) and r.joint_positions.shape == (fx.T, 8)
    assert r.joint_positions[0, 7] == 0.0 and r.joint_positions[3, 7] == pytest.approx(0.8044, abs=1e-3)
    assert r.embodiment == EMBODIMENT
    np.testing.assert_array_equal(r.T_world_base, np.eye(4))


def test_language_success_and_id_come_from_the_metadata(tmp_path, fx):
    ep, _ = load(tmp_path, fx)
    assert ep.episode_id == fx.UUID and ep.fps == 15.0 and ep.num_frames == fx.T
    assert ep.language == "put the marker in the cup" and ep.success is True
    assert ep.metadata["calibrated"] is True and ep.metadata["droid"]["serials"]["wrist_left"] == fx.SERIALS["wrist"]
    failed, _ = load(tmp_path / "f", fx, success_dir=False)
    assert failed.success is False


def test_success_falls_back_to_the_success_folder_in_the_path(tmp_path, fx):
    folder, cfg = fx.write_droid_episode(tmp_path)
    meta_path = next(folder.glob("metadata_*.json"))
    meta = json.loads(meta_path.read_text())
    del meta["success"]
    meta_path.write_text(json.dumps(meta))
    assert read_droid_episode(folder, DroidConfig(**cfg)).success is True


def test_language_annotations_file_overrides_current_task(tmp_path, fx):
    notes = tmp_path / "droid_language_annotations.json"
    notes.write_text(json.dumps({fx.UUID: {"language_instruction1": "drop the marker into the mug",
                                            "language_instruction2": "marker in cup"}}))
    ep, _ = load(tmp_path, fx, config={"language_path": notes})
    assert ep.language == "drop the marker into the mug"
    assert ep.metadata["droid"]["instructions"] == ["drop the marker into the mug", "marker in cup"]


def test_cam2base_extrinsics_override_the_recorded_ones(tmp_path, fx):
    override = tmp_path / "cam2base_extrinsics.json"
    override.write_text(json.dumps({fx.UUID: {fx.SERIALS["ext1"]: [1.0, 2.0, 3.0, 0.0, 0.0, 0.0],
                                              "quality": "ok"}}))
    ep, _ = load(tmp_path, fx, config={"extrinsics_path": override})
    np.testing.assert_allclose(ep.cameras["exterior_1_left"].camera.T_world_cam[:3, 3], [1, 2, 3])


def test_missing_trajectory_field_names_file_and_field(tmp_path, fx):
    with pytest.raises(FileFormatError, match=r"trajectory\.h5.*observation/robot_state/cartesian_position"):
        load(tmp_path, fx, drop="observation/robot_state/cartesian_position")


def test_arrays_of_different_lengths_raise_naming_the_field(tmp_path, fx):
    with pytest.raises(ValidationError, match="gripper_position") as err:
        load(tmp_path, fx, joints_len=4)
    assert "trajectory.h5" in str(err.value)


def test_missing_intrinsics_raise_naming_camera_and_file(tmp_path, fx):
    with pytest.raises(ValidationError, match=f"intrinsics.*{fx.SERIALS['ext1']}") as err:
        load(tmp_path, fx, with_intrinsics=False)
    assert "intrinsics.json" in str(err.value)


def test_missing_intrinsics_can_be_allowed_and_mark_the_camera_uncalibrated(tmp_path, fx):
    with pytest.warns(UserWarning, match="uncalibrated"):
        ep, _ = load(tmp_path, fx, with_intrinsics=False, config={"require_intrinsics": False})
    stream = ep.cameras["exterior_1_left"]
    assert not stream.calibrated and ep.metadata["uncalibrated_cameras"] == ["exterior_1_left"]
    with pytest.raises(ValidationError, match="nominal"):
        stream.require_calibration("projection")


def test_recording_shorter_than_the_trajectory_raises(tmp_path, fx):
    with pytest.raises(ValidationError, match=r"\.mp4"):
        load(tmp_path, fx, video_frames=3)


def test_dataset_finds_episode_folders_below_a_root(tmp_path, fx):
    folder, cfg = fx.write_droid_episode(tmp_path)
    ds = DroidRawDataset(tmp_path, DroidConfig(**cfg))
    assert len(ds) == 1 and ds.episode_ids == [fx.UUID]
    assert ds.load_episode(fx.UUID).num_frames == fx.T
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileFormatError, match="no DROID episode"):
        DroidRawDataset(tmp_path / "empty")
