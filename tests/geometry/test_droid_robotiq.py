"""DROID's Franka + Robotiq 2F-85 (``droid_panda_robotiq``): the generated description against the
numbers it is built from (85 mm stroke, pads meeting at the 0.1493 m TCP, DROID's gripper_position)."""

import numpy as np
import pytest

from contactflow.data import robot_descriptions as rd
from contactflow.data.embodiments import get_embodiment
from contactflow.geometry.description import load_robot_model

pytest.importorskip("pybullet_data")
pytest.importorskip("yourdfpy")


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("CONTACTFLOW_CACHE", str(tmp_path_factory.mktemp("cache")))
    spec = get_embodiment("droid_panda_robotiq")
    path = spec.resolve_path()
    mp.undo()
    return spec, load_robot_model(path)


def _pads_in_tcp(spec, model, state: float):
    g = spec.gripper
    q = {f"panda_joint{i}": np.array([0.3 * (-1) ** i]) for i in range(1, 8)}  # any arm pose
    q["finger_joint"] = g.positions_for_states([state])[:, 0]
    fk = model.forward_kinematics(q)
    T_tcp = fk[g.tcp_link][0] @ np.block([[np.eye(3), np.array(g.tcp_offset)[:, None]], [np.zeros((1, 3)), 1]])
    out = []
    for link in g.finger_links:
        T = np.linalg.inv(T_tcp) @ fk[link][0]
        v = model.meshes[link].vertices
        out.append(v @ T[:3, :3].T + T[:3, 3])
    return out


def test_the_generated_description_has_the_franka_arm_and_one_driven_gripper_joint(model):
    spec, m = model
    assert m.movable_joints == tuple(f"panda_joint{i}" for i in range(1, 8)) + ("finger_joint",)
    for link in spec.gripper.finger_links + ("panda_link7", "robotiq_arg2f_base_link"):
        assert link in m.meshes


@pytest.mark.parametrize("state", [0.0, 0.25, 0.5, 0.75, 1.0])
def test_pad_gap_is_droids_gripper_position_and_pads_close_on_the_tcp(model, state):
    """gripper_position = 1 - gap / 85 mm (droid/franka/robot.py) through the linkage, to 0.5 mm."""
    spec, m = model
    left, right = _pads_in_tcp(spec, m, state)
    axis = np.array(spec.gripper.closing_axis)
    gap = (left @ axis).min() - (right @ axis).max()
    assert gap == pytest.approx((1 - state) * rd.ROBOTIQ_2F85_STROKE, abs=5e-4)
    mid = (left.mean(0) + right.mean(0)) / 2
    assert np.abs(mid[:2]).max() < 1e-6  # pads symmetric about the flange axis, moving along closing_axis
    if state == 1.0:  # closed: the pad centres are at the TCP the reader uses (0.1493 m along the flange)
        assert abs(mid[2]) < 1e-6
    else:  # open: the 2F-85 pads sit nearer the hand (they travel 14 mm along z while closing)
        assert -0.015 < mid[2] < 0


def test_linkage_numbers_agree_with_the_published_limits():
    # the 85 mm stroke fixes the pad thickness; then the pads touch at the descriptions' 0.8 rad limit
    assert 2 * rd.pad_half_thickness() == pytest.approx(0.0074, abs=2e-4)
    assert rd.closed_angle() == pytest.approx(0.8, abs=0.01)
    assert float(rd.pad_centre(rd.closed_angle())[1]) == pytest.approx(0.145, abs=0.002)  # Menagerie's pinch site
    assert 0 < rd.coupling_length() < 0.01
