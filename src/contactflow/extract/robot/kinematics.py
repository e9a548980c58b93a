"""Robot kinematics of an episode: the description, its link poses per frame, TCP and fingers."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from contactflow.core.errors import ContactFlowError, ValidationError
from contactflow.core.transforms import make_pose
from contactflow.data.embodiments import EmbodimentSpec, get_embodiment
from contactflow.data.episode import RobotTrack
from contactflow.extract.robot.config import EpisodeSkipped
from contactflow.geometry.description import RobotModel, load_robot_model


@dataclass
class EpisodeKinematics:
    """Forward kinematics of a whole episode, world frame.

    Attributes:
        model: the robot description with meshes.
        spec: the embodiment (gripper description).
        link_poses: link -> (T, 4, 4) ``T_world_link`` for every link with geometry and the TCP link.
        tcp: (T, 4, 4) ``T_world_tcp`` (the TCP link's pose times the spec's TCP offset).
        finger_links: per finger, the links that make it up (the spec's finger link and its
            contact links).
        grip: (T, 4, 4) the frame a held object moves with: the TCP's orientation at the
            midpoint of the finger pads (equal to the TCP for a symmetric gripper; it also
            follows fingers that slide together, as independently driven simulated fingers do).
    """

    model: RobotModel
    spec: EmbodimentSpec
    link_poses: dict[str, np.ndarray]
    tcp: np.ndarray
    finger_links: list[tuple[str, ...]]
    grip: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.tcp.shape[0])


def resolve_description(robot: RobotTrack, spec: EmbodimentSpec, dataset_root: str | None = None) -> str:
    """The description file to load: the track's ``urdf_path`` (absolute or under the dataset
    root) when it exists, else the embodiment's own file."""
    if robot.urdf_path:
        for cand in (robot.urdf_path, os.path.join(dataset_root or "", robot.urdf_path)):
            if cand and os.path.isfile(cand):
                return cand
    return spec.resolve_path()


def episode_kinematics(robot: RobotTrack | None, mesh_source: str = "visual", decimate_cell: float = 0.01,
                       dataset_root: str | None = None) -> EpisodeKinematics:
    """Load the description and run forward kinematics for every frame.

    Raises:
        EpisodeSkipped: no robot (``no_robot``), an unknown embodiment (``unknown_embodiment``),
            joints that do not match the description (``joint_mismatch``).
    """
    if robot is None:
        raise EpisodeSkipped("no_robot", "the episode has no robot track")
    try:
        spec = get_embodiment(robot.embodiment)
    except ValidationError as exc:
        raise EpisodeSkipped("unknown_embodiment", str(exc)) from exc
    path = resolve_description(robot, spec, dataset_root)
    try:
        model = load_robot_model(path, mesh_source, decimate_cell)
    except ContactFlowError as exc:
        raise EpisodeSkipped("unknown_embodiment", f"cannot load the robot description: {exc}") from exc
    try:
        values = model.joint_values(robot.joint_names, robot.joint_positions, source=path)
    except ValidationError as exc:
        raise EpisodeSkipped("joint_mismatch", str(exc)) from exc
    g = spec.gripper
    fingers = [tuple(dict.fromkeys((g.finger_links[i],) + g.links_of_finger(i))) for i in range(len(g.finger_links))]
    wanted = set(model.mesh_links()) | {g.tcp_link} | {lk for f in fingers for lk in f}
    missing = [lk for lk in wanted if lk not in model.links]
    if missing:
        raise EpisodeSkipped("unknown_embodiment", f"links {missing} of embodiment '{spec.name}' are not in {path}")
    fk = model.forward_kinematics(values, links=sorted(wanted))
    base = np.asarray(robot.T_world_base, np.float64)
    poses = {k: base[None] @ v for k, v in fk.items()}
    tcp = poses[g.tcp_link] @ make_pose(translation=np.asarray(g.tcp_offset, float))[None]
    grip = tcp.copy()
    centers = []
    for f in fingers:
        pad = f[0]
        c = model.meshes[pad].vertices.mean(0) if pad in model.meshes else np.zeros(3)
        centers.append(np.einsum("tij,j->ti", poses[pad][:, :3, :3], c) + poses[pad][:, :3, 3])
    if centers:
        grip[:, :3, 3] = np.mean(centers, axis=0)
    return EpisodeKinematics(model, spec, poses, tcp, fingers, grip)
