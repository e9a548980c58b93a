"""Configuration, backends and skip records of the robot extraction pipeline."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from contactflow.backends import (
    CroppedCloudSegmenter2D,
    GeometricInteractionFilter,
    OracleMaskDetector3D,
    OraclePoseDetector3D,
    OracleSegmenter2D,
    SupportPlaneDetector3D,
    noun_extractor,
)
from contactflow.backends.protocols import Detector3D, InteractionFilter, NounExtractor, ObjectPoseOracle, Segmenter2D
from contactflow.core.confidence import ConfidenceParams
from contactflow.core.errors import ContactFlowError, ValidationError
from contactflow.extract.hough import HoughParams
from contactflow.extract.robot.depth_filter import MaskCleaning

SKIP_REASONS = (
    "missing_calibration", "missing_depth", "invalid_depth", "no_robot", "unknown_embodiment",
    "joint_mismatch", "missing_ee_pose", "gripper_never_closes", "no_candidates", "no_interaction", "empty_object_mask",
    "empty_robot_mask", "too_many_dropped_frames", "rejected_by_interaction_filter", "no_contact",
)
"""Codes recorded for an episode that produces no output (see docs/extract.md)."""


class EpisodeSkipped(ContactFlowError):
    """An episode cannot be extracted; ``code`` is one of ``SKIP_REASONS``."""

    def __init__(self, code: str, detail: str):
        self.code = code
        self.detail = detail
        super().__init__(f"{code}: {detail}")


@dataclass(frozen=True)
class RobotExtractionConfig:
    """Parameters of :func:`contactflow.extract.robot.extract_robot_episode`.

    Attributes:
        camera: name of the exocentric camera (default: the first static one).
        reference_frame: frame whose pointmap and object mask give the object (before contact).
        contact_distance: an object point is in contact when within this distance of a finger's
            surface; also the back finger's allowed gap to the object box, meters.
        finger_samples: surface samples per finger link for the distance test.
        approach_margin: contact is looked for only while the TCP is within this distance of the
            object box, meters.
        entry_margin: the TCP "enters" a candidate box when inside it grown by this, meters.
        lock_motion: the contact set is recomputed per frame until the wrist has moved this far
            (meters; rotation counted as ``lock_motion`` per 0.05 rad) since the first contact of
            the grasp, then carried rigidly with the wrist, meters.
        release_opening: while carrying, the gripper counts as opened when its pad gap grew by
            this much over the gap at the lock (meters; ``gripper_width`` needed) or when
            ``gripper_state`` fell below the closing threshold.
        release_state_drop: while carrying, the gripper also counts as opened when its state
            fell by this much below its largest value during the carry.
        mesh_source: robot meshes to render, ``"visual"`` or ``"collision"``.
        decimate_cell: vertex-clustering cell of robot meshes for rendering, meters.
        cull_backfaces: skip back faces when rendering the whole robot (about a third faster;
            the masks agree with the unculled render to IoU >= 0.99 on the pybullet robots).
        align_search_px: the rendered robot is shifted by up to this many pixels in x and y to
            best match a detected robot mask.
        qc_min_iou: frames whose rendered-vs-detected robot mask IoU is below this are dropped.
        qc_min_pixels: frames where both masks have fewer pixels are not judged.
        max_dropped_fraction: an episode with more contact frames dropped than this is skipped.
        max_invalid_depth: reference-frame depth with a larger non-finite fraction is invalid.
        closeness_sigma: base confidence ``exp(-(d / sigma)^2 / 2)`` of a point at distance d
            from the finger (front) or the object box (back), meters.
        match_radius: unmatched points take the nearest next-frame point of their finger within
            this radius as correspondence, meters.
        hough: the Hough smoothing of displacements (``contactflow.extract.hough``).
        confidence: the core confidence modulation; None skips it.
        min_contact_points: frames with fewer contact points count as no contact.
        min_front_points: a front finger whose observed contact has fewer points also gets the
            back-finger (box) rule's points.
        open_contact: also look for contact while the gripper is open (pushes, slides): the
            fingers' surface against the object's points observed in that frame, in a box fitted
            to them (the object may have moved since the reference frame).
        open_box_rule: with the gripper open, a finger that presses into the object box
            (``contact.finger_presses``: its samples near the box move into it by the next frame)
            gets the closed front finger's rule (observed points near it, plus the box rule: its
            surface samples within ``contact_distance`` of the fitted box, moved onto the box
            surface), not the observed points alone: the face a finger pushes is mostly hidden
            behind the finger. Not in the 3 frames before the gripper closes (the fingers then
            move into the object for the grasp). docs/extract.md has the measurements.
        front_box_rule: the front finger also gets the box rule's points (its surface samples
            near the object box, moved onto the box surface) where the face under it is partly
            unobserved, not only when fewer than ``min_front_points`` are observed.
        mask_erode_px: per-frame object masks are eroded by this much before their points are
            used (edge pixels mix the object with the background behind it).
        mask_cleaning: every object mask's points (reference and per frame, any backend set) are
            cleaned before use: pixels on the support or behind a depth edge dropped, depth
            smoothed within the object (``extract.robot.depth_filter``); None: used as they are.
        reference_retries: when the object is not found in the reference frame (a missed
            detection or mask: ``no_candidates``, ``empty_object_mask``, ``no_interaction``), up to
            this many following frames before the gripper first closes are tried as the reference.
        refit_object_box: the interacting object's box is refitted to its cleaned reference
            points (bottom kept) unless an object-pose oracle gives it.
        self_calibration_rounds: rounds of correcting the camera rotation and the joint-signal
            time offset from the detected robot masks (0: trust the calibration and the clocks).
        sync_search_frames: time offsets tried, +- frames.
        sync_min_gain: a non-zero time offset must raise the mean robot-mask IoU (or, without a
            robot segmenter, the depth agreement) by this much.
        sync_depth_tolerance: without a robot segmenter, a rendered robot pixel agrees with the
            observed depth when within this distance (meters): the time offset is then found by
            render and compare on depth (``pipeline.sync_by_depth``).
    """

    camera: str | None = None
    reference_frame: int = 0
    contact_distance: float = 0.007
    finger_samples: int = 3000
    approach_margin: float = 0.05
    entry_margin: float = 0.01
    lock_motion: float = 0.002
    release_opening: float = 0.004
    release_state_drop: float = 0.03
    mesh_source: str = "visual"
    decimate_cell: float = 0.02
    cull_backfaces: bool = True
    align_search_px: int = 3
    qc_min_iou: float = 0.5
    qc_min_pixels: int = 50
    max_dropped_fraction: float = 0.5
    max_invalid_depth: float = 0.5
    closeness_sigma: float = 0.004
    match_radius: float = 0.004
    hough: HoughParams = field(default_factory=HoughParams)
    confidence: ConfidenceParams | None = field(default_factory=ConfidenceParams)
    min_contact_points: int = 3
    min_front_points: int = 5
    open_contact: bool = True
    open_box_rule: bool = True
    front_box_rule: bool = True
    mask_erode_px: int = 1
    mask_cleaning: MaskCleaning | None = field(default_factory=MaskCleaning)
    refit_object_box: bool = True
    reference_retries: int = 3
    self_calibration_rounds: int = 2
    sync_search_frames: int = 1
    sync_min_gain: float = 0.01
    sync_depth_tolerance: float = 0.01

    def __post_init__(self):
        for name in ("contact_distance", "approach_margin", "closeness_sigma", "match_radius"):
            if not getattr(self, name) > 0:
                raise ValidationError(f"RobotExtractionConfig.{name}", "a positive length in meters",
                                      repr(getattr(self, name)))
        if self.mesh_source not in ("visual", "collision"):
            raise ValidationError("RobotExtractionConfig.mesh_source", "'visual' or 'collision'",
                                  repr(self.mesh_source))
        if not 0 <= self.qc_min_iou <= 1 or not 0 <= self.max_dropped_fraction <= 1:
            raise ValidationError("RobotExtractionConfig.qc_min_iou", "fractions in [0, 1]",
                                  f"{self.qc_min_iou}, {self.max_dropped_fraction}")
        if int(self.align_search_px) != self.align_search_px or self.align_search_px < 0:
            raise ValidationError("RobotExtractionConfig.align_search_px", "a non-negative integer",
                                  repr(self.align_search_px))

    def to_dict(self) -> dict:
        return asdict(self)


BACKEND_SETS = ("oracle_masks", "oracle_pose", "geometric")
"""Built-in backend sets, named for what they read: ``oracle_masks`` the dataset's segmentation,
depth and robot description (the stand-in for SAM3 + stereo); ``oracle_pose`` also the object's
ground-truth pose in every frame and its mesh (the upper bound); ``geometric`` no ground truth."""


@dataclass
class RobotBackends:
    """The learned-model slots of the pipeline, each typed with its protocol.

    Attributes:
        detector: 3D boxes of candidate objects (stage 2).
        object_segmenter: 2D mask of the interacting object (stage 4).
        robot_segmenter: detected robot mask (stage 5 alignment, stage 11 QC); None: the
            rendered robot alone is used and the IoU check is not made.
        interaction_filter: rejects samples (stage 11); None: no filter.
        nouns: candidate nouns from the task text (stage 1).
        object_pose: ground truth of the object's pose and surface in every frame (only the
            ``oracle_pose`` upper bound has one); None for perception.
        set_name: the preset these came from (``BACKEND_SETS``), or ``"custom"``.
    """

    detector: Detector3D
    object_segmenter: Segmenter2D
    robot_segmenter: Segmenter2D | None
    interaction_filter: InteractionFilter | None
    nouns: NounExtractor
    object_pose: ObjectPoseOracle | None = None
    set_name: str = "custom"

    @classmethod
    def preset(cls, name: str, episode, camera: str | None = None, nouns: str = "auto") -> RobotBackends:
        """A built-in set (``BACKEND_SETS``), each with the geometric interaction filter:
        ``"oracle_masks"``: the episode's segmentation (object and robot masks) on its depth,
        boxes fitted to the masked points; ``"oracle_pose"``: also the object's pose and mesh
        (``ObjectPoseOracle``); ``"geometric"``: support plane + clustering, cropped-cloud mask,
        the rendered robot only."""
        if name == "oracle_masks":
            seg = OracleSegmenter2D(episode, camera)
            return cls(OracleMaskDetector3D(episode, camera), seg, seg, GeometricInteractionFilter(),
                       noun_extractor(nouns), None, name)
        if name == "oracle_pose":
            seg = OracleSegmenter2D(episode, camera)
            det = OraclePoseDetector3D(episode, camera)
            return cls(det, seg, seg, GeometricInteractionFilter(), noun_extractor(nouns), det, name)
        if name == "geometric":
            return cls(SupportPlaneDetector3D(), CroppedCloudSegmenter2D(), None, GeometricInteractionFilter(),
                       noun_extractor(nouns), None, name)
        hint = " ('oracle' was split: oracle_masks reads masks + depth, oracle_pose also the object pose)" \
            if name == "oracle" else ""
        raise ValidationError("backends", f"one of {BACKEND_SETS}{hint}", repr(name))

    def names(self) -> dict:
        return {"set": self.set_name, **{k: getattr(v, "name", None) if v is not None else None
                for k, v in (("detector", self.detector), ("object_segmenter", self.object_segmenter),
                             ("robot_segmenter", self.robot_segmenter),
                             ("interaction_filter", self.interaction_filter), ("nouns", self.nouns),
                             ("object_pose", self.object_pose))}}
