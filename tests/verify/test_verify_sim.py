"""The loop on the simulator: the planner's plans are what the simulator executes, and with the
simulator itself as the (perfect) world model the judge accepts the clean grasp."""

import numpy as np
import pytest

from contactflow.demo.scenes import demo_sim_config
from contactflow.sim.runner import planned_trajectory, simulate_episode
from contactflow.verify.sim import (
    SimExecutor,
    SimPlanPolicy,
    measure_verifier,
    sim_anticipator,
    sim_scene_observation,
)


@pytest.fixture(scope="module")
def config():
    from dataclasses import replace

    return replace(demo_sim_config(width=48, height=48), num_frames=17)


def test_planned_trajectory_is_what_the_simulator_executes(config):
    plan = planned_trajectory(config, 3)
    ep = simulate_episode(config, 3)
    assert plan["T_world_tcp"].shape == (17, 4, 4)
    np.testing.assert_allclose(plan["gripper"], ep.metadata["gripper_command"])
    # IK tracking lags the command a little; the plan is the command
    assert np.linalg.norm(plan["T_world_tcp"][:, :3, 3] - ep.robot.ee_pose[:, :3, 3], axis=1).max() < 0.04


def test_anticipated_flow_of_the_clean_plan_has_contact_while_grasping(config):
    scene = sim_scene_observation(config, 3)
    plans = SimPlanPolicy(config, 3, strategies=("none", "missed_grasp", "knocked_over")).propose(
        scene.observation, 3, None)
    clean, missed, knocked = (sim_anticipator(scene)(p) for p in plans)
    assert clean.num_frames == 17 and clean.coordinate_frame == "camera"
    assert (clean.counts > 0).sum() >= 3
    assert clean.num_points > missed.num_points  # an offset grasp touches the object less, if at all
    # a hand closed before it reaches the object sweeps into it: a brief push, never a carry to the tray
    executed = SimExecutor(config).episode(plans[2]).ground_truth["contact_patch"]
    assert 1 <= (knocked.counts > 0).sum() <= (executed.counts > 0).sum() + 1 <= 5


@pytest.mark.slow
def test_simulator_as_world_model_accepts_the_clean_grasp(config):
    result = measure_verifier("simulator", config, [3], num_candidates=4, oracle_anticipation=False, progress=False)
    clean = next(r for r in result["candidates"] if r["kind"] == "none")
    assert clean["real_success"] and clean["simulator"]["accepted"]
    assert result["summary"]["simulator"]["tp"] >= 1 and result["summary"]["simulator"]["acted_fraction"] == 1.0
    assert sorted(r["kind"] for r in result["candidates"]) == sorted(["none", "missed_grasp", "dropped",
                                                                      "knocked_over"])


def test_perturbed_plans_are_what_the_simulator_executes(config):
    scene = sim_scene_observation(config, 3)
    plans = SimPlanPolicy(config, 3).propose(scene.observation, 6, np.random.default_rng(1))
    assert [p.metadata["kind"] for p in plans[4:]] == ["perturbed", "perturbed"]
    p = plans[4]
    ep = SimExecutor(config).episode(p)
    np.testing.assert_allclose(p.gripper, ep.metadata["gripper_command"])
    assert ep.metadata["plan"].get("perturbed_place_offset") == p.metadata["place_offset"]
    assert not np.allclose(p.ee_poses[-1, :3, 3], plans[0].ee_poses[-1, :3, 3])  # placed elsewhere


@pytest.mark.slow
def test_rejudging_saved_videos_replays_the_same_loop(config, tmp_path):
    from contactflow.verify.judges import ColorTrackJudge
    from contactflow.verify.sim import rejudge_saved

    res = measure_verifier("simulator", config, [3], num_candidates=5, oracle_anticipation=False, progress=False,
                           save_dir=tmp_path, judge=ColorTrackJudge(tracker="color"))
    same = rejudge_saved(res, config, ColorTrackJudge(tracker="color"), progress=False)
    for a, b in zip(res["candidates"], same["candidates"]):
        assert a["simulator"] == b["simulator"]
    strict = rejudge_saved(res, config, ColorTrackJudge(tracker="color", inside_fraction=1.01), progress=False)
    assert not any(r["simulator"]["accepted"] for r in strict["candidates"])
    assert strict["summary"]["simulator"]["acted_fraction"] == 0.0


@pytest.mark.slow
def test_several_models_verify_the_same_candidates_and_a_silhouette_model_gets_each_plans_silhouette(config):
    from contactflow.model.predictor import WorldModel
    from contactflow.model.processor_contactflow import ContactFlowProcessor, ProcessorConfig
    from contactflow.model.world_model import ContactFlowWorldModel

    def wm(source, seed):
        proc = ContactFlowProcessor(ProcessorConfig(height=48, width=48, num_frames=17, fps=config.fps,
                                                    control_source=source))
        return WorldModel(ContactFlowWorldModel.from_preset("tiny", seed=seed), proc, source)

    cf, sil = wm("contact_flow", 0), wm("robot_silhouette", 1)
    seen = []
    imagine = sil.model.imagine
    sil.model.imagine = lambda first, control, **kw: seen.append(np.asarray(control)) or imagine(first, control, **kw)
    res = measure_verifier({"cf": cf, "sil": sil}, config, [3], num_candidates=3, steps=1, oracle_anticipation=False,
                           progress=False)
    a, b = res["cf"], res["sil"]
    assert (a["control_source"], b["control_source"]) == ("contact_flow", "robot_silhouette")
    for ra, rb in zip(a["candidates"], b["candidates"]):  # same candidates, order, executions and bound
        assert (ra["kind"], ra["real_success"], ra["simulator"]) == (rb["kind"], rb["real_success"], rb["simulator"])
    control = seen[0]  # (K, T, 7, H, W): the silhouette alone, in channel w
    assert control.shape == (3, 17, 7, 48, 48)
    assert not control[:, :, :6].any() and set(np.unique(control[:, :, 6])) == {0.0, 1.0}
    assert not np.array_equal(control[0], control[1])  # each candidate its own plan's silhouette
