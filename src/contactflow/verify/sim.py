"""The propose-imagine-verify-act loop on the built-in simulator, and its measurement.

- ``SimPlanPolicy`` proposes the simulator's scripted plans for one scene under different grasp
  strategies (a clean grasp, an offset grasp that misses, a weak grasp that drops the object, a
  path that knocks it over): trajectories whose outcome the policy does not know.
- ``SimExecutor`` acts: the simulator executes a proposed plan (``simulate_episode`` runs exactly
  the plan ``planned_trajectory`` returned, same scene and draws) and reports the real outcome.
- ``sim_scene_observation`` gives what the loop may see before acting: the first frame, the
  object and tray masks, the first-frame object model.
- ``ModelImaginer`` imagines rollouts with a ContactFlowWorldModel, chaining clips of the
  model's length (the last imagined frame starts the next clip) to cover a whole plan.
- ``measure_verifier`` executes *every* candidate too (which a real robot would not), so the
  judge's accept/reject can be compared with what really happens (``verifier_confusion``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from tqdm import tqdm

from contactflow.backends import OracleDetector3D
from contactflow.core.flow import ContactFlow
from contactflow.data.embodiments import get_embodiment
from contactflow.extract.anticipate import anticipate_contact_flow
from contactflow.model.predictor import ImagineSettings, WorldModel
from contactflow.sim.runner import planned_trajectory, simulate_episode
from contactflow.verify.judges import ColorTrackJudge, JudgeContext
from contactflow.verify.loop import (
    ExecutionResult,
    Observation,
    VerifyConfig,
    propose_imagine_verify_act,
    verifier_confusion,
)
from contactflow.verify.types import PlannedTrajectory

STRATEGIES = ("none", "missed_grasp", "dropped", "knocked_over")
"""Grasp strategies proposed per scene; ``none`` is the clean scripted grasp."""


@dataclass
class SimScene:
    """A scene as the loop sees it before acting."""

    config: object
    seed: int
    observation: Observation
    object_points_world: np.ndarray
    camera: object


def sim_scene_observation(config, seed: int, samples: int = 4000) -> SimScene:
    """Render the first frame of scene ``seed`` and recover what acting needs from it."""
    first = simulate_episode(replace(config, num_frames=2, force_failure_mode="none"), seed)
    stream = first.camera_stream()
    name = next(iter(first.objects))
    seg = stream.segmentation[0]
    object_mask = np.isin(seg, stream.label_ids("object/"))
    tray_mask = np.isin(seg, [i for i, lab in stream.segmentation_labels.items() if lab == "tray"])
    surface = OracleDetector3D(first).surface_of(name, 0, samples)
    obs = Observation(stream.rgb[0], first.language, first.fps, JudgeContext(object_mask, tray_mask),
                      {"episode_id": first.episode_id})
    return SimScene(config, seed, obs, surface, stream.camera)


class SimPlanPolicy:
    """Proposes the scripted plans of one scene under the strategies in ``STRATEGIES``."""

    name = "sim-scripted-strategies"

    def __init__(self, config, seed: int, strategies: tuple[str, ...] = STRATEGIES):
        self.config, self.seed, self.strategies = config, seed, strategies

    def propose(self, observation, num, rng) -> list[PlannedTrajectory]:
        out = []
        for i in range(num):
            mode = self.strategies[i % len(self.strategies)]
            plan = planned_trajectory(replace(self.config, force_failure_mode=mode), self.seed)
            out.append(PlannedTrajectory(plan["T_world_tcp"], plan["gripper"], plan["fps"], self.config.embodiment,
                                         {"seed": self.seed, "strategy": mode}))
        return out


class SimExecutor:
    """Executes a plan proposed by ``SimPlanPolicy`` in the simulator."""

    def __init__(self, config):
        self.config = config

    def execute(self, trajectory: PlannedTrajectory) -> ExecutionResult:
        md = trajectory.metadata
        ep = simulate_episode(replace(self.config, force_failure_mode=md["strategy"]), int(md["seed"]))
        return ExecutionResult(bool(ep.success), ep.camera_stream().rgb.read_all(), {"outcome": ep.metadata["outcome"]})


def sim_anticipator(scene: SimScene):
    """trajectory -> anticipated contact flow, from the scene's first-frame object model."""
    def anticipate(traj: PlannedTrajectory) -> ContactFlow:
        flow = anticipate_contact_flow(traj.ee_poses, traj.gripper, get_embodiment(traj.embodiment), scene.camera,
                                       scene.object_points_world, traj.fps)
        return replace(flow, metadata={**flow.metadata, "plan": dict(traj.metadata)})

    return anticipate


class ModelImaginer:
    """Imagine whole plans with a world model trained on clips of ``clip_frames`` frames.

    ``model`` is a :class:`~contactflow.model.predictor.WorldModel` (``load_world_model``: its
    processor cuts each first frame and camera as training did, and sets ``clip_frames``) or a bare
    ``ContactFlowWorldModel`` (frames must already be at model resolution).
    """

    def __init__(self, model, clip_frames: int = 17, steps: int = 20):
        if isinstance(model, WorldModel):
            clip_frames = model.num_frames
        self.model, self.clip_frames, self.steps = model, clip_frames, steps

    def _imagine(self, frame0, clip, seed):
        if isinstance(self.model, WorldModel):
            return self.model.imagine(frame0, clip, clip.camera, ImagineSettings(steps=self.steps, seed=seed))
        return self.model.imagine(frame0, clip, steps=self.steps, seed=seed)

    def imagine_batch(self, first_frame, flows, prompt, seed) -> list[np.ndarray]:
        T = flows[0].num_frames
        n = self.clip_frames
        videos = [[first_frame] for _ in flows]
        starts = list(range(0, max(T - n, 0) + 1, n - 1))
        for start in starts:
            clips = [f.crop(start, n) for f in flows]
            firsts = [v[-1] for v in videos]
            for k, (clip, frame0) in enumerate(zip(clips, firsts)):
                # candidates share the first frame only in the first clip; later clips start from
                # each candidate's own imagined frame
                video = self._imagine(frame0, clip, seed + start)
                videos[k].extend(video[1:])
        return [np.stack(v) for v in videos]


class SimulatorImaginer:
    """The simulator itself as the "world model": it executes the plan behind each anticipated
    flow (``flow.metadata["plan"]``) and returns the real video. Not a learned model: it is the
    upper bound a perfect world model would reach, and it checks the judge on real rollouts."""

    def __init__(self, config):
        self.executor = SimExecutor(config)

    def imagine_batch(self, first_frame, flows, prompt, seed) -> list[np.ndarray]:
        out = []
        for f in flows:
            md = f.metadata["plan"]
            traj = PlannedTrajectory(np.repeat(np.eye(4)[None], 2, 0), np.zeros(2), 1.0,
                                     self.executor.config.embodiment, md)
            out.append(self.executor.execute(traj).video)
        return out


def measure_verifier(model, config, seeds, judge=None, steps: int = 20, clip_frames: int = 17,
                     progress: bool = True) -> dict:
    """Run the loop on each scene, and execute every candidate to score the judge against reality.

    ``model`` is a WorldModel (``load_world_model``) or a ContactFlowWorldModel, or ``"simulator"``
    for the :class:`SimulatorImaginer` upper bound.
    """
    judge = judge or ColorTrackJudge()
    imaginer = SimulatorImaginer(config) if model == "simulator" else ModelImaginer(model, clip_frames, steps)
    executor = SimExecutor(config)
    predicted, actual, scenes = [], [], []
    for seed in tqdm(list(seeds), desc="verify scenes", disable=not progress):
        scene = sim_scene_observation(config, seed)
        outcome = propose_imagine_verify_act(scene.observation, SimPlanPolicy(config, seed), sim_anticipator(scene),
                                             imaginer, judge, executor,
                                             VerifyConfig(num_candidates=len(STRATEGIES), seed=seed))
        real = [executor.execute(c.trajectory).success for c in outcome.candidates]
        predicted += [c.accepted for c in outcome.candidates]
        actual += real
        scenes.append({"seed": int(seed), **outcome.summary(),
                       "strategies": [c.trajectory.metadata["strategy"] for c in outcome.candidates],
                       "real_success": real})
    return {"scenes": scenes, "confusion": verifier_confusion(predicted, actual),
            "executed_success_rate": float(np.mean([s["execution_success"] for s in scenes if s["executed"]]))
            if any(s["executed"] for s in scenes) else None,
            "acted_fraction": float(np.mean([s["executed"] for s in scenes])), "judge": judge.name}
