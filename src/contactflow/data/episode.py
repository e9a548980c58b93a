"""Episode: the unified record of one demonstration (robot or human), in project conventions.

Meters, seconds, radians; poses ``T_world_x`` (x to world); cameras in OpenCV axes. Readers of
external formats convert into this at load time, so nothing downstream sees a dataset's own
conventions. All per-frame arrays have the episode's frame count T as their first axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.core.validate import check_array
from contactflow.data.frames import ArrayFrames, FrameSource

AGENT_PREFIXES = ("robot/", "hand/")
"""Segmentation labels starting with one of these belong to the actor (masked in loss/metrics)."""


@dataclass
class CameraStream:
    """One camera's recordings.

    Attributes:
        name: camera key, e.g. ``"exterior"`` or ``"wrist"``.
        camera: intrinsics, image size and the (first-frame) pose ``T_world_cam``.
        rgb: (T, H, W, 3) uint8 frames.
        depth: (T, H, W) float32 metric depth along z, meters (NaN/0 = unknown), or None.
        segmentation: (T, H, W) int32 instance ids, or None; ``segmentation_labels`` names them.
        segmentation_labels: id -> label, e.g. ``{3: "object/duck", 7: "robot/panda_leftfinger"}``;
            labels starting with ``robot/`` or ``hand/`` are the actor.
        poses: (T, 4, 4) per-frame ``T_world_cam`` for a moving camera, None for a static one.
        calibrated: False when ``camera`` is a nominal stand-in (a dataset without calibration
            was read); geometry that needs real intrinsics/extrinsics calls ``require_calibration``.
    """

    name: str
    camera: Camera
    rgb: FrameSource
    depth: FrameSource | None = None
    segmentation: FrameSource | None = None
    segmentation_labels: dict[int, str] = field(default_factory=dict)
    poses: np.ndarray | None = None
    calibrated: bool = True

    @property
    def is_static(self) -> bool:
        return self.poses is None

    @property
    def has_agent_labels(self) -> bool:
        """Whether the segmentation names the actor (a ``robot/`` or ``hand/`` label): a
        segmentation of unnamed ids (RLBench's object handles) says nothing about the robot."""
        return self.segmentation is not None and any(lab.startswith(AGENT_PREFIXES)
                                                     for lab in self.segmentation_labels.values())

    def require_calibration(self, purpose: str = "3D geometry") -> Camera:
        """The camera, or ValidationError when it is only a nominal stand-in."""
        if not self.calibrated:
            raise ValidationError(f"cameras[{self.name}].camera", f"a calibrated camera for {purpose}",
                                  "a nominal camera (the dataset stores no calibration for it)")
        return self.camera

    def label_ids(self, prefix: str) -> list[int]:
        """Segmentation ids whose label starts with ``prefix`` (e.g. ``"robot/"``)."""
        return sorted(i for i, lab in self.segmentation_labels.items() if lab.startswith(prefix))

    def agent_mask(self, t: int) -> np.ndarray:
        """(H, W) bool mask of the actor (robot or hand) in frame t, from the segmentation."""
        if self.segmentation is None:
            raise ValidationError(f"cameras[{self.name}].segmentation", "a segmentation to derive agent masks",
                                  "None")
        ids = [i for p in AGENT_PREFIXES for i in self.label_ids(p)]
        return np.isin(self.segmentation[t], ids)


@dataclass
class RobotTrack:
    """Robot state over time.

    Attributes:
        embodiment: name of the embodiment description (e.g. ``"panda"``, ``"kuka_wsg50"``).
        urdf_path: URDF (or SDF) of the robot, absolute or relative to the dataset root.
        joint_names: the J joint names in the column order of ``joint_positions``.
        joint_positions: (T, J) radians / meters.
        gripper_state: (T,) 0 = open .. 1 = closed (DROID convention).
        T_world_base: (4, 4) robot base pose.
        gripper_width: (T,) finger opening in meters, or None.
        ee_pose: (T, 4, 4) end-effector (tool center point) pose in the world, or None.
    """

    embodiment: str
    urdf_path: str
    joint_names: tuple[str, ...]
    joint_positions: np.ndarray
    gripper_state: np.ndarray
    T_world_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    gripper_width: np.ndarray | None = None
    ee_pose: np.ndarray | None = None


@dataclass
class ObjectTrack:
    """A rigid object over time.

    Attributes:
        name: noun used in the instruction, e.g. ``"duck"``.
        poses: (T, 4, 4) ``T_world_object``.
        mesh_path: mesh or URDF of the object (object frame, meters), or None.
        mesh_scale: uniform scale applied to the mesh.
        segmentation_id: the object's id in the cameras' segmentation, or None.
        extents: (3,) object-frame bounding-box size in meters, or None.
    """

    name: str
    poses: np.ndarray
    mesh_path: str | None = None
    mesh_scale: float = 1.0
    segmentation_id: int | None = None
    extents: np.ndarray | None = None


@dataclass
class HandTrack:
    """A human hand over time (MANO parameters and/or 3D joints, world frame).

    Attributes:
        side: ``"left"`` or ``"right"``.
        joints: (T, 21, 3) joint positions in the world (NaN where unknown), or None.
        mano_pose: (T, 48) axis-angle MANO pose (global orient + 15 joints), or None.
        mano_betas: (10,) shape, or None.
        mano_trans: (T, 3) translation, or None.
        confidence: (T,) per-frame hand confidence in [0, 1], or None.
        mesh_vertices: (T, V, 3) a posed hand mesh per frame in the world (the simulated hand's
            own geometry, standing in for a hand-mesh estimator's output), or None.
        mesh_faces: (F, 3) triangle vertex indices of that mesh (stored as floats, integer-valued).
        mesh_parts: (V,) part of each vertex: 0..4 thumb, index, middle, ring, pinky, 5 palm.
        mesh_pads: (V,) 1 for the vertices of the fingers' palmar pads, else 0.
    """

    side: str
    joints: np.ndarray | None = None
    mano_pose: np.ndarray | None = None
    mano_betas: np.ndarray | None = None
    mano_trans: np.ndarray | None = None
    confidence: np.ndarray | None = None
    mesh_vertices: np.ndarray | None = None
    mesh_faces: np.ndarray | None = None
    mesh_parts: np.ndarray | None = None
    mesh_pads: np.ndarray | None = None

    @property
    def has_mesh(self) -> bool:
        """Whether a posed mesh per frame is given (``mesh_vertices`` with its faces and parts)."""
        return self.mesh_vertices is not None


@dataclass
class Episode:
    """One demonstration.

    Attributes:
        episode_id: unique id within its dataset.
        fps: frames per second.
        language: the task instruction ("put the duck in the tray"), may be empty.
        cameras: camera name -> CameraStream.
        robot: the robot, or None for human demonstrations.
        objects: object name -> ObjectTrack.
        hands: side -> HandTrack.
        ground_truth: name -> ContactFlow known to be exact (the simulator's ``"contact_patch"``
            and ``"contact_points"``, world frame).
        timestamps: (T,) seconds (default ``arange(T) / fps``).
        success: task success label, None if unknown.
        metadata: JSON-serializable extras (source, seed, failure mode ...).
    """

    episode_id: str
    fps: float
    language: str = ""
    cameras: dict[str, CameraStream] = field(default_factory=dict)
    robot: RobotTrack | None = None
    objects: dict[str, ObjectTrack] = field(default_factory=dict)
    hands: dict[str, HandTrack] = field(default_factory=dict)
    ground_truth: dict[str, ContactFlow] = field(default_factory=dict)
    timestamps: np.ndarray | None = None
    success: bool | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.validate()

    @property
    def num_frames(self) -> int:
        if self.timestamps is not None:
            return int(len(self.timestamps))
        if self.cameras:
            return len(next(iter(self.cameras.values())).rgb)
        if self.robot is not None:
            return int(self.robot.joint_positions.shape[0])
        raise ValidationError("episode", "at least one camera, robot or timestamps", "none of them")

    def validate(self, source=None) -> Episode:
        """Check that every per-frame array has T entries and every value is well formed."""
        src = source or f"episode {self.episode_id}"
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValidationError("fps", "a positive number", repr(self.fps), src)
        T = self.num_frames
        if self.timestamps is None:
            self.timestamps = np.arange(T, dtype=np.float64) / self.fps
        self.timestamps = check_array("timestamps", self.timestamps, (T,), source=src).astype(np.float64)

        def frames(field_name, value, shape):
            if value is None:
                return
            if len(value) != T:
                raise ValidationError(field_name, f"{T} frames", f"{len(value)} frames", src)
            if tuple(value.frame_shape[: len(shape)]) != shape:
                raise ValidationError(field_name, f"frames of shape {shape}", f"{value.frame_shape}", src)

        for name, cam in self.cameras.items():
            hw = (cam.camera.height, cam.camera.width)
            if isinstance(cam.rgb, np.ndarray):
                cam.rgb = ArrayFrames(cam.rgb, f"cameras[{name}].rgb")
            if isinstance(cam.depth, np.ndarray):
                cam.depth = ArrayFrames(cam.depth, f"cameras[{name}].depth")
            if isinstance(cam.segmentation, np.ndarray):
                cam.segmentation = ArrayFrames(cam.segmentation, f"cameras[{name}].segmentation")
            frames(f"cameras[{name}].rgb", cam.rgb, hw)
            frames(f"cameras[{name}].depth", cam.depth, hw)
            frames(f"cameras[{name}].segmentation", cam.segmentation, hw)
            if cam.poses is not None:
                cam.poses = check_array(f"cameras[{name}].poses", cam.poses, (T, 4, 4), source=src)
        if self.robot is not None:
            r = self.robot
            r.joint_positions = check_array("robot.joint_positions", r.joint_positions,
                                            (T, len(r.joint_names)), source=src).astype(np.float64)
            r.gripper_state = check_array("robot.gripper_state", r.gripper_state, (T,), source=src).astype(np.float64)
            if r.gripper_state.size and (r.gripper_state.min() < -1e-6 or r.gripper_state.max() > 1 + 1e-6):
                raise ValidationError("robot.gripper_state", "values in [0, 1] (0 open, 1 closed)",
                                      f"range [{r.gripper_state.min():.3g}, {r.gripper_state.max():.3g}]", src)
            r.T_world_base = check_array("robot.T_world_base", r.T_world_base, (4, 4), source=src)
            if r.gripper_width is not None:
                r.gripper_width = check_array("robot.gripper_width", r.gripper_width, (T,), source=src)
            if r.ee_pose is not None:
                r.ee_pose = check_array("robot.ee_pose", r.ee_pose, (T, 4, 4), source=src)
        for name, obj in self.objects.items():
            obj.poses = check_array(f"objects[{name}].poses", obj.poses, (T, 4, 4), source=src)
            if obj.extents is not None:
                obj.extents = check_array(f"objects[{name}].extents", obj.extents, (3,), source=src)
        for side, hand in self.hands.items():
            if hand.joints is not None:
                hand.joints = check_array(f"hands[{side}].joints", hand.joints, (T, 21, 3), finite=False, source=src)
            if hand.mano_pose is not None:
                hand.mano_pose = check_array(f"hands[{side}].mano_pose", hand.mano_pose, (T, 48), source=src)
            if hand.mano_trans is not None:
                hand.mano_trans = check_array(f"hands[{side}].mano_trans", hand.mano_trans, (T, 3), source=src)
            if hand.confidence is not None:
                hand.confidence = check_array(f"hands[{side}].confidence", hand.confidence, (T,), source=src)
            if hand.mesh_vertices is not None:
                hand.mesh_vertices = check_array(f"hands[{side}].mesh_vertices", hand.mesh_vertices, (T, None, 3),
                                                 source=src)
                V = hand.mesh_vertices.shape[1]
                if hand.mesh_faces is None or hand.mesh_parts is None:
                    raise ValidationError(f"hands[{side}].mesh_faces/mesh_parts", "faces and parts with the mesh",
                                          "None", src)
                faces = check_array(f"hands[{side}].mesh_faces", hand.mesh_faces, (None, 3), source=src)
                if faces.size and (faces.min() < 0 or faces.max() >= V or not np.all(faces == np.round(faces))):
                    raise ValidationError(f"hands[{side}].mesh_faces", f"integer vertex indices in [0, {V})",
                                          f"range [{faces.min():g}, {faces.max():g}]", src)
                hand.mesh_faces = faces.astype(np.int64)
                hand.mesh_parts = check_array(f"hands[{side}].mesh_parts", hand.mesh_parts, (V,),
                                              source=src).astype(np.int64)
                if hand.mesh_pads is not None:
                    hand.mesh_pads = check_array(f"hands[{side}].mesh_pads", hand.mesh_pads, (V,),
                                                 source=src).astype(bool)
        for name, flow in self.ground_truth.items():
            if flow.num_frames != T:
                raise ValidationError(f"ground_truth[{name}]", f"{T} frames", f"{flow.num_frames} frames", src)
        return self

    def camera_stream(self, name: str | None = None) -> CameraStream:
        """The named camera, or the first static one when ``name`` is None."""
        if name is None:
            static = [c for c in self.cameras.values() if c.is_static]
            if not static:
                raise ValidationError("cameras", "at least one static camera", f"{list(self.cameras)}")
            return static[0]
        if name not in self.cameras:
            raise ValidationError("camera", f"one of {sorted(self.cameras)}", repr(name))
        return self.cameras[name]

    def summary(self) -> dict:
        """JSON-serializable overview (what `contactflow info` prints)."""
        return {
            "episode_id": self.episode_id,
            "frames": self.num_frames,
            "fps": self.fps,
            "duration_s": self.num_frames / self.fps,
            "language": self.language,
            "success": self.success,
            "cameras": {n: {"width": c.camera.width, "height": c.camera.height, "depth": c.depth is not None,
                            "segmentation": c.segmentation is not None, "static": c.is_static,
                                "calibrated": c.calibrated}
                        for n, c in self.cameras.items()},
            "robot": None if self.robot is None else {"embodiment": self.robot.embodiment,
                                                      "joints": len(self.robot.joint_names)},
            "objects": sorted(self.objects),
            "hands": sorted(self.hands),
            "ground_truth": {n: f.stats() for n, f in self.ground_truth.items()},
            "metadata": self.metadata,
        }
