"""The propose-imagine-verify-act loop on the built-in simulator, and its measurement.

- ``SimPlanPolicy`` proposes the simulator's scripted plans for one scene: the clean grasp, an
  offset grasp that misses, a weak grasp that drops the object, a path that knocks it over
  (``STRATEGIES``), plus *perturbed clean plans* (the clean plan with its grasp point and place
  point moved by random offsets, which may or may not still succeed). The policy does not know
  any outcome.
- ``SimExecutor`` acts: the simulator executes exactly a proposed plan (``simulate_episode`` with
  the plan's strategy and offsets, same scene and draws) and reports the real outcome; executions
  are cached, so a plan is simulated once however often it is asked for.
- ``sim_scene_observation`` gives what the loop may see before acting: the first frame with its
  depth, the object and tray masks (from the simulator's segmentation: ``oracle`` masks), the
  object recovered by ``contactflow.extract.object_pose`` and, labelled as an upper bound, the
  simulator's mesh at its first-frame pose.
- ``ModelImaginer`` imagines whole plans with a ContactFlowWorldModel, chaining clips of the
  model's length; each clip of all K candidates is one batched ``imagine`` call.
- ``SimulatorImaginer``: the simulator as the world model (the executed video): the upper bound.
- ``measure_verifier`` runs the loop with the learned model and with the simulator bound on each
  scene and executes *every* candidate too (which a real robot would not), so the judge's
  accept/reject can be compared with what really happens; ``summarize`` and
  ``policy_evaluation`` turn the per-candidate records into the figures with scene-bootstrap CIs.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from contactflow.backends import OracleDetector3D
from contactflow.core.atomic import atomic_write_json
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.data.embodiments import get_embodiment
from contactflow.extract.anticipate import anticipate_contact_flow, object_from_surface, recover_object
from contactflow.extract.score import score_flow
from contactflow.model.predictor import WorldModel
from contactflow.model.processor_contactflow import silhouette_control
from contactflow.sim.runner import planned_agent_masks, planned_trajectory, simulate_episode
from contactflow.verify.judges import ColorTrackJudge, JudgeContext
from contactflow.verify.loop import ExecutionResult, Observation, VerifyConfig, propose_imagine_verify_act
from contactflow.verify.stats import bootstrap_ci, pearson, spearman
from contactflow.verify.types import PlannedTrajectory

STRATEGIES = ("none", "missed_grasp", "dropped", "knocked_over")
"""Grasp strategies proposed per scene; ``none`` is the clean scripted grasp."""

PERTURBED = "perturbed"
"""Kind of the perturbed clean plans."""

GRASP_OFFSET_RANGE = (0.035, 0.012, 0.0)
"""Uniform half-ranges of a perturbed plan's grasp offset (along the object's long side, along the
closing direction, up), meters: up to 3.5 cm sideways reaches past a 5 cm cube's edge."""

PLACE_OFFSET_RANGE = 0.10
"""Uniform half-range of a perturbed plan's place offset in x and y, meters (the tray's inner
half-size is about 0.11 m at the demo's scale, so the larger offsets land on or over its rim)."""


@dataclass
class SimScene:
    """A scene as the loop sees it before acting."""

    config: object
    seed: int
    observation: Observation
    camera: object
    depth: np.ndarray
    object_mask: np.ndarray
    object_surface_world: np.ndarray | None

    def recovered_object(self):
        """The object recovered from the first frame by ``extract.object_pose`` (cached)."""
        if not hasattr(self, "_recovered"):
            self._recovered = recover_object(self.observation.first_frame, self.depth, self.object_mask, self.camera)
        return self._recovered

    def oracle_object(self):
        """The simulator's mesh at its first-frame pose: the upper bound of anticipation."""
        if self.object_surface_world is None:
            raise ValidationError("scene.object_surface_world", "the simulator's object mesh", "None")
        return object_from_surface(self.object_surface_world, self.camera)


def sim_scene_observation(config, seed: int, samples: int = 4000) -> SimScene:
    """Render the first frame of scene ``seed`` and what acting needs from it."""
    first = simulate_episode(replace(config, num_frames=2, force_failure_mode="none"), seed)
    stream = first.camera_stream()
    name = next(iter(first.objects))
    seg = stream.segmentation[0]
    object_mask = np.isin(seg, stream.label_ids("object/"))
    tray_mask = np.isin(seg, [i for i, lab in stream.segmentation_labels.items() if lab == "tray"])
    surface = OracleDetector3D(first).surface_of(name, 0, samples)
    obs = Observation(stream.rgb[0], first.language, first.fps, JudgeContext(object_mask, tray_mask),
                      {"episode_id": first.episode_id})
    return SimScene(config, seed, obs, stream.camera, np.asarray(stream.depth[0], np.float32), object_mask, surface)


def candidate_key(md: dict) -> tuple:
    return (int(md["seed"]), md["strategy"], tuple(md.get("grasp_offset", (0.0, 0.0, 0.0))),
            tuple(md.get("place_offset", (0.0, 0.0))))


class SimPlanPolicy:
    """Proposes the scripted plans of one scene: the strategies in ``strategies`` first, then
    perturbed clean plans (offsets drawn from the loop's generator) up to ``num``."""

    name = "sim-scripted-strategies"

    def __init__(self, config, seed: int, strategies: tuple[str, ...] = STRATEGIES):
        self.config, self.seed, self.strategies = config, seed, strategies

    def plan(self, md: dict) -> PlannedTrajectory:
        plan = planned_trajectory(plan_config(self.config, md), self.seed)
        return PlannedTrajectory(plan["T_world_tcp"], plan["gripper"], plan["fps"], self.config.embodiment, md)

    def propose(self, observation, num, rng) -> list[PlannedTrajectory]:
        rng = rng if rng is not None else np.random.default_rng(self.seed)
        out = []
        for i in range(num):
            if i < len(self.strategies):
                md = {"seed": self.seed, "strategy": self.strategies[i], "kind": self.strategies[i]}
            else:
                g = rng.uniform(-1, 1, 3) * np.asarray(GRASP_OFFSET_RANGE)
                pl = rng.uniform(-1, 1, 2) * PLACE_OFFSET_RANGE
                md = {"seed": self.seed, "strategy": "none", "kind": PERTURBED,
                      "grasp_offset": [round(float(v), 4) for v in g], "place_offset": [round(float(v), 4) for v in pl]}
            out.append(self.plan(md))
        return out


def plan_config(config, md: dict):
    """The SimConfig that executes the plan described by ``md``."""
    return replace(config, force_failure_mode=md["strategy"],
                   grasp_offset=tuple(float(v) for v in md.get("grasp_offset", (0.0, 0.0, 0.0))),
                   place_offset=tuple(float(v) for v in md.get("place_offset", (0.0, 0.0))))


class SimExecutor:
    """Executes a plan proposed by ``SimPlanPolicy`` in the simulator (cached per plan)."""

    def __init__(self, config):
        self.config = config
        self.episodes: dict = {}

    def episode(self, trajectory: PlannedTrajectory):
        key = candidate_key(trajectory.metadata)
        if key not in self.episodes:
            self.episodes[key] = simulate_episode(plan_config(self.config, trajectory.metadata), key[0])
        return self.episodes[key]

    def execute(self, trajectory: PlannedTrajectory) -> ExecutionResult:
        ep = self.episode(trajectory)
        return ExecutionResult(bool(ep.success), ep.camera_stream().rgb.read_all(), {"outcome": ep.metadata["outcome"]})


def sim_anticipator(scene: SimScene, source: str = "recovered"):
    """trajectory -> anticipated contact flow (extraction geometry), from the object recovered by
    ``extract.object_pose`` (``source="recovered"``) or the simulator's mesh (``"oracle"``, an
    upper bound)."""
    if source not in ("recovered", "oracle"):
        raise ValidationError("anticipation source", "'recovered' or 'oracle'", repr(source))

    cache = scene.__dict__.setdefault("_flows", {})

    def anticipate(traj: PlannedTrajectory) -> ContactFlow:
        key = (source, candidate_key(traj.metadata))
        if key not in cache:  # the model loop and the simulator bound anticipate the same plans
            obj = scene.recovered_object() if source == "recovered" else scene.oracle_object()
            flow = anticipate_contact_flow(traj.ee_poses, traj.gripper, get_embodiment(traj.embodiment), scene.camera,
                                           obj, traj.fps)
            cache[key] = replace(flow, metadata={**flow.metadata, "plan": dict(traj.metadata)})
        return cache[key]

    return anticipate


def _bare(model):
    """The ContactFlowWorldModel of a WorldModel (or the model itself)."""
    return model.model if isinstance(model, WorldModel) else model


def planned_silhouettes(config):
    """flow (``metadata["plan"]``) -> its plan's (T, H, W) robot silhouette by kinematic replay
    (:func:`~contactflow.sim.runner.planned_agent_masks`), cached per plan."""
    cache: dict = {}

    def silhouette(flow: ContactFlow) -> np.ndarray:
        md = flow.metadata["plan"]
        key = candidate_key(md)
        if key not in cache:
            cache[key] = planned_agent_masks(plan_config(config, md), key[0])
        return cache[key]

    return silhouette


class ModelImaginer:
    """Imagine whole plans with a world model trained on clips of ``clip_frames`` frames.

    ``model`` is a :class:`~contactflow.model.predictor.WorldModel` (``load_world_model``: its
    processor cuts the first frame and camera as training did, and sets ``clip_frames``) or a bare
    ``ContactFlowWorldModel`` (frames must already be at model resolution). Clips are chained (the
    last imagined frame of each candidate starts its next clip); every clip of all K candidates is
    ONE batched ``imagine`` call (``calls`` counts them). ``silhouettes`` (flow -> (T, H, W) robot
    mask at source resolution, :func:`planned_silhouettes`) gives a silhouette-conditioned model its
    control instead of the flow.
    """

    def __init__(self, model, clip_frames: int = 17, steps: int | None = None, decode: str = "direct",
                 guidance: float = 1.0, silhouettes=None):
        if isinstance(model, WorldModel):
            clip_frames = model.num_frames
        self.model, self.clip_frames, self.steps = model, clip_frames, steps
        self.decode, self.guidance = decode, guidance
        self.silhouettes = silhouettes
        self.calls = 0

    def imagine_batch(self, first_frame, flows, prompt, seed) -> list[np.ndarray]:
        T = flows[0].num_frames
        n = self.clip_frames
        wm = self.model if isinstance(self.model, WorldModel) else None
        bare = _bare(self.model)
        videos: list[list[np.ndarray]] = []
        # a silhouette model's control: each plan's own robot silhouette (source resolution)
        masks = [self.silhouettes(f) for f in flows] if self.silhouettes is not None else None
        for start in range(0, max(T - n, 0) + 1, n - 1):
            clips = [f.crop(start, n) for f in flows]
            cut = None if masks is None else [m[start:start + n] for m in masks]
            if wm is not None:  # the processor cuts frame 0 and the camera as in training
                inputs = wm.processor.prepare(np.asarray(first_frame), clips, clips[0].camera, warn=start == 0,
                                              agent_masks=cut)
                control = inputs.control
                firsts = inputs.first_frame if start == 0 else np.stack([v[-1] for v in videos])
            else:
                control = clips if cut is None else np.stack([silhouette_control(m) for m in cut])
                firsts = np.asarray(first_frame) if start == 0 else np.stack([v[-1] for v in videos])
            out = bare.imagine(firsts, control, steps=self.steps, seed=seed + start, decode=self.decode,
                               guidance=self.guidance)
            self.calls += 1
            if start == 0:  # frame 0 is the given frame (at model resolution), as the loop's judge sees it
                videos = [[np.asarray(firsts)] for _ in flows]
            for k in range(len(flows)):
                videos[k].extend(out[k][1:])
        return [np.stack(v) for v in videos]


class SimulatorImaginer:
    """The simulator itself as the "world model": the executed video of the plan behind each
    anticipated flow (``flow.metadata["plan"]``). Not a learned model: the upper bound a perfect
    world model would reach, which also checks the judge on real rollouts."""

    def __init__(self, executor: SimExecutor, policy: SimPlanPolicy):
        self.executor, self.policy = executor, policy
        self.calls = 0

    def imagine_batch(self, first_frame, flows, prompt, seed) -> list[np.ndarray]:
        self.calls += 1
        out = []
        for f in flows:
            md = f.metadata["plan"]
            traj = PlannedTrajectory(np.repeat(np.eye(4)[None], 2, 0), np.zeros(2), 1.0,
                                     self.executor.config.embodiment, md)
            out.append(self.executor.execute(traj).video)
        return out


def _save_candidate(folder: Path, c, real_video: np.ndarray | None) -> str:
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {"imagined": np.asarray(c.imagined, np.uint8)}
    if c.verdict.masks is not None:
        arrays["judge_masks"] = np.asarray(c.verdict.masks, bool)
    if real_video is not None:
        arrays["executed"] = np.asarray(real_video, np.uint8)
    np.savez_compressed(folder / "candidate.npz", **arrays)
    (folder / "verdict.json").write_text(json.dumps({
        "success": bool(c.verdict.success), "confidence": float(c.verdict.confidence), "accepted": c.accepted,
        "reason": c.verdict.reason, "finish_step": c.verdict.finish_step, "raw": c.verdict.raw,
        "plan": c.trajectory.metadata}, indent=2))
    return str(folder / "candidate.npz")


def measure_verifier(model, config, seeds, judge=None, steps: int | None = None, clip_frames: int = 17,
                     num_candidates: int = 6, rounds: int = 1, threshold: float = 0.5, decode: str = "direct",
                     guidance: float = 1.0, simulator_bound: bool = True, oracle_anticipation: bool = True,
                     save_dir: str | Path | None = None, progress: bool = True, time_limit_s: float | None = None,
                     checkpoint: str | Path | None = None, control_source: str | None = None) -> dict:
    """Run the loop on each scene with ``model`` (a WorldModel from ``load_world_model``, a
    ContactFlowWorldModel, or None / ``"simulator"`` for the simulator bound alone) and with the
    simulator as the world model, execute every candidate,
    and return per-candidate records plus :func:`summarize` and :func:`policy_evaluation`.
    ``checkpoint``: the records so far are written there (JSON) after every scene, so a run that
    is stopped keeps its scenes (:func:`result_from_records` turns them into the same result).

    ``model`` may also be a dict ``{name: model}``: every model then verifies the same scenes,
    candidates (same order) and executions, each simulated once, and the result is
    ``{name: result}`` (each with the same simulator bound); ``checkpoint`` gets one file per
    model (``<checkpoint>.<name>.json``) and saved candidates a ``<name>/`` folder per model.

    Candidate order is shuffled per scene (seeded by the scene) and ties are broken at random;
    the learned model and the simulator bound see the same candidates in the same order.

    ``control_source``: what the model is conditioned on (default: its processor's, else
    ``"contact_flow"``): ``"contact_flow"``, the plan's anticipated contact flow; or
    ``"robot_silhouette"``, the plan's robot silhouette rendered by kinematic replay
    (:func:`~contactflow.sim.runner.planned_agent_masks`; nothing of the outcome is in it). With
    several models, each model's own.
    """

    judge = judge or ColorTrackJudge()
    multi = isinstance(model, dict)
    if multi:
        models = dict(model)
    elif model is None or (isinstance(model, str) and model == "simulator"):
        models = {}
    else:
        models = {"model": model}
    sources = {}
    for name, m in models.items():
        src = control_source if control_source is not None and not multi else (
            m.processor.config.control_source if isinstance(m, WorldModel) else "contact_flow")
        if src not in ("contact_flow", "robot_silhouette"):
            raise ValidationError("control_source", "'contact_flow' or 'robot_silhouette'", repr(src))
        sources[name] = src
    simulator_bound = simulator_bound or not models
    t0 = time.perf_counter()
    names = list(models) or [None]
    records: dict = {n: [] for n in names}
    scenes: dict = {n: [] for n in names}
    imagine_calls: list[int] = []
    save = Path(save_dir) if save_dir else None
    silhouettes = planned_silhouettes(config)
    metas: dict = {}
    for seed in tqdm(list(seeds), desc=f"verify {config.embodiment}", disable=not progress):
        if time_limit_s is not None and time.perf_counter() - t0 > time_limit_s:
            break
        scene = sim_scene_observation(config, seed)
        policy, executor = SimPlanPolicy(config, seed), SimExecutor(config)
        vcfg = VerifyConfig(num_candidates=num_candidates, max_rounds=rounds, min_confidence=threshold, seed=int(seed))
        learned = {}
        for name, m in models.items():
            imaginer = ModelImaginer(m, clip_frames, steps, decode, guidance,
                                     silhouettes if sources[name] == "robot_silhouette" else None)
            learned[name] = propose_imagine_verify_act(scene.observation, policy, sim_anticipator(scene), imaginer,
                                                       judge, executor, vcfg)
            imagine_calls.append(imaginer.calls)
        bound = None
        if simulator_bound:
            bound = propose_imagine_verify_act(scene.observation, policy, sim_anticipator(scene),
                                               SimulatorImaginer(executor, policy), judge, executor, vcfg)
        ref = next(iter(learned.values())) if learned else bound
        with_oracle = oracle_anticipation and scene.object_surface_world is not None
        oracle_ant = sim_anticipator(scene, "oracle") if with_oracle else None
        facts = []  # per candidate, shared by every model: the execution and the anticipation scores
        for i, c in enumerate(ref.candidates):
            ep = executor.episode(c.trajectory)
            md = c.trajectory.metadata
            gt = ep.ground_truth["contact_patch"]
            rec = {"seed": int(seed), "embodiment": config.embodiment, "position": i, "round": c.round,
                   "kind": md["kind"], "strategy": md["strategy"], "grasp_offset": md.get("grasp_offset"),
                   "place_offset": md.get("place_offset"), "real_success": bool(ep.success),
                   "real_outcome": ep.metadata["outcome"],
                   "anticipation_recovered": _f1(score_flow(c.flow, gt))}
            if oracle_ant is not None:
                rec["anticipation_oracle_mesh"] = _f1(score_flow(oracle_ant(c.trajectory), gt))
            facts.append((ep, md, rec))
        for name in names:
            loops = {**({"model": learned[name]} if name is not None else {}),
                     **({"simulator": bound} if bound is not None else {})}
            scenes[name].append({"seed": int(seed), **{f"{k}_loop": v.summary() for k, v in loops.items()}})
            folder = (save / name) if (save is not None and multi) else save
            for i, (ep, md, shared) in enumerate(facts):
                rec = dict(shared)
                for wm, out in loops.items():
                    cc = out.candidates[i]
                    assert candidate_key(cc.trajectory.metadata) == candidate_key(md)
                    rec[wm] = {"success": bool(cc.verdict.success), "confidence": float(cc.verdict.confidence),
                               "accepted": cc.accepted, "chosen": out.chosen == i, "reason": cc.verdict.reason}
                    if folder is not None:
                        rec[wm]["saved"] = _save_candidate(
                            folder / config.embodiment / f"scene_{seed}" / f"{wm}_{i}_{md['kind']}", cc,
                            ep.camera_stream().rgb.read_all() if wm == "model" or name is None else None)
                records[name].append(rec)
            metas[name] = {
                "embodiment": config.embodiment, "judge": judge.name, "control_source": sources.get(name),
                "judge_tracker": getattr(judge, "tracker_used", None), "num_candidates": num_candidates,
                "rounds": rounds, "threshold": threshold, "decode": decode, "clip_frames": clip_frames,
                "steps": None if name is None else _bare(models[name]).resolve_steps(steps),
                "imagine_calls_per_scene": sorted(set(imagine_calls)), "seconds": round(time.perf_counter() - t0, 1),
                "scenes": scenes[name], "candidates": records[name]}
            if checkpoint is not None:
                atomic_write_json(f"{checkpoint}.{name}.json" if multi else checkpoint, metas[name])
    if not metas:
        raise ValidationError("seeds", "at least one scene before the time limit", "none")
    results = {name: result_from_records(metas[name]) for name in names}
    return results if multi else results[names[0]]


def result_from_records(meta: dict) -> dict:
    """The measurement result (with ``summary`` and ``policy_evaluation``) from its records."""
    recs = meta["candidates"]
    return {**meta, "summary": summarize(recs), "policy_evaluation": policy_evaluation(recs)}


def _f1(s: dict) -> dict:
    return {k: s.get(k) for k in ("f1_at_1cm", "f1_at_5mm", "onset_frame_error", "release_frame_error",
                                  "gt_contact_frames", "pred_contact_frames")}


def _by_scene(records: list[dict]) -> list[list[dict]]:
    groups: dict = {}
    for r in records:
        groups.setdefault(r["seed"], []).append(r)
    return list(groups.values())


def _pooled(fn):
    def stat(groups):
        return fn([r for g in groups for r in g])
    return stat


def _precision(recs, wm):
    acc = [r for r in recs if r[wm]["accepted"]]
    return float(np.mean([r["real_success"] for r in acc])) if acc else None


def _recall(recs, wm):
    pos = [r for r in recs if r["real_success"]]
    return float(np.mean([r[wm]["accepted"] for r in pos])) if pos else None


def _accuracy(recs, wm):
    return float(np.mean([r[wm]["accepted"] == r["real_success"] for r in recs])) if recs else None


def _executed(groups, wm):
    """Success rate of the loop's executed plans over the scenes where it acted."""
    vals = [r["real_success"] for g in groups for r in g if r[wm]["chosen"]]
    return float(np.mean(vals)) if vals else None


def summarize(records: list[dict], n_bootstrap: int = 2000) -> dict:
    """Judge precision/recall/accuracy per world model, the loop's executed success and acted
    fraction, and the baselines (base rate, reject-all, random pick), each with a 95% CI from a
    scene bootstrap."""
    groups = _by_scene(records)
    if not groups:
        return {"scenes": 0}
    base = bootstrap_ci(groups, _pooled(lambda rs: float(np.mean([r["real_success"] for r in rs]))), n_bootstrap)
    random_pick = bootstrap_ci(groups, lambda gs: float(np.mean([np.mean([r["real_success"] for r in g])
                                                                 for g in gs])), n_bootstrap)
    out = {"scenes": len(groups), "candidates": len(records), "base_success_rate": base,
           "baselines": {
               "reject_all": {"precision": None, "recall": 0.0, "acted_fraction": 0.0,
                              "accuracy": None if base["value"] is None else 1 - base["value"],
                              "note": "never acts: precision undefined, recall 0, accuracy = 1 - base rate"},
               "random_pick": {"executed_success": random_pick, "acted_fraction": 1.0,
                               "note": "executes one candidate per scene picked uniformly at random"}},
           "by_kind": {}}
    for kind in sorted({r["kind"] for r in records}):
        rs = [r for r in records if r["kind"] == kind]
        out["by_kind"][kind] = {"n": len(rs), "real_success_rate": float(np.mean([r["real_success"] for r in rs]))}
    for wm in ("model", "simulator"):
        if wm not in records[0]:
            continue
        tp = sum(r[wm]["accepted"] and r["real_success"] for r in records)
        fp = sum(r[wm]["accepted"] and not r["real_success"] for r in records)
        fn = sum(not r[wm]["accepted"] and r["real_success"] for r in records)
        tn = len(records) - tp - fp - fn
        ex = bootstrap_ci(groups, lambda gs, wm=wm: _executed(gs, wm), n_bootstrap)
        acted = float(np.mean([any(r[wm]["chosen"] for r in g) for g in groups]))
        out[wm] = {"tp": tp, "fp": fp, "tn": tn, "fn": fn,
                   "precision": bootstrap_ci(groups, _pooled(lambda rs, wm=wm: _precision(rs, wm)), n_bootstrap),
                   "recall": bootstrap_ci(groups, _pooled(lambda rs, wm=wm: _recall(rs, wm)), n_bootstrap),
                   "accuracy": bootstrap_ci(groups, _pooled(lambda rs, wm=wm: _accuracy(rs, wm)), n_bootstrap),
                   "executed_success": ex, "acted_fraction": acted,
                   "executed_over_base": None if ex["value"] is None or not base["value"]
                   else ex["value"] / base["value"],
                   "by_kind_accept_rate": {k: float(np.mean([r[wm]["accepted"] for r in records if r["kind"] == k]))
                                           for k in out["by_kind"]}}
    for src in ("anticipation_recovered", "anticipation_oracle_mesh"):
        vals = [r[src]["f1_at_1cm"] for r in records if src in r and r[src]["gt_contact_frames"]]
        if vals:
            out[src] = {"f1_at_1cm_mean": bootstrap_ci(
                groups, _pooled(lambda rs, src=src: float(np.mean(
                    [r[src]["f1_at_1cm"] for r in rs if src in r and r[src]["gt_contact_frames"]]))
                    if any(src in r and r[src]["gt_contact_frames"] for r in rs) else None), n_bootstrap),
                "candidates_with_contact": len(vals),
                "f1_at_5mm_mean": float(np.mean([r[src]["f1_at_5mm"] for r in records
                                                 if src in r and r[src]["gt_contact_frames"]]))}
    return out


POLICIES = {
    "scripted": {"none": 1.0},
    "mostly_clean": {"none": 0.7, PERTURBED: 0.3},
    "perturbed": {PERTURBED: 1.0},
    "half_failing": {"none": 0.5, "missed_grasp": 0.25, "dropped": 0.25},
    "sloppy": {"none": 0.25, "dropped": 0.25, "knocked_over": 0.25, PERTURBED: 0.25},
    "clumsy": {"none": 0.1, "dropped": 0.45, "knocked_over": 0.45},
    "failing": {"missed_grasp": 0.5, "knocked_over": 0.5},
}
"""Policies as mixtures of the candidate kinds (weights sum to 1): their true success rates
differ because the kinds' do."""


def policy_evaluation(records: list[dict], policies: dict | None = None, n_bootstrap: int = 2000) -> dict:
    """The world model as a policy evaluator (WorldArena / WorldEval style): for each policy (a
    mixture over candidate kinds) its success rate judged on imagined rollouts and in the
    simulator, and the Pearson / Spearman correlation across policies, with scene-bootstrap CIs;
    the same with the simulator as the world model (upper bound)."""
    policies = policies or POLICIES
    groups = _by_scene(records)
    if not groups:
        return {"policies": {}}

    def rates(gs, field):
        rs = [r for g in gs for r in g]
        out = {}
        for name, mix in policies.items():
            tot, ok = 0.0, True
            for kind, w in mix.items():
                vals = [(r["real_success"] if field == "real" else r[field]["accepted"])
                        for r in rs if r["kind"] == kind]
                if not vals:
                    ok = False
                    break
                tot += w * float(np.mean(vals))
            out[name] = tot if ok else None
        return out

    real = rates(groups, "real")
    usable = [p for p in policies if real[p] is not None]
    res = {"policies": {p: {"mixture": policies[p], "real_success": real[p]} for p in usable}}
    for wm in ("model", "simulator"):
        if wm not in records[0]:
            continue
        judged = rates(groups, wm)
        for p in usable:
            res["policies"][p][f"judged_{wm}"] = judged[p]

        def corr(gs, fn, wm=wm):
            r, j = rates(gs, "real"), rates(gs, wm)
            ps = [p for p in usable if r[p] is not None and j[p] is not None]
            return fn([r[p] for p in ps], [j[p] for p in ps])

        res[wm] = {"pearson": bootstrap_ci(groups, lambda gs: corr(gs, pearson), n_bootstrap),
                   "spearman": bootstrap_ci(groups, lambda gs: corr(gs, spearman), n_bootstrap),
                   "mean_abs_error": float(np.mean([abs(judged[p] - real[p]) for p in usable]))}
    return res


class ReplayImaginer:
    """Returns the videos a previous run saved for each plan (``{candidate_key: video}``): re-judging
    a measurement with another judge replays the same loop (same order, same tie-break draws)
    without simulating or imagining again."""

    def __init__(self, videos: dict):
        self.videos = videos

    def imagine_batch(self, first_frame, flows, prompt, seed) -> list[np.ndarray]:
        return [self.videos[candidate_key(f.metadata["plan"])] for f in flows]


def rejudge_saved(meta: dict, config, judge, progress: bool = True) -> dict:
    """Re-judge a measurement's saved videos (``measure_verifier(..., save_dir=...)`` records or
    checkpoint) with ``judge``: the loop is replayed per scene with :class:`ReplayImaginer`, so
    only the verdicts, acceptances and choices change; real outcomes and anticipation scores are
    kept. Returns the new result (with ``summary`` and ``policy_evaluation``)."""
    records = [dict(r) for r in meta["candidates"]]
    wms = [wm for wm in ("model", "simulator") if wm in records[0]]
    by_seed: dict = {}
    for r in records:
        by_seed.setdefault(r["seed"], []).append(r)
    for seed, recs in tqdm(by_seed.items(), desc=f"rejudge {config.embodiment}", disable=not progress):
        scene = sim_scene_observation(config, seed)
        vcfg = VerifyConfig(num_candidates=meta["num_candidates"], max_rounds=meta["rounds"],
                            min_confidence=meta["threshold"], seed=int(seed))
        for wm in wms:
            videos = {}
            for r in recs:
                md = {"seed": seed, "strategy": r["strategy"], "kind": r["kind"]}
                if r["kind"] == PERTURBED:
                    md.update(grasp_offset=r["grasp_offset"], place_offset=r["place_offset"])
                videos[candidate_key(md)] = np.load(r[wm]["saved"])["imagined"]

            def anticipate(traj):
                return ContactFlow.empty(traj.num_frames, traj.fps, metadata={"plan": dict(traj.metadata)})

            out = propose_imagine_verify_act(scene.observation, SimPlanPolicy(config, seed), anticipate,
                                             ReplayImaginer(videos), judge, None, vcfg)
            for i, (r, c) in enumerate(zip(recs, out.candidates)):
                assert candidate_key(c.trajectory.metadata)[1] == r["strategy"]
                r[wm] = {**r[wm], "success": bool(c.verdict.success), "confidence": float(c.verdict.confidence),
                         "accepted": c.accepted, "chosen": out.chosen == i, "reason": c.verdict.reason}
    return result_from_records({**{k: v for k, v in meta.items() if k not in ("summary", "policy_evaluation")},
                                "candidates": records, "judge": judge.name,
                                "judge_tracker": getattr(judge, "tracker_used", None), "rejudged": True})
