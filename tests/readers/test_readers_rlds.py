"""RLDS (TFDS TFRecord) datasets read without TensorFlow, against files tensorflow-datasets wrote.

tests/fixtures/upstream/rlds/make_rlds_fixtures.py (tensorflow-datasets 4.9.10) made
``libero_spatial_no_noops`` from the robosuite LIBERO fixture (images rotated 180 degrees, as
OpenVLA does) and ``droid_100`` from the robosuite DROID-layout fixture; fixture_truth.json says
which source frames each episode holds. Images are JPEG: pixels are compared within JPEG's loss,
and against the other orientations, which must be far off.
"""

import json
import re
import shutil
import warnings

import numpy as np
import pytest

from contactflow.cli.main import main
from contactflow.core.camera import Camera
from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.core.io import save_flow
from contactflow.core.transforms import pose_from_euler6
from contactflow.core.video import read_video
from contactflow.data.readers import detect_format, open_dataset
from contactflow.data.readers.droid import DroidConfig, DroidRawDataset
from contactflow.data.readers.libero import LiberoDataset
from contactflow.data.readers.registry import episode_length
from contactflow.data.readers.rlds import (
    RldsDataset,
    RldsDroidDataset,
    RldsLiberoDataset,
    TFRecordShard,
    crc32c,
    masked_crc32c,
    read_features,
)
from tests_paths import UPSTREAM

RLDS = UPSTREAM / "rlds"
LIBERO_RLDS = RLDS / "libero_spatial_no_noops"
DROID_RLDS = RLDS / "droid_100"
TRUTH = json.loads((RLDS / "fixture_truth.json").read_text())
LIBERO_H5 = UPSTREAM / "robosuite" / "libero" / "lift_demo.hdf5"
DROID_RAW = UPSTREAM / "robosuite" / "droid"
SHARD = "{0}/1.0.0/{0}-train.tfrecord-00000-of-00001"
JPEG_MEAN_ERR = 1.5  # mean |difference| of a JPEG frame and its source, gray levels (measured: 0.6-0.95)


def mean_abs(a, b) -> float:
    return float(np.mean(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))


def source_index(ep) -> int:
    """The source episode a fixture episode was cut from (its file_path ends in #demo_<e> / #ep<e>)."""
    path = ep.metadata["rlds"]["episode_metadata"]["file_path"]
    return int(re.search(r"#(?:demo_|ep)(\d+)$", path).group(1))


@pytest.fixture(scope="module")
def hdf5_episode():
    return LiberoDataset(LIBERO_H5).load_episode(0)


@pytest.fixture(scope="module")
def raw_droid_episode():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return DroidRawDataset(DROID_RAW, DroidConfig(intrinsics_size=(128, 72))).load_episode(0)


def copy_fixture(tmp_path, src=LIBERO_RLDS):
    dst = tmp_path / src.name
    shutil.copytree(src, dst)
    return dst


# ---------------------------------------------------------------------- framing, checksums
def test_crc32c_known_values_and_the_tfrecord_headers_tensorflow_wrote():
    assert crc32c(b"123456789") == 0xE3069283  # the iSCSI check value
    assert crc32c(b"") == 0 and crc32c(bytes(32)) == 0x8A9136AA  # RFC 3720 B.4: 32 bytes of zeros
    rng = np.random.default_rng(0)
    data = rng.integers(0, 256, 300_001, dtype=np.uint8).tobytes()  # the vectorized path: lanes + a tail
    c = 0xFFFFFFFF
    for b in data[:5000]:  # a bitwise reference on a prefix
        c ^= b
        for _ in range(8):
            c = (c >> 1) ^ (0x82F63B78 if c & 1 else 0)
    assert crc32c(data[:5000]) == c ^ 0xFFFFFFFF
    assert crc32c(data) == crc32c(data[:150_000] + data[150_000:])
    assert masked_crc32c(b"x") == ((((crc32c(b"x") >> 15) | (crc32c(b"x") << 17)) + 0xA282EAD8) & 0xFFFFFFFF)
    shard = TFRecordShard(RLDS / SHARD.format("libero_spatial_no_noops"), expected_records=2)
    assert len(shard) == 2 and all(length > 10_000 for _, length in shard.index())
    shard.read(1)  # the data crc tensorflow wrote matches ours


def test_features_json_is_flattened_to_the_record_keys():
    f = read_features(LIBERO_RLDS / "1.0.0" / "features.json")
    assert f["steps/observation/image"].kind == "image" and f["steps/observation/image"].shape == (128, 128, 3)
    assert f["steps/observation/image"].encoding == "jpeg"
    assert f["steps/observation/state"].shape == (8,) and f["steps/observation/state"].dtype == "float32"
    assert f["steps/is_first"].dtype == "bool" and f["steps/is_first"].shape == ()
    assert f["episode_metadata/file_path"].kind == "text" and not f["episode_metadata/file_path"].in_steps
    d = read_features(DROID_RLDS / "1.0.0" / "features.json")
    assert d["steps/action_dict/joint_velocity"].dtype == "float64" and d["steps/action"].shape == (7,)
    assert d["steps/observation/wrist_image_left"].shape == (72, 128, 3)


# ---------------------------------------------------------------------- LIBERO
def test_libero_rlds_is_detected_and_refused_without_the_image_transform():
    for path in (LIBERO_RLDS, LIBERO_RLDS / "1.0.0"):
        assert detect_format(path) == "rlds_libero"
    with pytest.raises(FileFormatError, match="an RLDS shard: give its folder"):
        detect_format(RLDS / SHARD.format("libero_spatial_no_noops"))
    for fmt in ("auto", "rlds", "rlds_libero"):  # forcing the generic reader does not skip the question
        with pytest.raises(ValidationError, match="--image-transform hflip") as exc:
            open_dataset(LIBERO_RLDS, format=fmt)
        msg = str(exc.value)
        assert "features.json" in msg and "steps/observation/wrist_image" in msg and "--image-transform none" in msg
    assert isinstance(open_dataset(LIBERO_RLDS, image_transform="none"), RldsLiberoDataset)


def test_libero_rlds_pixels_are_the_hdf5_frames_rotated_and_hflip_makes_them_upright(hdf5_episode):
    fixed = open_dataset(LIBERO_RLDS, image_transform="hflip")
    stored = open_dataset(LIBERO_RLDS, image_transform="none")
    assert fixed.episode_ids == ["train_000000", "train_000001"]
    frames = TRUTH["libero_spatial_no_noops"]["source_frames"]
    for i in range(2):
        ep, raw = fixed.load_episode(i), stored.load_episode(i)
        src = frames[source_index(ep)]
        assert ep.num_frames == len(src) == episode_length(fixed, i)
        assert ep.metadata["image_transform"] == "hflip" and ep.metadata["source"] == "rlds_libero"
        for cam in ("agentview", "eye_in_hand"):
            for k in (0, len(src) - 1):
                upright = np.asarray(hdf5_episode.cameras[cam].rgb[src[k]])  # LiberoDataset: hdf5[::-1]
                got = np.asarray(ep.cameras[cam].rgb[k])
                assert got.shape == (128, 128, 3)
                assert mean_abs(got, upright) < JPEG_MEAN_ERR
                assert mean_abs(got, upright[:, ::-1]) > 2 * JPEG_MEAN_ERR  # a mirror is off (measured: >= 3.9)
                assert mean_abs(raw.cameras[cam].rgb[k], upright[:, ::-1]) < JPEG_MEAN_ERR  # as stored


def test_libero_rlds_state_task_fps_and_actions_match_the_hdf5(hdf5_episode):
    import h5py

    ds = open_dataset(LIBERO_RLDS, image_transform="hflip")
    with h5py.File(LIBERO_H5) as f:
        actions = np.asarray(f["data/demo_0/actions"][()])
    for i in range(2):
        ep = ds.load_episode(i)
        src = TRUTH["libero_spatial_no_noops"]["source_frames"][source_index(ep)]
        assert ep.fps == 20.0 and ep.language == "lift the red cube" == TRUTH["libero_spatial_no_noops"]["language"]
        assert ep.success is True  # reward 1 on the last step
        r, h = ep.robot, hdf5_episode.robot
        assert r.embodiment == "panda" and r.joint_names == h.joint_names
        np.testing.assert_allclose(r.joint_positions, h.joint_positions[src], atol=1e-6)
        np.testing.assert_allclose(r.gripper_state, h.gripper_state[src], atol=1e-5)
        np.testing.assert_allclose(r.gripper_width, h.gripper_width[src], atol=1e-6)
        np.testing.assert_allclose(r.ee_pose, h.ee_pose[src], atol=1e-5)  # grip site, as the hdf5 reader
        assert ep.metadata["libero"]["base_pose_known"] is False and np.allclose(r.T_world_base, np.eye(4))
        steps = ds.read_steps(i)
        np.testing.assert_allclose(steps["steps/action"], actions[src], atol=1e-6)
        assert steps["steps/is_first"].tolist() == [True] + [False] * (len(src) - 1)
        assert steps["steps/action"].dtype == np.float32
    base = hdf5_episode.robot.T_world_base
    posed = open_dataset(LIBERO_RLDS, image_transform="hflip", base_pose=base.tolist()).load_episode(0)
    np.testing.assert_allclose(posed.robot.T_world_base, base)


def test_libero_rlds_takes_the_hdf5_calibration_and_extract_stops_at_missing_depth(tmp_path):
    cal = UPSTREAM / "robosuite" / "libero" / "calibration.json"  # 128x128, with depth planes (ignored)
    ep = open_dataset(LIBERO_RLDS, image_transform="hflip", calibration=cal).load_episode(0)
    h5 = LiberoDataset(LIBERO_H5, calibration=cal).load_episode(0)
    assert ep.metadata["calibrated"] is True and ep.metadata["uncalibrated_cameras"] == []
    for cam in ("agentview", "eye_in_hand"):  # the same camera models as the hdf5 reader's, frame for frame
        np.testing.assert_allclose(ep.cameras[cam].camera.K, h5.cameras[cam].camera.K)
    np.testing.assert_allclose(ep.cameras["agentview"].camera.T_world_cam, h5.cameras["agentview"].camera.T_world_cam)
    np.testing.assert_allclose(ep.cameras["eye_in_hand"].poses, h5.cameras["eye_in_hand"].poses[:10], atol=1e-5)
    out = tmp_path / "extract"
    main(["extract", "--dataset", str(LIBERO_RLDS), "--calibration", str(cal), "--image-transform", "hflip",
          "--out", str(out), "--backends", "geometric", "--camera", "agentview", "--no-progress"])
    recs = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines() if line.strip()]
    assert len(recs) == 2 and {r["reason"] for r in recs} == {"missing_depth"}, recs
    assert "RLDS holds RGB only" in recs[0]["detail"] and "--flow-dir" in recs[0]["detail"]
    assert "libero_spatial_no_noops-train.tfrecord" in recs[0]["detail"]


# ---------------------------------------------------------------------- DROID
def test_droid_rlds_pixels_and_state_match_the_raw_recording(raw_droid_episode):
    import h5py

    assert detect_format(DROID_RLDS) == "rlds_droid"
    with pytest.warns(UserWarning, match="uncalibrated"):
        ds = open_dataset(DROID_RLDS)
        ep = ds.load_episode(1)
    assert isinstance(ds, RldsDroidDataset) and len(ds) == 2 and ep.episode_id == "train_000001"
    assert ep.fps == 15.0 and ep.language == "lift the red cube" and ep.success is True  # "/success/" in file_path
    assert ep.metadata["droid"]["instructions"] == ["lift the red cube", "lift the red cube (episode 1)"]
    assert ep.metadata["uncalibrated_cameras"] == ["exterior_1_left", "exterior_2_left", "wrist_left"]
    src = TRUTH["droid_100"]["source_steps"][source_index(ep)]
    assert ep.num_frames == len(src)
    for cam in ("exterior_1_left", "exterior_2_left", "wrist_left"):
        for k in (0, len(src) // 2, len(src) - 1):
            want = np.asarray(raw_droid_episode.cameras[cam].rgb[src[k]])
            got = np.asarray(ep.cameras[cam].rgb[k])
            assert got.shape == (72, 128, 3) and mean_abs(got, want) < JPEG_MEAN_ERR
            assert mean_abs(got, want[::-1, ::-1]) > 2 * JPEG_MEAN_ERR  # DROID's images are not rotated
    r, raw = ep.robot, raw_droid_episode.robot
    assert r.embodiment == raw.embodiment == "droid_panda_robotiq" and r.joint_names == raw.joint_names
    np.testing.assert_allclose(r.joint_positions, raw.joint_positions[src], atol=1e-6)  # float64 stored as float32
    np.testing.assert_allclose(r.gripper_state, raw.gripper_state[src], atol=1e-6)
    np.testing.assert_allclose(r.ee_pose, raw.ee_pose[src], atol=1e-5)  # flange @ the 2F-85 TCP, as raw
    steps = ds.read_steps(1)
    with h5py.File(next(DROID_RAW.rglob("trajectory.h5"))) as f:
        action = np.concatenate([f["action/cartesian_velocity"][()], f["action/gripper_position"][()][:, None]], 1)
    assert steps["steps/action"].dtype == np.float64  # features.json's dtype (the record holds float32)
    np.testing.assert_allclose(steps["steps/action"], action[src], atol=1e-6)
    assert steps["episode_metadata/recording_folderpath"].endswith("/recordings/MP4")


def test_droid_rlds_cameras_take_user_intrinsics_extrinsics_and_wrist_offset(tmp_path):
    ext1 = [0.5, 0.1, 0.6, -2.3, 0.0, 1.57]
    fp = "gs://xembodiment/r2d2/r2d2-data-full/FIXTURE/success/2023-07-18/Tue_Jul_18_10:00:00_2023/trajectory.h5#ep0"
    (tmp_path / "intrinsics.json").write_text(json.dumps({"*": {
        "exterior_1_left": {"cameraMatrix": [520.0, 640.0, 530.0, 360.0]},   # [fx, cx, fy, cy] at 1280x720
        "wrist_left": {"cameraMatrix": [260.0, 64.0, 265.0, 36.0], "width": 128, "height": 72}}}))
    (tmp_path / "cam2base.json").write_text(json.dumps({fp: {"exterior_1_left": ext1}}))
    with pytest.warns(UserWarning, match="exterior_2_left"):
        ep = open_dataset(DROID_RLDS, calibration=tmp_path / "intrinsics.json", extrinsics=tmp_path / "cam2base.json",
                          config=DroidConfig(wrist_offset=(0.0, 0.0, 0.05, 0.0, 0.0, 0.0))).load_episode(0)
    cam = ep.cameras["exterior_1_left"]
    assert cam.calibrated and cam.camera.width == 128
    assert cam.camera.fx == pytest.approx(520.0 / 10) and cam.camera.fy == pytest.approx(530.0 / 10)
    assert cam.camera.cx == pytest.approx((640.0 + 0.5) / 10 - 0.5)  # pixel-center rescale, 1280 -> 128
    np.testing.assert_allclose(cam.camera.T_world_cam, pose_from_euler6(np.array(ext1)))
    wrist = ep.cameras["wrist_left"]
    assert wrist.calibrated and wrist.poses.shape == (9, 4, 4)
    flange = pose_from_euler6(ds_cartesian := open_dataset(DROID_RLDS, format="rlds_droid").read_steps(0)[
        "steps/observation/cartesian_position"])
    np.testing.assert_allclose(wrist.poses[:, :3, 3], (flange @ np.r_[0, 0, 0.05, 1.0])[:, :3], atol=1e-9)
    assert ds_cartesian.shape == (9, 6)
    assert ep.metadata["uncalibrated_cameras"] == ["exterior_2_left"]  # no extrinsics for it in any file
    (tmp_path / "cam2base2.json").write_text(json.dumps({"*": {"exterior_2_left": ext1}}))
    with pytest.raises(ValidationError, match="intrinsics of camera exterior_2_left") as exc:
        open_dataset(DROID_RLDS, calibration=tmp_path / "intrinsics.json",
                     extrinsics=tmp_path / "cam2base2.json").load_episode(0)
    assert "intrinsics.json" in str(exc.value)


@pytest.mark.filterwarnings("ignore:DROID cameras")
def test_droid_rlds_extract_stops_at_missing_depth(tmp_path):
    (tmp_path / "intrinsics.json").write_text(json.dumps({"*": {
        "exterior_1_left": {"cameraMatrix": [520.0, 640.0, 530.0, 360.0]}}}))
    (tmp_path / "cam2base.json").write_text(json.dumps({"*": {"exterior_1_left": [1.06, 0, 0.44, -2.35, 0, 1.57]}}))
    out = tmp_path / "extract"
    main(["extract", "--dataset", str(DROID_RLDS), "--calibration", str(tmp_path / "intrinsics.json"),
          "--extrinsics", str(tmp_path / "cam2base.json"), "--camera", "exterior_1_left", "--out", str(out),
          "--backends", "geometric", "--no-progress"])
    recs = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines() if line.strip()]
    assert {r["reason"] for r in recs} == {"missing_depth"} and "RLDS holds RGB only" in recs[0]["detail"], recs


# ---------------------------------------------------------------------- generic RLDS, forcing
def test_format_forcing_reads_droid_as_generic_rlds_and_refuses_the_wrong_kind(tmp_path):
    generic = open_dataset(DROID_RLDS, format="rlds")
    assert type(generic) is RldsDataset and generic.fps == 10.0
    ep = generic.load_episode(0)
    assert sorted(ep.cameras) == ["exterior_image_1_left", "exterior_image_2_left", "wrist_image_left"]
    assert ep.robot is None and ep.metadata["rlds"]["fps_assumed"] is True and ep.num_frames == 9
    assert open_dataset(DROID_RLDS, format="rlds", fps=15).fps == 15.0
    with pytest.raises(FileFormatError, match="steps/observation/cartesian_position' missing") as exc:
        open_dataset(LIBERO_RLDS, format="rlds_droid")
    assert "features.json" in str(exc.value)
    with pytest.raises(ValidationError, match="DROID only"):
        open_dataset(LIBERO_RLDS, image_transform="hflip", embodiment="panda")
    other = copy_fixture(tmp_path, DROID_RLDS)  # an RLDS dataset of neither kind
    fj = other / "1.0.0" / "features.json"
    feats = json.loads(fj.read_text())
    obs = feats["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]["features"]
    obs["observation"]["featuresDict"]["features"].pop("cartesian_position")
    fj.write_text(json.dumps(feats))
    assert detect_format(other) == "rlds"


# ---------------------------------------------------------------------- damaged copies
def test_a_flipped_byte_is_a_crc_error_naming_the_file_and_record(tmp_path):
    root = copy_fixture(tmp_path)
    shard = root / SHARD.format(root.name).split("/", 1)[1]
    data = bytearray(shard.read_bytes())
    first_len = int.from_bytes(data[:8], "little")
    data[12 + first_len // 2] ^= 0x01  # inside record 0's data
    shard.write_bytes(bytes(data))
    ds = open_dataset(root, image_transform="hflip")
    with pytest.raises(FileFormatError, match="record 0: data crc mismatch") as exc:
        ds.load_episode(0)
    assert shard.name in str(exc.value)
    assert ds.load_episode(1).num_frames == 12  # records are read one at a time: record 1 is intact
    data[3] ^= 0x10  # record 0's length field
    shard.write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match="record 0 at byte 0: length crc mismatch"):
        open_dataset(root, image_transform="hflip").load_episode(1)


def test_a_truncated_shard_is_an_error_naming_the_record(tmp_path):
    root = copy_fixture(tmp_path)
    shard = next((root / "1.0.0").glob("*.tfrecord-*"))
    shard.write_bytes(shard.read_bytes()[:-1000])
    with pytest.raises(FileFormatError, match=r"record 1 at byte \d+: truncated \(expected \d+ data bytes") as exc:
        open_dataset(root, image_transform="hflip").load_episode(0)
    assert str(shard) in str(exc.value)
    shard.write_bytes(shard.read_bytes()[:5])
    with pytest.raises(FileFormatError, match="record 0 at byte 0: truncated header"):
        open_dataset(root, image_transform="hflip").load_episode(0)


def test_shard_lengths_that_disagree_with_the_file_are_an_error(tmp_path):
    root = copy_fixture(tmp_path)
    info_path = root / "1.0.0" / "dataset_info.json"
    info = json.loads(info_path.read_text())
    info["splits"][0]["shardLengths"] = ["3"]
    info_path.write_text(json.dumps(info))
    ds = open_dataset(root, image_transform="hflip")
    assert len(ds) == 3
    with pytest.raises(FileFormatError, match=r"expected 3 records \(dataset_info.json shardLengths\), found 2"):
        ds.load_episode(0)
    shard = next((root / "1.0.0").glob("*.tfrecord-*"))  # another file name template, as TFDS allows
    shard.rename(root / "1.0.0" / "libero_spatial_no_noops-train.tfrecord-00000")
    info["splits"][0].update(shardLengths=["2"], filepathTemplate="{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_INDEX}")
    info_path.write_text(json.dumps(info))
    assert open_dataset(root, image_transform="hflip").load_episode(1).num_frames == 12
    info["splits"][0].update(shardLengths=["1", "1"])
    info_path.write_text(json.dumps(info))
    with pytest.raises(FileFormatError, match="tfrecord-00001: TFRecord shard of split 'train' listed in "
                                              "dataset_info.json not found"):
        open_dataset(root, image_transform="hflip")


def _edit_features(root, edit):
    fj = root / "1.0.0" / "features.json"
    feats = json.loads(fj.read_text())
    steps = feats["featuresDict"]["features"]["steps"]["sequence"]["feature"]["featuresDict"]["features"]
    edit(steps)
    fj.write_text(json.dumps(feats))
    return fj


def test_a_feature_missing_from_features_json_is_named(tmp_path):
    root = copy_fixture(tmp_path)
    fj = _edit_features(root, lambda s: s["observation"]["featuresDict"]["features"].pop("state"))
    with pytest.raises(FileFormatError, match="feature 'steps/observation/state' missing") as exc:
        open_dataset(root, image_transform="hflip")
    assert str(fj) in str(exc.value)


def test_a_feature_missing_from_a_record_is_named(tmp_path):
    root = copy_fixture(tmp_path)
    _edit_features(root, lambda s: s.__setitem__("extra", {"tensor": {"dtype": "float32", "shape": {}}}))
    with pytest.raises(FileFormatError, match="record 0, feature 'steps/extra': missing from the record"):
        open_dataset(root, image_transform="hflip").load_episode(0)


def test_wrong_shapes_are_errors_naming_feature_expected_and_found(tmp_path):
    root = copy_fixture(tmp_path)
    fj = _edit_features(root, lambda s: s["action"]["tensor"]["shape"].__setitem__("dimensions", ["8"]))
    with pytest.raises(FileFormatError, match=r"record 0, feature 'steps/action': expected 10 x \[8\] = 80 values "
                                              r"\(float32\), found 70"):
        open_dataset(root, image_transform="hflip").load_episode(0)
    _edit_features(root, lambda s: s["action"]["tensor"]["shape"].__setitem__("dimensions", ["7"]))
    _edit_features(root, lambda s: s["observation"]["featuresDict"]["features"]["state"]["tensor"]["shape"]
                   .__setitem__("dimensions", ["9"]))
    with pytest.raises(FileFormatError, match=r"feature 'steps/observation/state': expected tensor float32/float64 "
                                              r"\[8\], found tensor float32 \[9\]") as exc:
        open_dataset(root, image_transform="hflip")
    assert str(fj) in str(exc.value)
    _edit_features(root, lambda s: s["observation"]["featuresDict"]["features"]["state"]["tensor"]["shape"]
                   .__setitem__("dimensions", ["8"]))
    _edit_features(root, lambda s: s["observation"]["featuresDict"]["features"]["image"]["image"]["shape"]
                   .__setitem__("dimensions", ["64", "64", "3"]))
    ep = open_dataset(root, image_transform="hflip").load_episode(0)
    with pytest.raises(FileFormatError, match=r"record 0, feature 'steps/observation/image'\): step 2: expected an "
                                              r"image of shape \[64, 64, 3\] \(features.json\), found \[128, 128, 3\]"):
        ep.cameras["agentview"].rgb[2]


# ---------------------------------------------------------------------- commands
@pytest.mark.filterwarnings("ignore:DROID cameras")
def test_info_on_both_rlds_fixtures(capsys):
    assert main(["info", str(LIBERO_RLDS), "--image-transform", "hflip", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["reader"] == "rlds_libero" and s["episodes"] == 2 and s["rlds"]["name"] == "libero_spatial_no_noops"
    assert main(["info", str(DROID_RLDS), "--episode", "train_000001", "--json"]) == 0
    e = json.loads(capsys.readouterr().out)
    assert e["frames"] == 11 and e["fps"] == 15.0 and e["robot"]["embodiment"] == "droid_panda_robotiq"
    assert main(["info", str(LIBERO_RLDS)]) != 0  # refused: names the evidence and both choices
    err = capsys.readouterr().err
    assert "steps/observation/wrist_image" in err and "--image-transform hflip" in err


@pytest.mark.parametrize("path, camera, extra, hw", [
    (LIBERO_RLDS, "agentview", ["--image-transform", "hflip"], (128, 128)),
    (DROID_RLDS, "exterior_1_left", [], (72, 128))])
def test_render_draws_over_an_rlds_episode(tmp_path, path, camera, extra, hw):
    h, w = hw
    pos = np.zeros((5, 1, 3))
    pos[:, 0] = [0.0, 0.0, 1.0]
    flow = ContactFlow.from_tracks(pos, np.ones((5, 1), bool), 10.0, camera=Camera.from_fov(w, h, 60.0),
                                   agents=("gripper/left_finger",))
    out = tmp_path / "render.mp4"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["render", str(save_flow(tmp_path / "f.cflow.safetensors", flow)), "--out", str(out), "--rgb",
                     str(path), "--episode", "1", "--camera", camera, *extra]) == 0
        ds = open_dataset(path, image_transform=extra[1] if extra else None)
        frames = ds.load_episode(1).cameras[camera].rgb
    video = read_video(out)
    assert video.shape == (5, h, w, 3)
    corner = (slice(0, h // 4), slice(0, w // 4))  # away from the splat in the middle
    assert mean_abs(video[3][corner], np.asarray(frames[3])[corner]) < 8  # the episode's frames, h264-encoded
