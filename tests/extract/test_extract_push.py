"""Open-gripper contact (pushes): the box rule finds the face a finger pushes, which the finger hides."""

from dataclasses import replace

import pytest

from contactflow.extract.robot import RobotExtractionConfig, extract_robot_episode
from contactflow.extract.score import score_flow

pytest.importorskip("pybullet")


@pytest.mark.slow  # ~5 s: one simulated push at 160x120 and two extractions
def test_open_box_rule_finds_the_pushed_face():
    from contactflow.sim import SimConfig, simulate_episode
    from contactflow.sim.config import VARIED_TASKS

    cfg = SimConfig(embodiment="kuka_wsg50", width=160, height=120, failure_rate=0.0, distractors=(0, 0),
                    objects=("cube_small",), variation=replace(VARIED_TASKS, force_task="push"))
    ep = simulate_episode(cfg, seed=3)
    gt = ep.ground_truth["contact_patch"]
    assert (gt.counts > 0).sum() >= 3
    observed = score_flow(extract_robot_episode(ep, RobotExtractionConfig(open_box_rule=False)).flow, gt)
    boxed = score_flow(extract_robot_episode(ep, RobotExtractionConfig()).flow, gt)
    assert boxed["recall_at_1cm"] > observed["recall_at_1cm"] + 0.1, (observed, boxed)
    assert boxed["f1_at_1cm"] > observed["f1_at_1cm"], (observed, boxed)


def test_finger_presses_into_the_box_not_along_it():
    import numpy as np

    from contactflow.backends.protocols import Box3D
    from contactflow.extract.robot.contact import finger_presses

    box = Box3D("cube", np.eye(4), np.array([0.04, 0.04, 0.04]))
    rng = np.random.default_rng(0)
    pad = rng.uniform([-0.005, -0.01, -0.01], [0.005, 0.01, 0.01], (200, 3)) + [0.027, 0, 0]  # 2 mm off the +x face
    assert finger_presses(box, pad, pad - [0.004, 0, 0], 0.007)  # moving into the face (a push)
    assert not finger_presses(box, pad, pad - [0, 0, 0.01], 0.007)  # descending beside it (a pick's approach)
    assert not finger_presses(box, pad, pad + [0.004, 0, 0], 0.007)  # moving away
    assert not finger_presses(box, pad + [0.02, 0, 0], pad, 0.007)  # nowhere near the box this frame


@pytest.mark.slow  # ~6 s: two simulated episodes at 96x96 and their extractions
def test_a_closed_hand_swept_into_the_object_pushes_it_and_never_carries_it():
    from contactflow.sim import SimConfig, simulate_episode

    base = SimConfig(embodiment="panda", width=96, height=96, distractors=(0, 0), objects=("cube_small",))
    knock = simulate_episode(replace(base, force_failure_mode="knocked_over"), seed=5)
    gt = knock.ground_truth["contact_patch"]
    assert 1 <= (gt.counts > 0).sum() <= 4 and not knock.success  # the sweep touches it briefly and tips it
    flow = extract_robot_episode(knock, RobotExtractionConfig()).flow
    contact = int((flow.counts > 0).sum())
    assert 1 <= contact <= 4, f"{contact} frames of contact (a grasp carried to the tray: ~20)"
    clean = simulate_episode(replace(base, force_failure_mode="none"), seed=5)
    carried = extract_robot_episode(clean, RobotExtractionConfig()).flow
    assert (carried.counts > 0).sum() >= 8  # a hand that closes at the object still takes hold and carries
