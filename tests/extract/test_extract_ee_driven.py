"""Gripper-only embodiments posed by the recorded end-effector pose (``EmbodimentSpec.driven_by =
"ee_pose"``): the registered AgiBot G1 gripper (generated, assumed dimensions)."""

import dataclasses

import numpy as np
import pytest

from contactflow.core.errors import ValidationError
from contactflow.core.transforms import make_pose
from contactflow.data import robot_descriptions as rd
from contactflow.data.embodiments import AGIBOT_G1, PANDA, EmbodimentSpec
from contactflow.data.episode import RobotTrack
from contactflow.extract.robot.config import EpisodeSkipped
from contactflow.extract.robot.kinematics import episode_kinematics
from contactflow.extract.robot.pipeline import agent_mask_coverage


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CONTACTFLOW_CACHE", str(tmp_path))


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _track(ee, state):
    T = len(state)
    return RobotTrack("agibot_g1", "", ("left_joint_0",), np.zeros((T, 1)), np.asarray(state, float),
                      np.eye(4), None, ee)


def _inner_faces(kin, t):
    """World points of each finger's inner face (the link-frame plane y = 0)."""
    out = []
    for link in ("left_finger", "right_finger"):
        v = kin.model.meshes[link].vertices
        face = v[np.abs(v[:, 1]) < 1e-9]
        out.append(face @ kin.link_poses[link][t, :3, :3].T + kin.link_poses[link][t, :3, 3])
    return out


def test_a_known_pose_puts_the_fingers_where_expected_and_states_0_and_1_give_the_stroke():
    # TCP at (0.4, -0.2, 0.3), turned 30 degrees about z and pointing down (180 degrees about x)
    R = _rot_z(np.pi / 6) @ np.diag([1.0, -1.0, -1.0])
    ee = np.stack([make_pose(R, [0.4, -0.2, 0.3])] * 3)
    kin = episode_kinematics(_track(ee, [0.0, 0.5, 1.0]))
    np.testing.assert_allclose(kin.tcp, ee, atol=1e-12)  # the spec's TCP is the recorded end pose
    base = ee[0] @ AGIBOT_G1.mount_matrix  # the gripper base 0.095 m above the TCP (flange side)
    np.testing.assert_allclose(kin.link_poses["g1_gripper_base"][0], base, atol=1e-12)
    np.testing.assert_allclose(base[:3, 3], [0.4, -0.2, 0.3 + 0.095], atol=1e-12)
    closing = R @ np.array(AGIBOT_G1.gripper.closing_axis)
    for t, gap in ((0, 0.120), (1, 0.060), (2, 0.0)):
        left, right = _inner_faces(kin, t)
        # inner faces are planes across the closing axis, at +-gap/2 from the TCP
        yl, yr = (left - ee[t, :3, 3]) @ closing, (right - ee[t, :3, 3]) @ closing
        np.testing.assert_allclose(yl, gap / 2, atol=1e-9)
        np.testing.assert_allclose(yr, -gap / 2, atol=1e-9)
        # the pads span the TCP along the approach axis: 0.025 m before and after it
        along = np.concatenate([left, right]) - ee[t, :3, 3]
        a = along @ (R @ np.array(AGIBOT_G1.gripper.approach_axis))
        np.testing.assert_allclose([a.min(), a.max()], [-0.025, 0.025], atol=1e-9)
    assert AGIBOT_G1.gripper.open_width == rd.AGIBOT_G1_STROKE == 0.120
    np.testing.assert_allclose(AGIBOT_G1.gripper.positions_for_states([0.0, 1.0]), [[0.06, 0.06], [0.0, 0.0]])


def test_the_pose_follows_the_recorded_end_pose_per_frame_not_the_arm_joints():
    ee = np.stack([make_pose(np.eye(3), [0.1 * t, 0.0, 0.5]) for t in range(4)])
    a = episode_kinematics(_track(ee, np.zeros(4)))
    b = episode_kinematics(dataclasses.replace(_track(ee, np.zeros(4)), joint_positions=np.ones((4, 1)) * 2.0))
    np.testing.assert_allclose(a.link_poses["left_finger"][:, :3, 3] - a.tcp[:, :3, 3],
                               np.tile(a.link_poses["left_finger"][0, :3, 3] - a.tcp[0, :3, 3], (4, 1)), atol=1e-12)
    np.testing.assert_allclose(a.tcp[:, 0, 3], [0.0, 0.1, 0.2, 0.3])
    for k in a.link_poses:
        np.testing.assert_allclose(a.link_poses[k], b.link_poses[k])


def test_no_ee_pose_is_a_skip_and_bad_specs_are_refused():
    with pytest.raises(EpisodeSkipped) as info:
        episode_kinematics(_track(None, np.zeros(3)))
    assert info.value.code == "missing_ee_pose" and "agibot_g1" in str(info.value)
    with pytest.raises(EpisodeSkipped, match=r"expected \(3, 4, 4\)"):
        episode_kinematics(_track(np.zeros((2, 4, 4)), np.zeros(3)))
    with pytest.raises(ValidationError, match="driven_by"):
        dataclasses.replace(AGIBOT_G1, driven_by="flange")
    with pytest.raises(ValidationError, match="ee_mount"):
        dataclasses.replace(AGIBOT_G1, ee_mount=((1.0, 0.0), (0.0, 1.0)))
    with pytest.raises(ValidationError, match="rigid"):
        dataclasses.replace(AGIBOT_G1, ee_mount=tuple(map(tuple, np.diag([2.0, 1.0, 1.0, 1.0]))))
    assert isinstance(PANDA, EmbodimentSpec) and not PANDA.gripper_only and PANDA.driven_by == "joints"
    np.testing.assert_allclose(PANDA.mount_matrix, np.eye(4))


def test_masks_of_a_gripper_only_embodiment_say_so_and_the_simulator_refuses_it():
    assert agent_mask_coverage(AGIBOT_G1)["cover"] == "gripper" and "arm" in agent_mask_coverage(AGIBOT_G1)["note"]
    assert agent_mask_coverage(PANDA) == {"cover": "robot", "note": None}
    from contactflow.sim.config import SimConfig

    with pytest.raises(ValidationError, match="gripper-only"):
        SimConfig(embodiment="agibot_g1")


def test_the_description_is_generated_once_per_content_into_the_cache(tmp_path):
    path = AGIBOT_G1.resolve_path()
    assert path.startswith(str(tmp_path)) and "agibot_g1_gripper-" in path
    assert AGIBOT_G1.resolve_path() == path
    text = open(path).read()
    assert text == rd.agibot_g1_gripper_urdf()
    for name in ("left_finger_joint", "right_finger_joint", "g1_gripper_base"):
        assert name in text
