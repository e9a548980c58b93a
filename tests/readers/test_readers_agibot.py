"""AgiBot World reader against the fixture in the release layout of the AgiBotWorld-Alpha card
(tests/fixtures/upstream/agibot: written to that layout by our script, not by AgiBot's tools)."""

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.data.readers import detect_format, open_dataset
from contactflow.extract.robot.kinematics import episode_kinematics

ROOT = Path(__file__).resolve().parents[1] / "fixtures" / "upstream" / "agibot" / "agibot_world"
TRUTH = json.loads((ROOT / "fixture_truth.json").read_text())
CAM = ROOT / "parameters" / "327" / "648642" / "parameters" / "camera"
H5 = ROOT / "proprio_stats" / "327" / "648642" / "proprio_stats.h5"


@pytest.fixture(scope="module")
def ep():
    return open_dataset(ROOT).load_episode("327/648642")


def test_detection_ids_lengths_and_language(ep):
    assert detect_format(ROOT) == "agibot"
    ds = open_dataset(ROOT)
    assert ds.episode_ids == ["327/648642", "327/648649"] and ds.episode_length(0) == 8
    assert ds.episode_length("327/648649") == 30
    assert ep.num_frames == 8 and ep.fps == 30.0
    np.testing.assert_allclose(ep.timestamps, np.arange(8) * 0.033333333, atol=1e-9)
    assert ep.language == "Pick up the red cube. The robot stands in front of a table with a red cube"
    assert ep.metadata["agibot"]["action_config"][0]["skill"] == "Pick"
    assert ep.metadata["agibot"]["cameras_not_read"] == ["head_center_fisheye"]
    assert sorted(ep.cameras) == ["hand_left", "head"]


def test_camera_calibration_is_camera_to_world_in_opencv_axes(ep):
    head = ep.cameras["head"]
    np.testing.assert_allclose(head.camera.K, TRUTH["K"])
    np.testing.assert_allclose(head.camera.T_world_cam, TRUTH["head_T_world_cam"])
    assert head.poses is None  # a static head camera
    uv, _ = head.camera.project(head.camera.world_to_cam(np.array([TRUTH["cube_center_world"]])))
    r, c, inside = head.camera.pixel_of(uv)
    px = head.rgb[0][r[0], c[0]]
    assert inside[0] and px[0] > 170 and px[1] < 90  # the cube center projects onto red pixels
    hand = ep.cameras["hand_left"]
    assert hand.poses is not None and hand.poses.shape == (8, 4, 4)
    for t in (0, 7):
        cam = hand.camera.with_pose(hand.poses[t])
        uv, _ = cam.project(cam.world_to_cam(np.array([TRUTH["cube_center_world"]])))
        r, c, inside = cam.pixel_of(uv)
        assert inside[0] and hand.rgb[t][r[0], c[0]][0] > 170


def test_head_depth_is_millimeters_to_meters(ep):
    head = ep.cameras["head"]
    z = np.asarray(head.depth[0])
    c = head.camera.world_to_cam(np.array([TRUTH["cube_center_world"]]))[0]
    uv, _ = head.camera.project(c[None])
    r, col, _ = head.camera.pixel_of(uv)
    assert c[2] - 0.06 < z[r[0], col[0]] < c[2]  # the cube's near face, in meters
    assert ep.cameras["hand_left"].depth is None


def test_robot_state_and_the_gripper_only_embodiment(ep, tmp_path, monkeypatch):
    """The episode without a grasp still reads; its robot is the registered gripper-only agibot_g1,
    posed from the recorded end pose (ee_pose = the flange moved to the assumed TCP, 0.095 m along z)."""
    monkeypatch.setenv("CONTACTFLOW_CACHE", str(tmp_path))
    r = ep.robot
    assert r.embodiment == "agibot_g1" and len(r.joint_names) == 14 and r.joint_names[7] == "right_joint_0"
    np.testing.assert_allclose(r.gripper_state, np.arange(8) / 7)  # right gripper 0 -> 120
    # quaternion (x, y, z, w) = (0, sin 45, 0, cos 45): 90 degrees about y, flange z along world +x
    np.testing.assert_allclose(r.ee_pose[0, :3, :3], [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(r.ee_pose[7, :3, 3], [0.55 + 0.095, 0.0, 0.1])  # flange (0.55, 0, 0.1) + TCP
    assert ep.metadata["agibot"]["flange_tcp_offset"] == [0.0, 0.0, 0.095]
    left = open_dataset(ROOT, arm="left", gripper_closed_at="min").load_episode(0)
    np.testing.assert_allclose(left.robot.gripper_state, np.ones(8))
    # left quaternion (1, 0, 0, 0): 180 degrees about y, flange z down
    np.testing.assert_allclose(left.robot.ee_pose[:, :3, 3], np.tile([0.5, 0.3, 0.3 - 0.095], (8, 1)), atol=1e-12)
    kin = episode_kinematics(r)
    assert kin.spec.gripper_only and sorted(kin.link_poses) == ["g1_gripper_base", "left_finger", "right_finger"]
    np.testing.assert_allclose(kin.tcp, r.ee_pose, atol=1e-12)  # the spec's TCP is the recorded one


def _copy(tmp_path) -> Path:
    shutil.copytree(ROOT, tmp_path / "ab")
    return tmp_path / "ab"


def test_bad_inputs_name_file_and_field(tmp_path):
    root = _copy(tmp_path)
    h5 = root / "proprio_stats" / "327" / "648642" / "proprio_stats.h5"
    with h5py.File(h5, "a") as f:
        del f["state/end/orientation"]
    with pytest.raises(FileFormatError, match=r"proprio_stats\.h5: missing dataset 'state/end/orientation'"):
        open_dataset(root).load_episode(0)
    shutil.copy(H5, h5)
    with h5py.File(h5, "a") as f:
        del f["state/effector/position"]
        f["state/effector/position"] = np.zeros((5, 2))
    with pytest.raises(ValidationError, match=r"proprio_stats\.h5: field 'state/effector/position': "
                                              r"expected shape \(8, 2\), found shape \(5, 2\)"):
        open_dataset(root).load_episode(0)
    shutil.copy(H5, h5)
    cam = root / "parameters" / "327" / "648642" / "parameters" / "camera"
    (cam / "head_extrinsic_params_aligned.json").write_text(json.dumps([{"extrinsic": {}}] * 8))
    with pytest.raises(ValidationError, match=r"head_extrinsic_params_aligned\.json.*\[0\]\.extrinsic"):
        open_dataset(root).load_episode(0)
    (cam / "head_extrinsic_params_aligned.json").write_text("[]")
    with pytest.raises(ValidationError, match=r"at least 8 per-frame extrinsics"):
        open_dataset(root).load_episode(0)
    (cam / "head_extrinsic_params_aligned.json").unlink()
    with pytest.raises(FileFormatError, match=r"camera 'head': missing head_intrinsic_params\.json or "
                                              r"head_extrinsic_params_aligned\.json"):
        open_dataset(root).load_episode(0)
    (cam / "hand_left_intrinsic_params.json").write_text(json.dumps({"intrinsic": {"fx": 1}}))
    with pytest.raises(ValidationError, match=r"intrinsic\.fx/fy/ppx/ppy"):
        from contactflow.data.readers.agibot import read_intrinsics
        read_intrinsics(cam / "hand_left_intrinsic_params.json")
    with pytest.raises(ValidationError, match="arm"):
        open_dataset(ROOT, arm="both")
    with pytest.raises(ValidationError, match="calibration"):
        open_dataset(ROOT, calibration="x.json")
