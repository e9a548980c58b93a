"""The object catalog: which ``pybullet_data`` models can be the target (or a distractor), how
they are loaded, and the fixed surface samples that carry the ground-truth contact patch.

Names are ``cube_small``, ``duck``, ``lego``, ``mug``, ``sphere_small``, ``jenga``, ``toys/<shape>``
(``cube``, ``cylinder``, ``prism``) and ``random_urdfs/<NNN>`` (000 .. 999, the out-of-distribution
set); the patterns ``toys/*`` and ``random_urdfs/*`` stand for "one of these, drawn per episode".
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np

from contactflow.core.errors import ValidationError
from contactflow.core.transforms import compose, invert, pose_from_pos_quat
from contactflow.geometry.surface import sample_surface


@dataclass(frozen=True)
class ObjectSpec:
    """One graspable model.

    Attributes:
        name: catalog name (``"duck"``, ``"toys/cylinder"``, ``"random_urdfs/017"``).
        noun: what the instruction calls it (``"duck"``, ``"toy cylinder"``, ``"object"``).
        urdf: URDF path relative to ``pybullet_data`` (None for a bare mesh).
        mesh: OBJ path relative to ``pybullet_data`` for bare meshes (the toys), else None.
        mesh_scale: scale of ``mesh`` (bare meshes only).
        symmetric_up: whether "upright" is meaningless for it (a sphere): no upright check.
        face_symmetric: a cube: resting on any of its faces is upright (the tilt counts modulo 90
            degrees), since a cube on its side is as placed as one on its base (and, uniformly
            coloured, looks the same to any camera).
        rest_rpy: roll and pitch (rad) that make the model rest on a flat face (before the yaw).
    """

    name: str
    noun: str
    urdf: str | None = None
    mesh: str | None = None
    mesh_scale: float = 1.0
    symmetric_up: bool = False
    face_symmetric: bool = False
    rest_rpy: tuple[float, float] = (0.0, 0.0)

    @property
    def description_path(self) -> str:
        """Absolute path of the URDF (or mesh) in ``pybullet_data``."""
        import pybullet_data

        return os.path.join(pybullet_data.getDataPath(), self.urdf or self.mesh)


BASE_OBJECTS = {
    "cube_small": ObjectSpec("cube_small", "cube", urdf="cube_small.urdf", face_symmetric=True),
    "duck": ObjectSpec("duck", "duck", urdf="duck_vhacd.urdf"),
    "lego": ObjectSpec("lego", "lego brick", urdf="lego/lego.urdf"),
    "mug": ObjectSpec("mug", "mug", urdf="objects/mug.urdf"),
    "sphere_small": ObjectSpec("sphere_small", "ball", urdf="sphere_small.urdf", symmetric_up=True),
    "jenga": ObjectSpec("jenga", "jenga block", urdf="jenga/jenga.urdf"),
}
TOYS = {
    f"toys/{shape}": ObjectSpec(f"toys/{shape}", f"toy {shape}", mesh=f"toys/{shape}.obj", rest_rpy=rpy,
                                face_symmetric=shape == "cube")
    # the prism stands on a slanted face as modeled; lay it on its long parallel side
    for shape, rpy in (("cube", (0.0, 0.0)), ("cylinder", (0.0, 0.0)), ("prism", (np.pi / 2, 0.0)))
}
IN_DISTRIBUTION = tuple(BASE_OBJECTS) + tuple(TOYS)
"""Default target set: the named models and the toys (the random URDFs are held out)."""
NUM_RANDOM_URDFS = 1000


def object_spec(name: str) -> ObjectSpec:
    """The catalog entry for ``name`` (ValidationError naming the known ones)."""
    if name in BASE_OBJECTS:
        return BASE_OBJECTS[name]
    if name in TOYS:
        return TOYS[name]
    m = re.fullmatch(r"random_urdfs/(\d{3})", name)
    if m and int(m.group(1)) < NUM_RANDOM_URDFS:
        n = m.group(1)
        return ObjectSpec(name, "object", urdf=f"random_urdfs/{n}/{n}.urdf")
    raise ValidationError("objects", f"one of {sorted(BASE_OBJECTS) + sorted(TOYS)}, 'toys/*', "
                          "'random_urdfs/NNN' (000-999) or 'random_urdfs/*'", repr(name))


def validate_object_patterns(patterns) -> tuple[str, ...]:
    """Check object names/patterns (``toys/*``, ``random_urdfs/*`` allowed) and return them."""
    patterns = tuple(patterns)
    if not patterns:
        raise ValidationError("objects", "at least one object name", "an empty list")
    for p in patterns:
        if p not in ("toys/*", "random_urdfs/*"):
            object_spec(p)
    return patterns


def draw_object(patterns: tuple[str, ...], rng: np.random.Generator, exclude: tuple[str, ...] = ()) -> ObjectSpec:
    """Draw one object: a pattern uniformly, then (for ``*``) a member uniformly."""
    for _ in range(100):
        p = patterns[int(rng.integers(len(patterns)))]
        if p == "toys/*":
            p = sorted(TOYS)[int(rng.integers(len(TOYS)))]
        elif p == "random_urdfs/*":
            p = f"random_urdfs/{int(rng.integers(NUM_RANDOM_URDFS)):03d}"
        if p not in exclude:
            return object_spec(p)
    return object_spec(p)


# ---------------------------------------------------------------------------------------- loading
def load_object(client: int, spec: ObjectSpec, position, yaw: float, scale: float) -> int:
    """Load ``spec`` into pybullet at ``position`` (m) rotated by ``yaw`` (rad) about z.

    Bare meshes are centered on their bounding-box center and get a convex-hull collision shape.
    Returns the body id.
    """
    import pybullet as p

    quat = p.getQuaternionFromEuler([spec.rest_rpy[0], spec.rest_rpy[1], yaw])
    if spec.urdf is not None:
        return p.loadURDF(spec.description_path, list(position), quat, globalScaling=float(scale),
                          physicsClientId=client)
    T_link_file, s = mesh_file_frame(spec, scale)
    center = T_link_file[:3, 3]
    col = p.createCollisionShape(p.GEOM_MESH, fileName=spec.description_path, meshScale=[s] * 3,
                                 collisionFramePosition=center.tolist(), physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_MESH, fileName=spec.description_path, meshScale=[s] * 3,
                              visualFramePosition=center.tolist(), physicsClientId=client)
    return p.createMultiBody(0.1, col, vis, list(position), quat, physicsClientId=client)


def mesh_file_frame(spec: ObjectSpec, scale: float) -> tuple[np.ndarray, float]:
    """How the file at ``spec.description_path`` sits in the loaded body's link frame.

    Returns ``(T_link_file, file_scale)``: a point ``q`` of the file, multiplied by ``file_scale``
    and moved by ``T_link_file``, is where that surface point is in the link frame. URDFs are
    loaded as they are (identity, ``globalScaling``); bare meshes are scaled by
    ``spec.mesh_scale x scale`` and shifted so that their bounding-box center is the link origin
    (see :func:`load_object`).
    """
    if spec.urdf is not None:
        return np.eye(4), float(scale)
    import trimesh

    s = spec.mesh_scale * float(scale)
    T = np.eye(4)
    T[:3, 3] = -(trimesh.load(spec.description_path, force="mesh").bounds.mean(axis=0) * s)
    return T, float(s)


def _primitive_mesh(geom_type: int, dims, filename: bytes, mesh_scale):
    """A trimesh of one pybullet visual/collision shape in its own local frame."""
    import pybullet as p
    import trimesh

    if geom_type == p.GEOM_BOX:
        return trimesh.creation.box(extents=np.asarray(dims[:3], float))
    if geom_type == p.GEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=3, radius=float(dims[0]))
    if geom_type == p.GEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=float(dims[1]), height=float(dims[0]), sections=32)
    if geom_type == p.GEOM_CAPSULE:
        return trimesh.creation.capsule(height=float(dims[0]), radius=float(dims[1]))
    if geom_type == p.GEOM_MESH:
        path = filename.decode() if isinstance(filename, bytes) else str(filename)
        mesh = trimesh.load(path, force="mesh")
        mesh = mesh.copy()
        mesh.apply_scale(np.asarray(mesh_scale, float))
        return mesh
    return None


def base_com_from_link(client: int, body: int) -> np.ndarray:
    """(4, 4) ``T_com_link`` of a body's base: pybullet reports base poses at the center of mass."""
    import pybullet as p

    info = p.getDynamicsInfo(body, -1, physicsClientId=client)
    return invert(pose_from_pos_quat(np.asarray(info[3]), np.asarray(info[4])))


def visual_mesh_in_body_frame(client: int, body: int):
    """The base link's visual geometry as one trimesh in the body (center-of-mass) frame.

    Visual frames are relative to the URDF link frame; the body frame pybullet reports
    (``getBasePositionAndOrientation``) is the inertial frame, so the inertial offset is undone.
    """
    import pybullet as p
    import trimesh

    T_com_link = base_com_from_link(client, body)
    parts = []
    for shape in p.getVisualShapeData(body, physicsClientId=client):
        if shape[1] != -1:
            continue
        mesh = _primitive_mesh(shape[2], shape[3], shape[4], shape[3])
        if mesh is None or len(mesh.faces) == 0:
            continue
        T_link_vis = pose_from_pos_quat(np.asarray(shape[5]), np.asarray(shape[6]))
        mesh.apply_transform(compose(T_com_link, T_link_vis))
        parts.append(mesh)
    if not parts:
        raise ValidationError(f"body {body}", "a base link with visual geometry", "none")
    return trimesh.util.concatenate(parts)


def sample_object_surface(mesh, density_per_cm2: float, max_points: int, seed: int) -> np.ndarray:
    """(M, 3) float64 points sampled uniformly by area on a trimesh ``mesh`` (its frame, meters).

    ``M = clip(area_cm2 * density_per_cm2, 64, max_points)``; the points are
    ``geometry.surface.sample_surface``'s (deterministic for a given seed).
    """
    area_cm2 = float(mesh.area) * 1e4
    count = int(np.clip(round(area_cm2 * density_per_cm2), 64, max_points))
    return sample_surface(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces), count, int(seed))
