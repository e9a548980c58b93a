"""End to end: a tiny MANO-like hand grasps and moves a box."""

import numpy as np
import pytest
import trimesh

from contactflow.extract.human.pipeline import HumanExtractionConfig, extract_human_episode


def _run(episode, mano, **kw):
    cfg = HumanExtractionConfig(mesh_samples=3000, **kw)
    return extract_human_episode(episode, cfg, mano={"right": mano})


def test_contact_points_lie_on_the_box_face_where_the_fingertips_touch(grasp_episode, tiny_mano, grasp_facts):
    BOX_EXTENTS, FAR_FRAMES, NUM_FRAMES = grasp_facts.box_extents, grasp_facts.far_frames, grasp_facts.num_frames
    res = _run(grasp_episode, tiny_mano)
    flow = res.flow.to_world()
    box = grasp_episode.objects["box"]
    assert (flow.counts[:FAR_FRAMES] == 0).all() and (flow.counts[FAR_FRAMES:] > 0).all()
    labels = set()
    for t in range(FAR_FRAMES, NUM_FRAMES):
        pts = flow.frame_points(t)
        local = (np.linalg.inv(box.poses[t]) @ np.c_[pts[:, :3], np.ones(len(pts))].T).T[:, :3]
        np.testing.assert_allclose(local[:, 0], -BOX_EXTENTS[0] / 2, atol=1e-5)  # the face the fingers touch
        assert (np.abs(local[:, 1:]) <= BOX_EXTENTS[1:] / 2 + 1e-6).all()
        # each contact point is within delta of a fingertip row (y = +-0.01, +-0.03; z = 0)
        assert np.min(np.abs(np.abs(local[:, 1:2]) - [0.01, 0.03]), axis=1).max() < 0.01
        sl = flow.frame_slice(t)
        labels |= {flow.agents[a] for a in flow.agent_ids[sl]}
    assert labels == {"hand/right/index", "hand/right/middle", "hand/right/ring", "hand/right/pinky"}


def test_displacements_equal_the_box_motion(grasp_episode, tiny_mano, grasp_facts):
    FAR_FRAMES, NUM_FRAMES = grasp_facts.far_frames, grasp_facts.num_frames
    flow = _run(grasp_episode, tiny_mano).flow.to_world()
    poses = grasp_episode.objects["box"].poses
    for t in range(FAR_FRAMES, NUM_FRAMES):
        pts = flow.frame_points(t).astype(np.float64)
        if t == NUM_FRAMES - 1:
            np.testing.assert_allclose(pts[:, 3:6], 0.0)
            continue
        step = poses[t + 1] @ np.linalg.inv(poses[t])
        moved = (step[:3, :3] @ pts[:, :3].T).T + step[:3, 3]
        np.testing.assert_allclose(pts[:, 3:6], moved - pts[:, :3], atol=1e-5)
    assert np.abs(flow.displacements).max() > 0.005  # the box does move


def test_points_keep_track_ids_and_weights_in_range(grasp_episode, tiny_mano, grasp_facts):
    FAR_FRAMES = grasp_facts.far_frames
    flow = _run(grasp_episode, tiny_mano).flow
    assert flow.coordinate_frame == "camera"
    assert (flow.track_ids >= 0).all()
    # the same object sample under the same fingertip is tracked through the still frames
    a, b = flow.frame_slice(FAR_FRAMES), flow.frame_slice(FAR_FRAMES + 1)
    assert set(flow.track_ids[a]) == set(flow.track_ids[b])
    assert (flow.weights > 0).all() and (flow.weights <= 1).all()


def test_agent_masks_are_the_rendered_hand(grasp_episode, tiny_mano, grasp_facts):
    FAR_FRAMES, NUM_FRAMES = grasp_facts.far_frames, grasp_facts.num_frames
    res = _run(grasp_episode, tiny_mano)
    cam = grasp_episode.cameras["exterior"].camera
    assert res.agent_masks.shape == (NUM_FRAMES, cam.height, cam.width)
    assert (res.agent_masks.sum((1, 2)) > 50).all()
    hand = grasp_episode.hands["right"]
    wrist = cam.world_to_cam(hand.mano_trans[FAR_FRAMES:FAR_FRAMES + 1])
    uv, _ = cam.project(wrist)
    r, c, inside = cam.pixel_of(uv)
    assert inside[0]
    ys, xs = np.nonzero(res.agent_masks[FAR_FRAMES])
    assert np.hypot(ys - r[0], xs - c[0]).min() <= 3


@pytest.mark.slow
def test_estimated_hands_fitted_through_the_pointmap_give_the_same_contacts(grasp_episode, tiny_mano, grasp_facts):
    """hand_source='estimate': oracle 2D keypoints lifted through a rendered depth map, MANO fitted."""
    FAR_FRAMES, NUM_FRAMES = grasp_facts.far_frames, grasp_facts.num_frames
    from contactflow.extract.human.mano import ManoLayer
    from contactflow.extract.human.pipeline import mano_from_track
    from contactflow.geometry.zbuffer import render_depth_ids

    stream = grasp_episode.cameras["exterior"]
    cam = stream.camera
    box = grasp_episode.objects["box"]
    mesh = trimesh.load(box.mesh_path, force="mesh")
    verts = mano_from_track(ManoLayer(tiny_mano), grasp_episode.hands["right"])["vertices"]
    depth = []
    for t in range(NUM_FRAMES):
        bv = (box.poses[t][:3, :3] @ mesh.vertices.T).T + box.poses[t][:3, 3]
        allv = cam.world_to_cam(np.concatenate([verts[t], bv]))
        faces = np.concatenate([tiny_mano.faces, np.asarray(mesh.faces) + len(verts[t])])
        d = render_depth_ids(allv, faces, np.zeros(len(faces), np.int32), cam).depth
        depth.append(np.where(np.isfinite(d), d, 0.0).astype(np.float32))
    stream.depth = np.stack(depth)
    grasp_episode.validate()
    # the pointmap sees the skin, not the joint: ~6 mm bias, hence a looser contact distance
    from contactflow.extract.human.contact import ContactConfig

    res = _run(grasp_episode, tiny_mano, hand_source="estimate", contact=ContactConfig(delta_contact_dist=0.015))
    rmse = [r for r in res.qc["hands"]["right"]["fit_rmse_m"] if r is not None]
    assert len(rmse) == NUM_FRAMES and max(rmse) < 0.01
    assert (res.flow.counts[:FAR_FRAMES] == 0).all() and (res.flow.counts[FAR_FRAMES:] > 0).all()


def test_a_one_frame_touch_is_removed_by_the_temporal_smoothing(grasp_episode, tiny_mano, grasp_facts):
    from contactflow.extract.human.contact import ContactConfig

    grasp_episode.hands["right"].mano_trans[1] = 0.0  # frame 1 alone: the hand at the box (a glitch)
    raw = _run(grasp_episode, tiny_mano, contact=ContactConfig(smoothing="none")).flow.counts
    smoothed = _run(grasp_episode, tiny_mano).flow.counts
    assert raw[1] > 0 and smoothed[1] == 0
    assert (smoothed[grasp_facts.far_frames:] > 0).all()


def test_left_hand_grasp_labels_the_left_fingers(grasp_episode_left, grasp_facts):
    from contactflow.extract.human.mano import synthetic_mano_model

    left = synthetic_mano_model(0, side="left")
    cfg = HumanExtractionConfig(mesh_samples=3000)
    flow = extract_human_episode(grasp_episode_left, cfg, mano={"left": left}).flow
    assert (flow.counts[:grasp_facts.far_frames] == 0).all() and (flow.counts[grasp_facts.far_frames:] > 0).all()
    used = {flow.agents[a] for a in np.unique(flow.agent_ids)}
    assert used == {"hand/left/index", "hand/left/middle", "hand/left/ring", "hand/left/pinky"}


def _render_depth_and_segmentation(episode, mano, side="right"):
    """Depth + segmentation (1 = box, 2 = hand) of the scene rendered into its camera."""
    from contactflow.extract.human.mano import ManoLayer
    from contactflow.extract.human.pipeline import mano_from_track
    from contactflow.geometry.zbuffer import render_depth_ids

    stream = episode.cameras["exterior"]
    cam = stream.camera
    box = episode.objects["box"]
    mesh = trimesh.load(box.mesh_path, force="mesh")
    verts = mano_from_track(ManoLayer(mano), episode.hands[side])["vertices"]
    depth, seg = [], []
    for t in range(episode.num_frames):
        bv = (box.poses[t][:3, :3] @ mesh.vertices.T).T + box.poses[t][:3, 3]
        allv = cam.world_to_cam(np.concatenate([bv, verts[t]]))
        faces = np.concatenate([np.asarray(mesh.faces), mano.faces + len(bv)])
        ids = np.concatenate([np.ones(len(mesh.faces), np.int32), np.full(len(mano.faces), 2, np.int32)])
        r = render_depth_ids(allv, faces, ids, cam)
        depth.append(np.where(np.isfinite(r.depth), r.depth, 0.0).astype(np.float32))
        seg.append(np.where(r.ids >= 0, r.ids, 0).astype(np.int32))
    stream.depth, stream.segmentation = np.stack(depth), np.stack(seg)
    stream.segmentation_labels = {1: "object/box", 2: f"hand/{side}"}
    episode.validate()


def test_pointmap_objects_use_the_segmenter_and_nearest_neighbour_motion(tmp_path, tiny_mano, grasp_facts,
                                                                          grasp_factory):
    """Object points from the depth inside a Segmenter2D mask; displacement by nearest neighbour."""
    from contactflow.backends.oracle import OracleSegmenter2D
    from contactflow.core.camera import Camera
    from contactflow.data.episode import CameraStream

    # look at the touched face (-x) obliquely from behind the hand so the pointmap sees it
    ep = grasp_factory(tmp_path)
    K = Camera.from_fov(320, 240, 60.0).K
    cam = Camera.look_at(K, 320, 240, eye=[-0.15, -0.2, 0.3], target=[0.1, 0.0, 0.0])
    ep.cameras["exterior"] = CameraStream("exterior", cam, np.zeros((grasp_facts.num_frames, 240, 320, 3), np.uint8))
    _render_depth_and_segmentation(ep, tiny_mano)
    from contactflow.extract.human.contact import ContactConfig

    cfg = HumanExtractionConfig(object_points="pointmap", modulate=False,
                                contact=ContactConfig(delta_contact_dist=0.012))
    res = extract_human_episode(ep, cfg, mano={"right": tiny_mano}, segmenter=OracleSegmenter2D(ep, "exterior"))
    flow = res.flow.to_world()
    far = grasp_facts.far_frames
    assert (flow.counts[:far] == 0).all() and flow.counts[far:].sum() > 0
    assert (flow.track_ids == -1).all()  # pointmap points carry no correspondence
    box = ep.objects["box"]
    for t in range(far, grasp_facts.num_frames - 1):
        pts = flow.frame_points(t).astype(np.float64)
        if not len(pts):
            continue
        local = (np.linalg.inv(box.poses[t]) @ np.c_[pts[:, :3], np.ones(len(pts))].T).T[:, :3]
        assert np.abs(local[:, 0] + grasp_facts.box_extents[0] / 2).max() < 2e-3  # on the touched face
        step = box.poses[t + 1] @ np.linalg.inv(box.poses[t])
        true = (step[:3, :3] @ pts[:, :3].T).T + step[:3, 3] - pts[:, :3]
        # ICP on the visible box (three faces): the rigid motion up to a few millimeters
        assert np.linalg.norm(pts[:, 3:6] - true, axis=1).max() < 3e-3
    icp = res.qc["hands"]["right"]["objects"]["box"]["icp_rmse_m"]
    assert max(icp.values()) < 3e-3
    # nearest-neighbour correspondence loses the motion along the touched face (z here)
    cfg.displacement = "nearest"
    nearest = extract_human_episode(ep, cfg, mano={"right": tiny_mano},
                                    segmenter=OracleSegmenter2D(ep, "exterior")).flow.to_world()
    t = grasp_facts.still_frames
    assert np.abs(nearest.frame_points(t)[:, 5]).max() < 0.005 < np.abs(flow.frame_points(t)[:, 5]).min()


def test_box_check_rejects_a_sample_whose_detected_box_misses_the_object(grasp_episode, tiny_mano):
    class Boxes:
        def __init__(self, box):
            self.box = box

        def detect_boxes(self, rgb, prompt):
            return [np.array(self.box, float)]

    cfg = HumanExtractionConfig(mesh_samples=500)
    good = extract_human_episode(grasp_episode, cfg, mano={"right": tiny_mano}, box_detector=Boxes([0, 0, 159, 119]))
    bad = extract_human_episode(grasp_episode, cfg, mano={"right": tiny_mano}, box_detector=Boxes([0, 0, 20, 20]))
    assert good.qc["accepted"] and good.qc["box_check"]["box"]["coverage"] == 1.0
    assert not bad.qc["accepted"] and bad.qc["box_check"]["box"]["coverage"] < 0.9


def test_result_is_written_by_the_shared_extraction_writer(tmp_path, grasp_episode, tiny_mano):
    from contactflow.core.io import load_flow
    from contactflow.extract.robot.output import load_agent_masks, write_outputs

    res = extract_human_episode(grasp_episode, HumanExtractionConfig(mesh_samples=500), mano={"right": tiny_mano})
    paths = write_outputs(tmp_path / "out", grasp_episode.episode_id, res.flow, res.agent_masks, res.qc)
    back = load_flow(paths["flow"])
    np.testing.assert_allclose(back.points, res.flow.points)
    assert back.agents == res.flow.agents
    assert (load_agent_masks(paths["agent_masks"]) == res.agent_masks).all()


@pytest.mark.slow
def test_hands_given_only_as_3d_joints_are_fitted_and_give_the_same_contacts(grasp_episode, tiny_mano, grasp_facts):
    from contactflow.extract.human.mano import ManoLayer
    from contactflow.extract.human.pipeline import mano_from_track

    reference = _run(grasp_episode, tiny_mano)
    hand = grasp_episode.hands["right"]
    hand.joints = mano_from_track(ManoLayer(tiny_mano), hand)["keypoints"]
    hand.mano_pose, hand.mano_trans = None, None
    res = _run(grasp_episode, tiny_mano)
    assert res.qc["hands"]["right"]["source"] == "MANO fitted to dataset joints"
    assert max(res.qc["hands"]["right"]["fit_rmse_m"]) < 1e-3
    np.testing.assert_array_equal(res.flow.counts, reference.flow.counts)
    np.testing.assert_allclose(res.flow.points[:, :6], reference.flow.points[:, :6], atol=1e-4)
