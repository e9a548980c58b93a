"""The robot contact-flow extraction pipeline (paper Sec. 3.3.2), stage by stage.

Each stage is a named function over a small typed state; ``extract_robot_episode`` runs them in
order. The stage API (also used by inference-time contact flow):

- ``prepare_inputs(episode, cfg, dataset_root) -> EpisodeInputs``: calibration, kinematics,
  gripper signals, the reference observation (skips bad episodes).
- ``render_robot(inputs, cfg, robot_segmenter) -> RobotMasks``: stage 5, the robot rendered
  into every frame and aligned to a detected robot mask.
- ``self_calibrate(inputs, masks, cfg) -> RobotSync``: the camera rotation and the joint-signal
  time offset that best explain the detected robot masks (``RobotSync.apply`` corrects the
  episode; the pipeline then reruns setup and stage 5 on it).
- ``find_object(inputs, masks, backends, cfg) -> ObjectScene``: stages 1-4, nouns, candidate
  boxes, the interacting object, its reference model.
- ``track_contact(inputs, masks, scene, backends, cfg) -> ContactTrack``: stages 6-8, finger
  roles, per-frame finger contact (``frame_contact``), the rigid carry while closed.
- ``contact_flow(inputs, track, backends, cfg, episode_id) -> ContactFlow``: stages 9-10,
  correspondences, Hough smoothing, confidence.
- ``quality_filter(inputs, masks, scene, flow, backends, cfg) -> QualityResult``: stage 11.
- ``build_qc(...) -> dict``: the QC record.
"""

from __future__ import annotations

import dataclasses
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import binary_dilation, binary_erosion

from contactflow.backends.oracle import box_of_mask_points
from contactflow.backends.protocols import Box3D, FilterDecision, FrameObservation, InteractionSample, Segmenter2D
from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.core.transforms import invert, transform_points
from contactflow.data.episode import CameraStream, Episode
from contactflow.extract.robot.config import EpisodeSkipped, RobotBackends, RobotExtractionConfig
from contactflow.extract.robot.contact import (
    FingerGeometry,
)
from contactflow.extract.robot.depth_filter import clean_object_points, refit_object_box
from contactflow.extract.robot.frame_contact import (
    closed_at_object,
    finger_contact_frame,
    flow_from_frame_points,
    wrist_moved,
)
from contactflow.extract.robot.kinematics import EpisodeKinematics, episode_kinematics
from contactflow.extract.robot.render import RobotMeshes, align_to_mask, shift_image
from contactflow.extract.robot.scene import (
    Interaction,
    ObservedObject,
    check_reference_depth,
    current_object_model,
    moved_object_model,
    object_model_from_observation,
    observe,
    select_interacting_object,
)
from contactflow.extract.robot.tracks import FramePoints

EXTRACTOR = "contactflow.extract.robot"


@dataclass
class RobotExtraction:
    """What the pipeline returns for one episode.

    Attributes:
        flow: the contact flow, camera frame (agents: the gripper's finger labels).
        agent_masks: (T, H, W) bool robot masks (aligned render, united with the detected mask).
        qc: the QC record (JSON-serializable): what ran, what was found, what was dropped and why.
        stages: inspectable intermediate outputs (boxes, object model, per-frame finger roles ...).
        timings: stage name -> seconds.
    """

    flow: ContactFlow
    agent_masks: np.ndarray
    qc: dict
    stages: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)


class StageTimer:
    """Accumulates seconds per stage name (``with timer("7_contact"): ...``)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0


# ---------------------------------------------------------------------------------------- state
@dataclass
class EpisodeInputs:
    """What every stage reads: the episode's calibrated stream, kinematics and gripper signals.

    Attributes:
        stream: the static exocentric camera stream.
        camera: its calibrated camera.
        kin: forward kinematics of every frame.
        state: (T,) gripper state, 0 open .. 1 closed.
        closed: (T,) bool, state at or above the closing threshold.
        width: (T,) pad gap (m), or None when not measured.
        ref: the reference frame index.
        obs_ref: the reference frame's observation (RGB, depth, pointmap).
    """

    episode: Episode
    stream: CameraStream
    camera: Camera
    kin: EpisodeKinematics
    state: np.ndarray
    closed: np.ndarray
    width: np.ndarray | None
    ref: int
    obs_ref: FrameObservation

    @property
    def num_frames(self) -> int:
        return self.episode.num_frames


@dataclass
class RobotMasks:
    """Stage 5: rendered (and aligned) robot masks, the detected ones, the shifts and IoUs
    (``raw``: the renders before alignment)."""

    rendered: np.ndarray
    detected: np.ndarray | None
    shifts: np.ndarray
    ious: np.ndarray
    raw: np.ndarray | None = None
    depth: np.ndarray | None = None  # (T, H, W) rendered robot depth (inf off the robot), without a segmenter

    def robot_at(self, t: int) -> np.ndarray:
        """(H, W) robot pixels of frame t (the aligned render united with the detection)."""
        return self.rendered[t] | (self.detected[t] if self.detected is not None else False)

    @property
    def agent_masks(self) -> np.ndarray:
        return self.rendered | self.detected if self.detected is not None else self.rendered


@dataclass
class ObjectScene:
    """Stages 1-4: nouns, candidate boxes, the interacting object and its reference model."""

    nouns: list[str]
    boxes: list[Box3D]
    interaction: Interaction
    noun: str
    model_ref: ObservedObject


@dataclass
class ContactTrack:
    """Stages 6-8: per-frame contact points, finger roles and grasp phases."""

    frames: list[FramePoints]
    roles: list[list[str]]
    phases: list[dict]


@dataclass
class QualityResult:
    """Stage 11: the kept flow, the dropped frames and the interaction filter's verdict."""

    flow: ContactFlow
    dropped: list[dict]
    decision: FilterDecision | None


# ---------------------------------------------------------------------------------------- setup
def prepare_inputs(episode: Episode, cfg: RobotExtractionConfig, dataset_root: str | None = None,
                   timer: StageTimer | None = None) -> EpisodeInputs:
    """Calibration, kinematics, gripper signals and the reference observation.

    Raises:
        EpisodeSkipped: ``missing_calibration`` (or a moving camera), ``gripper_never_closes``
            (unless ``cfg.open_contact``), ``missing_depth``, ``invalid_depth``.
    """
    timer = timer or StageTimer()
    with timer("setup"):
        try:
            stream = episode.camera_stream(cfg.camera)
            camera = stream.require_calibration("robot contact extraction")
        except ValidationError as exc:
            raise EpisodeSkipped("missing_calibration", str(exc)) from exc
        if not stream.is_static:
            raise EpisodeSkipped("missing_calibration", f"camera '{stream.name}' moves; the robot pipeline needs a "
                                                        "static exocentric camera")
    with timer("kinematics"):
        kin = episode_kinematics(episode.robot, cfg.mesh_source, cfg.decimate_cell, dataset_root)
    g = kin.spec.gripper
    state = np.asarray(episode.robot.gripper_state, float)
    closed = state >= g.closing_threshold
    if not closed.any() and not cfg.open_contact:
        raise EpisodeSkipped("gripper_never_closes", f"gripper_state never reaches the closing threshold "
                                                     f"{g.closing_threshold} (max {state.max():.3f})")
    width = None if episode.robot.gripper_width is None else np.asarray(episode.robot.gripper_width, float)
    if width is not None and not (np.nanmax(width) - np.nanmin(width) > 1e-3):
        width = None  # a constant width carries no information (e.g. not measured)
    ref = int(cfg.reference_frame)
    if not 0 <= ref < episode.num_frames:
        raise ValidationError("reference_frame", f"a frame in [0, {episode.num_frames})", repr(ref))
    with timer("observe"):
        obs_ref = observe(stream, ref, camera)
        check_reference_depth(obs_ref, cfg.max_invalid_depth)
    return EpisodeInputs(episode, stream, camera, kin, state, closed, width, ref, obs_ref)


# ---------------------------------------------------------------------------------------- stage 5
def render_robot(inp: EpisodeInputs, cfg: RobotExtractionConfig, robot_segmenter: Segmenter2D | None,
                 timer: StageTimer | None = None, cache: dict | None = None) -> RobotMasks:
    """Stage 5: the robot rendered into every frame; with a robot segmenter, each render is
    shifted by the integer offset (within ``cfg.align_search_px``) that best matches the mask.
    ``cache`` (one dict per episode, see ``RobotMeshes.render_mask``) lets a rerun after a
    re-timing self-calibration reuse the renders of identical link poses.

    Raises:
        EpisodeSkipped: ``empty_robot_mask`` when the segmenter finds the robot in no frame.
    """
    timer = timer or StageTimer()
    T, H, W = inp.num_frames, inp.camera.height, inp.camera.width
    meshes = RobotMeshes.of(inp.kin)
    rendered = np.zeros((T, H, W), bool)
    shifts = np.zeros((T, 2), np.int64)
    ious = np.full(T, np.nan)
    keep_depth = robot_segmenter is None and inp.stream.depth is not None
    depth = np.full((T, H, W), np.inf, np.float32) if keep_depth else None
    with timer("5_render_robot"):
        for t in range(T):
            if keep_depth:  # no robot segmenter: the depth is what self-calibration compares
                r = meshes.render(inp.kin, t, inp.camera, cfg.cull_backfaces)
                rendered[t], depth[t] = r.mask, r.depth
            else:
                rendered[t] = meshes.render_mask(inp.kin, t, inp.camera, cfg.cull_backfaces, cache)
    if robot_segmenter is None:
        return RobotMasks(rendered, None, shifts, ious, depth=depth)
    raw = rendered.copy()
    with timer("5_align_robot"):
        detected = np.zeros((T, H, W), bool)
        for t in range(T):
            frame = inp.obs_ref if t == inp.ref else FrameObservation(t, inp.stream.rgb[t], None, None, inp.camera)
            detected[t] = np.asarray(robot_segmenter.segment(frame, "robot"), bool)
        if not detected.any():
            raise EpisodeSkipped("empty_robot_mask", "the robot segmenter found the robot in no frame")
        for t in range(T):
            dy, dx, iou = align_to_mask(rendered[t], detected[t], cfg.align_search_px)
            shifts[t] = (dy, dx)
            ious[t] = iou
            if (dy, dx) != (0, 0):
                rendered[t] = shift_image(rendered[t], dy, dx, False)
    return RobotMasks(rendered, detected, shifts, ious, raw)


# ---------------------------------------------------------------------------------------- self-calibration
@dataclass
class RobotSync:
    """What the detected robot masks say about the calibration and the timing.

    Attributes:
        time_offset: the robot signals of frame t show the robot of image ``t + time_offset``.
        shift_px: (dy, dx) mean image shift of the rendered robot onto the detected masks.
        iou_by_offset: mean IoU of the renders against the masks per tried time offset.
    """

    time_offset: int = 0
    shift_px: tuple[float, float] = (0.0, 0.0)
    iou_by_offset: dict = field(default_factory=dict)

    @property
    def needed(self) -> bool:
        return self.time_offset != 0 or max(abs(self.shift_px[0]), abs(self.shift_px[1])) >= 0.5

    def apply(self, episode: Episode, camera_name: str) -> Episode:
        """The episode with the robot signals re-timed and the camera turned to match the masks
        (a small rotation moving projections by ``shift_px``)."""
        robot = episode.robot
        k = self.time_offset
        if k:
            idx = np.clip(np.arange(episode.num_frames) - k, 0, episode.num_frames - 1)

            def sh(a):
                return None if a is None else np.asarray(a)[idx]

            robot = dataclasses.replace(robot, joint_positions=sh(robot.joint_positions),
                                        gripper_state=sh(robot.gripper_state), gripper_width=sh(robot.gripper_width),
                                        ee_pose=sh(robot.ee_pose))
        if self.shift_px == (0.0, 0.0):  # re-timed only: the camera stays as it is (bit for bit)
            return dataclasses.replace(episode, robot=robot)
        st = episode.cameras[camera_name]
        cam = st.camera
        dy, dx = self.shift_px
        a, b = dx / cam.fx, -dy / cam.fy
        Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
        T_cam_world = cam.T_cam_world.copy()
        T_cam_world[:3] = (Rx @ Ry) @ T_cam_world[:3]
        cameras = dict(episode.cameras)
        cameras[camera_name] = dataclasses.replace(st, camera=dataclasses.replace(cam, T_world_cam=invert(T_cam_world)))
        return dataclasses.replace(episode, robot=robot, cameras=cameras)


def self_calibrate(inp: EpisodeInputs, masks: RobotMasks, cfg: RobotExtractionConfig) -> RobotSync:
    """The time offset (within ``cfg.sync_search_frames``) and the mean image shift that best
    align the rendered robot with the detected robot masks; without a robot segmenter, the time
    offset at which the rendered robot's depth best agrees with the observed depth
    (``sync_by_depth``)."""
    if masks.detected is None and masks.depth is not None:
        return sync_by_depth(inp, masks, cfg)
    if masks.detected is None or masks.raw is None:
        return RobotSync()
    T = inp.num_frames
    big = ((masks.raw.reshape(T, -1).sum(1) >= cfg.qc_min_pixels)
           & (masks.detected.reshape(T, -1).sum(1) >= cfg.qc_min_pixels))
    n = int(cfg.sync_search_frames)
    ious = {}
    if n > 0 and T > 2 * n + 2:
        for k in range(-n, n + 1):
            vals = [mask_iou_fast(masks.raw[t], masks.detected[t + k])
                    for t in range(n, T - n) if big[t] and big[t + k]]
            ious[k] = float(np.mean(vals)) if vals else 0.0
    best = max(ious, key=lambda k: (ious[k] - (0.0 if k == 0 else cfg.sync_min_gain), -abs(k))) if ious else 0
    sel = big if big.any() else np.ones(T, bool)
    shift = masks.shifts[sel].mean(0) if best == 0 else np.zeros(2)
    return RobotSync(int(best), (float(shift[0]), float(shift[1])), {str(k): round(v, 4) for k, v in ious.items()})


def sync_by_depth(inp: EpisodeInputs, masks: RobotMasks, cfg: RobotExtractionConfig) -> RobotSync:
    """The joint-signal time offset from depth alone (no robot mask detector, no ground truth).

    Render and compare: the robot rendered from the joints of frame t is laid over the observed
    depth of frame ``t + k`` for each k within ``cfg.sync_search_frames``; the score of k is the
    mean fraction of the rendered robot's pixels whose observed depth is within
    ``cfg.sync_depth_tolerance`` of the rendered depth (over frames where the render covers at
    least ``cfg.qc_min_pixels``). While the arm moves, a wrong offset puts the render beside the
    arm; a non-zero offset must win by ``cfg.sync_min_gain``. No image shift is estimated.
    """
    T = inp.num_frames
    n = int(cfg.sync_search_frames)
    if n <= 0 or T <= 2 * n + 2:
        return RobotSync()
    big = masks.rendered.reshape(T, -1).sum(1) >= cfg.qc_min_pixels
    frames = [t for t in range(n, T - n) if big[t]]
    observed = [np.asarray(inp.stream.depth[t], np.float32) for t in range(T)]
    on = {t: np.isfinite(masks.depth[t]) for t in frames}
    scores = {}
    for k in range(-n, n + 1):
        vals = [float(np.mean(np.abs(observed[t + k][on[t]] - masks.depth[t][on[t]]) < cfg.sync_depth_tolerance))
                for t in frames]
        scores[k] = float(np.mean(vals)) if vals else 0.0
    best = max(scores, key=lambda k: (scores[k] - (0.0 if k == 0 else cfg.sync_min_gain), -abs(k)))
    return RobotSync(int(best), (0.0, 0.0), {str(k): round(v, 4) for k, v in scores.items()})


def mask_iou_fast(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


# ---------------------------------------------------------------------------------------- stages 1-4
def find_object(inp: EpisodeInputs, masks: RobotMasks, backends: RobotBackends, cfg: RobotExtractionConfig,
                timer: StageTimer | None = None) -> ObjectScene:
    """Stages 1-4: nouns, candidate boxes (robot pixels hidden from the detector), the box the
    TCP enters, and the object's reference point cloud and mask."""
    timer = timer or StageTimer()
    obs_ref, camera = inp.obs_ref, inp.camera
    with timer("1_nouns"):
        nouns = backends.nouns.nouns(inp.episode.language)
    with timer("2_detect"):
        robot_ref = masks.robot_at(inp.ref)
        hide = binary_dilation(robot_ref, iterations=2)
        pm = obs_ref.pointmap.copy()
        pm[hide] = np.nan
        hidden_obs = FrameObservation(inp.ref, obs_ref.rgb, obs_ref.depth, pm, camera)
        boxes = backends.detector.detect(hidden_obs, nouns)
    with timer("3_interaction"):
        near = inp.closed if inp.closed.any() else np.ones_like(inp.closed)
        try:
            inter = select_interacting_object(boxes, inp.kin.tcp[:, :3, 3], near, cfg.entry_margin)
        except EpisodeSkipped as exc:
            if exc.code != "no_interaction" or not cfg.open_contact:
                raise
            # a push: the hand comes beside the object, not around it (a finger's reach further)
            reach = cfg.entry_margin + 0.5 * inp.kin.spec.gripper.open_width + 0.02
            inter = select_interacting_object(boxes, inp.kin.tcp[:, :3, 3], near, reach)
        label = inter.box.label
        noun = label if label in nouns or not nouns else (
            next((n for n in nouns if n.split()[-1] in label), nouns[-1]))
    with timer("4_object"):
        obj_mask = np.asarray(backends.object_segmenter.segment(obs_ref, noun, inter.box), bool) & ~robot_ref
        if cfg.mask_cleaning is not None:
            cleaned = clean_object_points(hidden_obs, obj_mask, hide, cfg.mask_cleaning)
            hidden_obs, obj_mask = cleaned.obs, cleaned.mask
            if cfg.refit_object_box and backends.object_pose is None:
                inter = dataclasses.replace(inter, box=refit_object_box(inter.box, hidden_obs, obj_mask))
        model_ref = object_model_from_observation(hidden_obs, obj_mask, inter.box)
    return ObjectScene(nouns, boxes, inter, noun, model_ref)


REFERENCE_RETRY_CODES = ("no_candidates", "empty_object_mask", "no_interaction")


def find_object_retrying(inp: EpisodeInputs, masks: RobotMasks, backends: RobotBackends, cfg: RobotExtractionConfig,
                         timer: StageTimer | None = None) -> tuple[EpisodeInputs, ObjectScene]:
    """Stages 1-4 (``find_object``) on the reference frame, or, when the object is not found there
    (``REFERENCE_RETRY_CODES``: a missed detection or mask), on each of the next
    ``cfg.reference_retries`` frames before the gripper first closes; returns the inputs with the
    reference frame used.

    Raises:
        EpisodeSkipped: the reference frame's reason when no tried frame finds the object.
    """
    try:
        return inp, find_object(inp, masks, backends, cfg, timer)
    except EpisodeSkipped as exc:
        if exc.code not in REFERENCE_RETRY_CODES:
            raise
        first = exc
    for t in range(inp.ref + 1, min(inp.ref + 1 + int(cfg.reference_retries), inp.num_frames)):
        if inp.closed[t]:
            break
        obs = observe(inp.stream, t, inp.camera)
        if obs.depth is None:
            break
        retry = dataclasses.replace(inp, ref=t, obs_ref=obs)
        try:
            return retry, find_object(retry, masks, backends, cfg, timer)
        except EpisodeSkipped as exc:
            if exc.code not in REFERENCE_RETRY_CODES:
                raise
    raise first


# ---------------------------------------------------------------------------------------- stages 6-8
@dataclass
class _GraspState:
    """The per-frame state machine of stages 6-8 (first contact, lock, carry, release)."""

    obj: ObservedObject
    carry: dict | None = None  # points (FramePoints at the lock), T_lock, lock, model, width, max_state
    first_contact: tuple[int, np.ndarray] | None = None
    armed: bool = True
    phase_id: int = 0
    closed_from: int | None = None  # first frame of the current closed run
    prev_free: tuple[int, FramePoints] | None = None  # last contact set of the static grasp


def _carried(points: FramePoints, M: np.ndarray, lock: int) -> FramePoints:
    return FramePoints(transform_points(M, points.points), points.agents, points.keys, points.weights,
                       carried_from=lock)


def _carry_step(inp: EpisodeInputs, cfg: RobotExtractionConfig, gs: _GraspState, track: ContactTrack, t: int,
                n_fingers: int) -> bool:
    """Stage 8 while carrying: move the locked set with the grip frame, or end the carry when
    the gripper opened. True when frame t is done (carried)."""
    c = gs.carry
    c["max_state"] = max(c["max_state"], float(inp.state[t - 1]))
    w = inp.width
    opened = (not inp.closed[t] or inp.state[t] < c["max_state"] - cfg.release_state_drop
              or (c["width"] is not None and np.isfinite(w[t]) and w[t] > c["width"] + cfg.release_opening))
    grip = inp.kin.grip
    if not opened:
        track.frames[t] = _carried(c["points"], grip[t] @ invert(c["T_lock"]), c["lock"])
        track.frames[t - 1].motion = grip[t] @ invert(grip[t - 1]) if len(track.frames[t - 1]) else None
        track.roles[t] = ["carried"] * n_fingers
        return True
    gs.obj = moved_object_model(c["model"], grip[t - 1] @ invert(c["T_lock"]), inp.camera, t)
    track.phases[-1]["release_frame"] = t
    gs.carry, gs.first_contact, gs.armed = None, None, False
    gs.phase_id += 1
    return False


def _start_carry(inp: EpisodeInputs, gs: _GraspState, track: ContactTrack, t: int, n_fingers: int) -> None:
    """Stage 8: the wrist moved after the first contact: lock the last static contact set."""
    lock_t, pts = gs.prev_free
    grip = inp.kin.grip
    gs.carry = {"points": pts, "T_lock": grip[lock_t].copy(), "lock": lock_t, "model": gs.obj,
                "width": None if inp.width is None else float(inp.width[lock_t]), "max_state": float(inp.state[lock_t])}
    track.phases[-1]["lock_frame"] = lock_t
    M = grip[t] @ invert(gs.carry["T_lock"])
    track.frames[t] = _carried(pts, M, lock_t)
    track.frames[t - 1].motion = M if lock_t == t - 1 else None
    track.roles[t] = ["carried"] * n_fingers
    gs.prev_free = None


def _object_now(inp: EpisodeInputs, masks: RobotMasks, scene: ObjectScene, backends: RobotBackends,
                gs: _GraspState, t: int, cfg: RobotExtractionConfig) -> tuple[ObservedObject, np.ndarray | None] | None:
    """Stage 7 input: the object as seen in frame t (None: the TCP is not at the object)."""
    kin, label = inp.kin, scene.interaction.box.label
    obj = gs.obj
    pose = backends.object_pose if backends.object_pose is not None and backends.object_pose.knows(label) else None
    closed = bool(inp.closed[t])
    carried_box = obj.box
    if closed and gs.closed_from is not None:
        carried_box = Box3D(obj.box.label, kin.grip[t] @ invert(kin.grip[gs.closed_from]) @ obj.box.T_world_box,
                            obj.box.extents, obj.box.score, obj.box.source)
    box_t = (pose.box_at(label, t, inp.camera) if pose is not None else None) or obj.box
    # contact is looked for only while the TCP is at the object (where it rests, where it would
    # be if it moved with the closed gripper, or where the pose oracle says it is)
    tcp_t = kin.tcp[t, :3, 3][None]
    if min(b.distance(tcp_t)[0] for b in (obj.box, carried_box, box_t)) > cfg.approach_margin + (
            0.0 if closed else 0.5 * kin.spec.gripper.open_width):
        return None
    obs_t = inp.obs_ref if t == inp.ref else observe(inp.stream, t, inp.camera)
    robot_t = masks.robot_at(t)
    mask_t = np.asarray(backends.object_segmenter.segment(obs_t, scene.noun, box_t), bool)
    if carried_box is not obj.box and pose is None:
        mask_c = np.asarray(backends.object_segmenter.segment(obs_t, scene.noun, carried_box), bool)
        if (mask_c & ~robot_t).sum() > (mask_t & ~robot_t).sum():
            mask_t, box_t = mask_c, carried_box
    if cfg.mask_cleaning is not None:
        cleaned = clean_object_points(obs_t, mask_t & ~robot_t, robot_t, cfg.mask_cleaning)
        obs_t, mask_t = cleaned.obs, cleaned.mask
    if not closed and pose is None:
        # open gripper: the object may have been pushed away from the reference box; take the
        # box of what is observed under the mask now
        fitted = box_of_mask_points(label, mask_t & ~robot_t, obs_t.pointmap, inp.camera, "observed")
        box_t = fitted or box_t
    visible = mask_t & ~robot_t
    if cfg.mask_erode_px > 0:  # a mask's edge pixels mix the object with what is behind it
        inner = binary_erosion(visible, iterations=cfg.mask_erode_px)
        visible = inner if inner.sum() >= 20 else visible
    obj_t = current_object_model(obs_t, visible, obj, robot_t, box_t)
    surface = pose.surface_at(label, t) if pose is not None else None
    return obj_t, surface


def frame_contact(inp: EpisodeInputs, masks: RobotMasks, fingers: list[FingerGeometry], obj_t: ObservedObject,
                  fallback: ObservedObject, surface: np.ndarray | None, t: int, phase_id: int,
                  cfg: RobotExtractionConfig, observed_only: bool = False,
                  pressing_only: bool = False) -> tuple[FramePoints, list[str]]:
    """Stages 6-7 for one frame: each finger's role (front/back) and contact points, by
    :func:`contactflow.extract.robot.frame_contact.finger_contact_frame` (the one per-frame rule,
    shared with inference-time anticipation) at this frame's render alignment shift."""
    dy, dx = masks.shifts[t]
    return finger_contact_frame(inp.kin, t, fingers, obj_t, fallback, inp.camera, cfg, phase_id, surface,
                                (int(dy), int(dx)), observed_only=observed_only, pressing_only=pressing_only)


def track_contact(inp: EpisodeInputs, masks: RobotMasks, scene: ObjectScene, backends: RobotBackends,
                  cfg: RobotExtractionConfig, timer: StageTimer | None = None) -> ContactTrack:
    """Stages 6-8 over all frames: per-frame contact while the gripper is closed (and, with
    ``cfg.open_contact``, while open near the object); once the wrist moves after a grasp's first
    contact, that grasp's last static contact set is carried rigidly with the grip frame until
    the gripper opens."""
    timer = timer or StageTimer()
    T = inp.num_frames
    fingers = [FingerGeometry.of(inp.kin, links, cfg.finger_samples, seed=i)
               for i, links in enumerate(inp.kin.finger_links)]
    track = ContactTrack([FramePoints() for _ in range(T)], [[] for _ in range(T)], [])
    gs = _GraspState(scene.model_ref)
    for t in range(T):
        if gs.carry is not None:
            with timer("8_carry"):
                if _carry_step(inp, cfg, gs, track, t, len(fingers)):
                    continue
        closed = bool(inp.closed[t])
        if not closed:
            gs.armed, gs.first_contact, gs.prev_free, gs.closed_from = True, None, None, None
            if not cfg.open_contact:
                continue
        elif gs.closed_from is None:
            gs.closed_from = t
            if not closed_at_object(inp.kin.tcp[t, :3, 3], gs.obj.box, cfg):
                gs.armed = False  # closed away from the object: a sweep pushes it, never holds it
        if closed and gs.armed and gs.first_contact is not None and gs.prev_free is not None and \
                wrist_moved(inp.kin.grip[t], gs.first_contact[1], cfg.lock_motion):
            _start_carry(inp, gs, track, t, len(fingers))
            continue
        # open gripper: observed points only, unless cfg.open_box_rule gives a finger that presses
        # into the object the box rule too; not in the 3 frames before closing (the fingers then
        # move into the object for the grasp, not a push)
        observed_only = not closed and (not cfg.open_box_rule or bool(inp.closed[t + 1:t + 4].any()))
        with timer("7_object_now"):
            now = _object_now(inp, masks, scene, backends, gs, t, cfg)
        if now is None:
            continue
        with timer("7_contact"):
            fp, track.roles[t] = frame_contact(inp, masks, fingers, now[0], gs.obj, now[1], t, gs.phase_id, cfg,
                                               observed_only=observed_only,
                                               pressing_only=not closed and not observed_only)
        if not len(fp):
            continue
        track.frames[t] = fp
        if not closed:
            continue  # open-gripper contact (a push) is per frame: no grasp phase, no carry
        if gs.armed and gs.first_contact is None:
            gs.first_contact = (t, inp.kin.grip[t].copy())
            track.phases.append({"phase": gs.phase_id, "first_contact_frame": t, "lock_frame": None,
                                 "release_frame": None})
        gs.prev_free = (t, fp)
    return track


# ---------------------------------------------------------------------------------------- stages 9-11
def contact_flow(inp: EpisodeInputs, track: ContactTrack, backends: RobotBackends, cfg: RobotExtractionConfig,
                 timer: StageTimer | None = None) -> ContactFlow:
    """Stages 9-10: correspondences, Hough smoothing, base confidence and its modulation (camera
    frame), by :func:`contactflow.extract.robot.frame_contact.flow_from_frame_points` (shared with
    anticipation)."""
    timer = timer or StageTimer()
    meta = {"source_episode": inp.episode.episode_id, "extractor": EXTRACTOR, "embodiment": inp.kin.spec.name,
            "backends": backends.names(), "noun_extractor": backends.nouns.name}
    with timer("9_tracks"):  # stages 9 and 10 together: track ids, displacements, confidence
        return flow_from_frame_points(track.frames, inp.episode.fps, inp.camera,
                                      tuple(inp.kin.spec.gripper.finger_labels), cfg, meta)


def quality_filter(inp: EpisodeInputs, masks: RobotMasks, scene: ObjectScene, flow: ContactFlow,
                   backends: RobotBackends, cfg: RobotExtractionConfig) -> QualityResult:
    """Stage 11: drop frames whose rendered-vs-detected robot mask IoU is low; ask the
    interaction filter.

    Raises:
        EpisodeSkipped: ``too_many_dropped_frames``, ``no_contact``.
    """
    dropped = []
    contact_frames = flow.counts > 0
    if masks.detected is not None:
        for t in range(inp.num_frames):
            big = masks.rendered[t].sum() >= cfg.qc_min_pixels or masks.detected[t].sum() >= cfg.qc_min_pixels
            if big and masks.ious[t] < cfg.qc_min_iou:
                dropped.append({"frame": t, "reason": "robot_mask_iou", "iou": round(float(masks.ious[t]), 4)})
    drop_frames = np.array([d["frame"] for d in dropped], np.int64)
    n_contact = int(contact_frames.sum())
    n_dropped_contact = int(contact_frames[drop_frames].sum()) if len(drop_frames) else 0
    if n_contact and n_dropped_contact / n_contact > cfg.max_dropped_fraction:
        raise EpisodeSkipped("too_many_dropped_frames",
                             f"{n_dropped_contact} of {n_contact} contact frames fail the robot-mask IoU check "
                             f"(< {cfg.qc_min_iou})")
    if len(drop_frames):
        flow = flow.select(~np.isin(flow.frame_index, drop_frames))
    if flow.num_points == 0:
        raise EpisodeSkipped("no_contact", "no contact point was found in any frame")
    decision = None
    if backends.interaction_filter is not None:
        sample = InteractionSample(inp.episode.episode_id, inp.episode.language, flow.counts > 0, inp.state,
                                   scene.interaction.tcp_distance, inp.kin.spec.gripper.closing_threshold)
        decision = backends.interaction_filter.judge(sample)
    return QualityResult(flow, dropped, decision)


def build_qc(inp: EpisodeInputs, masks: RobotMasks, scene: ObjectScene, track: ContactTrack, quality: QualityResult,
             backends: RobotBackends, timings: dict) -> dict:
    """The episode's QC record (JSON-serializable): what ran, what was found, what was dropped."""
    counts = quality.flow.counts
    active = np.nonzero(counts > 0)[0]
    inter, decision, det = scene.interaction, quality.decision, masks.detected
    return {
        "episode_id": inp.episode.episode_id,
        "embodiment": inp.kin.spec.name,
        "agent_masks": agent_mask_coverage(inp.kin.spec),
        "camera": inp.stream.name,
        "frames": inp.num_frames,
        "backends": backends.names(),
        "nouns": scene.nouns,
        "noun_extractor": backends.nouns.name,
        "candidates": [b.to_dict() for b in scene.boxes],
        "interacting_object": {"label": inter.box.label, "noun": scene.noun, "entry_frame": inter.entry_frame,
                               "box": inter.box.to_dict()},
        "object_points": int(len(scene.model_ref.points_world)),
        "object_mask_pixels": int(scene.model_ref.mask.sum()),
        "phases": track.phases,
        "finger_roles": {str(t): r for t, r in enumerate(track.roles) if r},
        "robot_mask": {"checked": det is not None,
                       "iou_mean": None if det is None else float(np.nanmean(masks.ious)),
                       "iou_min": None if det is None else float(np.nanmin(masks.ious)),
                       "max_shift_px": int(np.abs(masks.shifts).max())},
        "dropped_frames": quality.dropped,
        "contact_frames": int((counts > 0).sum()),
        "first_contact_frame": int(active[0]) if active.size else None,
        "last_contact_frame": int(active[-1]) if active.size else None,
        "points": int(quality.flow.num_points),
        "interaction_filter": None if decision is None else {
            "name": backends.interaction_filter.name, "accepted": decision.accepted, "score": decision.score,
            "reason": decision.reason, "details": decision.details},
        "status": "done" if decision is None or decision.accepted else "rejected",
        "timings_s": {k: round(v, 5) for k, v in timings.items()},
    }


GRIPPER_ONLY_NOTE = ("agent masks cover the gripper only: the embodiment is a gripper-only description driven by "
                     "the recorded end pose, the arm is not rendered and not masked")


def agent_mask_coverage(spec) -> dict:
    """What the rendered agent masks of an embodiment cover (``"robot"`` or ``"gripper"``), with a
    note when the arm is left out (a gripper-only, ee_pose-driven embodiment)."""
    if spec.gripper_only:
        return {"cover": "gripper", "note": GRIPPER_ONLY_NOTE}
    return {"cover": "robot", "note": None}


def extract_robot_episode(episode: Episode, config: RobotExtractionConfig | None = None,
                          backends: RobotBackends | None = None, dataset_root: str | None = None) -> RobotExtraction:
    """Extract the contact flow of a robot episode (the stages above, in order).

    Args:
        episode: a robot episode with a calibrated static camera, depth and joint states.
        config: pipeline parameters.
        backends: the learned-model slots (default: the ``oracle_masks`` set).
        dataset_root: folder that relative URDF paths of the episode are resolved against.

    Raises:
        EpisodeSkipped: the episode cannot be extracted (``code`` says why; see SKIP_REASONS).
    """
    cfg = config or RobotExtractionConfig()
    timer = StageTimer()
    inp = prepare_inputs(episode, cfg, dataset_root, timer)
    if backends is None:
        backends = RobotBackends.preset("oracle_masks", episode, inp.stream.name)
    render_cache: dict = {}
    masks = render_robot(inp, cfg, backends.robot_segmenter, timer, render_cache)
    sync = RobotSync()
    for _ in range(cfg.self_calibration_rounds):
        with timer("5_self_calibrate"):
            step = self_calibrate(inp, masks, cfg)
        if not step.needed:
            if not sync.iou_by_offset:  # nothing corrected: keep the scores that said so
                sync = dataclasses.replace(sync, iou_by_offset=step.iou_by_offset)
            break
        episode = step.apply(episode, inp.stream.name)
        sync = RobotSync(sync.time_offset + step.time_offset,
                         (sync.shift_px[0] + step.shift_px[0], sync.shift_px[1] + step.shift_px[1]), step.iou_by_offset)
        inp = prepare_inputs(episode, cfg, dataset_root, timer)
        masks = render_robot(inp, cfg, backends.robot_segmenter, timer, render_cache)
    inp, scene = find_object_retrying(inp, masks, backends, cfg, timer)
    track = track_contact(inp, masks, scene, backends, cfg, timer)
    flow = contact_flow(inp, track, backends, cfg, timer)
    with timer("11_quality"):
        quality = quality_filter(inp, masks, scene, flow, backends, cfg)
    qc = build_qc(inp, masks, scene, track, quality, backends, timer.seconds)
    qc["reference_frame"] = inp.ref
    qc["self_calibration"] = {"time_offset_frames": sync.time_offset, "shift_px": list(sync.shift_px),
                              "iou_by_offset": sync.iou_by_offset}
    stages = {"nouns": scene.nouns, "boxes": scene.boxes, "interaction": scene.interaction, "object": scene.model_ref,
              "roles": track.roles, "shifts": masks.shifts, "ious": masks.ious, "rendered_masks": masks.rendered,
              "detected_masks": masks.detected, "frame_points": track.frames}
    return RobotExtraction(quality.flow, masks.agent_masks, qc, stages, timer.seconds)
