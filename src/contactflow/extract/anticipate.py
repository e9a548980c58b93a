"""Inference-time contact flow (paper Sec. 3.3.3): the contact flow a planned end-effector
trajectory would produce, built *exactly as* robot extraction builds it.

Inputs: the planned TCP poses ``T_world_tcp`` (T, 4, 4) and gripper state (T,) (0 open .. 1
closed), the embodiment, the camera, and the object as known at the first frame
(:class:`AnticipatedObject`):

- :func:`recover_object` (the default): the object recovered from the first RGB-D frame and its
  mask by ``contactflow.extract.object_pose`` (the partial cloud as the model, posed by
  ``recover_object_pose``; SAM 3D Objects plugs into the same slot), its box fitted upright on
  the support plane as the geometric detector fits boxes. What extraction with the geometric
  backends knows about the object at its reference frame.
- :func:`object_from_surface`: whole-surface samples of a known mesh (the simulator's, at its
  first-frame pose): an *upper bound* that knows the unobserved back of the object.

Per frame the same code as extraction runs (``contactflow.extract.robot.frame_contact`` with a
``RobotExtractionConfig``): the fingers posed by the gripper's own forward kinematics hung from
the planned TCP; contact looked for only while the TCP is within ``approach_margin`` of the box;
the front/back finger rule (front: object points within ``contact_distance`` of the finger;
back: the rendered finger behind the object and the box rule, or the whole surface when known);
base confidence ``exp(-(d / closeness_sigma)^2 / 2)``; the rigid carry once the wrist moved
``lock_motion`` and the release rule; then track ids, Hough-smoothed displacements and the core
confidence modulation. The object is static until it is carried (a plan has no observation of
later frames).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from contactflow.backends import OracleDetector3D
from contactflow.backends.geometric import fit_support_plane
from contactflow.backends.protocols import Box3D
from contactflow.core.camera import Camera
from contactflow.core.errors import ValidationError
from contactflow.core.flow import ContactFlow
from contactflow.core.transforms import invert, make_pose, transform_points
from contactflow.core.validate import check_array
from contactflow.data.embodiments import EmbodimentSpec, get_embodiment
from contactflow.data.lerobot import LeRobotDataset
from contactflow.extract.object_pose import (
    ObjectObservation,
    PartialCloudReconstructor,
    posed_points,
    recover_object_pose,
)
from contactflow.extract.robot.config import RobotExtractionConfig
from contactflow.extract.robot.contact import FingerGeometry
from contactflow.extract.robot.frame_contact import (
    closed_at_object,
    finger_contact_frame,
    flow_from_frame_points,
    wrist_moved,
)
from contactflow.extract.robot.kinematics import EpisodeKinematics
from contactflow.extract.robot.scene import ObservedObject, moved_object_model
from contactflow.extract.robot.tracks import FramePoints
from contactflow.extract.score import aggregate_scores, score_flow
from contactflow.geometry.description import load_robot_model

EXTRACTOR = "contactflow.extract.anticipate"


@dataclass
class AnticipatedObject:
    """The object as anticipation knows it at the first frame.

    Attributes:
        model: points (world), their pixels, mask, depth and box (the extraction's ObservedObject).
        surface: (M, 3) whole-surface samples (world) when a full model is known, else None
            (the back-finger box rule is used, as in extraction without an oracle surface).
        source: where it came from (``"object_pose:partial_cloud"``, ``"oracle_mesh (upper bound)"``).
        report: JSON-serialisable provenance (pose-recovery gates ...).
    """

    model: ObservedObject
    surface: np.ndarray | None = None
    source: str = ""
    report: dict = field(default_factory=dict)


def _project_model(points_world: np.ndarray, camera: Camera, box: Box3D, unique_keys: bool) -> ObservedObject:
    uv, z = camera.project(camera.world_to_cam(points_world))
    row, col, inside = camera.pixel_of(uv)
    inside &= z > 0
    H, W = camera.height, camera.width
    flat = np.where(inside, row * W + col, 0).astype(np.int64)
    depth = np.full(H * W, np.inf, np.float32)
    np.minimum.at(depth, flat[inside], z[inside].astype(np.float32))
    mask = np.isfinite(depth).reshape(H, W)
    keys = np.arange(len(points_world), dtype=np.int64) if unique_keys else flat
    return ObservedObject(np.asarray(points_world, np.float64), keys, mask, depth.reshape(H, W), box, 0)


def upright_box(points_world: np.ndarray, label: str, source: str, floor: float | None = None,
                step_deg: float = 1.0) -> Box3D:
    """The smallest-footprint upright box around (N, 3) points (yaw searched in ``step_deg``
    steps: principal axes are degenerate for square footprints), from ``floor`` (or the lowest
    point) to the highest point."""
    pts = np.asarray(points_world, np.float64)
    best = None
    for a in np.deg2rad(np.arange(0.0, 90.0, step_deg)):
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        q = pts[:, :2] @ R
        lo, hi = q.min(0), q.max(0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0]:
            best = (area, a, lo, hi)
    _, a, lo, hi = best
    z0 = float(pts[:, 2].min()) if floor is None else float(floor)
    z1 = float(pts[:, 2].max())
    c2 = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) @ ((lo + hi) / 2)
    T = make_pose(np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]]),
                  np.array([c2[0], c2[1], (z0 + z1) / 2]))
    return Box3D(label, T, np.array([hi[0] - lo[0], hi[1] - lo[1], z1 - z0]), 1.0, source)


def object_from_surface(surface_world: np.ndarray, camera: Camera, label: str = "object",
                        source: str = "oracle_mesh (upper bound)") -> AnticipatedObject:
    """A known whole surface (e.g. the simulator's mesh at its first-frame pose) as the object:
    the upper bound of anticipation (it knows the back of the object). Its box is fitted upright
    around the samples; the samples' keys are their indices (capped at H * W samples)."""
    pts = check_array("surface_world", surface_world, (None, 3), dtype=np.float64)
    if len(pts) == 0:
        raise ValidationError("surface_world", "a non-empty object model", "0 points")
    pts = pts[: camera.height * camera.width]
    box = upright_box(pts, label, source)
    return AnticipatedObject(_project_model(pts, camera, box, unique_keys=True), pts, source, {"points": len(pts)})


def recover_object(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, camera: Camera, label: str = "object",
                   pose_config=None) -> AnticipatedObject:
    """The object recovered from one RGB-D frame and its mask by ``contactflow.extract.object_pose``.

    The model is the observed partial cloud (``PartialCloudReconstructor``; the slot SAM 3D Objects
    fills with a full model), posed by ``recover_object_pose`` (its gates are in ``report``); the
    box is fitted upright on the support plane found in the frame (as ``SupportPlaneDetector3D``
    fits the boxes extraction starts from).

    Raises:
        ValidationError: too few object pixels with valid depth.
    """
    obs = ObjectObservation.from_frame(np.asarray(rgb), np.asarray(depth, np.float32), np.asarray(mask, bool), camera,
                                       min_points=5)
    rec = PartialCloudReconstructor().reconstruct(obs)
    res = recover_object_pose(rec.model, obs, pose_config, rec.T_cam_object, rec.scale)
    pts_cam = posed_points(res.model.points, res.T_cam_object, res.scale)
    pts_world = camera.cam_to_world(pts_cam)
    cloud = camera.depth_to_pointmap(np.asarray(depth, np.float32)).reshape(-1, 3)
    cloud = camera.cam_to_world(cloud[np.isfinite(cloud).all(1)].astype(np.float64))
    plane = fit_support_plane(cloud)
    box = upright_box(pts_world, label, "object_pose:partial_cloud", floor=plane.offset if plane is not None else None)
    ext = box.extents
    model = _project_model(pts_world, camera, box, unique_keys=False)
    report = {"reconstructor": rec.__class__.__name__ if hasattr(rec, "__class__") else "partial_cloud",
              "points": int(len(pts_world)), "gates": res.gates.to_dict(), "accepted_stages": list(res.accepted_stages),
              "box_extents_m": [float(e) for e in ext]}
    return AnticipatedObject(model, None, "object_pose:partial_cloud", report)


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


def swept_frames(spec: EmbodimentSpec, T_world_tcp: np.ndarray, gripper_state: np.ndarray, box: Box3D,
                 cfg: RobotExtractionConfig) -> np.ndarray:
    """(T,) bool: the frames of each closed run that began away from the object
    (``closed_at_object``): a closed hand moved into it, whose fingers stay closed and push."""
    closed = np.asarray(gripper_state, float) >= spec.gripper.closing_threshold
    out = np.zeros(len(closed), bool)
    away = False
    for t in range(len(closed)):
        if closed[t] and (t == 0 or not closed[t - 1]):
            away = not closed_at_object(T_world_tcp[t, :3, 3], box, cfg)
        out[t] = closed[t] and away
    return out


def contact_limited_state(spec: EmbodimentSpec, T_world_tcp: np.ndarray, gripper_state: np.ndarray, box: Box3D,
                          mesh_source: str = "visual", samples: int = 600, iterations: int = 10,
                          swept: np.ndarray | None = None) -> np.ndarray:
    """The finger opening a closing gripper really reaches: a plan commands "closed" (the fingers
    would meet), the real fingers stop at the object. Per frame, where the commanded state puts a
    finger inside the object's box, the state is lowered (bisection) to the largest one whose
    fingers stay outside the box shrunk by 1 mm. Frames in ``swept`` (:func:`swept_frames`: a hand
    closed before it reached the object) keep their state: those fingers were together before they
    met the object. Only the finger poses use it; "closed" is still decided by the commanded state."""
    state = np.clip(np.asarray(gripper_state, float), 0, 1)
    kin = gripper_kinematics(spec, T_world_tcp, state, mesh_source)
    fingers = [FingerGeometry.of(kin, links, samples, seed=i) for i, links in enumerate(kin.finger_links)]

    def penetrates(s: np.ndarray) -> np.ndarray:
        k = gripper_kinematics(spec, T_world_tcp, s, mesh_source)
        return np.array([any(box.contains(fg.samples_world(k, t), -0.001).any() for fg in fingers)
                         for t in range(len(s))])

    bad = penetrates(state) & (state > 0)
    if swept is not None:
        bad &= ~np.asarray(swept, bool)
    if not bad.any():
        return state
    lo, hi = np.zeros_like(state), state.copy()
    for _ in range(iterations):
        mid = np.where(bad, 0.5 * (lo + hi), state)
        pen = penetrates(mid)
        hi = np.where(bad & pen, mid, hi)
        lo = np.where(bad & ~pen, mid, lo)
    out = np.where(bad, lo, state)
    # once the fingers stopped on the object they stay there while the gripper is held closed
    # (the object then moves with them, so the static box no longer stops them)
    limit = None
    for t in range(len(out)):
        if state[t] <= 0:
            limit = None
            continue
        if bad[t]:
            limit = out[t] if limit is None else min(limit, out[t])
        if limit is not None:
            out[t] = min(state[t], limit)
    return out


def anticipate_contact_flow(T_world_tcp: np.ndarray, gripper_state: np.ndarray, spec: EmbodimentSpec,
                            camera: Camera, obj, fps: float, config: RobotExtractionConfig | None = None,
                            kinematics: EpisodeKinematics | None = None) -> ContactFlow:
    """The anticipated contact flow of a planned trajectory (camera frame).

    Args:
        T_world_tcp: (T, 4, 4) planned TCP poses.
        gripper_state: (T,) planned gripper state, 0 open .. 1 closed.
        spec: the embodiment executing it.
        camera: the camera the flow is expressed in.
        obj: an :class:`AnticipatedObject`, or (N, 3) whole-surface samples of the object at the
            first frame (world; :func:`object_from_surface`).
        fps: frame rate of the trajectory.
        config: the robot extraction config (the same geometry and confidence rule).
        kinematics: finger poses to use instead of hanging the gripper from ``T_world_tcp``
            (e.g. a recorded episode's full forward kinematics).
    """
    cfg = config or RobotExtractionConfig()
    T_world_tcp = check_array("T_world_tcp", T_world_tcp, (None, 4, 4), dtype=np.float64)
    T = len(T_world_tcp)
    state = check_array("gripper_state", gripper_state, (T,), dtype=np.float64)
    if not isinstance(obj, AnticipatedObject):
        obj = object_from_surface(np.asarray(obj, np.float64), camera)
    if kinematics is None:
        reached = contact_limited_state(spec, T_world_tcp, state, obj.model.box, cfg.mesh_source,
                                        swept=swept_frames(spec, T_world_tcp, state, obj.model.box, cfg))
        kinematics = gripper_kinematics(spec, T_world_tcp, reached, cfg.mesh_source)
    kin = kinematics
    g = spec.gripper
    closed = state >= g.closing_threshold
    fingers = [FingerGeometry.of(kin, links, cfg.finger_samples, seed=i) for i, links in enumerate(kin.finger_links)]
    frames = [FramePoints() for _ in range(T)]
    model = obj.model
    surface = obj.surface
    carry, first_contact, prev_free, armed, phase_id, closed_from = None, None, None, True, 0, None
    for t in range(T):
        if carry is not None:
            carry["max_state"] = max(carry["max_state"], float(state[t - 1]))
            opened = not closed[t] or state[t] < carry["max_state"] - cfg.release_state_drop
            if not opened:
                p = carry["points"]
                M = kin.grip[t] @ invert(carry["T_lock"])
                frames[t] = FramePoints(transform_points(M, p.points), p.agents, p.keys, p.weights,
                                        carried_from=carry["lock"])
                frames[t - 1].motion = kin.grip[t] @ invert(kin.grip[t - 1]) if len(frames[t - 1]) else None
                continue
            moved = kin.grip[t - 1] @ invert(carry["T_lock"])  # the object stays where it was let go
            model = moved_object_model(carry["model"], moved, camera, t)
            if surface is not None:
                surface = transform_points(moved, carry["surface"])
            carry, first_contact, armed = None, None, False
            phase_id += 1
        if not closed[t]:
            armed, first_contact, prev_free, closed_from = True, None, None, None
            continue
        if closed_from is None:
            closed_from = t
            if not closed_at_object(kin.tcp[t, :3, 3], model.box, cfg):
                armed = False  # closed away from the object: a sweep pushes it, never holds it
        if armed and first_contact is not None and prev_free is not None and \
                wrist_moved(kin.grip[t], first_contact, cfg.lock_motion):
            lock_t, p = prev_free
            carry = {"points": p, "T_lock": kin.grip[lock_t].copy(), "lock": lock_t, "model": model,
                     "surface": surface, "max_state": float(state[lock_t])}
            M = kin.grip[t] @ invert(carry["T_lock"])
            frames[t] = FramePoints(transform_points(M, p.points), p.agents, p.keys, p.weights, carried_from=lock_t)
            frames[t - 1].motion = M if lock_t == t - 1 else None
            prev_free = None
            continue
        b = model.box
        carried_box = Box3D(b.label, kin.grip[t] @ invert(kin.grip[closed_from]) @ b.T_world_box, b.extents, b.score,
                            b.source)
        tcp_t = kin.tcp[t, :3, 3][None]
        if min(bx.distance(tcp_t)[0] for bx in (b, carried_box)) > cfg.approach_margin:
            continue
        fp, _ = finger_contact_frame(kin, t, fingers, model, model, camera, cfg, phase_id, surface)
        if not len(fp):
            continue
        if armed and first_contact is None:
            first_contact = kin.grip[t].copy()
        frames[t] = fp
        prev_free = (t, fp)
    meta = {"extractor": EXTRACTOR, "embodiment": spec.name, "object_source": obj.source}
    return flow_from_frame_points(frames, fps, camera, tuple(g.finger_labels), cfg, meta)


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
        cam = ep.camera_stream().camera
        flow = anticipate_contact_flow(ep.robot.ee_pose, ep.robot.gripper_state, get_embodiment(ep.robot.embodiment),
                                       cam, object_from_surface(surface, cam), ep.fps)
        per.append(score_flow(flow, ep.ground_truth["contact_patch"]))
    return {"dataset": str(dataset), "scored": len(per), "skipped": skipped, "score": aggregate_scores(per)}

