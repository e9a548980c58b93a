"""Per-frame recording of a simulated episode (images, robot and object state) and its
assembly into an ``Episode``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from contactflow.core.transforms import compose
from contactflow.data.episode import CameraStream, ObjectTrack, RobotTrack
from contactflow.sim.cameras import Lighting, RenderSpec, render
from contactflow.sim.objects import mesh_file_frame
from contactflow.sim.scene import FIRST_DISTRACTOR_ID, OBJECT_ID, Scene, SceneObject


@dataclass
class CameraRecording:
    """Frames of one camera (``poses`` set for a moving camera)."""

    name: str
    spec: RenderSpec
    moving: bool = False
    rgb: list = field(default_factory=list)
    depth: list = field(default_factory=list)
    segmentation: list = field(default_factory=list)
    poses: list = field(default_factory=list)


class FrameRecorder:
    """Collects one frame at a time: renders every camera and reads robot and object state.

    Args:
        scene: the scene being recorded.
        cameras: the cameras; a moving camera's pose is updated through ``mounts``.
        lighting: the episode's lighting.
        record_depth: keep metric depth.
        record_segmentation: keep segmentation (mapped to the scene's recorded ids).
        mounts: camera name -> (4, 4) ``T_tcp_cam`` for cameras carried by the hand.
        rgb_only: names of cameras recorded without depth and segmentation (stereo right views).
    """

    def __init__(self, scene: Scene, cameras: list[RenderSpec], names: list[str], lighting: Lighting,
                 record_depth: bool = True, record_segmentation: bool = True, mounts: dict | None = None,
                 rgb_only: set[str] | frozenset = frozenset()):
        self.scene = scene
        self.lighting = lighting
        self.record_depth = record_depth
        self.record_segmentation = record_segmentation
        self.mounts = dict(mounts or {})
        self.rgb_only = set(rgb_only)
        self.cameras = [CameraRecording(n, s, moving=n in self.mounts) for n, s in zip(names, cameras)]
        self.joint_positions, self.gripper_state, self.gripper_width, self.ee_pose = [], [], [], []
        self.gripper_command, self.phase = [], []
        self.object_poses: dict[str, list] = {o.label: [] for o in self._objects()}

    def _objects(self) -> list[SceneObject]:
        return [self.scene.target] + list(self.scene.distractors)

    def record(self, gripper_command: float, phase: str):
        state = self.scene.robot.state()
        self.joint_positions.append(state.joint_positions)
        self.gripper_state.append(state.gripper_state)
        self.gripper_width.append(state.gripper_width)
        self.ee_pose.append(state.ee_pose)
        self.gripper_command.append(float(gripper_command))
        self.phase.append(phase)
        for o in self._objects():
            self.object_poses[o.label].append(o.pose(self.scene.client))
        for cam in self.cameras:
            spec = cam.spec
            if cam.moving:
                spec = spec.with_pose(state.ee_pose @ self.mounts[cam.name])
                cam.poses.append(spec.camera.T_world_cam)
            plain = cam.name in self.rgb_only
            rgb, depth, raw = render(self.scene.client, spec, self.lighting, self.record_segmentation and not plain)
            cam.rgb.append(rgb)
            if self.record_depth and not plain:
                cam.depth.append(depth)
            if self.record_segmentation and not plain:
                cam.segmentation.append(self.scene.map_segmentation(raw))

    @property
    def num_frames(self) -> int:
        return len(self.phase)

    # ------------------------------------------------------------------ assembly
    def camera_streams(self) -> dict[str, CameraStream]:
        out = {}
        for cam in self.cameras:
            poses = np.stack(cam.poses) if cam.moving else None
            camera = cam.spec.camera if not cam.moving else cam.spec.camera.with_pose(poses[0])
            out[cam.name] = CameraStream(
                cam.name, camera, np.stack(cam.rgb),
                np.stack(cam.depth) if cam.depth else None,
                np.stack(cam.segmentation) if cam.segmentation else None,
                dict(self.scene.labels) if cam.segmentation else {}, poses)
        return out

    def robot_track(self) -> RobotTrack:
        r = self.scene.robot
        return RobotTrack(r.spec.name, r.spec.resolve_path(), r.joint_names, np.stack(self.joint_positions),
                          np.asarray(self.gripper_state), r.base_link_pose(), np.asarray(self.gripper_width),
                          np.stack(self.ee_pose))

    def object_tracks(self) -> dict[str, ObjectTrack]:
        """One ObjectTrack per object; its poses are those of the frame of its ``mesh_path`` file.

        For URDFs that is the link frame; a bare mesh (the toys) is recentered when loaded, so its
        poses are ``T_world_link @ T_link_file`` and its ``mesh_scale`` the scale the file was
        loaded with: posing the file's vertices by the track lands them on the rendered object.
        """
        out = {}
        for i, o in enumerate(self._objects()):
            key = o.spec.name if o is self.scene.target else o.label.split("/", 1)[1]
            seg_id = OBJECT_ID if o is self.scene.target else FIRST_DISTRACTOR_ID + i - 1
            extents = np.ptp(np.asarray(o.mesh.vertices), axis=0)
            T_link_file, file_scale = mesh_file_frame(o.spec, o.scale)
            poses = np.stack([compose(T, T_link_file) for T in self.object_poses[o.label]])
            out[key] = ObjectTrack(key, poses, o.spec.description_path, file_scale,
                                   seg_id if self.record_segmentation else None, extents)
        return out
