"""Strict scoring (Chamfer, contact-frame P/R, missed episodes, bootstrap CIs), the
kinematics-only baseline, the backend sets and the sensor-noise models."""

import dataclasses

import numpy as np
import pytest

from contactflow.backends import ObjectPoseOracle, OracleMaskDetector3D, OraclePoseDetector3D
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.extract.robot import RobotBackends, extract_robot_episode
from contactflow.extract.robot.baseline import kinematics_only_flow
from contactflow.extract.score import aggregate_scores, score_flow, score_missed
from contactflow.sim.noise import SensorNoise, apply_sensor_noise, noisy_depth, noisy_segmentation


def _flow(frames):
    return ContactFlow.from_frames([np.c_[np.asarray(f, float).reshape(-1, 3), np.zeros((len(f), 3)), np.ones(len(f))]
                                    if len(f) else np.zeros((0, 7)) for f in frames], 10.0, coordinate_frame="world")


def test_chamfer_and_frame_detection():
    pts = np.stack(np.meshgrid(np.arange(4) * 0.03, np.arange(4) * 0.03, [0.0]), -1).reshape(-1, 3)
    gt = _flow([[], pts, pts, []])
    pred = _flow([pts, pts + [0.002, 0, 0], [], []])
    s = score_flow(pred, gt)
    assert s["chamfer_mm"] == pytest.approx(2.0)  # one frame with both sides, 2 mm each way
    assert s["frame_precision"] == 0.5 and s["frame_recall"] == 0.5


def test_a_missed_episode_counts_all_its_ground_truth_as_misses():
    pts = np.zeros((10, 3))
    good = score_flow(_flow([pts, pts]), _flow([pts, pts]))
    missed = score_missed(_flow([pts, pts]), reason="skipped:no_contact")
    agg = aggregate_scores([good, missed], ci_samples=0)
    assert agg["recall_at_1cm"] == 0.5 and agg["precision_at_1cm"] == 1.0
    assert agg["frame_recall"] == 0.5 and agg["episodes_missed"] == 1


def test_bootstrap_interval_brackets_the_pooled_value_and_narrows_with_agreement():
    rng = np.random.default_rng(0)
    eps = []
    for _ in range(30):
        pts = rng.uniform(size=(20, 3))
        off = pts + rng.normal(0, 0.004, pts.shape) * (rng.uniform() < 0.5)
        eps.append(score_flow(_flow([off]), _flow([pts])))
    agg = aggregate_scores(eps, ci_samples=300)
    lo, hi = agg["ci95"]["f1_at_5mm"]
    assert lo <= agg["f1_at_5mm"] <= hi and hi - lo > 0.01
    same = aggregate_scores([score_flow(_flow([p]), _flow([p])) for p in [rng.uniform(size=(5, 3))] * 5],
                            ci_samples=100)
    assert same["ci95"]["f1_at_5mm"] == [1.0, 1.0]


def test_kinematics_only_baseline_puts_points_on_the_inner_faces_while_closed(handmade_episode):
    ep = handmade_episode
    f = kinematics_only_flow(ep)
    closed = ep.robot.gripper_state >= 0.1
    assert ((f.counts > 0) == closed).all()
    s = score_flow(f, ep.ground_truth["contact_patch"])
    assert s["recall_at_1cm"] > 0.5  # the faces are where the cube is held ...
    assert s["frame_precision"] < 1.0  # ... but closed frames before the touch count as contact


def test_backend_sets_read_what_they_are_named_for(handmade_episode):
    ep = handmade_episode
    masks, pose = RobotBackends.preset("oracle_masks", ep), RobotBackends.preset("oracle_pose", ep)
    assert masks.object_pose is None and isinstance(masks.detector, OracleMaskDetector3D)
    assert isinstance(pose.object_pose, ObjectPoseOracle) and isinstance(pose.detector, OraclePoseDetector3D)
    # the mask detector never reads the object's pose: a wrong pose track changes nothing
    wrong = {"cube": dataclasses.replace(ep.objects["cube"], poses=ep.objects["cube"].poses * 0 + np.eye(4))}
    ep2 = dataclasses.replace(ep, objects=wrong)
    a = extract_robot_episode(ep, backends=RobotBackends.preset("oracle_masks", ep))
    b = extract_robot_episode(ep2, backends=RobotBackends.preset("oracle_masks", ep2))
    np.testing.assert_array_equal(a.flow.points, b.flow.points)
    assert a.qc["backends"]["set"] == "oracle_masks"
    with pytest.raises(ValidationError, match="oracle_pose"):
        RobotBackends.preset("oracle", ep)


def test_stereo_depth_noise_grows_with_depth_squared():
    from contactflow.core.camera import Camera

    cam = Camera.from_fov(320, 240, 50.0)
    rng = np.random.default_rng(0)
    err = {}
    for z in (0.5, 1.0):
        d = noisy_depth(np.full((240, 320), z, np.float32), cam, 0.1, 0.095, rng)
        err[z] = float(np.nanstd(d - z))
    assert err[1.0] / err[0.5] == pytest.approx(4.0, rel=0.1)


def test_mask_noise_and_missing_masks():
    seg = np.zeros((40, 30, 30), np.int32)
    seg[:, 10:20, 10:20] = 3
    labels = {0: "background", 3: "object/cube"}
    rng = np.random.default_rng(1)
    out = noisy_segmentation(seg, labels, SensorNoise(mask_dilate_px=2, missing_mask_rate=0.25), rng)
    areas = (out == 3).sum((1, 2))
    assert (areas == 0).sum() >= 3  # some frames lose the mask
    kept = areas[areas > 0]
    assert set(kept) - {100} and kept.min() >= 36 and kept.max() <= 196  # eroded/dilated by at most 2 px


def test_apply_sensor_noise_leaves_the_ground_truth_and_shifts_calibration(handmade_episode):
    ep = handmade_episode
    noisy = apply_sensor_noise(ep, SensorNoise(extrinsic_mm=5.0, extrinsic_deg=0.5, time_offset_frames=1), seed=2)
    assert noisy.ground_truth is ep.ground_truth
    dt = np.linalg.norm(noisy.camera_stream().camera.T_world_cam[:3, 3] - ep.camera_stream().camera.T_world_cam[:3, 3])
    assert dt == pytest.approx(0.005, abs=1e-6)
    assert noisy.metadata["sensor_noise"]["time_offset_frames"] == 1


@pytest.mark.parametrize("noise", [SensorNoise(time_offset_frames=1), SensorNoise(extrinsic_mm=5.0, extrinsic_deg=0.5)])
def test_self_calibration_recovers_timing_and_camera_rotation(handmade_episode, noise):
    """The joint signals one frame late / a 5 mm + 0.5 degree calibration error: the detected
    robot masks correct them (seed 0 draws a non-zero offset and an error of about 3 px)."""
    from contactflow.extract.robot import RobotExtractionConfig

    ep = apply_sensor_noise(handmade_episode, noise, seed=0 if noise.time_offset_frames else 2)
    gt = ep.ground_truth["contact_patch"]
    raw = score_flow(extract_robot_episode(ep, RobotExtractionConfig(self_calibration_rounds=0)).flow, gt)
    res = extract_robot_episode(ep)
    fixed = score_flow(res.flow, gt)
    assert fixed["f1_at_5mm"] >= raw["f1_at_5mm"] + 0.1 and fixed["f1_at_5mm"] > 0.8
    if noise.time_offset_frames:
        assert res.qc["self_calibration"]["time_offset_frames"] == -1


def test_self_calibration_without_a_robot_segmenter_finds_the_time_offset_from_depth(handmade_episode):
    """The geometric set has no robot mask detector: the offset comes from render-and-compare on
    depth (``sync_by_depth``), and the carried contact no longer trails the arm by a frame."""
    from contactflow.extract.robot import RobotExtractionConfig

    ep = apply_sensor_noise(handmade_episode, SensorNoise(time_offset_frames=1), seed=0)
    gt = ep.ground_truth["contact_patch"]
    backends = RobotBackends.preset("geometric", ep)
    raw = score_flow(extract_robot_episode(ep, RobotExtractionConfig(self_calibration_rounds=0), backends).flow, gt)
    res = extract_robot_episode(ep, backends=backends)
    sync = res.qc["self_calibration"]
    assert sync["time_offset_frames"] == -1 and sync["shift_px"] == [0.0, 0.0]
    assert sync["iou_by_offset"]["-1"] > sync["iou_by_offset"]["0"] + 0.05  # depth agreement per offset
    fixed = score_flow(res.flow, gt)
    assert fixed["f1_at_5mm"] >= raw["f1_at_5mm"] + 0.1, (raw, fixed)
    # without an offset the depth test leaves the timing alone
    clean = extract_robot_episode(handmade_episode, backends=RobotBackends.preset("geometric", handmade_episode))
    assert clean.qc["self_calibration"]["time_offset_frames"] == 0


def test_interaction_filter_judges_closed_gripper_frames_only():
    from contactflow.backends import GeometricInteractionFilter, InteractionSample

    T = 20
    state = np.zeros(T)
    contact = np.zeros(T, bool)
    contact[5:12] = True  # a push: contact with the open hand
    f = GeometricInteractionFilter()
    push = InteractionSample("p", "push it", contact, state, np.zeros(T), 0.1)
    assert f.judge(push).accepted
    state[5:12] = 1.0  # the same contact frames, but closed at the object and predicted: still kept
    assert f.judge(dataclasses.replace(push, gripper_state=state)).accepted
    far = dataclasses.replace(push, gripper_state=state, tcp_to_object=np.full(T, 0.5))
    assert not f.judge(far).accepted  # closed away from the object: no interaction predicted
