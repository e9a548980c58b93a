"""The embodiment registry entries match the robot description files."""

import numpy as np
import pytest

from contactflow.core.errors import ValidationError
from contactflow.data.embodiments import EMBODIMENTS, get_embodiment
from contactflow.extract.robot.kinematics import episode_kinematics


@pytest.mark.parametrize("name", ["panda", "kuka_wsg50"])
def test_registered_names_exist_in_the_description_and_open_width_is_measured(name):
    import pybullet as p

    from contactflow.sim.robot import SimRobot

    spec = get_embodiment(name)
    cid = p.connect(p.DIRECT)
    try:
        robot = SimRobot(cid, spec)  # raises ValidationError on any unknown joint or link name
        # the recorded base pose is the base's link frame (pybullet reports its inertial frame)
        np.testing.assert_allclose(robot.base_pose()[:3, 3], spec.extra["base_position"], atol=1e-6)
        g = spec.gripper
        assert len(g.finger_links) == len(g.finger_labels) == 2
        assert robot.gripper_width() == pytest.approx(g.open_width, abs=0.004)
        assert robot.state().gripper_state == pytest.approx(0.0, abs=1e-6)
        # the TCP sits between the pads
        pads = [robot.link_pose(link)[:3, 3] for link in robot.pad_links]
        tcp = robot.tcp_pose()[:3, 3]
        closing = robot.tcp_pose()[:3, :3] @ np.asarray(g.closing_axis)
        assert abs(np.dot(tcp - (pads[0] + pads[1]) / 2, closing)) < 0.005
    finally:
        p.disconnect(cid)


def test_gripper_state_maps_joint_positions_linearly():
    g = get_embodiment("kuka_wsg50").gripper
    assert g.state_from_positions(g.open_positions) == 0.0
    assert g.state_from_positions(g.closed_positions) == 1.0
    assert g.state_from_positions(g.positions_for_state(0.25)) == pytest.approx(0.25)


def test_unknown_embodiment_lists_the_known_ones():
    with pytest.raises(ValidationError, match="kuka_wsg50"):
        get_embodiment("ur5")
    assert {"panda", "kuka_wsg50"} <= set(EMBODIMENTS)


def test_recorded_base_and_joints_reproduce_the_tcp_through_the_description(panda_clean, kuka_clean):
    """T_world_base (the base's link frame) + forward kinematics of the description file gives the
    recorded ee_pose: what extraction relies on."""
    for ep in (panda_clean, kuka_clean):
        k = episode_kinematics(ep.robot)
        np.testing.assert_allclose(k.tcp, ep.robot.ee_pose, atol=1e-5)
