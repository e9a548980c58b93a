"""Contact flow from a human demonstration (paper Sec 3.3.1): ``extract_human_episode``.

Per hand and frame:

1. **Hand mesh.** ``hand_source="dataset"``: the dataset's MANO parameters (TACO, OakInk2) or, if
   it only has 3D joints, a MANO fit to them. ``hand_source="mesh"``: the episode's own posed hand
   mesh per frame (``HandTrack.mesh_vertices``; the simulated hand's ground-truth geometry, the
   ``oracle_hand_mesh`` stand-in for a hand-mesh estimator such as HaMeR; no MANO model needed).
   ``hand_source="estimate"``: a
   :class:`~contactflow.backends.hands.HandPoseEstimator` (HaMeR; default the oracle projection of
   the dataset's hands) gives 2D keypoints + confidence; confident keypoints are lifted through the
   pointmap of the depth and MANO is fitted to them (:mod:`.fit`).
2. **Object.** ``object_points="mesh"``: surface samples of the object's mesh moved by its pose
   track (the dataset meshes of TACO / OakInk2); ``"pointmap"``: the pointmap inside the object's
   mask. The object mask comes from a :class:`~contactflow.backends.protocols.Segmenter2D`
   prompted with the object's name when one is given (SAM3 slot), else from the camera's
   segmentation when it labels the object, else from rendering the mesh.
3. **Contact.** Per-vertex contact from a :class:`~contactflow.backends.hands.HandContactEstimator`
   (HACO; default the geometric one), gated by the binary per-frame test (proximity AND overlap of
   the dilated hand mask with the object mask) and temporally smoothed (:mod:`.contact`).
4. **Contact flow.** Contact points are object points; their displacement to the next frame
   follows the object's pose track (``displacement="pose"``), the rigid motion of the object's
   cloud estimated by ICP (``"rigid"``, :mod:`.motion`) or the nearest object point of the next
   frame (``"nearest"``, which only recovers motion normal to the surface); the base confidence
   is hand confidence x vertex contact probability, then modulated by
   :func:`contactflow.core.confidence.modulate_confidence`.
   Agents are ``hand/<side>/<finger>`` (finger by skinning weights, :meth:`ManoModel.vertex_fingers`).

The agent mask is the hand meshes rendered into the camera (:mod:`.render`). The result is in the
camera frame for a static camera and in the world frame for a moving one (its ``camera`` is then
the first-frame camera).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from contactflow.backends.hands import GeometricHandContact, HandContactEstimator, HandPoseEstimator, OracleHandPose
from contactflow.backends.protocols import FrameObservation, Segmenter2D
from contactflow.core.confidence import ConfidenceParams, modulate_confidence
from contactflow.core.errors import ValidationError
from contactflow.core.flow import NO_TRACK, ContactFlow
from contactflow.core.transforms import invert, transform_points
from contactflow.data.episode import CameraStream, Episode, HandTrack, ObjectTrack
from contactflow.extract.human.contact import ContactConfig, contact_points, frame_contact_test, smooth_binary
from contactflow.extract.human.fit import FitConfig, fit_mano_to_keypoints, lift_keypoints
from contactflow.extract.human.mano import (
    FINGERS,
    ManoLayer,
    ManoModel,
    left_shapedirs_bug,
    load_mano,
    with_fixed_left_shapedirs,
)
from contactflow.extract.human.motion import rigid_step
from contactflow.extract.human.qc import ObjectBoxDetector2D, box_check
from contactflow.extract.human.render import face_fingers, render_mesh
from contactflow.geometry.meshes import load_object_mesh
from contactflow.geometry.surface import sample_surface

HAND_SOURCES = ("dataset", "estimate", "mesh")
OBJECT_SOURCES = ("mesh", "pointmap")
DISPLACEMENTS = ("auto", "pose", "rigid", "nearest")


@dataclass
class HumanExtractionConfig:
    """Settings of :func:`extract_human_episode`.

    Attributes:
        camera: camera stream to extract for (default: the first static one; TACO / OakInk2 views
            are processed one by one as separate samples).
        sides: hands to use (those present in the episode).
        objects: object names to consider (default: all of the episode's objects).
        hand_source: ``"dataset"``, ``"estimate"`` or ``"mesh"`` (module docstring).
        object_points: ``"mesh"`` or ``"pointmap"``.
        mesh_samples: surface samples per object mesh (object frame, area-weighted, fixed seed).
        displacement: ``"pose"`` (object pose track), ``"rigid"`` (ICP motion of the object cloud),
            ``"nearest"`` (nearest object point in the next frame; loses tangential motion) or
            ``"auto"`` (pose for meshes, rigid for pointmaps).
        flat_hand_mean: the MANO pose convention of the dataset (True for TACO, OakInk2, HaMeR).
        mano_dir: directory of the MANO model files (default ``$CONTACTFLOW_MANO_DIR``).
        keypoint_min_confidence: keypoints below this are occluded and not used for the fit.
        contact: contact gating and smoothing (:class:`ContactConfig`).
        fit: MANO fitting settings for ``hand_source="estimate"``.
        modulate: apply :func:`contactflow.core.confidence.modulate_confidence`.
        confidence_params: its parameters (None = defaults).
        box_check_min_coverage: with a box detector (GroundingDINO slot), the fraction of the
            object mask its best box must cover in the first frame, else ``qc["accepted"]`` is False.
    """

    camera: str | None = None
    sides: tuple[str, ...] = ("right", "left")
    objects: tuple[str, ...] | None = None
    hand_source: str = "dataset"
    object_points: str = "mesh"
    mesh_samples: int = 4000
    displacement: str = "auto"
    flat_hand_mean: bool = True
    mano_dir: str | None = None
    keypoint_min_confidence: float = 0.5
    contact: ContactConfig = field(default_factory=ContactConfig)
    fit: FitConfig = field(default_factory=lambda: FitConfig(optimize_pose=True))
    modulate: bool = True
    confidence_params: object | None = None
    box_check_min_coverage: float = 0.9

    def __post_init__(self):
        for name, value, allowed in (("hand_source", self.hand_source, HAND_SOURCES),
                                     ("object_points", self.object_points, OBJECT_SOURCES),
                                     ("displacement", self.displacement, DISPLACEMENTS)):
            if value not in allowed:
                raise ValidationError(f"HumanExtractionConfig.{name}", f"one of {allowed}", repr(value))
        if self.mesh_samples < 1:
            raise ValidationError("HumanExtractionConfig.mesh_samples", "a positive count", repr(self.mesh_samples))


@dataclass
class HumanExtractionResult:
    """Output of :func:`extract_human_episode`.

    Attributes:
        flow: the contact flow (camera frame for a static camera, else world frame).
        agent_masks: (T, H, W) bool rendered hand silhouettes.
        qc: JSON-serializable quality record (per hand and object: the raw and smoothed in-contact
            tests with their distances and overlaps; fit residuals; point counts).
    """

    flow: ContactFlow
    agent_masks: np.ndarray
    qc: dict


@dataclass
class _Hand:
    side: str
    faces: np.ndarray  # (F, 3) int
    vertices: np.ndarray  # (T, V, 3) world, NaN where unknown
    confidence: np.ndarray  # (T,)
    vertex_finger: np.ndarray  # (V,) index into FINGERS
    qc: dict


@dataclass
class _Object:
    name: str
    points: list  # per frame (N_t, 3) world
    track_ids: list  # per frame (N_t,) ids or None
    poses: np.ndarray
    mask: np.ndarray  # (T, H, W)
    displacement: str
    steps: dict = field(default_factory=dict)  # t -> (T_next_t, rmse) for "rigid"


def _camera_pose(stream: CameraStream, t: int) -> np.ndarray:
    return stream.camera.T_world_cam if stream.poses is None else stream.poses[t]


def _mano_layers(sides, mano, cfg, fix_left: bool = False) -> dict[str, ManoLayer]:
    """Layers per side; given models are used as they are, files are loaded from ``cfg.mano_dir``.

    ``fix_left``: the dataset was fitted with a left model whose shapedirs sign bug is fixed
    (manotorch, OakInk2): fix a loaded ``MANO_LEFT`` that still has it.
    """
    layers = {}
    for side in sides:
        model = mano.get(side) if isinstance(mano, dict) else None
        if isinstance(model, ManoLayer):
            layers[side] = model
            continue
        if not isinstance(model, ManoModel):
            model = load_mano(side, cfg.mano_dir)
            if side == "left" and fix_left and left_shapedirs_bug(model, load_mano("right", cfg.mano_dir)):
                model = with_fixed_left_shapedirs(model)
        layers[side] = ManoLayer(model, flat_hand_mean=cfg.flat_hand_mean)
    return layers


def trans_origin(episode: Episode, side: str) -> str:
    """``"model"`` (smplx/manopth: translation added to the posed model) or ``"wrist"``."""
    origins = episode.metadata.get("mano_trans_origin")
    return origins.get(side, "model") if isinstance(origins, dict) else "model"


def mano_from_track(layer: ManoLayer, hand: HandTrack, origin: str = "model") -> dict:
    """World ``vertices`` (T, V, 3), ``joints`` (T, 16, 3), ``keypoints`` (T, 21, 3) of a dataset hand.

    ``origin="wrist"`` means the dataset's translation is the wrist position (manotorch with
    ``center_idx=0``, OakInk2), converted here to the layer's convention.
    """
    T = hand.mano_pose.shape[0]
    betas = np.zeros(layer.shapedirs.shape[2]) if hand.mano_betas is None else np.asarray(hand.mano_betas, float)
    trans = np.zeros((T, 3)) if hand.mano_trans is None else np.asarray(hand.mano_trans, float)
    if origin == "wrist":
        trans = trans - layer.numpy(np.zeros(layer.pose_dim), betas)["joints"][0, 0]
    return layer.numpy(hand.mano_pose, betas[None].repeat(T, 0), trans)


def _dataset_hand(side, hand: HandTrack, layer, episode, cfg) -> tuple[np.ndarray, dict]:
    T = episode.num_frames
    if hand.mano_pose is not None:
        verts = mano_from_track(layer, hand, trans_origin(episode, side))["vertices"]
        return verts, {"source": "dataset MANO parameters"}
    if hand.joints is None:
        raise ValidationError(f"hands[{side}]", "MANO parameters or 3D joints", "neither",
                              f"episode {episode.episode_id}")
    verts = np.full((T, layer.model.num_vertices, 3), np.nan)
    rmse = []
    for t in range(T):
        ok = np.isfinite(hand.joints[t]).all(1)
        if ok.sum() < cfg.fit.min_visible:
            rmse.append(None)
            continue
        r = fit_mano_to_keypoints(layer, hand.joints[t], ok, init_betas=hand.mano_betas, config=cfg.fit)
        verts[t] = r.vertices
        rmse.append(r.rmse)
    return verts, {"source": "MANO fitted to dataset joints", "fit_rmse_m": rmse}


def _estimated_hand(side, layer, stream: CameraStream, estimator: HandPoseEstimator, cfg,
                    T) -> tuple[np.ndarray, np.ndarray, dict]:
    if stream.depth is None:
        raise ValidationError(f"cameras[{stream.name}].depth", "depth (the pointmap the keypoints are lifted with)",
                              "None")
    verts = np.full((T, layer.model.num_vertices, 3), np.nan)
    conf = np.zeros(T)
    rmse, used = [], []
    prev = None
    for t in range(T):
        cam = stream.camera.with_pose(_camera_pose(stream, t))
        est = [e for e in estimator.estimate(stream.rgb[t], cam, t) if e.side == side]
        if not est:
            rmse.append(None)
            used.append(0)
            continue
        e = max(est, key=lambda x: x.hand_confidence)
        pointmap = cam.depth_to_pointmap(np.asarray(stream.depth[t], np.float32))
        targets, visible = lift_keypoints(e.keypoints_2d, e.confidence, pointmap, cam, cfg.keypoint_min_confidence)
        if visible.sum() < cfg.fit.min_visible:
            rmse.append(None)
            used.append(int(visible.sum()))
            continue
        init_pose = e.mano_pose if e.mano_pose is not None else (prev.pose if prev is not None else None)
        if init_pose is not None:
            init_pose = np.concatenate([np.zeros(3), np.asarray(init_pose, float)[3:]])
        r = fit_mano_to_keypoints(layer, targets, visible, init_pose=init_pose, init_betas=e.betas, config=cfg.fit)
        prev = r
        verts[t] = transform_points(cam.T_world_cam, r.vertices)
        conf[t] = e.hand_confidence
        rmse.append(r.rmse)
        used.append(r.num_visible)
    return verts, conf, {"source": f"fitted to lifted keypoints of {type(estimator).__name__}",
                         "fit_rmse_m": rmse, "visible_keypoints": used}


def _load_mesh(obj: ObjectTrack):
    """(V, 3) scaled vertices and (F, 3) faces of the object's mesh file or single-body URDF (the simulator's)."""
    v, f = load_object_mesh(str(obj.mesh_path), float(obj.mesh_scale))
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def _observation(stream: CameraStream, t: int) -> FrameObservation:
    cam = stream.camera.with_pose(_camera_pose(stream, t))
    depth = None if stream.depth is None else np.asarray(stream.depth[t], np.float32)
    pointmap = None if depth is None else cam.depth_to_pointmap(depth)
    return FrameObservation(t, np.asarray(stream.rgb[t]), depth, pointmap, cam)


def _object(obj: ObjectTrack, stream: CameraStream, cfg, T, seed, segmenter: Segmenter2D | None = None) -> _Object:
    H, W = stream.camera.height, stream.camera.width
    seg_ids = []
    if stream.segmentation is not None:
        seg_ids = [i for i, lab in stream.segmentation_labels.items() if lab == f"object/{obj.name}"]
        if obj.segmentation_id is not None and obj.segmentation_id in stream.segmentation_labels:
            seg_ids.append(obj.segmentation_id)
    mesh = _load_mesh(obj) if obj.mesh_path else None
    masks = np.zeros((T, H, W), bool)
    mode = cfg.displacement if cfg.displacement != "auto" else ("pose" if cfg.object_points == "mesh" else "rigid")
    points, tids = [], []
    samples = None
    if cfg.object_points == "mesh":
        if mesh is None:
            raise ValidationError(f"objects[{obj.name}].mesh_path", "a mesh for object_points='mesh'", "None")
        samples = sample_surface(mesh[0], mesh[1], cfg.mesh_samples, seed)
    for t in range(T):
        T_cam_world = invert(_camera_pose(stream, t))
        if segmenter is not None:
            masks[t] = np.asarray(segmenter.segment(_observation(stream, t), obj.name), bool)
        elif seg_ids:
            masks[t] = np.isin(stream.segmentation[t], seg_ids)
        elif mesh is not None:
            masks[t] = render_mesh(transform_points(obj.poses[t], mesh[0]), mesh[1], stream.camera,
                                   T_cam_world=T_cam_world).mask
        else:
            raise ValidationError(f"objects[{obj.name}]", "a segmenter, a segmentation label or a mesh for the "
                                  "object mask", "none of them")
        if samples is not None:
            points.append(transform_points(obj.poses[t], samples))
            tids.append(np.arange(len(samples), dtype=np.int64))
        else:
            if stream.depth is None:
                raise ValidationError(f"cameras[{stream.name}].depth", "depth for object_points='pointmap'", "None")
            cam = stream.camera.with_pose(_camera_pose(stream, t))
            pm = cam.depth_to_pointmap(np.asarray(stream.depth[t], np.float32))[masks[t]]
            pm = pm[np.isfinite(pm).all(1)]
            points.append(transform_points(cam.T_world_cam, pm.astype(np.float64)))
            tids.append(None)
    return _Object(obj.name, points, tids, obj.poses, masks, mode)


def _hands(episode: Episode, stream, sides: list[str], layers: dict, cfg: HumanExtractionConfig,
           hand_pose) -> list[_Hand]:
    """The posed hand meshes: the dataset's MANO fits (``hand_source="dataset"``) or fits to the
    keypoints ``hand_pose`` estimates (default: the oracle projection of the episode's own hands)."""
    T = episode.num_frames
    if cfg.hand_source == "estimate" and hand_pose is None:
        kps = {}
        for side in sides:
            track = episode.hands[side]
            kps[side] = track.joints if track.mano_pose is None else \
                mano_from_track(layers[side], track, trans_origin(episode, side))["keypoints"]
        hand_pose = OracleHandPose(kps, depth=stream.depth,
                                   hand_confidence={s: episode.hands[s].confidence for s in sides
                                                    if episode.hands[s].confidence is not None})
    hands = []
    for side in sides:
        track = episode.hands[side]
        if cfg.hand_source == "mesh":
            if not track.has_mesh:
                raise ValidationError(f"hands[{side}].mesh_vertices", "a posed hand mesh per frame for "
                                      "hand_source='mesh' (the simulated hand records one)", "None",
                                      f"episode {episode.episode_id}")
            conf = np.ones(T) if track.confidence is None else np.clip(np.asarray(track.confidence, float), 0, 1)
            hands.append(_Hand(side, np.asarray(track.mesh_faces, np.int64), np.asarray(track.mesh_vertices, float),
                               conf, np.asarray(track.mesh_parts, np.int64),
                               {"source": "the episode's posed hand mesh (oracle_hand_mesh)"}))
            continue
        lay = layers[side]
        if cfg.hand_source == "dataset":
            verts, qc = _dataset_hand(side, track, lay, episode, cfg)
            conf = np.ones(T) if track.confidence is None else np.clip(np.asarray(track.confidence, float), 0, 1)
        else:
            verts, conf, qc = _estimated_hand(side, lay, stream, hand_pose, cfg, T)
        hands.append(_Hand(side, lay.model.faces, verts, conf, lay.model.vertex_fingers(), qc))
    return hands


def extract_human_episode(episode: Episode, config: HumanExtractionConfig | None = None, *,
                          mano: dict | None = None, hand_pose: HandPoseEstimator | None = None,
                          hand_contact: HandContactEstimator | None = None, segmenter: Segmenter2D | None = None,
                          box_detector: ObjectBoxDetector2D | None = None, seed: int = 0) -> HumanExtractionResult:
    """Contact flow of a human demonstration (module docstring).

    Args:
        episode: the demonstration (hands as HandTrack, objects with poses and meshes or masks).
        config: settings.
        mano: side -> ManoModel or ManoLayer (default: :func:`load_mano` from ``config.mano_dir``).
        hand_pose: estimator for ``hand_source="estimate"`` (default: oracle projection of the
            episode's own hands).
        hand_contact: per-vertex contact model (default: :class:`GeometricHandContact` at
            ``config.contact.delta_contact_dist``).
        segmenter: text-prompted object segmentation (SAM3 slot), prompted with each object's name.
        box_detector: text-prompted 2D boxes (GroundingDINO slot) for the quality check; None skips it.
        seed: seed of the mesh surface sampling.
    """
    cfg = config or HumanExtractionConfig()
    stream = episode.camera_stream(cfg.camera)
    stream.require_calibration("human contact extraction")
    T = episode.num_frames
    H, W = stream.camera.height, stream.camera.width
    sides = [s for s in cfg.sides if s in episode.hands]
    if not sides:
        raise ValidationError("hands", f"at least one of {cfg.sides}", f"{sorted(episode.hands)}",
                              f"episode {episode.episode_id}")
    names = list(cfg.objects) if cfg.objects is not None else sorted(episode.objects)
    missing = [n for n in names if n not in episode.objects]
    if missing or not names:
        raise ValidationError("objects", f"names among {sorted(episode.objects)}", f"{missing or names}")
    layers = {} if cfg.hand_source == "mesh" else _mano_layers(
        sides, mano or {}, cfg, bool(episode.metadata.get("mano_fix_left_shapedirs", False)))
    contact_model = hand_contact or GeometricHandContact(cfg.contact.delta_contact_dist)

    hands = _hands(episode, stream, sides, layers, cfg, hand_pose)
    objects = [_object(episode.objects[n], stream, cfg, T, seed + k, segmenter) for k, n in enumerate(names)]

    agents = tuple(f"hand/{h.side}/{f}" for h in hands for f in FINGERS)
    agent_masks = np.zeros((T, H, W), bool)
    frames = [[] for _ in range(T)]
    frame_tids = [[] for _ in range(T)]
    frame_aids = [[] for _ in range(T)]
    qc: dict = {"camera": stream.name, "hands": {}, "config": _jsonable(asdict(cfg))}
    for hi, hand in enumerate(hands):
        ffid = face_fingers(hand.faces, hand.vertex_finger)
        hand_masks = np.zeros((T, H, W), bool)
        known = np.isfinite(hand.vertices).all((1, 2))
        for t in range(T):
            if known[t]:
                hand_masks[t] = render_mesh(hand.vertices[t], hand.faces, stream.camera, ffid,
                                            T_cam_world=invert(_camera_pose(stream, t))).mask
        agent_masks |= hand_masks
        hqc = dict(hand.qc, objects={})
        for oi, obj in enumerate(objects):
            tests = [frame_contact_test(hand.vertices[t], obj.points[t], hand_masks[t], obj.mask[t], cfg.contact)
                     if known[t] else None for t in range(T)]
            raw = np.array([bool(x and x.in_contact) for x in tests])
            smooth = smooth_binary(raw, cfg.contact.smoothing, cfg.contact.window) & known
            counts = np.zeros(T, np.int64)
            for t in np.flatnonzero(smooth):
                T_cam_world = invert(_camera_pose(stream, t))
                cam = stream.camera.with_pose(_camera_pose(stream, t))
                prob = np.asarray(contact_model.per_vertex_contact(
                    stream.rgb[t], cam, transform_points(T_cam_world, hand.vertices[t]), hand.side,
                    transform_points(T_cam_world, obj.points[t])), np.float64)
                cp = contact_points(hand.vertices[t], prob, obj.points[t], cfg.contact)
                if cp.object_index.size == 0:
                    continue
                pos = obj.points[t][cp.object_index]
                disp = _displacement(obj, t, cp.object_index, pos, T)
                w = np.clip(hand.confidence[t] * cp.probability, 0, 1)
                frames[t].append(np.concatenate([pos, disp, w[:, None]], 1).astype(np.float32))
                tid = obj.track_ids[t]
                base = oi * cfg.mesh_samples
                frame_tids[t].append(np.full(len(pos), NO_TRACK, np.int64) if tid is None
                                     else (tid[cp.object_index] + base + hi * len(objects) * cfg.mesh_samples))
                frame_aids[t].append((hi * len(FINGERS) + hand.vertex_finger[cp.vertex_index]).astype(np.int16))
                counts[t] = len(pos)
            hqc["objects"][obj.name] = {
                "in_contact_raw": raw.tolist(), "in_contact": smooth.tolist(),
                "min_distance_m": [None if x is None or not np.isfinite(x.min_distance) else float(x.min_distance)
                                   for x in tests],
                "overlap_px": [None if x is None else x.overlap_px for x in tests],
                "points_per_frame": counts.tolist(),
            }
            if obj.steps:
                # an empty cloud (a frame without the object's mask) has no fit: None, not inf
                hqc["objects"][obj.name]["icp_rmse_m"] = {int(k): float(v[1]) if np.isfinite(v[1]) else None
                                                          for k, v in sorted(obj.steps.items())}
        qc["hands"][hand.side] = hqc

    cat = lambda parts, dt, w: np.concatenate(parts) if parts else np.zeros((0, w) if w else 0, dt)  # noqa: E731
    world_cam = stream.camera.with_pose(_camera_pose(stream, 0))
    flow = ContactFlow.from_frames([cat(p, np.float32, 7) for p in frames], episode.fps, world_cam,
                                   [cat(p, np.int64, 0) for p in frame_tids], [cat(p, np.int16, 0) for p in frame_aids],
                                   agents=agents, coordinate_frame="world",
                                   metadata={"source_episode": episode.episode_id, "extractor": "human",
                                             "camera": stream.name})
    if stream.is_static:
        flow = flow.to_camera(stream.camera)
    if cfg.modulate:
        flow = _modulate(flow, cfg.confidence_params)
    qc["accepted"] = True
    if box_detector is not None:
        qc["box_check"] = {o.name: box_check(box_detector, np.asarray(stream.rgb[0]), o.name, o.mask[0],
                                             cfg.box_check_min_coverage) for o in objects}
        qc["accepted"] = all(v["passed"] for v in qc["box_check"].values())
    qc["points"] = int(flow.num_points)
    qc["frames_with_contact"] = int((flow.counts > 0).sum())
    return HumanExtractionResult(flow, agent_masks, qc)


def _displacement(obj: _Object, t: int, idx: np.ndarray, pos: np.ndarray, T: int) -> np.ndarray:
    """(M, 3) world displacement of contact points to frame t + 1 (0 in the last frame)."""
    if t + 1 >= T:
        return np.zeros_like(pos)
    if obj.displacement == "pose":
        step = obj.poses[t + 1] @ invert(obj.poses[t])
        return transform_points(step, pos) - pos
    if obj.displacement == "rigid":
        if t not in obj.steps:
            prev = obj.steps.get(t - 1, (None, None))[0]
            obj.steps[t] = rigid_step(obj.points[t], obj.points[t + 1], init=prev)
        return transform_points(obj.steps[t][0], pos) - pos
    nxt = obj.points[t + 1]
    if len(nxt) == 0:
        return np.zeros_like(pos)
    _, nn = cKDTree(nxt).query(pos, k=1)
    return nxt[nn] - pos


def _modulate(flow: ContactFlow, params) -> ContactFlow:
    return modulate_confidence(flow, params if params is not None else ConfidenceParams())


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return repr(value)
