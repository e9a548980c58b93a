"""Readers against files written by the upstream projects' own code (tests/fixtures/upstream).

The fixtures were made by lerobot 0.4.4 / 0.3.3 and by a real robosuite 1.4.1 environment
(scripts and README next to them); every expected number below is from those runs.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.transforms import pose_from_euler6
from contactflow.data.readers import detect_format, open_dataset

UP = Path(__file__).resolve().parents[1] / "fixtures" / "upstream"
LEROBOT = UP / "lerobot"
LIBERO = UP / "robosuite" / "libero"
DROID = UP / "robosuite" / "droid"
DROID_EPISODE = DROID / "FIXTURE" / "success" / "2023-07-18" / "Tue_Jul_18_10:00:00_2023"


def square_xy(episode, frame):  # as make_lerobot_fixtures.square_xy
    return 4 + 3 * frame, 6 + 10 * episode


@pytest.mark.parametrize("name, version", [("lerobot_v30_plain", "v3.0"), ("lerobot_v21_plain", "v2.1")])
def test_lerobot_written_dataset_reads_with_tasks_pixels_and_bounds(name, version):
    ds = open_dataset(LEROBOT / name)
    assert detect_format(LEROBOT / name) == "lerobot"
    assert ds.version == version and len(ds) == 2 and ds.fps == 10
    assert sorted(ds.tasks.values()) == ["pick up the red cube", "push the blue block to the left"]
    for e in (0, 1):
        ep = ds.load_episode(e)
        assert ep.num_frames == 12
        assert ep.language == ["pick up the red cube", "push the blue block to the left"][e]
        assert ep.metadata["calibrated"] is False  # lerobot stores no camera model
        for cam, frame_of in (("front", lambda t: t), ("wrist", lambda t: 11 - t)):  # video (AV1) and PNG
            for t in (0, 5, 11):
                img = np.asarray(ep.cameras[cam].rgb[t]).astype(int)
                x, y = square_xy(e, frame_of(t))
                inside = img[y + 2:y + 10, x + 2:x + 10].mean()
                mask = np.ones(img.shape[:2], bool)
                mask[max(0, y - 2):y + 14, max(0, x - 2):x + 14] = False
                assert inside > 235 and img[mask].mean() < 40, (cam, t, inside, img[mask].mean())
        cols = ds.read_columns(e)
        np.testing.assert_allclose(cols["observation.state"][:, -1], np.arange(12) / 11.0, atol=1e-6)


def test_lerobot_droid_port_needs_intrinsics_and_then_matches_the_ported_extrinsics(tmp_path):
    root = LEROBOT / "lerobot_v30_droid_port"
    assert detect_format(root) == "droid_lerobot"
    with pytest.raises(ValidationError, match="intrinsics.json"):
        open_dataset(root).load_episode(0)
    from contactflow.data.readers.droid import DroidConfig

    intr = tmp_path / "intrinsics.json"
    intr.write_text(json.dumps({"*": {"exterior_1_left": [520.0, 640.0, 520.0, 360.0],
                                      "exterior_2_left": [520.0, 640.0, 520.0, 360.0]}}))
    ds = open_dataset(root, config=DroidConfig(intrinsics_path=intr))
    truth = json.loads((root / "fixture_truth.json").read_text())["extrinsics"]
    for e in (0, 1):
        with pytest.warns(UserWarning):
            ep = ds.load_episode(e)
        assert ep.success is (e == 0)
        assert ep.language == ["put the marker in the cup", "close the drawer"][e]
        cam = ep.cameras["exterior_1_left"]
        assert cam.calibrated and (cam.camera.width, cam.camera.height) == (160, 90)
        np.testing.assert_allclose(cam.camera.T_world_cam, pose_from_euler6(truth["exterior_1_left"][e]), atol=1e-5)
        assert cam.camera.K[0, 0] == pytest.approx(520.0 / 8)  # 1280x720 intrinsics scaled to 160x90
        assert not ep.cameras["wrist_left"].calibrated  # a constant extrinsic for a moving camera is not used
        assert ep.robot.joint_positions.shape == (10, 8)  # 7 arm joints + the 2F-85 finger_joint


def test_libero_file_from_robosuite_ee_pose_is_the_grip_site_and_wrist_camera_follows_it():
    ds = open_dataset(LIBERO / "lift_demo.hdf5", calibration=LIBERO / "calibration.json")
    assert detect_format(LIBERO / "lift_demo.hdf5") == "libero"
    ep = ds.load_episode(0)
    truth = np.load(DROID / "fixture_truth.npz")
    T_world_base = ep.robot.T_world_base
    T_world_site = T_world_base @ truth["T_base_grip_site"]
    # position and orientation of the grip site (ee_states' axis-angle alone is the right_hand body's)
    np.testing.assert_allclose(ep.robot.ee_pose[:, :3, 3], T_world_site[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(ep.robot.ee_pose[:, :3, :3], T_world_site[:, :3, :3], atol=1e-5)
    # the calibrated wrist camera, composed per frame, is where robosuite put it (DROID h5 of the same run)
    h5py = pytest.importorskip("h5py")
    with h5py.File(DROID_EPISODE / "trajectory.h5", "r") as f:
        wrist = f["observation/camera_extrinsics/13062452_left"][()]
    poses = ep.cameras["eye_in_hand"].poses
    for t in (0, 20, 47):  # to 1 mm / 1e-3 (a wrong ee orientation is 90 degrees and ~5 cm off)
        np.testing.assert_allclose(poses[t], T_world_base @ pose_from_euler6(wrist[t]), atol=1e-3)
    assert ep.language == "lift the red cube" and ep.fps == 20 and ep.success is True
    # robosuite resets the fingers half open (state 0.48), the policy opens them, then closes them on the cube
    # (final state 0.39)
    assert ep.robot.gripper_state[:24].min() < 0.05 and ep.robot.gripper_state[-1] > 0.35


def test_libero_images_read_upright_match_robosuites_camera_model():
    """The stored agentview depth, flipped as the reader flips RGB, puts table pixels on the table plane."""
    h5py = pytest.importorskip("h5py")
    meas = json.loads((LIBERO / "measurements.json").read_text())
    best = min(meas["cube_top_depth_error_m_by_view"], key=meas["cube_top_depth_error_m_by_view"].get)
    assert best == "vflip"
    ds = open_dataset(LIBERO / "lift_demo.hdf5")
    with h5py.File(LIBERO / "lift_demo.hdf5", "r") as f:
        raw = f["data/demo_0/obs/agentview_rgb"][3]
    np.testing.assert_array_equal(np.asarray(ds.load_episode(0).cameras["agentview"].rgb[3]), raw[::-1])


def test_droid_raw_written_with_write_dict_to_hdf5_reads_calibrated_from_the_trajectory():
    from contactflow.data.readers.droid import DroidConfig

    assert detect_format(DROID) == "droid_raw"
    truth = np.load(DROID / "fixture_truth.npz")
    ds = open_dataset(DROID, config=DroidConfig(intrinsics_size=(128, 72),
                                                tcp_offset=tuple(truth["T_flange_grip_site"][:3, 3])))
    assert len(ds) == 1
    ep = ds.load_episode(0)
    assert ep.num_frames == 48 and ep.success is True and ep.language == "lift the red cube"
    np.testing.assert_allclose(ep.robot.ee_pose[:, :3, 3], truth["T_base_grip_site"][:, :3, 3], atol=1e-5)
    ext = ep.cameras["exterior_1_left"]
    assert ext.calibrated and ext.camera.width == 128 and ext.camera.height == 72
    # K from /observation/camera_intrinsics/<serial>_left (T, 3, 3) as RobotEnv records it
    assert ext.camera.K[0, 2] == pytest.approx(63.5)
    wrist = ep.cameras["wrist_left"]
    assert wrist.poses is not None and wrist.poses.shape == (48, 4, 4)
    # the true depth of the first frame, unprojected with this camera: the table pixels (depth < 1.2 m in the
    # lower rows; beyond it is the floor) lie on one horizontal plane in the base frame
    depth = truth["depth_ext1_left"][0].astype(np.float64)
    K = ext.camera.K
    v, u = np.mgrid[48:72, 0:128]
    d = depth[48:72]
    keep = d < 1.2
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d, np.ones_like(d)], -1)[keep]
    z = (pts @ ext.camera.T_world_cam.T)[:, 2]
    assert keep.mean() > 0.5 and np.std(z) < 0.005, (keep.mean(), np.std(z))


def test_libero_depth_with_the_calibrations_depth_planes_puts_the_table_at_its_height():
    ds = open_dataset(LIBERO / "lift_demo.hdf5", calibration=LIBERO / "calibration.json")
    cam = ds.load_episode(0).cameras["agentview"]
    d = np.asarray(cam.depth[0], np.float64)
    K, T = cam.camera.K, cam.camera.T_world_cam
    v, u = np.mgrid[0:d.shape[0], 0:d.shape[1]]
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d, np.ones_like(d)], -1).reshape(-1, 4)
    z = (pts @ T.T)[:, 2]
    assert np.mean(np.abs(z - 0.8) < 0.005) > 0.7  # robosuite Lift's table top is at z = 0.8 m (table_offset)
    assert open_dataset(LIBERO / "lift_demo.hdf5").load_episode(0).cameras["agentview"].depth is None  # no planes


def test_image_transform_flips_every_frame_and_is_recorded():
    plain = open_dataset(LEROBOT / "lerobot_v30_plain").load_episode(0)
    ds = open_dataset(LEROBOT / "lerobot_v30_plain", image_transform="hflip")
    ep = ds.load_episode(0)
    assert ep.metadata["image_transform"] == "hflip" and len(ds) == 2 and ds.fps == 10
    flipped = np.asarray(plain.cameras["wrist"].rgb[4])[:, ::-1]
    np.testing.assert_array_equal(np.asarray(ep.cameras["wrist"].rgb[4]), flipped)
    with pytest.raises(ValidationError, match="image_transform"):
        open_dataset(LEROBOT / "lerobot_v30_plain", image_transform="rot90")
    with pytest.raises(FileFormatError, match="cal.json: file not found"):  # LeRobot takes a calibration file
        open_dataset(LEROBOT / "lerobot_v30_plain", calibration="cal.json")


def test_lerobot_written_dataset_takes_a_calibration_per_camera_and_rejects_what_it_cannot_use(tmp_path):
    root, user = LEROBOT / "lerobot_v30_plain", LEROBOT / "user_inputs"
    cal = json.loads((user / "calibration.json").read_text())
    ep = open_dataset(root, calibration=user / "calibration.json").load_episode(0)
    front = ep.cameras["front"]
    assert front.calibrated and not ep.cameras["wrist"].calibrated  # only the camera the file names
    np.testing.assert_allclose(front.camera.K, cal["cameras"]["front"]["K"])
    np.testing.assert_allclose(front.camera.T_world_cam, cal["cameras"]["front"]["T_world_cam"])
    assert ep.metadata["uncalibrated_cameras"] == ["wrist"] and ep.metadata["calibrated"] is False

    def bad(edit):
        c = json.loads(json.dumps(cal))
        edit(c["cameras"])
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(c))
        return path

    cases = {"cameras.frnt": lambda cams: cams.update(frnt=cams.pop("front")),  # a typo
             "T_ee_cam": lambda cams: cams["front"].update(T_ee_cam=cams["front"].pop("T_world_cam")),
             "depth_near": lambda cams: cams["front"].update(depth_near=0.01, depth_far=5.0)}
    for field, edit in cases.items():
        path = bad(edit)
        with pytest.raises(ValidationError, match=field) as info:
            open_dataset(root, calibration=path).load_episode(0)
        assert str(path) in str(info.value)
    with pytest.raises(ValidationError, match="DROID only"):
        open_dataset(root, intrinsics_size="128x72")
    with pytest.raises(ValidationError, match="WIDTHxHEIGHT"):
        open_dataset(DROID, intrinsics_size="128")
    with pytest.raises(ValidationError, match="embodiment"):
        open_dataset(DROID, embodiment="no_such_robot")
