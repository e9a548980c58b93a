"""The robot silhouette a plan implies (kinematic replay) is the executed robot's, without its outcome."""

from dataclasses import replace

import numpy as np

from contactflow.demo.scenes import demo_sim_config
from contactflow.sim.runner import planned_agent_masks, simulate_episode


def _iou(a, b):
    return (a & b).sum((1, 2)) / np.maximum((a | b).sum((1, 2)), 1)


def test_the_planned_silhouette_overlaps_the_executed_robot():
    config = replace(demo_sim_config(width=48, height=48), num_frames=17)
    planned = planned_agent_masks(config, 3)
    stream = simulate_episode(config, 3).camera_stream()
    executed = np.stack([stream.agent_mask(t) for t in range(len(planned))])
    assert planned.shape == executed.shape and planned.dtype == bool
    iou = _iou(planned, executed)
    # the executed arm lags the planned target a little (position control), so not 1; a wrong camera,
    # robot pose or label set would give ~0
    assert iou.mean() > 0.7, iou
    # a plan that misses the grasp moves the arm elsewhere: its silhouette differs
    other = planned_agent_masks(replace(config, force_failure_mode="missed_grasp"), 3)
    assert _iou(planned, other).min() < 0.95
