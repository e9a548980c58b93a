"""RLBench reader against the fixture in RLBench's dataset_generator layout (tests/fixtures/upstream/
rlbench: written to that layout by our script, not by RLBench, which needs CoppeliaSim).

The camera check reproduces PyRep's ``VisionSensor.pointcloud_from_depth_and_camera_params``
(RLBench's own depth -> world points) from its published formula, independently of the reader.
"""

import json
import pickle
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from contactflow.core.errors import FileFormatError, ValidationError
from contactflow.data.embodiments import get_embodiment
from contactflow.data.readers import detect_format, open_dataset
from contactflow.data.readers.rlbench import RLBENCH_ALLOWED, RLBenchUnpickler, load_rlbench_pickle

ROOT = Path(__file__).resolve().parents[1] / "fixtures" / "upstream" / "rlbench" / "rlbench_data"
EP = ROOT / "pick_up_cube" / "variation0" / "episodes" / "episode0"
TRUTH = json.loads((ROOT / "fixture_truth.json").read_text())


def pyrep_pointcloud(depth, extrinsics, intrinsics):
    """PyRep's pointcloud_from_depth_and_camera_params: pixel (u = column, v = row) times depth
    through inv([K @ [R^T | -R^T C]; 0 0 0 1])."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pc = np.stack([u, v, np.ones_like(u)], -1) * depth[..., None]
    R, C = extrinsics[:3, :3], extrinsics[:3, 3:]
    P = np.concatenate([intrinsics @ np.concatenate([R.T, -R.T @ C], 1), [[0, 0, 0, 1]]])
    Pinv = np.linalg.inv(P)[:3]
    return np.einsum("ij,hwj->hwi", Pinv, np.concatenate([pc, np.ones((h, w, 1))], -1))


@pytest.fixture(scope="module")
def ds():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return open_dataset(ROOT)


@pytest.fixture(scope="module")
def ep(ds):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ds.load_episode(0)


def test_detected_at_the_root_task_and_episode_levels():
    for p in (ROOT, ROOT / "pick_up_cube", EP):
        assert detect_format(p) == "rlbench"
    assert open_dataset(EP).episode_ids == ["pick_up_cube/variation0/episode0"]


def test_lengths_language_and_ids(ds, ep):
    assert len(ds) == 1 and ds.episode_ids == ["pick_up_cube/variation0/episode0"]
    assert ds.episode_length(0) == 6 and ep.num_frames == 6
    assert ep.language == "pick up the red cube"
    assert ep.metadata["rlbench"]["descriptions"] == ["pick up the red cube", "grasp the red block"]
    assert ep.fps == 20.0 and ep.success is True
    assert sorted(ep.cameras) == ["front", "wrist"]


def test_the_fixture_pickle_names_rlbench_classes_and_numpy_1_globals():
    recorded = []

    class Recording(RLBenchUnpickler):
        def find_class(self, module, name):
            recorded.append((module, name))
            return super().find_class(module, name)

    with open(EP / "low_dim_obs.pkl", "rb") as f:
        Recording(f, EP).load()
    assert ("rlbench.demo", "Demo") in recorded and ("rlbench.backend.observation", "Observation") in recorded
    assert ("numpy.core.multiarray", "_reconstruct") in recorded  # written with numpy 1.x, as RLBench's files
    assert set(recorded) <= set(RLBENCH_ALLOWED)


def test_camera_model_matches_pyreps_own_point_cloud(ep):
    obs = load_rlbench_pickle(EP / "low_dim_obs.pkl").state["_observations"]
    for cam in ("front", "wrist"):
        stream = ep.cameras[cam]
        for t in (0, 5):
            misc = obs[t].state["misc"]
            depth = np.asarray(stream.depth[t], np.float64)
            ref = pyrep_pointcloud(depth, misc[f"{cam}_camera_extrinsics"], misc[f"{cam}_camera_intrinsics"])
            camera = stream.camera if stream.poses is None else stream.camera.with_pose(stream.poses[t])
            h, w = depth.shape
            v, u = np.mgrid[0:h, 0:w].reshape(2, -1).astype(np.float64)
            # our pixel-center convention: PyRep's integer u sits half a pixel before ours
            pts = camera.cam_to_world(camera.unproject(np.stack([u - 0.5, v - 0.5], 1), depth.reshape(-1)))
            assert np.abs(pts - ref.reshape(-1, 3)).max() < 1e-6
    K = ep.cameras["front"].camera.K
    assert K[0, 0] > 0 and K[1, 1] > 0 and K[0, 2] == pytest.approx(31.5)  # 64 / 2 - 0.5


def test_depth_is_near_plus_d_times_far_minus_near_and_the_cube_projects_onto_red(ep):
    front = ep.cameras["front"]
    z = np.asarray(front.depth[0])
    assert 0.5 < np.nanmin(z) and np.nanmax(z) < 4.5
    # the cube center, projected with the reader's camera, lands on red cube pixels
    uv, _ = front.camera.project(front.camera.world_to_cam(np.array([TRUTH["cube_center_world"]])))
    r, c, inside = front.camera.pixel_of(uv)
    assert inside[0]
    px = front.rgb[0][r[0], c[0]]
    assert px[0] > 180 and px[1] < 80
    # and the depth there lies between the cube's top face and its center along the ray
    center_cam = front.camera.world_to_cam(np.array([TRUTH["cube_center_world"]]))[0]
    assert center_cam[2] - 0.05 < z[r[0], c[0]] < center_cam[2]
    # the wrist camera moves: per-frame poses
    assert ep.cameras["wrist"].poses is not None and not np.allclose(ep.cameras["wrist"].poses[0],
                                                                   ep.cameras["wrist"].poses[5])


def test_masks_decode_to_the_object_handles(ep):
    seg = np.asarray(ep.cameras["front"].segmentation[0])
    assert set(np.unique(seg)) == {TRUTH["handles"]["table"], TRUTH["handles"]["cube"]}
    red = ep.cameras["front"].rgb[0][..., 0] > 180
    assert np.all(seg[red] == TRUTH["handles"]["cube"])
    assert ep.cameras["front"].segmentation_labels[85] == "handle/85"


def test_robot_state(ep):
    r = ep.robot
    assert r.embodiment == "panda" and r.joint_names[-2:] == ("panda_finger_joint1", "panda_finger_joint2")
    assert r.joint_positions.shape == (6, 9)
    assert r.joint_positions[0, 3] == pytest.approx(-2.0) and r.joint_positions[0, 7] == pytest.approx(0.04)
    assert r.joint_positions[0, 8] == pytest.approx(0.04)
    np.testing.assert_allclose(r.gripper_state, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5], atol=1e-9)
    np.testing.assert_allclose(r.gripper_width, 0.08 * (1 - np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])), atol=1e-9)
    np.testing.assert_allclose(r.ee_pose[0, :3, 3], [0.30, 0.05, 1.05])
    np.testing.assert_allclose(r.ee_pose[0, :3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    assert ep.metadata["rlbench"]["base_pose_known"] is False
    spec = get_embodiment(r.embodiment)  # registered: extraction runs forward kinematics on it
    assert set(spec.arm_joints) | set(spec.gripper.opening_joints) == set(r.joint_names)


def test_missing_base_pose_warns_and_a_given_one_is_used():
    with pytest.warns(UserWarning, match="base_pose"):
        open_dataset(ROOT).load_episode(0)
    base = np.eye(4)
    base[:3, 3] = [-0.3, 0.0, 0.752]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ep = open_dataset(ROOT, base_pose=base).load_episode(0)
    np.testing.assert_allclose(ep.robot.T_world_base, base)
    assert ep.metadata["rlbench"]["base_pose_known"] is True


class Evil:
    def __reduce__(self):
        return (print, ("pwned",))


def _copy(tmp_path) -> Path:
    dst = tmp_path / "rl"
    shutil.copytree(ROOT, dst)
    return dst / "pick_up_cube" / "variation0" / "episodes" / "episode0"


def test_a_pickle_naming_anything_else_is_refused_naming_file_and_global(tmp_path, capsys):
    ep = _copy(tmp_path)
    with open(ep / "low_dim_obs.pkl", "wb") as f:
        pickle.dump([Evil()], f)
    with pytest.raises(FileFormatError, match=r"low_dim_obs\.pkl.*builtins\.print.*not on the RLBench allow-list"):
        open_dataset(tmp_path / "rl").load_episode(0)
    assert "pwned" not in capsys.readouterr().out


def test_bad_inputs_give_one_line_errors_naming_file_and_field(tmp_path):
    ep = _copy(tmp_path)
    (ep / "front_rgb" / "3.png").unlink()
    with pytest.raises(FileFormatError, match=r"front_rgb: expected 6 images .*missing \['3.png'\]"):
        open_dataset(tmp_path / "rl", base_pose=np.eye(4)).load_episode(0)
    (ep / "low_dim_obs.pkl").write_bytes(b"not a pickle")
    with pytest.raises(FileFormatError, match=r"low_dim_obs\.pkl: not a readable RLBench pickle"):
        open_dataset(tmp_path / "rl", base_pose=np.eye(4)).load_episode(0)
    with pytest.raises(ValidationError, match="base_pose"):
        open_dataset(tmp_path / "rl", base_pose=np.eye(3))
    with pytest.raises(ValidationError, match="calibration"):
        open_dataset(ROOT, calibration="x.json")


def test_a_missing_joint_field_names_the_observation(tmp_path):
    ep = _copy(tmp_path)
    demo = load_rlbench_pickle(ep / "low_dim_obs.pkl")
    assert demo.state["_observations"][2].state["joint_positions"] is not None
    # rewrite the file without joint_positions in observation 2, keeping the class paths
    raw = (ep / "low_dim_obs.pkl").read_bytes()
    assert raw.count(b"joint_positions") >= 1
    sys_modules = __import__("sys").modules
    import types
    mods = {n: types.ModuleType(n) for n in ("rlbench", "rlbench.demo", "rlbench.backend",
                                             "rlbench.backend.observation")}

    class Observation:
        pass

    class Demo:
        pass

    Observation.__module__, Observation.__qualname__ = "rlbench.backend.observation", "Observation"
    Demo.__module__, Demo.__qualname__ = "rlbench.demo", "Demo"
    mods["rlbench.demo"].Demo, mods["rlbench.backend.observation"].Observation = Demo, Observation
    saved = {n: sys_modules.get(n) for n in mods}
    sys_modules.update(mods)
    try:
        obs = []
        for o in demo.state["_observations"]:
            x = Observation()
            x.__dict__.update(o.state)
            obs.append(x)
        obs[2].__dict__.pop("joint_positions")
        d = Demo()
        d.__dict__.update({"_observations": obs, "random_seed": None, "num_reset_attempts": None})
        with open(ep / "low_dim_obs.pkl", "wb") as f:
            pickle.dump(d, f)
    finally:
        for n, m in saved.items():
            if m is None:
                sys_modules.pop(n, None)
            else:
                sys_modules[n] = m
    with pytest.raises(FileFormatError, match=r"low_dim_obs\.pkl: observation 2 has no 'joint_positions'"):
        open_dataset(tmp_path / "rl", base_pose=np.eye(4)).load_episode(0)


def test_base_pose_flag_from_xyz_or_a_json_file_and_refused_for_other_formats(tmp_path):
    import argparse

    from contactflow.cli.dataset_args import add_dataset_arguments, open_from_args
    from contactflow.data.readers.registry import parse_base_pose

    p = argparse.ArgumentParser()
    add_dataset_arguments(p)
    want = np.eye(4)
    want[:3, 3] = [-0.3, 0.0, 0.752]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a given base pose: no missing-base warning
        ep = open_from_args(ROOT, p.parse_args(["--base-pose=-0.3,0,0.752"])).load_episode(0)
    np.testing.assert_allclose(ep.robot.T_world_base, want)
    f = tmp_path / "base.json"
    f.write_text(json.dumps(want.tolist()))
    assert parse_base_pose(str(f)) == want.tolist()
    for bad in ("1,2", "a,b,c", [[1, 0], [0, 1]]):
        with pytest.raises(ValidationError, match="base_pose"):
            parse_base_pose(bad)
    lerobot = Path(__file__).resolve().parents[1] / "fixtures" / "upstream" / "lerobot" / "lerobot_v30_plain"
    with pytest.raises(ValidationError, match="RLBench and LIBERO RLDS only"):
        open_from_args(lerobot, p.parse_args(["--base-pose", "0,0,0"]))


# --- the grasp episode: a pybullet Panda picking a cube, written in RLBench's layout
# (make_rlbench_grasp_fixture.py; the simulator's truth in fixture_truth.json / .npz)
GRASP = ROOT.parent / "rlbench_grasp"
GRASP_EP = GRASP / "pick_and_lift" / "variation0" / "episodes" / "episode0"


@pytest.fixture(scope="module")
def grasp():
    truth = json.loads((GRASP / "fixture_truth.json").read_text())
    ep = open_dataset(GRASP, base_pose=np.asarray(truth["T_world_base"])).load_episode(0)
    return ep, truth, np.load(GRASP / "fixture_truth.npz")


def test_grasp_pickle_written_with_numpy_2_names_only_allowed_globals():
    recorded = []

    class Recording(RLBenchUnpickler):
        def find_class(self, module, name):
            recorded.append((module, name))
            return super().find_class(module, name)

    with open(GRASP_EP / "low_dim_obs.pkl", "rb") as f:
        Recording(f, GRASP_EP).load()
    assert ("numpy._core.multiarray", "_reconstruct") in recorded and ("rlbench.demo", "Demo") in recorded
    assert set(recorded) <= set(RLBENCH_ALLOWED) | {("numpy.dtypes", n) for m, n in recorded if m == "numpy.dtypes"}


def test_grasp_both_finger_joints_are_read_as_stored(grasp):
    """RLBench stores Panda_gripper_joint1 and 2; an off-center grasp leaves them centimeters apart, so the
    second finger cannot be derived from the first (the URDF's mimic): both columns come from the file."""
    ep, truth, _ = grasp
    obs = load_rlbench_pickle(GRASP_EP / "low_dim_obs.pkl").state["_observations"]
    stored = np.stack([o.state["gripper_joint_positions"] for o in obs])
    r = ep.robot
    # (pybullet lets a finger overshoot its 0.04 m limit by 1e-5 m; the reader clips to the stroke)
    np.testing.assert_allclose(r.joint_positions[:, 7:9], np.clip(stored, 0, 0.04), atol=1e-12)
    held = truth["contact_frames"]
    assert np.abs(stored[held, 0] - stored[held, 1]).max() > 0.02  # the fingers really differ
    np.testing.assert_allclose(r.gripper_width, np.clip(stored.sum(1), 0, 0.08), atol=1e-12)
    # closed on the cube: the finger gap is the cube's width while it is held (not at the first and last touch)
    np.testing.assert_allclose(r.gripper_width[held[1:-1]], truth["object_extents_m"][0], atol=0.002)
    assert r.gripper_state[:10].max() < 0.05
    # gripper_open is RLBench's rule on finger 1 alone (open amount > 0.9)
    np.testing.assert_array_equal([o.state["gripper_open"] for o in obs], (stored[:, 0] / 0.04 > 0.9).astype(float))


def test_grasp_joints_and_base_pose_put_the_urdf_tcp_on_the_stored_gripper_pose(grasp):
    """Forward kinematics of the pybullet panda.urdf from the read joints, at the given base pose, gives
    the stored gripper_matrix (the TCP) in RLBench's world: joint order and base offset are right."""
    from contactflow.extract.robot.kinematics import episode_kinematics

    ep, _, npz = grasp
    kin = episode_kinematics(ep.robot)
    err = np.linalg.norm(kin.tcp[:, :3, 3] - ep.robot.ee_pose[:, :3, 3], axis=1)
    assert err.max() < 1e-3, err.max()
    np.testing.assert_allclose(ep.robot.ee_pose, npz["T_world_tcp"], atol=1e-9)


def test_grasp_cameras_see_the_cube_and_the_robot_where_the_truth_says(grasp):
    ep, truth, npz = grasp
    from contactflow.extract.robot.kinematics import episode_kinematics

    kin = episode_kinematics(ep.robot)
    robot_handles = {h for name, h in truth["cameras"]["front"]["handles_by_sim_label"].items()
                     if name.startswith("robot/")}
    for cam in ("front", "wrist"):
        stream = ep.cameras[cam]
        assert stream.camera.K[0, 2] == pytest.approx(47.5) and stream.camera.K[0, 0] > 0
        for t in (0, 20):
            camera = stream.camera if stream.poses is None else stream.camera.with_pose(stream.poses[t])
            seg = np.asarray(stream.segmentation[t])
            center = npz["T_world_object"][t][:3, 3]
            uv, z = camera.project(camera.world_to_cam(center[None]))
            r, c, inside = camera.pixel_of(uv)
            assert inside[0] and seg[r[0], c[0]] == truth["object_handle"], (cam, t)
            # the depth there is the cube's near surface: in front of its center by at most half a diagonal
            d = float(np.asarray(stream.depth[t])[r[0], c[0]])
            assert z[0] - 0.045 < d < z[0], (cam, t, d, z[0])
        if cam == "front":  # the hand, placed by FK at the given base pose, is on robot pixels
            hand = kin.link_poses["panda_hand"][20][:3, 3]
            uv, _ = camera.project(camera.world_to_cam(hand[None]))
            r, c, inside = camera.pixel_of(uv)
            assert inside[0] and seg[r[0], c[0]] in robot_handles
