"""Scripted outcomes: clean attempts succeed, each failure mode fails, labels come from the state."""

import numpy as np
import pytest

from contactflow.sim import FAILURE_MODES, simulate_episode
from contactflow.sim.tasks import UPRIGHT_TOLERANCE_DEG, rests_upright


def test_a_cube_on_any_face_is_upright_other_objects_only_on_their_base():
    assert rests_upright(10.0) and not rests_upright(90.0) and not rests_upright(180.0)
    for tilt in (0.0, 20.0, 89.0, 115.0, 178.0):
        assert rests_upright(tilt, face_symmetric=True), tilt
    for tilt in (45.0, 130.0):  # balanced on an edge
        assert not rests_upright(tilt, face_symmetric=True), tilt
    assert rests_upright(75.0, symmetric_up=True)


def test_clean_episode_succeeds_with_instruction_and_outcome(panda_clean):
    ep = panda_clean
    assert ep.success is True
    assert ep.metadata["failure_mode"] == "none"
    out = ep.metadata["outcome"]
    assert out["in_region"] and out["upright"] and out["lifted"] and not out["dropped"]
    assert ep.language == "put the cube in the tray"
    tray = np.asarray(ep.metadata["tray_center"])
    final = ep.objects["cube_small"].poses[-1][:3, 3]
    assert np.all(np.abs(final[:2] - tray[:2]) <= ep.metadata["tray_half_inner"])


@pytest.mark.parametrize("mode", FAILURE_MODES)
def test_each_failure_mode_fails(tiny_config, mode):
    ep = simulate_episode(tiny_config(force_failure_mode=mode), seed=2)
    assert ep.metadata["failure_mode"] == mode
    assert ep.success is False
    out = ep.metadata["outcome"]
    assert not out["in_region"]
    if mode == "missed_grasp":
        assert not out["lifted"]
        assert ep.ground_truth["contact_patch"].num_points == 0
    if mode == "dropped":
        assert out["lifted"] and out["dropped"]
    if mode == "knocked_over":
        assert not out["lifted"]
        assert out["tilt_deg"] > UPRIGHT_TOLERANCE_DEG  # tipped (a cube may come to rest on another face)


def test_failure_rate_draws_failures_and_one_draws_only_failures(tiny_config):
    from contactflow.sim.tasks import draw_failure_mode

    cfg = tiny_config(force_failure_mode=None, failure_rate=1.0)
    modes = {draw_failure_mode(cfg, np.random.default_rng(s)) for s in range(40)}
    assert modes == set(FAILURE_MODES)
    cfg = tiny_config(force_failure_mode=None, failure_rate=0.0)
    assert {draw_failure_mode(cfg, np.random.default_rng(s)) for s in range(20)} == {"none"}


@pytest.mark.slow
@pytest.mark.parametrize("embodiment", ["panda", "kuka_wsg50"])
def test_clean_runs_succeed_and_failures_fail_over_seeds_and_objects(tiny_config, embodiment):
    for seed, obj in enumerate(["cube_small", "lego", "jenga", "toys/cylinder"]):
        ep = simulate_episode(tiny_config(embodiment=embodiment, objects=(obj,), distractors=(0, 1)), seed=seed)
        assert ep.success, (embodiment, obj, seed, ep.metadata["outcome"])
    for seed, mode in enumerate(FAILURE_MODES * 2):
        ep = simulate_episode(tiny_config(embodiment=embodiment, objects=("lego",), force_failure_mode=mode),
                              seed=100 + seed)
        assert not ep.success, (embodiment, mode, seed, ep.metadata["outcome"])
