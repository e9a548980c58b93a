"""Inference-time contact flow (paper Sec. 3.3.3): the contact flow a planned end-effector
trajectory would produce, synthesized with the extraction's own geometry.

Inputs: the planned TCP poses ``T_world_tcp`` (T, 4, 4) and gripper state (T,) (0 open .. 1
closed), the embodiment (its description gives the fingers' shape and how they move with the
opening joints), the camera, and a recovered object model: surface points in the world at the
first frame (from a mesh placed at its recovered pose; ``contactflow.extract.object_pose``
recovers the pose with PCA alignment + trimmed ICP against the observed cloud).

Per frame: the fingers are posed as the trajectory and gripper state dictate (forward kinematics
of the gripper alone, hung from the planned TCP); while the gripper is closed, object surface
points within ``contact_distance`` of a finger's surface are in contact; once the wrist moves
(``lock_motion``) the last contact set moves rigidly with the grip frame until the gripper opens
(the same rules, code and track/Hough stages as ``contactflow.extract.robot``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from contactflow.backends import OracleDetector3D
from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.core.transforms import invert, make_pose, transform_points
from contactflow.core.validate import check_array
from contactflow.data.embodiments import EmbodimentSpec, get_embodiment
from contactflow.data.lerobot import LeRobotDataset
from contactflow.extract.hough import HoughParams
from contactflow.extract.robot.contact import FingerGeometry
from contactflow.extract.robot.kinematics import EpisodeKinematics
from contactflow.extract.robot.tracks import FramePoints, assign_track_ids, displacements
from contactflow.extract.score import aggregate_scores, score_flow
from contactflow.geometry.description import load_robot_model


@dataclass(frozen=True)
class AnticipationConfig:
    """Parameters of :func:`anticipate_contact_flow`.

    Attributes:
        contact_distance: object points within this distance of a finger are in contact, meters.
        finger_samples: surface samples per finger.
        lock_motion: the contact set is carried rigidly once the wrist moved this far since the
            first contact, meters.
        release_state_drop: while carrying, a fall of the gripper state by this much below its
            maximum counts as opening.
        hough: displacement smoothing.
    """

    contact_distance: float = 0.007
    finger_samples: int = 3000
    lock_motion: float = 0.002
    release_state_drop: float = 0.03
    hough: HoughParams = HoughParams()


def gripper_kinematics(spec: EmbodimentSpec, T_world_tcp: np.ndarray, gripper_state: np.ndarray,
                       mesh_source: str = "visual") -> EpisodeKinematics:
    """Finger link poses for a planned TCP trajectory: the gripper's own forward kinematics
    (opening joints from the state, held joints at their positions, arm joints irrelevant) hung
    from ``T_world_tcp``."""
    model = load_robot_model(spec.resolve_path(), mesh_source, 0.02)
    g = spec.gripper
    T = len(T_world_tcp)
    values = {n: np.zeros(T) for n in model.movable_joints}
    if g.open_positions and g.closed_positions:
        s = np.clip(np.asarray(gripper_state, float), 0, 1)
        for j, o, c in zip(g.opening_joints, g.open_positions, g.closed_positions):
            values[j] = o + s * (c - o)
    for j, q in g.held_joints:
        values[j] = np.full(T, float(q))
    fingers = [tuple(dict.fromkeys((g.finger_links[i],) + g.links_of_finger(i))) for i in range(len(g.finger_links))]
    links = sorted({g.tcp_link} | {lk for f in fingers for lk in f})
    fk = model.forward_kinematics(values, links=links)
    T_tcp0 = fk[g.tcp_link] @ make_pose(translation=np.asarray(g.tcp_offset, float))[None]
    rel = {lk: invert(T_tcp0) @ fk[lk] for lk in links}
    poses = {lk: T_world_tcp @ rel[lk] for lk in links}
    grip = np.array(T_world_tcp, float).copy()
    centers = []
    for f in fingers:
        pad = f[0]
        c = model.meshes[pad].vertices.mean(0) if pad in model.meshes else np.zeros(3)
        centers.append(np.einsum("tij,j->ti", poses[pad][:, :3, :3], c) + poses[pad][:, :3, 3])
    grip[:, :3, 3] = np.mean(centers, axis=0)
    return EpisodeKinematics(model, spec, poses, np.asarray(T_world_tcp, float), fingers, grip)


def anticipate_contact_flow(T_world_tcp: np.ndarray, gripper_state: np.ndarray, spec: EmbodimentSpec,
                            camera: Camera, object_points_world: np.ndarray, fps: float,
                            config: AnticipationConfig | None = None) -> ContactFlow:
    """The anticipated contact flow of a planned trajectory (camera frame).

    Args:
        T_world_tcp: (T, 4, 4) planned TCP poses.
        gripper_state: (T,) planned gripper state, 0 open .. 1 closed.
        spec: the embodiment executing it.
        camera: the camera the flow is expressed in.
        object_points_world: (N, 3) surface samples of the recovered object at the first frame.
        fps: frame rate of the trajectory.
    """
    cfg = config or AnticipationConfig()
    T_world_tcp = check_array("T_world_tcp", T_world_tcp, (None, 4, 4), dtype=np.float64)
    T = len(T_world_tcp)
    state = check_array("gripper_state", gripper_state, (T,), dtype=np.float64)
    obj0 = check_array("object_points_world", object_points_world, (None, 3), dtype=np.float64)
    if len(obj0) == 0:
        raise ValidationError("object_points_world", "a non-empty object model", "0 points")
    kin = gripper_kinematics(spec, T_world_tcp, state)
    g = spec.gripper
    closed = state >= g.closing_threshold
    fingers = [FingerGeometry.of(kin, links, cfg.finger_samples, seed=i) for i, links in enumerate(kin.finger_links)]
    frames = [FramePoints() for _ in range(T)]
    obj = obj0
    carry, first, last, armed = None, None, None, True
    for t in range(T):
        if carry is not None:
            carry["max"] = max(carry["max"], state[t - 1])
            if closed[t] and state[t] >= carry["max"] - cfg.release_state_drop:
                M = kin.grip[t] @ invert(carry["T"])
                p = carry["points"]
                frames[t] = FramePoints(transform_points(M, p.points), p.agents, p.keys, p.weights,
                                        carried_from=carry["lock"])
                frames[t - 1].motion = kin.grip[t] @ invert(kin.grip[t - 1])
                continue
            obj = transform_points(kin.grip[t - 1] @ invert(carry["T"]), carry["object"])  # where it was left
            carry, first, last, armed = None, None, None, False
        if not closed[t]:
            first, last, armed = None, None, True
            continue
        if armed and first is not None and last is not None:
            moved = np.linalg.norm(kin.grip[t][:3, 3] - first[:3, 3])
            if moved > cfg.lock_motion:
                lock_t, p = last
                carry = {"points": p, "T": kin.grip[lock_t].copy(), "lock": lock_t, "max": float(state[lock_t]),
                         "object": obj}
                M = kin.grip[t] @ invert(carry["T"])
                frames[t] = FramePoints(transform_points(M, p.points), p.agents, p.keys, p.weights, carried_from=lock_t)
                frames[t - 1].motion = M if lock_t == t - 1 else None
                continue
        pts, ags, keys, w = [], [], [], []
        for i, fg in enumerate(fingers):
            samples = fg.samples_world(kin, t)
            d, _ = cKDTree(samples).query(obj, k=1, distance_upper_bound=cfg.contact_distance)
            hit = np.isfinite(d)
            pts.append(obj[hit])
            ags.append(np.full(int(hit.sum()), i, np.int16))
            keys.append(np.nonzero(hit)[0].astype(np.int64))
            w.append(np.exp(-0.5 * (d[hit] / cfg.contact_distance) ** 2))
        fp = FramePoints(np.concatenate(pts), np.concatenate(ags), np.concatenate(keys), np.concatenate(w))
        if len(fp):
            frames[t] = fp
            last = (t, fp)
            if armed and first is None:
                first = kin.grip[t].copy()
    ids = assign_track_ids(frames, 0.004)
    disp, _ = displacements(frames, ids, 0.004, cfg.hough)
    packed = [np.concatenate([f.points, d, np.clip(f.weights, 0, 1)[:, None]], 1).astype(np.float32)
              if len(f) else np.zeros((0, 7), np.float32) for f, d in zip(frames, disp)]
    flow = ContactFlow.from_frames(packed, fps, camera, ids, [f.agents for f in frames], agents=tuple(g.finger_labels),
                                   coordinate_frame="world",
                                   metadata={"extractor": "contactflow.extract.anticipate", "embodiment": spec.name})
    return flow.to_camera(camera)


def score_dataset(dataset: str, samples: int = 6000) -> dict:
    """Anticipate every episode of a simulator dataset from its recorded TCP trajectory and gripper
    state, with the dataset's object mesh at its first-frame pose as the recovered model, and
    score against the ground-truth patch (episodes without a usable mesh are left out)."""
    ds = LeRobotDataset(dataset)
    per, skipped = [], []
    for i in range(len(ds)):
        ep = ds.load_episode(i)
        if ep.robot is None or ep.robot.ee_pose is None or not ep.objects or "contact_patch" not in ep.ground_truth:
            skipped.append(ep.episode_id)
            continue
        name = next(iter(ep.objects))
        surface = OracleDetector3D(ep).surface_of(name, 0, samples)
        if surface is None:
            skipped.append(ep.episode_id)
            continue
        flow = anticipate_contact_flow(ep.robot.ee_pose, ep.robot.gripper_state, get_embodiment(ep.robot.embodiment),
                                       ep.camera_stream().camera, surface, ep.fps)
        per.append(score_flow(flow, ep.ground_truth["contact_patch"]))
    return {"dataset": str(dataset), "scored": len(per), "skipped": skipped, "score": aggregate_scores(per)}
