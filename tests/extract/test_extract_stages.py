"""The pipeline's stages on the hand-made episode."""

import numpy as np
import pytest

from contactflow.backends import Box3D
from contactflow.core.transforms import make_pose
from contactflow.extract.robot.config import EpisodeSkipped
from contactflow.extract.robot.contact import (
    FingerGeometry,
    back_finger_contact,
    front_finger_contact,
    is_front_finger,
)
from contactflow.extract.robot.kinematics import episode_kinematics
from contactflow.extract.robot.render import RobotMeshes, align_to_mask, mask_iou, shift_image
from contactflow.extract.robot.scene import (
    current_object_model,
    object_model_from_observation,
    observe,
    select_interacting_object,
)

CUBE_BOX = Box3D("cube", make_pose(translation=(0.5, 0, 0.02)), np.array([0.04] * 3))
HOLD = 14  # the first frame where the hand-made gripper holds the cube (before lifting it)


def test_tcp_from_forward_kinematics_matches_the_recorded_tcp(handmade_episode):
    kin = episode_kinematics(handmade_episode.robot)
    np.testing.assert_allclose(kin.tcp, handmade_episode.robot.ee_pose, atol=1e-9)


def test_the_entered_box_is_the_interacting_object():
    tcp = np.array([[0.5, 0.3, 0.2], [0.5, 0.0, 0.05], [0.5, 0.0, 0.025]])
    other = Box3D("bowl", make_pose(translation=(0.2, 0.2, 0.02)), np.array([0.1, 0.1, 0.04]))
    inter = select_interacting_object([other, CUBE_BOX], tcp, np.array([False, True, True]), 0.01)
    assert inter.box.label == "cube" and inter.entry_frame == 2
    with pytest.raises(EpisodeSkipped, match="no_interaction"):
        select_interacting_object([other], tcp, np.ones(3, bool), 0.01)
    with pytest.raises(EpisodeSkipped, match="no_candidates"):
        select_interacting_object([], tcp, np.ones(3, bool), 0.01)


def test_rendered_robot_matches_the_segmentation(handmade_episode):
    kin = episode_kinematics(handmade_episode.robot, decimate_cell=0.0)
    st = handmade_episode.camera_stream()
    meshes = RobotMeshes.of(kin)
    assert mask_iou(meshes.render(kin, 0, st.camera).mask, st.segmentation[0] >= 10) > 0.97
    for t in (HOLD, 25):  # the cube hides part of the robot here: what is seen must be rendered
        seen = st.segmentation[t] >= 10
        assert (meshes.render(kin, t, st.camera).mask & seen).sum() >= 0.99 * seen.sum()


def test_alignment_search_recovers_a_known_offset(handmade_episode):
    st = handmade_episode.camera_stream()
    truth = st.segmentation[HOLD] >= 10
    dy, dx, iou = align_to_mask(shift_image(truth, 2, -3, False), truth, 4)
    assert (dy, dx) == (-2, 3) and iou == pytest.approx(1.0)


def test_alignment_search_wider_than_a_tiny_image_does_not_crash():
    tiny = np.zeros((3, 4), bool)
    tiny[1, 1:3] = True
    assert not shift_image(tiny, 3, 0, False).any() and not shift_image(tiny, 0, -4, False).any()
    dy, dx, iou = align_to_mask(tiny, shift_image(tiny, 1, 1, False), 5)
    assert (dy, dx) == (1, 1) and iou == pytest.approx(1.0)


def test_front_finger_is_the_one_nearer_the_camera(handmade_episode):
    kin = episode_kinematics(handmade_episode.robot)
    st = handmade_episode.camera_stream()
    obs = observe(st, 0, st.camera)
    obj = object_model_from_observation(obs, st.segmentation[0] == 2, CUBE_BOX)
    roles = []
    for links in kin.finger_links:
        fg = FingerGeometry.of(kin, links, 500)
        roles.append(is_front_finger(fg.pad_center_world(kin, HOLD), obj, st.camera))
    # the camera sits on the +y side (azimuth 35 deg), where the left finger is
    assert roles == [True, False]


def _hold_frame_model(ep):
    st = ep.camera_stream()
    obs0 = observe(st, 0, st.camera)
    ref = object_model_from_observation(obs0, st.segmentation[0] == 2, CUBE_BOX)
    obs = observe(st, HOLD, st.camera)
    robot = st.segmentation[HOLD] >= 10
    return st, current_object_model(obs, (st.segmentation[HOLD] == 2) & ~robot, ref, robot, CUBE_BOX)


def test_front_finger_contact_lies_on_the_face_the_pad_presses(handmade_episode):
    kin = episode_kinematics(handmade_episode.robot)
    st, obj = _hold_frame_model(handmade_episode)
    fg = FingerGeometry.of(kin, kin.finger_links[0], 3000)
    c = front_finger_contact(fg.samples_world(kin, HOLD), obj, 0.005)
    assert len(c) > 10
    on_face = np.abs(c.points_world[:, 1] - 0.02) < 0.004  # the cube's +y face (a few on its edge)
    assert on_face.mean() > 0.9 and (c.points_world[:, 1] > 0.02 - 0.005).all()
    assert (c.keys >= 0).all()


def test_back_finger_contact_is_projected_onto_the_far_face(handmade_episode):
    kin = episode_kinematics(handmade_episode.robot)
    st, obj = _hold_frame_model(handmade_episode)
    fg = FingerGeometry.of(kin, kin.finger_links[1], 3000)
    depth = fg.render(kin, HOLD, st.camera).depth
    c = back_finger_contact(depth, fg.samples_world(kin, HOLD), obj, st.camera, 0.005)
    assert len(c) > 10
    np.testing.assert_allclose(c.points_world[:, 1], -0.02, atol=1e-9)  # on the cube's -y face
    assert (np.abs(c.points_world[:, [0, 2]] - [0.5, 0.02]) <= 0.02 + 1e-9).all()


def test_fingers_away_from_the_object_give_no_contact(handmade_episode):
    kin = episode_kinematics(handmade_episode.robot)
    st, obj = _hold_frame_model(handmade_episode)
    fg = FingerGeometry.of(kin, kin.finger_links[0], 1000)
    far = fg.samples_world(kin, 0)  # frame 0: the hand is 20 cm above the cube
    assert len(front_finger_contact(far, obj, 0.005)) == 0
