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

    An embodiment with ``driven_by == "ee_pose"`` (a gripper-only description) is posed from
    ``robot.ee_pose @ spec.mount_matrix`` per frame, its opening joints from ``gripper_state``;
    the recorded arm joints are not used.

    Raises:
        EpisodeSkipped: no robot (``no_robot``), an unknown embodiment (``unknown_embodiment``),
            joints that do not match the description (``joint_mismatch``), an ee_pose-driven
            embodiment without a recorded end-effector pose (``missing_ee_pose``).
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
    g = spec.gripper
    if spec.driven_by == "ee_pose":
        values, base = _ee_driven(robot, spec, model, path)
    else:
        try:
            values = model.joint_values(robot.joint_names, robot.joint_positions, source=path)
        except ValidationError as exc:
            raise EpisodeSkipped("joint_mismatch", str(exc)) from exc
        base = np.asarray(robot.T_world_base, np.float64)[None]
    fingers = [tuple(dict.fromkeys((g.finger_links[i],) + g.links_of_finger(i))) for i in range(len(g.finger_links))]
    wanted = set(model.mesh_links()) | {g.tcp_link} | {lk for f in fingers for lk in f}
    missing = [lk for lk in wanted if lk not in model.links]
    if missing:
        raise EpisodeSkipped("unknown_embodiment", f"links {missing} of embodiment '{spec.name}' are not in {path}")
    fk = model.forward_kinematics(values, links=sorted(wanted))
    poses = {k: base @ v for k, v in fk.items()}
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


def _ee_driven(robot: RobotTrack, spec: EmbodimentSpec, model: RobotModel, path: str):
    """Joint values (the opening joints from ``gripper_state``, held joints fixed) and the (T, 4, 4)
    root pose per frame (``ee_pose @ mount``) of a gripper-only description."""
    if robot.ee_pose is None:
        raise EpisodeSkipped("missing_ee_pose", f"embodiment '{spec.name}' is driven by the recorded end-effector "
                                                "pose (RobotTrack.ee_pose), which this episode does not have")
    ee = np.asarray(robot.ee_pose, np.float64)
    state = np.asarray(robot.gripper_state, np.float64).reshape(-1)
    if ee.ndim != 3 or ee.shape[1:] != (4, 4) or len(ee) != len(state):
        raise EpisodeSkipped("missing_ee_pose", f"robot.ee_pose: expected ({len(state)}, 4, 4), found {ee.shape}")
    if not np.isfinite(ee).all() or not np.isfinite(state).all():
        raise EpisodeSkipped("missing_ee_pose", "robot.ee_pose / gripper_state: expected finite values, found NaN/inf")
    g = spec.gripper
    q = g.positions_for_states(state)
    values = {j: q[:, i] for i, j in enumerate(g.opening_joints)}
    values.update({j: np.full(len(state), float(v)) for j, v in g.held_joints})
    missing = [j for j in model.movable_joints if j not in values]
    if missing:
        raise EpisodeSkipped("joint_mismatch", f"{path}: joints {missing} of the gripper-only description of "
                                               f"'{spec.name}' are neither opening nor held joints of its GripperSpec")
    return values, ee @ spec.mount_matrix[None]
