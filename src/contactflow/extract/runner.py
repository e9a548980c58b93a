"""Run contact-flow extraction over a dataset: parallel (local processes or Ray tasks), resumable.

``ExtractJob.pipeline`` picks the pipeline: ``"robot"`` (Sec. 3.3.2, :mod:`contactflow.extract.robot`)
or ``"human"`` (Sec. 3.3.1, :func:`contactflow.extract.human.pipeline.extract_human_episode` on
the dataset's MANO hands and object meshes: TACO, OakInk2); ``"auto"`` is human for the human
dataset formats (``registry.HUMAN_FORMATS``). Both write the same files per episode (flow, agent
masks = the rendered robot or hands, QC).

Every episode is one task: load it, run the pipeline, write its files atomically
(``contactflow.extract.robot.output``), score it against the ground truth when asked, and
return a record. Only the parent appends records to ``<out>/manifest.jsonl``
(``contactflow.core.atomic.Manifest``, fsync'ed per record), after the episode's files are in
place, so a run killed at any moment (``kill -9`` included) leaves complete files and a
manifest listing exactly the episodes that are finished; ``resume=True`` skips those. An episode
whose files were written but whose record was not appended is redone (its files are replaced
atomically). Records with ``status`` ``done``, ``skipped`` (a bad episode, with its reason) or
``rejected`` (by the interaction filter) are final; ``failed`` (an unexpected error, or a worker
process that died) is retried by the next resume.

Resume verifies instead of trusting the manifest: every record carries the dataset's fingerprint
(:func:`dataset_fingerprint`: SHA-256 of its ``meta/`` files, sidecar index and episode ids) and
the SHA-256 of each output file. A resume refuses an ``out`` made from another dataset, and redoes
an episode whose output file is missing or changed, whose record predates these checks, or that
was skipped as ``unreadable`` (its file may have been restored). ``<out>/.contactflow.lock``
refuses a second concurrent writer. Worker processes die with the parent (``core.workers``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
import time
import traceback
from collections import Counter
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from contactflow.backends.depth import add_stereo_depth, make_estimator, require_depth
from contactflow.core.atomic import Manifest
from contactflow.core.errors import (
    ContactFlowError,
    FileFormatError,
    MissingDependencyError,
    ValidationError,
    redact,
    require,
)
from contactflow.core.locking import OutputLock
from contactflow.core.workers import kill_workers, worker_initializer
from contactflow.data.readers.registry import HUMAN_FORMATS, detect_format, open_dataset
from contactflow.extract.human.baseline import hand_kinematics_only_flow
from contactflow.extract.human.mano import load_mano
from contactflow.extract.human.pipeline import HumanExtractionConfig, extract_human_episode
from contactflow.extract.robot import EpisodeSkipped, RobotBackends, extract_robot_episode
from contactflow.extract.robot.baseline import kinematics_only_flow
from contactflow.extract.robot.output import write_outputs
from contactflow.extract.score import aggregate_scores, score_flow, score_missed
from contactflow.sim.noise import apply_sensor_noise

logger = logging.getLogger(__name__)

MANIFEST = "manifest.jsonl"
FINAL_STATUSES = ("done", "skipped", "rejected")
RETRIED_REASONS = ("unreadable",)
"""Skip reasons that a resume retries (the input may have been repaired since)."""
PIPELINES = ("auto", "robot", "human")
HAND_BACKENDS = {"oracle_masks": ("oracle_hand_mesh", "pointmap"),
                 "oracle_pose": ("oracle_hand_mesh+oracle_pose", "mesh")}
"""A simulated-hand episode (its posed mesh recorded, ``HandTrack.mesh_vertices``) runs the human
pipeline on that mesh (``oracle_hand_mesh``, the stand-in for HaMeR's MANO mesh), with the object
from its mask + depth pointmap (``--backends oracle_masks``) or, as the upper bound, from its
ground-truth pose + mesh (``oracle_pose``): backend set -> (recorded name, ``object_points``)."""


@dataclass(frozen=True)
class ExtractJob:
    """What to run.

    Attributes:
        dataset: LeRobot dataset folder (with our sidecars: calibration, depth, segmentation).
        out: output folder (flows/, masks/, qc/, manifest.jsonl).
        backends: a built-in set (``"oracle_masks"``, ``"oracle_pose"``, ``"geometric"``; see
            ``robot.config.BACKEND_SETS``) or a picklable callable ``episode -> RobotBackends``.
        config: pipeline parameters (a ``RobotExtractionConfig``), None for the defaults.
        score: score each episode against its ``ground_truth["contact_patch"]``; an episode
            that gives no flow (skipped, rejected, failed) scores all its ground truth as misses.
        nouns: noun extractor choice (``"auto"``, ``"spacy"``, ``"builtin"``).
        dataset_options: ``open_dataset`` keyword arguments (``format``, ``calibration``,
            ``extrinsics``, ``image_transform``; ``data.readers.registry.dataset_options``).
        depth: where depth comes from: ``"dataset"`` (as recorded), ``"sgbm"`` or
            ``"foundationstereo"`` (estimated from the episode's stereo recordings,
            ``backends.depth``); an episode whose camera ends up without depth is skipped with
            reason ``missing_depth`` and the fix in its detail.
        depth_weights: FoundationStereo checkpoint path.
        baselines: with ``score``, also score the kinematics-only baseline and the
            ``oracle_pose`` upper bound on every episode (``rec["baseline_scores"]``).
        noise: sensor noise applied to each episode after loading (``sim.noise.SensorNoise``);
            the ground truth is unchanged. None: the recorded data as is.
        limit: only the first ``limit`` episodes of the dataset (None: all).
        pipeline: ``"robot"``, ``"human"`` or ``"auto"`` (module docstring; :func:`resolve_pipeline`).
        human: the human pipeline's settings (a ``HumanExtractionConfig``; None: defaults, MANO
            from ``$CONTACTFLOW_MANO_DIR``).
    """

    dataset: str
    out: str
    backends: object = "oracle_masks"
    config: object = None
    score: bool = False
    nouns: str = "auto"
    dataset_options: dict = field(default_factory=dict)
    depth: str = "dataset"
    depth_weights: str | None = None
    baselines: bool = True
    noise: object = None
    limit: int | None = None
    pipeline: str = "auto"
    human: object = None

    def __post_init__(self):
        if self.pipeline not in PIPELINES:
            raise ValidationError("pipeline", f"one of {PIPELINES}", repr(self.pipeline))


def resolve_pipeline(job: ExtractJob) -> str:
    """``"robot"`` or ``"human"``: ``job.pipeline``, or for ``"auto"`` human exactly when the
    dataset's format (given in ``dataset_options`` or detected) is one of ``HUMAN_FORMATS``."""
    if job.pipeline != "auto":
        return job.pipeline
    fmt = (job.dataset_options or {}).get("format") or "auto"
    fmt = detect_format(job.dataset) if fmt == "auto" else fmt
    return "human" if fmt in HUMAN_FORMATS else "robot"


def check_human_job(job: ExtractJob) -> None:
    """Refuse robot-only settings on the human pipeline and fail before any episode when the
    MANO model is missing (``MissingWeightsError`` naming the folder and where to get it)."""
    bad = [name for name, on in (("--score", job.score), ("--noise", job.noise is not None),
                                 ("--depth", job.depth != "dataset"),
                                 ("config (RobotExtractionConfig)", job.config is not None),
                                 ("--backends", job.backends != "oracle_masks")) if on]
    if bad:
        raise ValidationError(", ".join(bad), "robot-pipeline settings only with the robot pipeline (human "
                              "datasets have no ground-truth contact to score; hands and objects come from the "
                              "dataset's MANO fits and meshes)", "them with the human pipeline", job.dataset)
    load_mano("right", getattr(job.human, "mano_dir", None))


def _backends_for(job: ExtractJob, spec, episode):
    return spec(episode) if callable(spec) else RobotBackends.preset(
        spec, episode, getattr(job.config, "camera", None), job.nouns)


def _score_run(job: ExtractJob, episode, spec) -> dict:
    """Score one backend set on an episode; no flow = all misses."""
    gt = episode.ground_truth["contact_patch"]
    try:
        res = extract_robot_episode(episode, job.config, _backends_for(job, spec, episode), dataset_root=job.dataset)
    except EpisodeSkipped as exc:
        return score_missed(gt, reason=f"skipped:{exc.code}")
    if res.qc["status"] != "done":
        return score_missed(gt, reason="rejected")
    return score_flow(res.flow, gt)


def _baseline_scores(job: ExtractJob, episode) -> dict:
    gt = episode.ground_truth["contact_patch"]
    out = {"kinematics_only": score_flow(kinematics_only_flow(episode, dataset_root=job.dataset), gt)}
    if job.backends != "oracle_pose":
        out["oracle_pose"] = _score_run(job, episode, "oracle_pose")
    return out


def extract_one(job: ExtractJob, index: int) -> dict:
    """Process one episode (runs in a worker); never raises for a bad episode. The record holds
    the SHA-256 of each output file (``checksums``)."""
    rec = _extract_human_one(job, index) if resolve_pipeline(job) == "human" else _extract_one(job, index)
    try:
        rec["checksums"] = {k: file_sha256(p) for k, p in (rec.get("outputs") or {}).items()}
    except OSError as exc:  # an output vanished right after writing: the record must not claim it
        rec.update(status="failed", reason="output_unreadable", detail=str(exc)[:500])
    return rec


def _skip_code(exc: Exception) -> str:
    msg = str(exc).lower()
    missing = any(w in msg for w in ("not found", "no calibration", "missing", "uncalibrated"))
    return "missing_calibration" if "calibrat" in msg and missing else "unreadable"


def _extract_one(job: ExtractJob, index: int) -> dict:
    t0 = time.perf_counter()
    rec: dict = {"index": int(index)}
    episode = None
    try:
        ds = _dataset(job.dataset, job.dataset_options)
        rec["id"] = ds.episode_ids[index]
        try:
            episode = ds.load_episode(index)
        except ContactFlowError as exc:
            code = _skip_code(exc)
            return rec | {"status": "skipped", "reason": code, "detail": str(exc), "seconds": time.perf_counter() - t0}
        if job.noise is not None:
            episode = apply_sensor_noise(episode, job.noise, seed=index)
        rec["embodiment"] = episode.robot.embodiment if episode.robot is not None else None
        rec["task"] = episode.metadata.get("task", "pick")
        rec["frames"] = episode.num_frames
        scoring = job.score and "contact_patch" in episode.ground_truth
        hand = is_hand_episode(episode)
        if scoring and job.baselines and not hand:
            rec["baseline_scores"] = _baseline_scores(job, episode)
        if episode.metadata.get("calibrated") is False:  # skip unless the camera used is calibrated
            name = getattr(job.config, "camera", None)
            stream = (episode.cameras.get(name) if name else
                      next((c for c in episode.cameras.values() if c.is_static), None))
            if stream is None or not stream.calibrated:
                return rec | {"status": "skipped", "reason": "missing_calibration",
                              "detail": f"the dataset stores no camera calibration for camera "
                                        f"{stream.name if stream is not None else name!r} of this episode: give it "
                                        "with --calibration (a calibration JSON for LIBERO and LeRobot datasets, "
                                        "DROID's intrinsics.json; docs/readers.md)",
                              "seconds": time.perf_counter() - t0}
        camera = getattr(job.config, "camera", None) or episode.camera_stream(None).name
        if job.depth != "dataset":
            add_stereo_depth(episode, make_estimator(job.depth, job.depth_weights), cameras=[camera], replace=True)
            if camera not in episode.metadata.get("depth", {}) and episode.cameras[camera].depth is not None:
                # never the dataset's depth under --depth sgbm (no depth at all: require_depth names the fix)
                return rec | {"status": "skipped", "reason": "missing_depth",
                              "detail": f"--depth {job.depth}: camera {camera!r} of episode {episode.episode_id} has "
                                        "no stereo recording to estimate depth from (use --depth dataset, or a "
                                        "dataset with stereo pairs: DROID raw, contactflow simulate "
                                        "--stereo-baseline)", "seconds": time.perf_counter() - t0}
        try:
            require_depth(episode, camera)
        except ValidationError as exc:
            return rec | {"status": "skipped", "reason": "missing_depth", "detail": str(exc),
                          "seconds": time.perf_counter() - t0}
        if hand:
            return _extract_hand_sim(job, episode, rec, index, scoring, t0)
        backends = _backends_for(job, job.backends, episode)
        rec["backends"] = backends.set_name
        try:
            res = extract_robot_episode(episode, job.config, backends, dataset_root=job.dataset)
        except FileFormatError as exc:  # frames are read lazily: a damaged depth/segmentation file shows here
            return rec | {"status": "skipped", "reason": "unreadable", "detail": str(exc),
                          "seconds": time.perf_counter() - t0}
        except EpisodeSkipped as exc:
            qc = {"episode_id": episode.episode_id, "status": "skipped", "reason": exc.code, "detail": exc.detail}
            if scoring:
                rec["score"] = qc["score"] = score_missed(episode.ground_truth["contact_patch"],
                                                          reason=f"skipped:{exc.code}")
            rec["outputs"] = write_outputs(job.out, episode.episode_id, None, None, qc)
            return rec | {"status": "skipped", "reason": exc.code, "detail": exc.detail,
                          "seconds": time.perf_counter() - t0}
        status = res.qc["status"]
        if scoring:
            gt = episode.ground_truth["contact_patch"]
            res.qc["score"] = score_flow(res.flow, gt) if status == "done" else score_missed(gt, reason="rejected")
            res.qc["score_of_rejected_flow"] = None if status == "done" else score_flow(res.flow, gt)
            rec["score"] = res.qc["score"]
        if status == "done":
            rec["outputs"] = write_outputs(job.out, episode.episode_id, res.flow, res.agent_masks, res.qc)
        else:  # rejected: only the QC record says why
            rec["outputs"] = write_outputs(job.out, episode.episode_id, None, None, res.qc)
            rec["reason"] = "rejected_by_interaction_filter"
            rec["detail"] = res.qc["interaction_filter"]["reason"]
        if res.qc["agent_masks"]["note"]:
            rec["note"] = res.qc["agent_masks"]["note"]
        rec.update(status=status, points=res.qc["points"], contact_frames=res.qc["contact_frames"],
                   dropped_frames=len(res.qc["dropped_frames"]), noun_extractor=res.qc["noun_extractor"],
                   timings_s=res.qc["timings_s"])
    except Exception as exc:  # noqa: BLE001 - a bad episode must not stop the run; the record says why
        rec.update(status="failed", reason=type(exc).__name__, detail=str(exc)[:500],
                   traceback=traceback.format_exc(limit=5)[-2000:])
        if job.score and episode is not None and "contact_patch" in episode.ground_truth:
            rec["score"] = score_missed(episode.ground_truth["contact_patch"], reason="failed")
        rec.setdefault("id", f"index-{index}")
        logger.warning("episode %s failed: %s: %s", rec["id"], type(exc).__name__, exc)
    rec["seconds"] = time.perf_counter() - t0
    return rec


def is_hand_episode(episode) -> bool:
    """A robot-format episode whose agent is a simulated hand with its posed mesh (``sim_hand``)."""
    return any(h.has_mesh for h in episode.hands.values())


def _hand_config(job: ExtractJob, episode, object_points: str) -> HumanExtractionConfig:
    base = job.human if isinstance(job.human, HumanExtractionConfig) else HumanExtractionConfig()
    target = episode.metadata.get("object")
    return dataclasses.replace(base, camera=getattr(job.config, "camera", None), hand_source="mesh",
                               sides=tuple(s for s, h in episode.hands.items() if h.has_mesh),
                               objects=(target,) if target in episode.objects else None,
                               object_points=object_points)


def _extract_hand_sim(job: ExtractJob, episode, rec: dict, index: int, scoring: bool, t0: float) -> dict:
    """The human pipeline on a simulated-hand episode (``HAND_BACKENDS``), scored like the grippers:
    beside it the hand's kinematics-only baseline and the object-pose upper bound."""
    if not isinstance(job.backends, str) or job.backends not in HAND_BACKENDS:
        return rec | {"status": "skipped", "reason": "unsupported_backends",
                      "detail": f"--backends {job.backends}: a simulated-hand episode runs the human pipeline on its "
                                f"own hand mesh (oracle_hand_mesh); use one of {sorted(HAND_BACKENDS)} (object from "
                                "its mask + depth, or from its pose + mesh)", "seconds": time.perf_counter() - t0}
    name, object_points = HAND_BACKENDS[job.backends]
    rec["backends"] = name
    gt = episode.ground_truth.get("contact_patch")
    if scoring and job.baselines:
        rec["baseline_scores"] = {"kinematics_only": score_flow(hand_kinematics_only_flow(episode), gt)}
        if object_points != "mesh":
            bound = extract_human_episode(episode, _hand_config(job, episode, "mesh"), seed=index)
            rec["baseline_scores"]["oracle_pose"] = score_flow(bound.flow, gt)
    res = extract_human_episode(episode, _hand_config(job, episode, object_points), seed=index)
    res.qc.update(episode_id=episode.episode_id, status="done", backends=name)
    if scoring:
        rec["score"] = res.qc["score"] = score_flow(res.flow, gt)
    rec["outputs"] = write_outputs(job.out, episode.episode_id, res.flow, res.agent_masks, res.qc)
    rec.update(status="done", points=res.qc["points"], contact_frames=res.qc["frames_with_contact"],
               seconds=time.perf_counter() - t0)
    return rec


def _extract_human_one(job: ExtractJob, index: int) -> dict:
    """The human pipeline on one episode (one camera view of TACO / OakInk2); same record and files
    as the robot path: ``done`` (flow, hand masks as agent masks, QC), ``rejected`` (the box check
    failed: QC only), ``skipped`` (unreadable input, no hands, no objects), ``failed``."""
    t0 = time.perf_counter()
    rec: dict = {"index": int(index), "embodiment": "human", "backends": "dataset_hands"}
    try:
        ds = _dataset(job.dataset, job.dataset_options)
        rec["id"] = ds.episode_ids[index]
        try:
            episode = ds.load_episode(index)
        except ContactFlowError as exc:
            return rec | {"status": "skipped", "reason": _skip_code(exc), "detail": str(exc),
                          "seconds": time.perf_counter() - t0}
        rec["task"] = episode.language or "human"
        rec["frames"] = episode.num_frames
        if not episode.hands or not episode.objects:
            what = "hands" if not episode.hands else "objects"
            return rec | {"status": "skipped", "reason": f"no_{what}",
                          "detail": f"the episode has no {what} (MANO hands and object poses + meshes needed)",
                          "seconds": time.perf_counter() - t0}
        cfg = job.human or HumanExtractionConfig()
        try:
            res = extract_human_episode(episode, cfg, seed=index)
        except FileFormatError as exc:  # a damaged video or mesh shows when it is read
            return rec | {"status": "skipped", "reason": "unreadable", "detail": str(exc),
                          "seconds": time.perf_counter() - t0}
        res.qc["episode_id"] = episode.episode_id
        res.qc["status"] = "done" if res.qc["accepted"] else "rejected"
        if res.qc["accepted"]:
            rec["outputs"] = write_outputs(job.out, episode.episode_id, res.flow, res.agent_masks, res.qc)
        else:
            rec["outputs"] = write_outputs(job.out, episode.episode_id, None, None, res.qc)
            rec.update(reason="rejected_by_box_check", detail=json.dumps(res.qc.get("box_check"))[:500])
        rec.update(status=res.qc["status"], points=res.qc["points"], contact_frames=res.qc["frames_with_contact"])
    except Exception as exc:  # noqa: BLE001 - a bad episode must not stop the run; the record says why
        rec.update(status="failed", reason=type(exc).__name__, detail=str(exc)[:500],
                   traceback=traceback.format_exc(limit=5)[-2000:])
        rec.setdefault("id", f"index-{index}")
        logger.warning("episode %s failed: %s: %s", rec["id"], type(exc).__name__, exc)
    rec["seconds"] = time.perf_counter() - t0
    return rec


_DATASETS: dict[str, object] = {}


def _dataset(root: str, options: dict | None = None):
    key = json.dumps([root, options or {}], sort_keys=True)
    if key not in _DATASETS:
        _DATASETS[key] = open_dataset(root, **(options or {}))
    return _DATASETS[key]


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def dataset_fingerprint(root: str | Path, episode_ids) -> str:
    """SHA-256 over a dataset's metadata (every file under ``meta/``, the sidecar index) and its
    episode ids: what identifies "the same dataset" on resume (the bulk data is not hashed)."""
    root = Path(root)
    h = hashlib.sha256()
    if root.is_file():  # a one-file dataset (LIBERO .hdf5): its name, size and first MiB
        with open(root, "rb") as f:
            h.update(root.name.encode() + b"\0" + str(root.stat().st_size).encode() + b"\0" + f.read(1 << 20))
    files = sorted(p for p in (root / "meta").rglob("*") if p.is_file()) if root.is_dir() else []
    files += [p for p in (root / "contactflow" / "dataset.json",) if p.is_file()]
    for p in files:
        h.update(str(p.relative_to(root)).encode() + b"\0")
        h.update(file_sha256(p).encode())
    h.update("\n".join(map(str, episode_ids)).encode())
    return h.hexdigest()


def _stale(rec: dict, fingerprint: str) -> str | None:
    """Why a finished record must be redone, or None when its outputs check out."""
    if rec.get("dataset") != fingerprint:
        return "the record has no dataset fingerprint (an older run): redone to verify"
    if rec.get("status") == "skipped" and rec.get("reason") in RETRIED_REASONS:
        return f"skipped as {rec['reason']} before: retried"
    sums = rec.get("checksums") or {}
    for kind, path in (rec.get("outputs") or {}).items():
        if not Path(path).is_file():
            return f"{kind} file {path} is missing"
        if kind not in sums or file_sha256(path) != sums[kind]:
            return f"{kind} file {path} changed since it was written"
    return None


@dataclass
class RunSummary:
    """The outcome of a run (JSON-serializable through ``to_dict``)."""

    episodes: int
    processed_now: int
    records: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    redone: list[dict] = field(default_factory=list)
    """Episodes a resume redid although a record said finished: ``{"id", "why"}``."""

    def to_dict(self) -> dict:
        final = {}
        for r in self.records:  # the last record of an id wins (a retry after failure)
            final[r["id"]] = r
        recs = list(final.values())
        status = Counter(r["status"] for r in recs)
        reasons = Counter(f'{r["status"]}:{r.get("reason")}' for r in recs if r["status"] != "done")
        frames = sum(r.get("frames", 0) for r in recs if r["status"] == "done")
        work = sum(r.get("seconds", 0.0) for r in recs if r["status"] == "done")
        out = {"episodes": self.episodes, "processed_now": self.processed_now, "status": dict(status),
               "not_done": dict(reasons), "frames_done": frames, "wall_seconds": round(self.seconds, 3),
               "worker_frames_per_second": round(frames / work, 2) if work else None,
               "noun_extractors": sorted({r["noun_extractor"] for r in recs if r.get("noun_extractor")}),
               # one entry per episode that is not done, with the reason: the per-item report
               "items": [{"id": r["id"], "status": r["status"], "reason": r.get("reason"),
                          "detail": redact(" ".join(str(r.get("detail", "")).split()))[:300]}
                         for r in recs if r["status"] != "done"],
               "redone": list(self.redone)}
        notes = sorted({r["note"] for r in recs if r.get("note")})
        if notes:  # e.g. agent masks of a gripper-only embodiment: the arm is not masked
            out["notes"] = {n: sorted(r["id"] for r in recs if r.get("note") == n) for n in notes}
        scored = [r for r in recs if r.get("score")]
        if scored:
            out["score_backends"] = sorted({r.get("backends") or "custom" for r in scored})
            out["score"] = _grouped(scored, lambda r: r["score"])
            out["score_by_task"] = _grouped(scored, lambda r: r["score"], by_task=True)
            methods = sorted({m for r in scored for m in r.get("baseline_scores", {})})
            out["baselines"] = {}
            for m in methods:
                def get(r, m=m):
                    return r.get("baseline_scores", {}).get(m)

                out["baselines"][m] = {"score": _grouped(scored, get), "score_by_task": _grouped(scored, get, True)}
        return out


def _grouped(records: list[dict], get, by_task: bool = False) -> dict:
    """Aggregate scores per embodiment (and task type), plus ``all``."""
    by: dict[str, list[dict]] = {}
    for r in records:
        s = get(r)
        if s is None:
            continue
        key = r.get("embodiment") or "unknown"
        by.setdefault(f"{key}/{r.get('task', 'pick')}" if by_task else key, []).append(s)
    out = {k: aggregate_scores(v) for k, v in sorted(by.items())}
    if not by_task and by:
        out["all"] = aggregate_scores([s for v in by.values() for s in v])
    return out


def run_extraction(job: ExtractJob, workers: int = 1, ray_address: str | None = None, resume: bool = False,
                   progress: bool = True, max_pool_restarts: int = 3,
                   on_record: Callable[[dict], None] | None = None) -> RunSummary:
    """Extract every episode of ``job.dataset`` into ``job.out``.

    Args:
        workers: local worker processes (1: in this process); with Ray, the CPUs to ask for
            when starting a local Ray (``ray_address="local"``).
        ray_address: run as Ray tasks on this cluster (``"auto"``, ``"ray://host:port"``) or
            on a local Ray (``"local"``).
        resume: continue a previous run into the same ``out`` (finished episodes are not redone).
            Without it, an ``out`` that already holds a manifest is refused.
        max_pool_restarts: a dead worker process breaks the local pool; it is restarted this
            many times (the episodes in flight are retried once, then recorded as failed).

    Raises:
        ValidationError: ``out`` holds a previous run and ``resume`` is False.
    """
    t0 = time.perf_counter()
    out = Path(job.out)
    if out.exists() and not out.is_dir():
        raise ValidationError("--out", "a folder (it is created when missing)", f"{out} is a file")
    ds = _dataset(job.dataset, job.dataset_options)  # an unreadable dataset fails before anything is written
    if resolve_pipeline(job) == "human":
        check_human_job(job)
    ids = ds.episode_ids[:job.limit] if job.limit else ds.episode_ids
    fingerprint = dataset_fingerprint(job.dataset, ids)
    with OutputLock(out, "--out"):
        manifest = Manifest(out / MANIFEST)
        if manifest.path.exists() and not resume:
            raise ValidationError("--out", "a new folder, or --resume to continue the run in it",
                                  f"{out} already holds a manifest of a previous run")
        records = manifest.records()
        foreign = next((r for r in records if r.get("dataset") not in (None, fingerprint)), None)
        if foreign is not None:
            raise ValidationError("--out", f"the output of {job.dataset} (dataset fingerprint {fingerprint[:12]})",
                                  f"outputs of another dataset (fingerprint {foreign['dataset'][:12]}, from "
                                  f"{foreign.get('dataset_path', '?')}); use another --out")
        last = {}
        for r in records:
            last[r.get("id")] = r
        redone, finished = [], set()
        for eid, r in last.items():
            if r.get("status") not in FINAL_STATUSES:
                continue
            why = _stale(r, fingerprint)
            if why is None:
                finished.add(eid)
            else:
                redone.append({"id": eid, "why": why})
        todo = [i for i, e in enumerate(ids) if e not in finished]
        bar = None
        if progress:
            bar = tqdm(total=len(ids), initial=len(ids) - len(todo), desc="extracting", unit="episode")

        def accept(rec: dict):
            rec["dataset"] = fingerprint
            rec["dataset_path"] = str(job.dataset)
            manifest.add(rec)
            records.append(rec)
            if on_record is not None:
                on_record(rec)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f'{rec["id"]}: {rec["status"]}')

        try:
            if ray_address:
                _run_ray(job, todo, ray_address, workers, accept)
            elif workers <= 1:
                for i in todo:
                    accept(extract_one(job, i))
            else:
                _run_pool(job, todo, workers, max_pool_restarts, accept)
        finally:
            if bar is not None:
                bar.close()
    current = [r for r in records if r.get("id") in set(ids)]
    return RunSummary(len(ids), len(todo), current, time.perf_counter() - t0, redone)


def _mp_context():
    # spawn, not fork: a forked child of a process that has used pyarrow (the dataset reader)
    # can deadlock on the parent's thread-pool locks. Spawned workers import what they run, so
    # embodiments registered at run time must be registered again there (e.g. by a backends
    # factory); the built-in ones register on import.
    return multiprocessing.get_context("spawn")


def _pool(workers: int) -> ProcessPoolExecutor:
    """A process pool whose workers die with this process (kill -9 included)."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=_mp_context(), initializer=worker_initializer,
                               initargs=(os.getpid(),))


class _killed_on_interrupt:
    """On any exception (Ctrl-C, SIGTERM, an error) kill the pool's workers instead of waiting."""

    def __init__(self, pool):
        self.pool = pool

    def __enter__(self):
        return self.pool

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            kill_workers(self.pool)
        return False


def _run_alone(job: ExtractJob, i: int) -> dict | None:
    """Run one episode in a fresh one-process pool; None when that process dies."""
    with _pool(1) as pool:
        try:
            return pool.submit(extract_one, job, i).result()
        except BrokenProcessPool:
            return None
        except BaseException:
            kill_workers(pool)  # interrupted: never wait for the episode in flight
            raise


def _run_pool(job: ExtractJob, todo: list[int], workers: int, max_restarts: int, accept) -> None:
    """Run episodes on a process pool. When a worker dies, every episode in flight is suspect:
    each is rerun alone in its own process (so the one that kills its worker is identified and
    recorded as failed), then the pool is restarted for the rest."""
    pending = list(todo)
    restarts = 0
    while pending:
        suspects: list[int] = []
        with _pool(workers) as pool, _killed_on_interrupt(pool):
            futures = {}
            queue = list(pending)

            def submit(pool=pool, queue=queue, futures=futures):
                while queue and len(futures) < 2 * workers:
                    i = queue.pop(0)
                    futures[pool.submit(extract_one, job, i)] = i

            submit()
            while futures:
                done, _ = wait(list(futures), return_when=FIRST_COMPLETED)
                for fut in done:
                    i = futures.pop(fut)
                    try:
                        rec = fut.result()
                    except BrokenProcessPool:
                        suspects.append(i)
                        continue
                    pending.remove(i)
                    accept(rec)
                if suspects:
                    suspects += list(futures.values())
                    break
                submit()
        if not suspects:
            break
        restarts += 1
        if restarts > max_restarts:
            raise ContactFlowError(f"worker processes died {restarts} times; {len(pending)} episodes left "
                                   "(rerun with --resume)")
        for i in sorted(set(suspects)):
            rec = _run_alone(job, i)
            if rec is None:
                rec = {"id": _dataset(job.dataset).episode_ids[i], "index": i, "status": "failed",
                       "reason": "worker_died", "detail": "the worker process died while extracting this episode"}
            pending.remove(i)
            accept(rec)


def _run_ray(job: ExtractJob, todo: list[int], address: str, workers: int, accept) -> None:
    ray = require("ray", "distributed", "running extraction on Ray")
    started = False
    if not ray.is_initialized():
        if address.startswith("ray://"):
            try:
                import grpc  # noqa: F401  (ray[client] brings it)
                import ray.util.client  # noqa: F401
            except ImportError as exc:
                raise MissingDependencyError("ray[client]", "distributed",
                                             f"connecting to {redact(address)} (a ray:// address)") from exc
        try:
            if address == "local":
                ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, include_dashboard=False, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError, ImportError, OSError) as exc:
            raise ContactFlowError(f"--ray-address {redact(address)}: cannot start or reach Ray "
                                   f"({type(exc).__name__}: {redact(' '.join(str(exc).split()))[:300]})") from exc
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(extract_one)
        refs = {task.remote(job, i): i for i in todo}
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            for ref in done:
                i = refs.pop(ref)
                try:
                    rec = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a worker that died is recorded, the run goes on
                    rec = {"id": _dataset(job.dataset).episode_ids[i], "index": i, "status": "failed",
                           "reason": "ray_task_failed", "detail": str(exc)[:500]}
                accept(rec)
    finally:
        if started:
            ray.shutdown()
