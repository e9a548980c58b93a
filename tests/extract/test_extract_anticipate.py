"""Anticipated contact flow from a planned trajectory (paper Sec. 3.3.3)."""

import numpy as np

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
