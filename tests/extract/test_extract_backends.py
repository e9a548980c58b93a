"""Built-in backends (oracle, geometric, nouns, interaction filter) and the learned-model adapters."""

import numpy as np
import pytest
import trimesh

from contactflow.backends import (
    Box3D,
    BuiltinNounMatcher,
    CroppedCloudSegmenter2D,
    GeometricInteractionFilter,
    InteractionSample,
    OracleDetector3D,
    OracleSegmenter2D,
    SupportPlaneDetector3D,
    noun_extractor,
)
from contactflow.backends.geometric import fit_support_plane
from contactflow.backends.learned import RobotInterFilter, SAM3Segmenter2D, WildDet3DDetector3D
from contactflow.core.errors import MissingWeightsError
from contactflow.core.transforms import make_pose
from contactflow.extract.robot.scene import observe


def test_builtin_matcher_yields_chunks_and_their_head_nouns():
    m = BuiltinNounMatcher()
    assert m.nouns("Pick up the red cube and put it in the tray.") == ["red cube", "cube", "tray"]
    assert m.nouns("put the duck into the bowl on the left") == ["duck", "bowl"]
    assert m.nouns("") == []


def test_auto_noun_extractor_names_what_ran():
    ex = noun_extractor("auto")
    assert ex.name == "builtin" or ex.name.startswith("spacy:")
    assert noun_extractor("builtin").name == "builtin"


def test_oracle_detector_boxes_the_named_object(handmade_episode):
    st = handmade_episode.camera_stream()
    obs = observe(st, 0, st.camera)
    boxes = OracleDetector3D(handmade_episode).detect(obs, ["red cube", "cube"])
    assert [b.label for b in boxes] == ["cube"]
    np.testing.assert_allclose(boxes[0].T_world_box[:3, 3], [0.5, 0.0, 0.02], atol=1e-9)
    np.testing.assert_allclose(boxes[0].extents, [0.04] * 3)


def test_oracle_segmenter_gives_object_and_robot_masks(handmade_episode):
    st = handmade_episode.camera_stream()
    seg = OracleSegmenter2D(handmade_episode)
    obs = observe(st, 0, st.camera)
    assert (seg.segment(obs, "cube") == (st.segmentation[0] == 2)).all()
    assert (seg.segment(obs, "robot") == (st.segmentation[0] >= 10)).all()
    assert not seg.segment(obs, "giraffe").any()


def test_support_plane_is_the_table(handmade_episode):
    st = handmade_episode.camera_stream()
    pm = st.camera.depth_to_pointmap(st.depth[0]).reshape(-1, 3)
    pts = st.camera.cam_to_world(pm[np.isfinite(pm).all(1)])
    plane = fit_support_plane(pts)
    np.testing.assert_allclose(plane.normal, [0, 0, 1], atol=1e-3)
    assert abs(plane.offset) < 1e-3


def test_support_plane_detector_finds_the_cube(handmade_episode):
    st = handmade_episode.camera_stream()
    obs = observe(st, 0, st.camera)
    pm = obs.pointmap.copy()
    pm[st.segmentation[0] >= 10] = np.nan  # hide the robot, as the pipeline does
    from contactflow.backends.protocols import FrameObservation

    boxes = SupportPlaneDetector3D().detect(FrameObservation(0, obs.rgb, obs.depth, pm, st.camera), ["cube"])
    centers = np.array([b.T_world_box[:3, 3] for b in boxes])
    best = boxes[int(np.argmin(np.linalg.norm(centers[:, :2] - [0.5, 0.0], axis=1)))]
    assert np.linalg.norm(best.T_world_box[:2, 3] - [0.5, 0.0]) < 0.01
    assert best.contains(np.array([[0.5, 0.0, 0.02]]))[0]
    assert best.extents[2] == pytest.approx(0.04, abs=0.006)


def test_cropped_cloud_mask_matches_the_visible_object(handmade_episode):
    st = handmade_episode.camera_stream()
    obs = observe(st, 0, st.camera)
    box = Box3D("cube", make_pose(translation=(0.5, 0, 0.02)), np.array([0.04] * 3))
    mask = CroppedCloudSegmenter2D().segment(obs, "cube", box)
    truth = st.segmentation[0] == 2
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.85


def test_box_distance_and_surface_projection():
    box = Box3D("b", make_pose(translation=(1, 0, 0)), np.array([0.2, 0.2, 0.2]))
    pts = np.array([[1.0, 0, 0.3], [1.0, 0, 0.05], [1.0, 0, 0.1]])
    np.testing.assert_allclose(box.distance(pts), [0.2, 0.0, 0.0])
    np.testing.assert_allclose(box.closest_surface_points(pts), [[1, 0, 0.1], [1, 0, 0.1], [1, 0, 0.1]])


def _sample(contact, state, dist):
    return InteractionSample("e", "", np.asarray(contact, bool), np.asarray(state, float), np.asarray(dist, float), 0.1)


def test_interaction_filter_accepts_agreement_and_rejects_contact_far_from_the_object():
    f = GeometricInteractionFilter()
    state = [0, 0, 1, 1, 1, 1, 0, 0]
    near = [1, 1, 0.0, 0.0, 0.2, 0.3, 1, 1]
    assert f.judge(_sample([0, 0, 1, 1, 1, 1, 0, 0], state, near)).accepted
    far = [1, 1, 0.5, 0.5, 0.5, 0.5, 1, 1]  # the gripper closed in the air: no interaction predicted
    d = f.judge(_sample([0, 0, 1, 1, 1, 1, 0, 0], state, far))
    assert not d.accepted and "IoU" in d.reason


@pytest.mark.parametrize("adapter", [SAM3Segmenter2D, WildDet3DDetector3D, RobotInterFilter])
def test_learned_adapters_name_the_missing_weights(adapter, tmp_path):
    with pytest.raises(MissingWeightsError) as err:
        adapter(tmp_path / "missing.pt")
    assert str(tmp_path) in str(err.value) and "obtain them from" in str(err.value)


def test_learned_adapters_look_under_the_weights_directory(monkeypatch, tmp_path):
    monkeypatch.setenv("CONTACTFLOW_WEIGHTS", str(tmp_path))
    with pytest.raises(MissingWeightsError, match=str(tmp_path / "sam3" / "sam3.pt")):
        SAM3Segmenter2D()


def test_robotiq_description_is_data_only(tmp_path):
    from contactflow.data.embodiments import EMBODIMENTS
    from contactflow.extract.robot.grippers import robotiq_2f85_embodiment

    spec = robotiq_2f85_embodiment(str(tmp_path / "droid.urdf"), tuple(f"panda_joint{i}" for i in range(1, 8)),
                                   name="test_robotiq", register=False)
    assert spec.gripper.finger_links == ("left_inner_finger_pad", "right_inner_finger_pad")
    assert spec.gripper.opening_joints == ("finger_joint",) and "test_robotiq" not in EMBODIMENTS


@pytest.mark.parametrize("offset, source", [(0.0, "mesh"), (0.2, "extents")])
def test_oracle_uses_the_dataset_mesh_only_where_it_covers_the_segmented_object(handmade_episode, tmp_path,
                                                                                offset, source):
    import dataclasses

    mesh = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    mesh.apply_translation((offset, 0, 0))  # a mesh that is not in the frame of the poses
    path = tmp_path / f"cube_{offset}.obj"
    mesh.export(path)
    cube = dataclasses.replace(handmade_episode.objects["cube"], mesh_path=str(path))
    ep = dataclasses.replace(handmade_episode, objects={"cube": cube})
    st = ep.camera_stream()
    det = OracleDetector3D(ep)
    box = det.detect(observe(st, 0, st.camera), ["cube"])[0]
    np.testing.assert_allclose(box.T_world_box[:3, 3], [0.5 + (offset if source == "mesh" else 0), 0, 0.02], atol=1e-6)
    assert (det.surface_of("cube", 0) is None) == (source != "mesh")
