"""Anticipated contact flow from a planned trajectory (paper Sec. 3.3.3)."""

import numpy as np
import pytest

from contactflow.data.embodiments import get_embodiment
from contactflow.extract.anticipate import anticipate_contact_flow, gripper_kinematics
from contactflow.extract.robot.kinematics import episode_kinematics
from contactflow.extract.score import score_flow
from contactflow.geometry.surface import sample_surface


def _cube_surface(ep):
    import trimesh

    m = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    pts = sample_surface(np.asarray(m.vertices), np.asarray(m.faces), 6000, seed=3)
    T0 = ep.objects["cube"].poses[0]
    return pts @ T0[:3, :3].T + T0[:3, 3]


def test_gripper_kinematics_from_the_tcp_matches_full_forward_kinematics(handmade_episode):
    ep = handmade_episode
    full = episode_kinematics(ep.robot)
    hung = gripper_kinematics(get_embodiment(ep.robot.embodiment), ep.robot.ee_pose, ep.robot.gripper_state)
    for lk in ("left_finger", "right_finger"):
        np.testing.assert_allclose(hung.link_poses[lk], full.link_poses[lk], atol=1e-9)


def test_recorded_trajectory_anticipates_the_ground_truth_patch(handmade_episode):
    ep = handmade_episode
    flow = anticipate_contact_flow(ep.robot.ee_pose, ep.robot.gripper_state, get_embodiment(ep.robot.embodiment),
                                   ep.camera_stream().camera, _cube_surface(ep), ep.fps)
    s = score_flow(flow, ep.ground_truth["contact_patch"])
    assert s["f1_at_1cm"] >= 0.9 and abs(s["onset_frame_error"]) <= 1 and abs(s["release_frame_error"]) <= 1


def test_a_trajectory_that_never_closes_anticipates_no_contact(handmade_episode):
    ep = handmade_episode
    flow = anticipate_contact_flow(ep.robot.ee_pose, np.zeros(ep.num_frames), get_embodiment(ep.robot.embodiment),
                                   ep.camera_stream().camera, _cube_surface(ep), ep.fps)
    assert flow.num_points == 0


def test_anticipation_builds_the_contact_exactly_as_extraction(handmade_episode):
    """One code path: with the extraction's own kinematics and stage-4 object model (and the
    oracle surface the oracle preset gives extraction), anticipation reproduces the extracted
    contact: same contact frames, same points."""
    from contactflow.backends import OracleDetector3D
    from contactflow.extract.anticipate import AnticipatedObject
    from contactflow.extract.robot import extract_robot_episode

    ep = handmade_episode
    ex = extract_robot_episode(ep)
    name = ex.stages["interaction"].box.label
    obj = AnticipatedObject(ex.stages["object"], OracleDetector3D(ep).surface_of(name, 0), "extraction stage 4")
    kin = episode_kinematics(ep.robot, "visual", 0.02)
    flow = anticipate_contact_flow(ep.robot.ee_pose, ep.robot.gripper_state, get_embodiment(ep.robot.embodiment),
                                   ep.camera_stream().camera, obj, ep.fps, kinematics=kin)
    np.testing.assert_array_equal(flow.counts > 0, ex.flow.counts > 0)
    assert np.abs(flow.counts.astype(int) - ex.flow.counts.astype(int)).max() <= 0.02 * ex.flow.counts.max()
    s = score_flow(flow, ex.flow)
    assert s["f1_at_5mm"] >= 0.99 and s["onset_frame_error"] == 0 and s["release_frame_error"] == 0


def test_planned_gripper_stops_at_the_object():
    """A plan commands "closed"; the anticipated fingers stop where they meet the object's box."""
    from contactflow.backends.protocols import Box3D
    from contactflow.core.transforms import make_pose
    from contactflow.extract.anticipate import contact_limited_state

    spec = get_embodiment("panda")
    T = 6
    tcp = np.repeat(make_pose(np.diag([1.0, -1.0, -1.0]), np.array([0.5, 0.0, 0.05]))[None], T, 0)
    state = np.array([0.0, 0.5, 1.0, 1.0, 1.0, 0.0])
    box = Box3D("cube", make_pose(np.eye(3), np.array([0.5, 0.0, 0.05])), np.array([0.04, 0.04, 0.04]))
    reached = contact_limited_state(spec, tcp, state, box)
    assert reached[0] == 0 and reached[-1] == 0
    assert 0 < reached[2] < 1 and reached[2] == pytest.approx(reached[4])
    far = Box3D("far", make_pose(np.eye(3), np.array([1.5, 0.0, 0.05])), np.array([0.04, 0.04, 0.04]))
    np.testing.assert_allclose(contact_limited_state(spec, tcp, state, far), state)
