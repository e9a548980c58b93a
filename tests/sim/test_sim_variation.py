"""Task variation (``SimConfig.variation``): pushes, near misses, coupled fingers, jittered timing."""

from dataclasses import replace

import numpy as np
import pytest

from contactflow.core.errors import ValidationError
from contactflow.data.embodiments import get_embodiment
from contactflow.sim import SimConfig, simulate_episode
from contactflow.sim.config import VARIED_TASKS, TaskVariation
from contactflow.sim.tasks import PhaseDurations, TaskDraw, jittered_phases

pytest.importorskip("pybullet")


def _cfg(task, **kw):
    return SimConfig(embodiment="panda", width=64, height=48, failure_rate=0.0, distractors=(0, 0),
                     objects=("cube_small",), variation=replace(VARIED_TASKS, force_task=task, **kw))


def test_near_miss_closes_without_contact():
    ep = simulate_episode(_cfg("near_miss"), seed=3)
    assert ep.metadata["task"] == "near_miss"
    assert (ep.robot.gripper_state >= 0.1).sum() >= 5  # the gripper does close ...
    assert ep.ground_truth["contact_patch"].num_points == 0  # ... beside the object


def test_push_touches_with_the_open_gripper():
    ep = simulate_episode(_cfg("push"), seed=3)
    gt = ep.ground_truth["contact_patch"]
    touching = gt.counts > 0
    assert touching.sum() >= 3
    assert (ep.robot.gripper_state[touching] < 0.5).all()  # the hand never grips
    obj = ep.objects["cube_small"].poses[:, :3, 3]
    assert np.linalg.norm(obj[-1, :2] - obj[0, :2]) > 0.02  # the object was slid along the table


def test_coupled_fingers_stay_symmetric():
    names = None
    asym = {}
    for couple in (False, True):
        ep = simulate_episode(_cfg("pick", couple_fingers=couple, tilt_deg=(0.0, 0.0)), seed=3)
        names = list(ep.robot.joint_names)
        g = get_embodiment("panda").gripper
        q = ep.robot.joint_positions[:, [names.index(n) for n in g.opening_joints]]
        asym[couple] = float(np.abs(q[:, 0] - q[:, 1]).max())
    assert asym[True] < 0.002
    assert asym[True] < asym[False]


def test_jittered_phases_keep_the_length_and_change_the_timing():
    ph = PhaseDurations()
    j = jittered_phases(ph, TaskDraw(phase_scale=(1.3, 0.7, 1.0, 1.2, 0.8, 1.0, 1.0, 1.1, 0.9)))
    assert j.total == pytest.approx(ph.total)
    assert j.settle > ph.settle and j.approach < ph.approach
    assert jittered_phases(ph, TaskDraw()) == ph


def test_variation_is_validated():
    with pytest.raises(ValidationError, match="variation.tasks"):
        SimConfig(variation=TaskVariation(tasks=("fly",)))
    with pytest.raises(ValidationError, match="phase_jitter"):
        SimConfig(variation=TaskVariation(phase_jitter=1.5))
    with pytest.raises(ValidationError, match="grasp_height"):
        SimConfig(variation=TaskVariation(grasp_height=(0.01, -0.01)))
    with pytest.raises(ValidationError, match="grasp_height"):
        SimConfig(variation=TaskVariation(grasp_height=(-0.1, 0.0)))
    cfg = SimConfig(variation=VARIED_TASKS)
    assert SimConfig.from_dict(cfg.to_dict()) == cfg


def _contact_above_centre(ep) -> float:
    """Mean height (m) of the contact patch above the object's centre over the frames it is touched."""
    gt, poses = ep.ground_truth["contact_patch"], ep.objects["cube_small"].poses
    rel = [gt.points[gt.offsets[t]:gt.offsets[t + 1], 2].mean() - poses[t][2, 3]
           for t in range(len(poses)) if gt.offsets[t + 1] > gt.offsets[t]]
    return float(np.mean(rel))


def test_grasp_height_moves_where_the_fingers_touch_and_nothing_else():
    base = SimConfig(embodiment="panda", width=32, height=24, failure_rate=0.0, distractors=(0, 0),
                     objects=("cube_small",))
    neutral = simulate_episode(replace(base, variation=TaskVariation(grasp_height=(0.0, 0.0))), seed=4)
    ref = simulate_episode(base, seed=4)
    np.testing.assert_array_equal(np.asarray(neutral.cameras["exterior"].rgb[:]),
                                  np.asarray(ref.cameras["exterior"].rgb[:]))  # a neutral range draws nothing new
    low = simulate_episode(replace(base, variation=TaskVariation(grasp_height=(-0.01, -0.01))), seed=4)
    high = simulate_episode(replace(base, variation=TaskVariation(grasp_height=(0.005, 0.005))), seed=4)
    assert low.success and high.success
    assert low.metadata["plan"]["variation"]["grasp_height"] == pytest.approx(-0.01)
    h_low, h_ref, h_high = (_contact_above_centre(e) for e in (low, ref, high))
    # the patch (the cube's surface within 5 mm of a pad) moves by about half the offset: only its
    # edge on the pads' side moves, the other is the cube's own edge
    assert h_ref - h_low == pytest.approx(0.005, abs=0.002)
    assert h_high - h_ref == pytest.approx(0.0025, abs=0.0015)
