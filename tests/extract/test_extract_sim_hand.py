"""Human extraction on the simulated hand (``sim_hand``): the human pipeline on the recorded hand
mesh (``oracle_hand_mesh``), the hand's kinematics-only baseline and the object-pose bound,
scored against the simulator's contact patch; through ``run_extraction`` like the grippers."""

import dataclasses

import numpy as np
import pytest

from contactflow.core.errors import ValidationError
from contactflow.extract.human.baseline import hand_kinematics_only_flow
from contactflow.extract.human.pipeline import HumanExtractionConfig, extract_human_episode
from contactflow.extract.score import score_flow


@pytest.fixture(scope="module")
def hand_episode():
    from contactflow.sim import SimConfig, simulate_episode

    cfg = SimConfig(embodiment="sim_hand", objects=("cube_small",), width=160, height=120, fps=4.0,
                    force_failure_mode="none", distractors=(0, 0))
    return simulate_episode(cfg, seed=3)


def _config(ep, object_points="pointmap"):
    return HumanExtractionConfig(hand_source="mesh", object_points=object_points, objects=(ep.metadata["object"],))


def test_the_pipeline_finds_contact_where_the_simulator_has_it(hand_episode):
    ep = hand_episode
    gt = ep.ground_truth["contact_patch"]
    res = extract_human_episode(ep, _config(ep))
    s = score_flow(res.flow, gt)
    assert all(np.isfinite(s[k]) for k in ("f1_at_5mm", "f1_at_1cm", "chamfer_mm"))
    gt_frames, got = gt.counts > 0, res.flow.counts > 0
    assert gt_frames.any() and (got & gt_frames).sum() >= 0.6 * gt_frames.sum()
    assert not (got & ~gt_frames).any() or (got & ~gt_frames).sum() <= 2
    assert s["f1_at_1cm"] > 0.2
    # agents are the hand's parts, as for MANO hands; masks are the rendered hand
    assert res.flow.agents[:6] == ("hand/right/thumb", "hand/right/index", "hand/right/middle", "hand/right/ring",
                                   "hand/right/pinky", "hand/right/palm")
    assert res.agent_masks.any(axis=(1, 2)).all()


def test_the_object_pose_bound_and_the_kinematics_baseline_score_finite(hand_episode):
    ep = hand_episode
    gt = ep.ground_truth["contact_patch"]
    bound = score_flow(extract_human_episode(ep, _config(ep, "mesh")).flow, gt)
    base = score_flow(hand_kinematics_only_flow(ep), gt)
    for s in (bound, base):
        assert np.isfinite(s["f1_at_5mm"]) and np.isfinite(s["f1_at_1cm"])
    assert bound["f1_at_1cm"] > 0.5
    # the baseline says contact exactly while some finger is flexed: not before the hand closes
    first_closed = int(np.argmax(np.asarray(ep.robot.gripper_state) >= 0.1))
    assert (hand_kinematics_only_flow(ep).counts[:max(first_closed - 1, 0)] == 0).all()


def test_run_extraction_scores_a_sim_hand_dataset_with_the_baselines(hand_episode, tmp_path):
    from contactflow.data.lerobot import write_dataset
    from contactflow.extract.runner import ExtractJob, run_extraction
    from contactflow.sim.noise import DEFAULT_NOISE

    root = write_dataset(tmp_path / "ds", [dataclasses.replace(hand_episode, episode_id="hand-0")], fps=4.0,
                         robot_type="sim_hand")
    summary = run_extraction(ExtractJob(str(root), str(tmp_path / "out"), score=True, noise=DEFAULT_NOISE),
                             progress=False).to_dict()
    assert summary["status"] == {"done": 1}
    assert summary["score_backends"] == ["oracle_hand_mesh"]
    for table in (summary["score"], summary["baselines"]["kinematics_only"]["score"],
                  summary["baselines"]["oracle_pose"]["score"]):
        assert np.isfinite(table["sim_hand"]["f1_at_5mm"])
    bad = run_extraction(ExtractJob(str(root), str(tmp_path / "out_geo"), backends="geometric", score=True),
                         progress=False).to_dict()
    assert bad["status"] == {"skipped": 1} and "oracle_hand_mesh" in bad["items"][0]["detail"]


def test_mesh_hands_need_a_mesh_and_valid_faces(hand_episode):
    from contactflow.data.episode import HandTrack

    ep = hand_episode
    bare = dataclasses.replace(ep, hands={"right": HandTrack("right")})
    with pytest.raises(ValidationError, match="mesh_vertices"):
        extract_human_episode(bare, _config(ep))
    h = ep.hands["right"]
    with pytest.raises(ValidationError, match="mesh_faces"):
        dataclasses.replace(ep, hands={"right": dataclasses.replace(h, mesh_faces=h.mesh_faces + 10**6)})
    no_hand = dataclasses.replace(ep, hands={})
    with pytest.raises(ValidationError, match="posed hand mesh"):
        hand_kinematics_only_flow(no_hand)


def test_a_frame_without_the_object_mask_leaves_a_json_clean_qc(hand_episode):
    import json

    ep = hand_episode
    st = ep.camera_stream("exterior")
    seg = np.array(st.segmentation, copy=True)
    k = int(np.flatnonzero(ep.ground_truth["contact_patch"].counts)[2])
    seg[k][np.isin(seg[k], st.label_ids("object/"))] = 0  # a missing mask: no object points in frame k
    cams = dict(ep.cameras, exterior=dataclasses.replace(st, segmentation=seg))
    res = extract_human_episode(dataclasses.replace(ep, cameras=cams), _config(ep))
    assert res.flow.counts[k] == 0
    icp = res.qc["hands"]["right"]["objects"][ep.metadata["object"]]["icp_rmse_m"]
    assert icp[k - 1] is None  # the ICP step into the empty frame has no residual (was inf)
    json.dumps(res.qc, allow_nan=False)
