"""The whole robot pipeline on hand-made episodes, and every kind of bad episode."""

import dataclasses

import numpy as np
import pytest

from contactflow.data.episode import CameraStream, Episode
from contactflow.extract.robot import EpisodeSkipped, RobotBackends, RobotExtractionConfig, extract_robot_episode
from contactflow.extract.score import score_flow


@pytest.mark.parametrize("backends", ["oracle_pose", "oracle_masks"])
def test_oracle_extraction_matches_the_ground_truth_patch(handmade_episode, backends):
    res = extract_robot_episode(handmade_episode, backends=RobotBackends.preset(backends, handmade_episode))
    s = score_flow(res.flow, handmade_episode.ground_truth["contact_patch"])
    # exact masks and calibration: no ground-truth contact point is missed, and the few extra points
    # are the finger pads' neighbours within contact_distance
    assert s["recall_at_1cm"] >= 0.99 and s["precision_at_1cm"] >= 0.85
    # contact_distance lets a closing finger count one frame before it touches and one after it
    # opens, never later or earlier: the extracted interval covers the true one, one frame wider at most
    assert s["onset_frame_error"] in (-1, 0) and s["release_frame_error"] in (0, 1)
    # carried points move exactly with the object (oracle_pose); oracle_masks' box-rule points are
    # projected onto a box fitted to the observed points, off the true faces by a fraction of a mm
    assert s["displacement_error_mm"] < (0.01 if backends == "oracle_pose" else 0.05)
    assert res.flow.coordinate_frame == "camera" and res.flow.agents == ("gripper/left_finger", "gripper/right_finger")
    assert set(np.unique(res.flow.agent_ids)) == {0, 1}


def test_contact_points_move_rigidly_with_the_gripper_while_closed(handmade_episode):
    res = extract_robot_episode(handmade_episode)
    f = res.flow.to_world()
    lock = res.qc["phases"][0]["lock_frame"]
    release = res.qc["phases"][0]["release_frame"]
    assert lock is not None and release is not None and lock < release
    T_obj = handmade_episode.objects["cube"].poses
    for t in range(lock + 1, release):  # in the object frame, the carried points stay put
        a = np.linalg.inv(T_obj[lock]) @ np.c_[f.frame_points(lock)[:, :3], np.ones(f.counts[lock])].T
        b = np.linalg.inv(T_obj[t]) @ np.c_[f.frame_points(t)[:, :3], np.ones(f.counts[t])].T
        np.testing.assert_allclose(a, b, atol=1e-5)
    np.testing.assert_array_equal(f.track_ids[f.frame_slice(lock)], f.track_ids[f.frame_slice(lock + 1)])


def test_displacements_point_to_the_next_frame_positions(handmade_episode):
    res = extract_robot_episode(handmade_episode)
    f = res.flow.to_world()
    lock = res.qc["phases"][0]["lock_frame"]
    for t in range(lock, lock + 4):
        np.testing.assert_allclose(f.frame_points(t)[:, :3] + f.frame_points(t)[:, 3:6], f.frame_points(t + 1)[:, :3],
                                   atol=1e-5)


def test_outputs_and_qc_record_say_what_ran(handmade_episode):
    res = extract_robot_episode(handmade_episode)
    qc = res.qc
    assert qc["status"] == "done"
    assert qc["noun_extractor"] == "builtin" or qc["noun_extractor"].startswith("spacy")
    assert qc["interacting_object"]["label"] == "cube" and "cube" in qc["nouns"]
    assert qc["robot_mask"]["checked"] and qc["robot_mask"]["iou_mean"] > 0.9
    assert set(qc["finger_roles"][str(qc["first_contact_frame"])]) == {"front", "back"}
    assert res.agent_masks.shape == (handmade_episode.num_frames, 120, 160) and res.agent_masks.any()
    assert all(k in res.timings for k in ("5_render_robot", "7_contact", "9_tracks"))
    assert 0 <= res.flow.weights.min() and res.flow.weights.max() <= 1


def test_geometric_backends_run_without_the_dataset_masks(handmade_episode):
    ep = handmade_episode
    res = extract_robot_episode(ep, backends=RobotBackends.preset("geometric", ep))
    s = score_flow(res.flow, ep.ground_truth["contact_patch"])
    oracle = score_flow(extract_robot_episode(ep).flow, ep.ground_truth["contact_patch"])
    assert res.qc["backends"]["detector"] == "geometric" and not res.qc["robot_mask"]["checked"]
    # without the dataset's masks the object is a fitted box: the true contact is still found
    # (recall near the oracle's), at the price of extra points (precision at least half the oracle's)
    assert s["recall_at_1cm"] >= oracle["recall_at_1cm"] - 0.1
    assert s["precision_at_1cm"] >= 0.5 * oracle["precision_at_1cm"]


def test_misaligned_render_is_recovered_by_the_image_search(make_episode):
    """A calibration error of a few pixels: shift the recorded images, keep the camera."""
    ep = make_episode()
    st = ep.camera_stream()
    shift = lambda a: np.roll(np.roll(a, 2, axis=1), -1, axis=2)  # noqa: E731
    moved = CameraStream(st.name, st.camera, shift(st.rgb.read_all()), shift(st.depth.read_all()),
                         shift(st.segmentation.read_all()), st.segmentation_labels)
    ep2 = dataclasses.replace(ep, cameras={"exterior": moved})
    res = extract_robot_episode(ep2, RobotExtractionConfig(self_calibration_rounds=0))
    assert res.qc["robot_mask"]["max_shift_px"] == 2
    assert tuple(res.stages["shifts"][5]) == (2, -1)
    # self-calibration turns the camera instead: the renders then need no shift
    res = extract_robot_episode(ep2)
    dy, dx = res.qc["self_calibration"]["shift_px"]
    assert abs(dy - 2) < 0.3 and abs(dx + 1) < 0.3
    assert res.qc["robot_mask"]["max_shift_px"] <= 1


# ------------------------------------------------------------------ bad episodes
def _with_stream(ep, **changes):
    st = ep.camera_stream()
    fields = {f.name: getattr(st, f.name) for f in dataclasses.fields(st)} | changes
    return dataclasses.replace(ep, cameras={"exterior": CameraStream(**fields)})


def _skip_code(ep, **kw):
    with pytest.raises(EpisodeSkipped) as err:
        extract_robot_episode(ep, **kw)
    return err.value.code


def test_missing_calibration_is_skipped(handmade_episode):
    assert _skip_code(_with_stream(handmade_episode, calibrated=False)) == "missing_calibration"


def test_nan_depth_is_skipped(handmade_episode):
    depth = handmade_episode.camera_stream().depth.read_all().copy()
    depth[0, :, :] = np.nan
    assert _skip_code(_with_stream(handmade_episode, depth=depth)) == "invalid_depth"
    assert _skip_code(_with_stream(handmade_episode, depth=None)) == "missing_depth"


def test_joint_count_not_matching_the_urdf_is_skipped(handmade_episode):
    r = handmade_episode.robot
    robot = dataclasses.replace(r, joint_names=r.joint_names[:-1], joint_positions=r.joint_positions[:, :-1])
    assert _skip_code(dataclasses.replace(handmade_episode, robot=robot)) == "joint_mismatch"


def test_gripper_that_never_closes_is_skipped(handmade_episode):
    """Without open-gripper contact (pushes), a gripper that never closes has nothing to extract."""
    robot = dataclasses.replace(handmade_episode.robot, gripper_state=np.zeros(handmade_episode.num_frames))
    ep = dataclasses.replace(handmade_episode, robot=robot)
    assert _skip_code(ep, config=RobotExtractionConfig(open_contact=False)) == "gripper_never_closes"
    # with it (the default), contact is looked for in every frame near the object
    res = extract_robot_episode(ep)
    assert res.qc["phases"] == [] and res.flow.num_points > 0


def test_empty_object_mask_is_skipped(handmade_episode):
    seg = handmade_episode.camera_stream().segmentation.read_all().copy()
    seg[seg == 2] = 1  # the cube never appears in the segmentation
    ep = _with_stream(handmade_episode, segmentation=seg)
    # mask-based detection finds no candidate; the pose oracle has the box but no mask inside it
    assert _skip_code(ep) == "no_candidates"
    assert _skip_code(ep, backends=RobotBackends.preset("oracle_pose", ep)) == "empty_object_mask"


def test_empty_robot_mask_is_skipped(handmade_episode):
    seg = handmade_episode.camera_stream().segmentation.read_all().copy()
    seg[seg >= 10] = 0
    assert _skip_code(_with_stream(handmade_episode, segmentation=seg)) == "empty_robot_mask"


def test_unknown_embodiment_is_skipped(handmade_episode):
    robot = dataclasses.replace(handmade_episode.robot, embodiment="no_such_robot")
    assert _skip_code(dataclasses.replace(handmade_episode, robot=robot)) == "unknown_embodiment"


def test_robot_mask_disagreement_drops_frames_with_the_reason(handmade_episode):
    seg = handmade_episode.camera_stream().segmentation.read_all().copy()
    seg[20:24][seg[20:24] >= 10] = 0  # the detector misses the robot in four frames
    res = extract_robot_episode(_with_stream(handmade_episode, segmentation=seg),
                                RobotExtractionConfig(max_dropped_fraction=0.6))
    dropped = {d["frame"]: d for d in res.qc["dropped_frames"]}
    assert set(dropped) == {20, 21, 22, 23} and all(d["reason"] == "robot_mask_iou" for d in dropped.values())
    assert (res.flow.counts[20:24] == 0).all() and res.flow.counts[19] > 0
    with pytest.raises(EpisodeSkipped, match="too_many_dropped_frames"):
        extract_robot_episode(_with_stream(handmade_episode, segmentation=seg),
                              RobotExtractionConfig(max_dropped_fraction=0.1))


def test_interaction_filter_rejection_is_recorded(handmade_episode):
    class Disagree:
        name = "always_disagrees"

        def judge(self, sample):
            from contactflow.backends import FilterDecision

            return FilterDecision(False, 0.0, "test filter says no")

    b = RobotBackends.preset("oracle_masks", handmade_episode)
    b.interaction_filter = Disagree()
    res = extract_robot_episode(handmade_episode, backends=b)
    assert res.qc["status"] == "rejected" and res.qc["interaction_filter"]["reason"] == "test filter says no"


def test_no_robot_is_skipped(handmade_episode):
    ep = Episode("human", 10.0, "", handmade_episode.cameras, None)
    assert _skip_code(ep) == "no_robot"
