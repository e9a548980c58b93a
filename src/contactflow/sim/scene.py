"""Building one tabletop scene: table, tray (the target region), the target object, distractors,
the robot, colors, and the segmentation ids/labels of everything in it."""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numpy as np

from contactflow.core.transforms import compose, invert, pose_from_pos_quat
from contactflow.data.embodiments import get_embodiment
from contactflow.sim.cameras import uniform
from contactflow.sim.config import SimConfig
from contactflow.sim.objects import ObjectSpec, base_com_from_link, draw_object, load_object, visual_mesh_in_body_frame
from contactflow.sim.robot import SimRobot

TABLE_ID, TRAY_ID, OBJECT_ID, FIRST_DISTRACTOR_ID, FIRST_ROBOT_ID = 1, 2, 3, 4, 16
"""Segmentation ids of the recorded masks: 0 background, then these; robot link ``l`` (base -1)
gets ``FIRST_ROBOT_ID + l + 1``."""
TABLE_TOP_Z = 0.0
TABLE_CENTER = (0.45, 0.0)
TABLE_HALF_EXTENTS = (0.6, 0.7, 0.02)


@dataclass
class SceneObject:
    """A loaded object.

    Attributes:
        spec: its catalog entry.
        body: pybullet body id.
        scale: global scale it was loaded with.
        label: segmentation label (``object/<name>`` or ``distractor/<name>``).
        T_com_link: (4, 4) URDF link frame in the body's center-of-mass frame.
        mesh: visual geometry (trimesh) in the URDF link frame.
    """

    spec: ObjectSpec
    body: int
    scale: float
    label: str
    T_com_link: np.ndarray
    mesh: object

    def pose(self, client: int) -> np.ndarray:
        """(4, 4) ``T_world_link`` now."""
        import pybullet as p

        pos, quat = p.getBasePositionAndOrientation(self.body, physicsClientId=client)
        return compose(pose_from_pos_quat(np.asarray(pos), np.asarray(quat)), self.T_com_link)


@dataclass
class Scene:
    """Everything in one episode's world.

    Attributes:
        client: pybullet client.
        robot: the robot.
        target: the object to put in the tray.
        distractors: other objects on the table.
        table_body: the table's body id.
        tray_body: the tray's body id.
        tray_center: (3,) tray center on the table, world, m.
        tray_half_inner: half size of the tray's inner floor (the target region), m.
        tray_height: height of the tray walls, m.
        seg_lut: raw pybullet segmentation value -> recorded id.
        labels: recorded id -> label.
    """

    client: int
    robot: SimRobot
    target: SceneObject
    distractors: list[SceneObject]
    table_body: int
    tray_body: int
    tray_center: np.ndarray
    tray_half_inner: float
    tray_height: float
    seg_lut: dict[int, int] = field(default_factory=dict)
    labels: dict[int, str] = field(default_factory=dict)

    def map_segmentation(self, raw: np.ndarray) -> np.ndarray:
        """(H, W) raw pybullet segmentation -> (H, W) int32 recorded ids (0 = background)."""
        keys = np.fromiter(self.seg_lut.keys(), np.int64)
        vals = np.fromiter(self.seg_lut.values(), np.int32)
        order = np.argsort(keys)
        keys, vals = keys[order], vals[order]
        idx = np.clip(np.searchsorted(keys, raw), 0, len(keys) - 1)
        return np.where(keys[idx] == raw, vals[idx], 0).astype(np.int32)


def _random_color(rng: np.random.Generator, sat, val) -> list[float]:
    r, g, b = colorsys.hsv_to_rgb(float(rng.uniform()), uniform(rng, sat), uniform(rng, val))
    return [r, g, b, 1.0]


def _grasp_width_scale(mesh, max_width: float) -> float:
    """Scale that makes the narrowest horizontal side of ``mesh`` at most ``max_width``."""
    v = np.asarray(mesh.vertices)[:, :2]
    angles = np.deg2rad(np.arange(0, 180, 3))
    widths = [np.ptp(v @ np.array([np.cos(a), np.sin(a)])) for a in angles]
    narrow = float(min(widths))
    return min(1.0, max_width / narrow) if narrow > 0 else 1.0


def _load_scaled(client: int, spec: ObjectSpec, rng: np.random.Generator, config: SimConfig,
                 max_width: float, xy, label: str) -> SceneObject:
    import pybullet as p

    yaw = float(rng.uniform(-np.pi, np.pi))
    jitter = uniform(rng, config.workspace.object_scale)
    probe = load_object(client, spec, [0, 0, -5.0], 0.0, 1.0)
    probe_mesh = visual_mesh_in_body_frame(client, probe)
    _, probe_quat = p.getBasePositionAndOrientation(probe, physicsClientId=client)
    probe_mesh.apply_transform(pose_from_pos_quat(np.zeros(3), np.asarray(probe_quat)))  # world-aligned
    fit = _grasp_width_scale(probe_mesh, max_width / jitter)
    p.removeBody(probe, physicsClientId=client)
    scale = fit * jitter
    body = load_object(client, spec, [xy[0], xy[1], 0.5], yaw, scale)
    T_com_link = base_com_from_link(client, body)
    mesh_com = visual_mesh_in_body_frame(client, body)
    # rest the object on the table: lowest point of its rotated geometry 1 mm above the top
    pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
    R = pose_from_pos_quat(np.zeros(3), np.asarray(quat))[:3, :3]
    zmin = float((np.asarray(mesh_com.vertices) @ R.T)[:, 2].min())
    p.resetBasePositionAndOrientation(body, [xy[0], xy[1], TABLE_TOP_Z - zmin + 0.001], quat,
                                      physicsClientId=client)
    p.changeDynamics(body, -1, mass=config.object_mass, lateralFriction=config.object_friction,
                     rollingFriction=0.0005, spinningFriction=0.001, physicsClientId=client)
    mesh_link = mesh_com.copy()
    mesh_link.apply_transform(invert(T_com_link))
    return SceneObject(spec, body, float(scale), label, T_com_link, mesh_link)


def build_scene(client: int, config: SimConfig, rng: np.random.Generator) -> Scene:
    """Reset the pybullet world and build one randomized scene (see ``SimConfig`` for the ranges)."""
    import pybullet as p
    import pybullet_data

    p.resetSimulation(physicsClientId=client)
    p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=client)
    p.setTimeStep(1.0 / config.physics_hz, physicsClientId=client)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    data = pybullet_data.getDataPath()
    ws, look = config.workspace, config.appearance

    # table: a box whose top is z = 0
    hx, hy, hz = TABLE_HALF_EXTENTS
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=client)
    gray = uniform(rng, look.table_gray)
    tint = rng.uniform(-0.06, 0.06, 3) if look.randomize_colors else np.zeros(3)
    table_rgba = (np.clip(gray + tint, 0, 1).tolist() + [1.0]) if look.randomize_colors else [0.6, 0.6, 0.6, 1]
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=table_rgba, physicsClientId=client)
    table = p.createMultiBody(0, col, vis, [TABLE_CENTER[0], TABLE_CENTER[1], TABLE_TOP_Z - hz],
                              physicsClientId=client)
    p.changeDynamics(table, -1, lateralFriction=1.0, physicsClientId=client)

    robot = SimRobot(client, get_embodiment(config.embodiment))
    robot.set_finger_friction(config.object_friction)
    # ranges are relative to the robot base, shifted forward for arms that cannot fold as close
    base_xy = robot.base_pose()[:2, 3] + [float(robot.spec.extra.get("workspace_x_shift", 0.0)), 0.0]

    # object and tray positions (robot base frame ranges), far enough apart
    for _ in range(200):
        obj_xy = base_xy + [uniform(rng, ws.object_x), uniform(rng, ws.object_y)]
        tray_xy = base_xy + [uniform(rng, ws.tray_x), uniform(rng, ws.tray_y)]
        if np.linalg.norm(obj_xy - tray_xy) >= ws.min_separation:
            break
    tray = p.loadURDF(f"{data}/tray/traybox.urdf", [tray_xy[0], tray_xy[1], TABLE_TOP_Z], [0, 0, 0, 1],
                      globalScaling=ws.tray_scale, useFixedBase=True, physicsClientId=client)
    p.changeDynamics(tray, -1, lateralFriction=config.object_friction, physicsClientId=client)
    if look.randomize_colors:
        p.changeVisualShape(tray, -1, rgbaColor=_random_color(rng, (0.1, 0.5), (0.5, 0.9)), physicsClientId=client)

    max_width = config.workspace.max_grasp_fraction * robot.spec.gripper.open_width
    target_spec = draw_object(config.objects, rng)
    target = _load_scaled(client, target_spec, rng, config, max_width, obj_xy, f"object/{target_spec.name}")
    if look.randomize_colors:
        p.changeVisualShape(target.body, -1, rgbaColor=_random_color(rng, look.object_saturation, look.object_value),
                            physicsClientId=client)

    distractors: list[SceneObject] = []
    n_distractors = int(rng.integers(config.distractors[0], config.distractors[1] + 1))
    taken = [obj_xy]
    tray_half = 0.3 * ws.tray_scale
    for i in range(n_distractors):
        for _ in range(100):
            xy = base_xy + [rng.uniform(0.3, 0.7), rng.uniform(-0.35, 0.35)]
            far_from_objects = all(np.linalg.norm(xy - q) > 0.14 for q in taken)
            off_tray = np.max(np.abs(xy - tray_xy)) > tray_half + 0.04
            off_path = _segment_distance(xy, obj_xy, tray_xy) > 0.12
            if far_from_objects and off_tray and off_path:
                break
        else:
            continue
        spec = draw_object(config.distractor_objects, rng, exclude=(target_spec.name,))
        d = _load_scaled(client, spec, rng, config, max_width, xy, f"distractor/{spec.name}_{i}")
        if look.randomize_colors:
            p.changeVisualShape(d.body, -1, rgbaColor=_random_color(rng, look.object_saturation, look.object_value),
                                physicsClientId=client)
        distractors.append(d)
        taken.append(xy)

    scene = Scene(client, robot, target, distractors, table, tray, np.array([tray_xy[0], tray_xy[1], TABLE_TOP_Z]),
                  tray_half_inner=0.25 * ws.tray_scale - 0.01, tray_height=0.15 * ws.tray_scale)
    _label(scene)
    return scene


def _segment_distance(q, a, b) -> float:
    q, a, b = (np.asarray(x, float) for x in (q, a, b))
    ab = b - a
    t = float(np.clip(np.dot(q - a, ab) / max(np.dot(ab, ab), 1e-12), 0, 1))
    return float(np.linalg.norm(q - (a + t * ab)))


def _label(scene: Scene):
    """Fill the raw-segmentation lookup and the labels of the recorded ids."""
    def add(body, link, rid, label):
        scene.seg_lut[int(body) + ((int(link) + 1) << 24)] = rid
        scene.labels[rid] = label

    import pybullet as p

    add(scene.table_body, -1, TABLE_ID, "table")
    add(scene.tray_body, -1, TRAY_ID, "tray")
    add(scene.target.body, -1, OBJECT_ID, scene.target.label)
    for i, d in enumerate(scene.distractors):
        add(d.body, -1, FIRST_DISTRACTOR_ID + i, d.label)
    r = scene.robot
    prefix = r.spec.extra.get("agent_label_prefix", "robot/")  # "hand/right/" for the simulated hand
    for link in [-1] + list(range(p.getNumJoints(r.body, physicsClientId=scene.client))):
        add(r.body, link, FIRST_ROBOT_ID + link + 1, f"{prefix}{r.link_names[link]}")
    scene.labels[0] = "background"
