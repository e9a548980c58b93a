"""The simulated articulated hand (``sim_hand``): its generated URDF, and a short episode that
records ground-truth contact, the posed hand mesh and hand agent masks."""

import numpy as np
import pytest

from contactflow.core.transforms import invert, transform_points
from contactflow.data import sim_hand
from contactflow.data.embodiments import get_embodiment


@pytest.fixture(scope="module")
def hand_pick(tiny_config):
    from contactflow.sim import simulate_episode

    return simulate_episode(tiny_config(embodiment="sim_hand", width=96, height=72), seed=3)


def _loaded_hand():
    import pybullet as p

    from contactflow.sim.robot import SimRobot

    cid = p.connect(p.DIRECT)
    return p, cid, SimRobot(cid, get_embodiment("sim_hand"))


def test_urdf_builds_and_loads_with_a_palm_and_five_three_link_fingers():
    p, cid, robot = _loaded_hand()
    try:
        finger_joints = [n for n in robot.joint_names if n.split("_")[0] in sim_hand.FINGER_NAMES]
        assert len(finger_joints) == 15 and set(sim_hand.VIRTUAL_JOINTS) <= set(robot.joint_names)
        for f in sim_hand.FINGER_NAMES:
            for k in range(3):
                info = p.getJointInfo(robot.body, robot.joint_index[sim_hand.finger_joint(f, k)], physicsClientId=cid)
                assert info[2] == p.JOINT_REVOLUTE
        # collision shapes: the palm a 9 x 8 x 2.5 cm box, phalanges capsules 1.6-2 cm thick
        palm = p.getCollisionShapeData(robot.body, robot.link_index["palm"], physicsClientId=cid)[0]
        assert palm[2] == p.GEOM_BOX and np.allclose(palm[3], sim_hand.PALM_SIZE)
        for f in sim_hand.FINGER_NAMES:
            shape = p.getCollisionShapeData(robot.body, robot.link_index[sim_hand.phalanx_link(f, 2)],
                                            physicsClientId=cid)[0]
            assert shape[2] == p.GEOM_CAPSULE and 0.016 <= 2 * shape[3][1] <= 0.020
    finally:
        p.disconnect(cid)


def test_thumb_opposes_the_fingers_across_the_tcp_along_the_closing_axis():
    p, cid, robot = _loaded_hand()
    try:
        T_tcp = robot.tcp_pose()
        axis = T_tcp[:3, :3] @ np.asarray(robot.spec.gripper.closing_axis)
        meshes = sim_hand.hand_link_meshes()

        def along(link):
            s = p.getLinkState(robot.body, robot.link_index[link], computeForwardKinematics=1, physicsClientId=cid)
            T = np.eye(4)
            T[:3, :3] = np.reshape(p.getMatrixFromQuaternion(s[5]), (3, 3))
            T[:3, 3] = s[4]
            return float(np.mean((transform_points(T, meshes[link].vertices) - T_tcp[:3, 3]) @ axis))

        thumb = along(sim_hand.phalanx_link("thumb", 2))
        assert thumb < -0.03
        for f in ("index", "middle", "ring", "pinky"):
            assert along(sim_hand.phalanx_link(f, 2)) > 0.03
    finally:
        p.disconnect(cid)


def test_a_short_pick_records_contact_while_the_hand_holds_the_object(hand_pick):
    ep = hand_pick
    gt = ep.ground_truth["contact_patch"]
    assert gt.agents == sim_hand.agent_labels()
    carrying = np.isin(ep.metadata["phase"], ["lift", "transit"])
    assert carrying.any() and (gt.counts[carrying] > 0).all()
    assert ep.metadata["outcome"]["lifted"]
    # the open hand far above the object touches nothing
    settle = np.asarray(ep.metadata["phase"]) == "settle"
    assert (gt.counts[settle] == 0).all()


def test_the_recorded_mesh_is_the_rendered_hand(hand_pick):
    from contactflow.extract.human.render import render_mesh

    ep = hand_pick
    hand = ep.hands["right"]
    T = ep.num_frames
    assert hand.mesh_vertices.shape[0] == T and hand.mesh_faces.max() < hand.mesh_vertices.shape[1]
    assert set(np.unique(hand.mesh_parts)) == set(range(6)) and hand.mesh_pads.any()
    stream = ep.camera_stream("exterior")
    labels = [lab for lab in stream.segmentation_labels.values() if lab.startswith("hand/")]
    assert labels and all(lab.startswith("hand/right/") for lab in labels)
    covered, total = 0, 0
    for t in range(T):
        seg_hand = stream.agent_mask(t)  # the hand is the agent of the segmentation
        mask = render_mesh(hand.mesh_vertices[t], hand.mesh_faces, stream.camera,
                           T_cam_world=invert(stream.camera.T_world_cam)).mask
        covered += int((seg_hand & mask).sum())
        total += int(seg_hand.sum())
    assert total > 0 and covered / total > 0.9, (covered, total)


def test_a_hand_near_miss_closes_beside_the_object_without_touching_it(tiny_config):
    import dataclasses

    from contactflow.sim import simulate_episode
    from contactflow.sim.config import VARIED_TASKS

    cfg = tiny_config(embodiment="sim_hand", objects=("jenga",),
                      variation=dataclasses.replace(VARIED_TASKS, force_task="near_miss"))
    ep = simulate_episode(cfg, seed=1)
    assert ep.metadata["task"] == "near_miss" and np.max(ep.robot.gripper_state) > 0.9
    assert ep.ground_truth["contact_patch"].counts.sum() == 0


def test_the_same_seed_gives_the_same_hand_episode(tiny_config):
    from contactflow.sim import simulate_episode

    cfg = tiny_config(embodiment="sim_hand", objects=("lego",), num_frames=9)
    a, b = simulate_episode(cfg, seed=5), simulate_episode(cfg, seed=5)
    assert np.array_equal(a.hands["right"].mesh_vertices, b.hands["right"].mesh_vertices)
    assert np.array_equal(a.ground_truth["contact_patch"].counts, b.ground_truth["contact_patch"].counts)
    assert np.array_equal(a.cameras["exterior"].segmentation, b.cameras["exterior"].segmentation)
