"""Robot descriptions (URDF, or the SDF subset pybullet ships) as kinematic trees with link meshes.

Parsing is yourdfpy's; forward kinematics is vectorized over frames here (yourdfpy's scene graph
updates one configuration at a time, which is too slow for video). SDF files are converted to an
equivalent URDF first: SDF link poses are model-frame poses at the zero configuration and a
joint without a ``<pose>`` sits at its child link's origin, so the URDF joint origin is
``inv(pose_parent) @ pose_child`` and the axis stays in the child frame (the SDF >= 1.5 meaning,
which is also how pybullet loads these files; checked against pybullet in the tests).
"""

from __future__ import annotations

import functools
import io
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from contactflow.core.errors import FileFormatError, ValidationError, require
from contactflow.core.transforms import make_pose
from contactflow.geometry.surface import sample_surface

MOVABLE = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class LinkMesh:
    """Triangles of one link in the link frame.

    Attributes:
        vertices: (V, 3) float64, meters, link frame.
        faces: (F, 3) int64 vertex indices.
    """

    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class JointSpec:
    """One joint of the tree (URDF semantics)."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray  # (4, 4) T_parent_joint at q = 0
    axis: np.ndarray  # (3,) unit axis in the joint (= child) frame
    mimic_of: str | None = None
    mimic_multiplier: float = 1.0
    mimic_offset: float = 0.0


def _axis_angle_matrices(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(T,) angles about a unit (3,) axis -> (T, 3, 3) rotations (Rodrigues)."""
    x, y, z = axis
    K = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]], np.float64)
    s = np.sin(angles)[:, None, None]
    c = np.cos(angles)[:, None, None]
    return np.eye(3)[None] + s * K[None] + (1 - c) * (K @ K)[None]


class RobotModel:
    """A robot's kinematic tree and link meshes.

    Args:
        root: the base link.
        joints: the joints, any order.
        meshes: link name -> triangles in the link frame (links without geometry are absent).
        source: the description file (for messages).
    """

    def __init__(self, root: str, joints: list[JointSpec], meshes: dict[str, LinkMesh], source: str = ""):
        self.root = root
        self.source = source
        self.meshes = meshes
        children: dict[str, list[JointSpec]] = {}
        for j in joints:
            children.setdefault(j.parent, []).append(j)
        order, stack = [], [root]
        while stack:  # depth-first from the root: parents before children
            link = stack.pop()
            for j in children.get(link, []):
                order.append(j)
                stack.append(j.child)
        self.joints: tuple[JointSpec, ...] = tuple(order)
        self.links: tuple[str, ...] = (root,) + tuple(j.child for j in order)
        self.joint_map = {j.name: j for j in order}
        self.movable_joints: tuple[str, ...] = tuple(
            j.name for j in order if j.type in MOVABLE and j.mimic_of is None)

    # ------------------------------------------------------------------ kinematics
    def joint_values(self, joint_names, joint_positions: np.ndarray, source=None) -> dict[str, np.ndarray]:
        """Check a (T, J) state against the description and split it per joint.

        Mimic joints may be given (their recorded value is used) or left out (derived).

        Returns:
            joint name -> (T,) positions, radians / meters.

        Raises:
            ValidationError: a movable joint of the description is missing from ``joint_names``,
                a name is unknown to it, or the column count differs from the name count.
        """
        q = np.asarray(joint_positions, np.float64)
        if q.ndim == 1:
            q = q[None]
        names = list(joint_names)
        if q.shape[1] != len(names):
            raise ValidationError("joint_positions", f"{len(names)} columns (one per joint name)",
                                  f"{q.shape[1]} columns", source)
        unknown = [n for n in names if n not in self.joint_map]
        missing = [n for n in self.movable_joints if n not in names]
        if unknown or missing:
            raise ValidationError(
                "robot.joint_names", f"the {len(self.movable_joints)} movable joints of {self.source}",
                f"{len(names)} joints; unknown {unknown[:5]}, missing {missing[:5]}", source)
        if not np.isfinite(q).all():
            raise ValidationError("robot.joint_positions", "finite values", "NaN/inf entries", source)
        return {n: q[:, i] for i, n in enumerate(names)}

    def forward_kinematics(self, q, links=None) -> dict[str, np.ndarray]:
        """Link poses in the base frame.

        Args:
            q: joint name -> (T,) positions (from ``joint_values``), or a (T, M) / (M,) array of
                the ``movable_joints`` in order.
            links: the links to return (default all); ancestors are computed as needed.

        Returns:
            link name -> (T, 4, 4) ``T_base_link``.
        """
        if isinstance(q, dict):
            values = {k: np.atleast_1d(np.asarray(v, np.float64)) for k, v in q.items()}
        else:
            arr = np.asarray(q, np.float64)
            arr = arr[None] if arr.ndim == 1 else arr
            values = {n: arr[:, i] for i, n in enumerate(self.movable_joints)}
        T = len(next(iter(values.values()))) if values else 1
        wanted = set(self.links if links is None else links)
        for link in list(wanted):
            if link not in self.links:
                raise ValidationError("link", f"one of the links of {self.source}", repr(link))
        need = set()
        parent_joint = {j.child: j for j in self.joints}
        for link in wanted:  # ancestors of the wanted links
            while link != self.root and link not in need:
                need.add(link)
                link = parent_joint[link].parent
        poses = {self.root: np.broadcast_to(np.eye(4), (T, 4, 4))}
        for j in self.joints:
            if j.child not in need:
                continue
            local = np.broadcast_to(j.origin, (T, 4, 4)).copy()
            if j.type in MOVABLE:
                if j.name in values:
                    v = values[j.name]
                else:
                    v = values[j.mimic_of] * j.mimic_multiplier + j.mimic_offset
                motion = np.broadcast_to(np.eye(4), (T, 4, 4)).copy()
                if j.type == "prismatic":
                    motion[:, :3, 3] = v[:, None] * j.axis[None]
                else:
                    motion[:, :3, :3] = _axis_angle_matrices(j.axis, v)
                local = local @ motion
            poses[j.child] = poses[j.parent] @ local
        return {k: np.asarray(v) for k, v in poses.items() if k in wanted}

    def mesh_links(self) -> tuple[str, ...]:
        return tuple(link for link in self.links if link in self.meshes)

    def surface_samples(self, link: str, count: int, seed: int = 0) -> np.ndarray:
        """(count, 3) points spread over a link's surface (link frame), area-weighted."""
        m = self.meshes.get(link)
        if m is None:
            raise ValidationError("link", f"a link with geometry in {self.source}", repr(link))
        return sample_surface(m.vertices, m.faces, count, seed)


# ---------------------------------------------------------------------------- loading
def _resolve_mesh(filename: str, base_dir: Path) -> Path:
    name = filename
    for prefix in ("package://", "file://", "model://"):
        if name.startswith(prefix):
            name = name[len(prefix):]
    candidates = [base_dir / name, base_dir / name.lstrip("/")]
    parts = Path(name.lstrip("/")).parts
    candidates += [base_dir / Path(*parts[i:]) for i in range(1, len(parts))]  # drop package names
    for c in candidates:
        if c.is_file():
            return c
    raise FileFormatError(base_dir, f"mesh '{filename}' not found (looked under {base_dir})")


def _geometry_mesh(geometry, base_dir: Path):
    trimesh = require("trimesh", "sim", "loading robot meshes")
    if geometry.box is not None:
        return trimesh.creation.box(extents=np.asarray(geometry.box.size, float))
    if geometry.cylinder is not None:
        return trimesh.creation.cylinder(radius=geometry.cylinder.radius, height=geometry.cylinder.length, sections=16)
    if geometry.sphere is not None:
        return trimesh.creation.icosphere(subdivisions=1, radius=geometry.sphere.radius)
    if geometry.mesh is not None:
        path = _resolve_mesh(geometry.mesh.filename, base_dir)
        try:
            mesh = trimesh.load(str(path), force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types
            raise FileFormatError(path, f"cannot load mesh: {exc}") from exc
        scale = geometry.mesh.scale
        if scale is not None:
            mesh.apply_scale(np.broadcast_to(np.asarray(scale, float), (3,)))
        return mesh
    return None


def sdf_to_urdf(sdf_path: str | Path) -> str:
    """Convert the first ``<model>`` of an SDF file (links, joints, visuals, collisions) to URDF XML.

    Mesh URIs become absolute paths; ``<pose>`` of links are model-frame, of visuals link-frame.
    """
    sdf_path = Path(sdf_path)
    try:
        root = ET.parse(sdf_path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise FileFormatError(sdf_path, f"cannot parse SDF: {exc}") from exc
    model = root.find(".//model")
    if model is None:
        raise FileFormatError(sdf_path, "no <model> element")

    def pose_of(el) -> np.ndarray:
        p = el.find("pose") if el is not None else None
        vals = [float(x) for x in p.text.split()] if p is not None and p.text else [0.0] * 6
        x, y, z, r, pi, ya = vals
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(pi), np.sin(pi), np.cos(ya), np.sin(ya)
        R = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                      [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                      [-sp, cp * sr, cp * cr]])
        return make_pose(R, np.array([x, y, z]))

    def origin_xml(T: np.ndarray) -> str:
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
        return (f'<origin xyz="{T[0, 3]:.9g} {T[1, 3]:.9g} {T[2, 3]:.9g}" '
                f'rpy="{rpy[0]:.9g} {rpy[1]:.9g} {rpy[2]:.9g}"/>')

    def geometry_xml(geom) -> str:
        box, cyl, sph, mesh = (geom.find(k) for k in ("box", "cylinder", "sphere", "mesh"))
        if box is not None:
            return f'<box size="{" ".join(box.find("size").text.split())}"/>'
        if cyl is not None:
            return f'<cylinder radius="{cyl.find("radius").text}" length="{cyl.find("length").text}"/>'
        if sph is not None:
            return f'<sphere radius="{sph.find("radius").text}"/>'
        if mesh is not None:
            uri = mesh.find("uri").text.strip()
            path = _resolve_mesh(uri, sdf_path.parent)
            scale = mesh.find("scale")
            s = f' scale="{" ".join(scale.text.split())}"' if scale is not None and scale.text else ""
            return f'<mesh filename="{path}"{s}/>'
        return ""

    link_pose = {}
    out = [f'<robot name="{model.get("name", "robot")}">']
    for link in model.findall("link"):
        name = link.get("name")
        link_pose[name] = pose_of(link)
        out.append(f'<link name="{name}">')
        for kind in ("visual", "collision"):
            for el in link.findall(kind):
                g = el.find("geometry")
                gx = geometry_xml(g) if g is not None else ""
                if gx:
                    out.append(f"<{kind}>{origin_xml(pose_of(el))}<geometry>{gx}</geometry></{kind}>")
        out.append("</link>")
    for joint in model.findall("joint"):
        parent, child = joint.find("parent").text.strip(), joint.find("child").text.strip()
        if parent == "world" or parent not in link_pose or child not in link_pose:
            continue
        T = np.linalg.inv(link_pose[parent]) @ link_pose[child] @ pose_of(joint)
        jtype = joint.get("type")
        axis_el = joint.find("axis/xyz")
        axis = axis_el.text.split() if axis_el is not None else ["1", "0", "0"]
        lim = joint.find("axis/limit")
        lo = lim.find("lower").text if lim is not None and lim.find("lower") is not None else "-3.14"
        hi = lim.find("upper").text if lim is not None and lim.find("upper") is not None else "3.14"
        out.append(f'<joint name="{joint.get("name")}" type="{jtype}"><parent link="{parent}"/>'
                   f'<child link="{child}"/>{origin_xml(T)}<axis xyz="{" ".join(axis)}"/>'
                   + (f'<limit lower="{lo}" upper="{hi}" effort="1" velocity="1"/>' if jtype != "fixed" else "")
                   + "</joint>")
    out.append("</robot>")
    return "\n".join(out)


def decimate_by_clustering(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering simplification: merge vertices per ``cell``-sized voxel (meters).

    Triangles that collapse are dropped; the surface moves by at most about ``cell / 2``, which
    at ``cell = 3 mm`` is below a pixel at 320x240 for a camera a meter away.
    """
    if cell <= 0 or len(faces) == 0:
        return vertices, faces
    keys = np.floor(vertices / cell).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, inverse, vertices)
    merged /= counts[:, None]
    f = inverse[faces]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[keep]
    if len(f):  # drop duplicate triangles, keeping each survivor's winding
        _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
        f = f[np.sort(first)]
    return merged, f


_XML_VERSION_0 = re.compile(rb"""^(\s*<\?xml[^>]*?version\s*=\s*["'])0\.0(["'])""")


def _xml_1_0(text: bytes) -> bytes:
    """``text`` with an XML declaration of version "0.0" (pybullet_data's URDFs) declared "1.0".

    lxml rejects version 0.0; yourdfpy then logs the parser error ("Unsupported version '0.0'")
    and parses again another way, a message a user cannot act on. Same content, one parse.
    """
    return _XML_VERSION_0.sub(rb"\g<1>1.0\g<2>", text, count=1)


@functools.lru_cache(maxsize=16)
def load_robot_model(path: str, mesh_source: str = "visual", decimate_cell: float = 0.003) -> RobotModel:
    """Load a URDF (or SDF) with its meshes; cached per process.

    Args:
        path: the description file.
        mesh_source: ``"visual"`` (what a camera sees) or ``"collision"`` (fewer triangles;
            what contact physics uses). A link missing the chosen kind falls back to the other.
        decimate_cell: voxel size (meters) of the vertex-clustering simplification of meshes
            with more than 1000 triangles (0 keeps them as they are).
    """
    yourdfpy = require("yourdfpy", "sim", "loading robot descriptions")
    p = Path(path)
    if not p.is_file():
        raise FileFormatError(p, "robot description not found")
    if mesh_source not in ("visual", "collision"):
        raise ValidationError("mesh_source", "'visual' or 'collision'", repr(mesh_source))
    try:
        if p.suffix.lower() == ".sdf":
            urdf = yourdfpy.URDF.load(io.StringIO(sdf_to_urdf(p)), build_scene_graph=False, load_meshes=False)
        else:
            urdf = yourdfpy.URDF.load(io.BytesIO(_xml_1_0(p.read_bytes())), build_scene_graph=False,
                                      load_meshes=False, mesh_dir=str(p.parent))
    except FileFormatError:
        raise
    except Exception as exc:  # yourdfpy raises lxml/its own errors
        raise FileFormatError(p, f"cannot parse robot description: {exc}") from exc
    robot = urdf.robot
    joints = []
    for j in robot.joints:
        axis = np.asarray(j.axis if j.axis is not None else [1.0, 0, 0], float)
        n = np.linalg.norm(axis)
        mim = j.mimic
        joints.append(JointSpec(
            j.name, j.type, j.parent, j.child, np.asarray(j.origin if j.origin is not None else np.eye(4), float),
            axis / n if n > 0 else axis, mim.joint if mim is not None else None,
            float(mim.multiplier) if mim is not None and mim.multiplier is not None else 1.0,
            float(mim.offset) if mim is not None and mim.offset is not None else 0.0))
    children = {j.child for j in joints}
    roots = [lk.name for lk in robot.links if lk.name not in children]
    if len(roots) != 1:
        raise FileFormatError(p, f"expected one root link, found {roots}")
    meshes = {}
    base_dir = p.parent
    for link in robot.links:
        prim = link.visuals if mesh_source == "visual" else link.collisions
        alt = link.collisions if mesh_source == "visual" else link.visuals
        parts_v, parts_f, nv = [], [], 0
        for item in (prim or alt or []):
            if item.geometry is None:
                continue
            m = _geometry_mesh(item.geometry, base_dir)
            if m is None or len(m.faces) == 0:
                continue
            T = np.asarray(item.origin if item.origin is not None else np.eye(4), float)
            v = np.asarray(m.vertices, float) @ T[:3, :3].T + T[:3, 3]
            parts_v.append(v)
            parts_f.append(np.asarray(m.faces, np.int64) + nv)
            nv += len(v)
        if parts_v:
            v, f = np.concatenate(parts_v), np.concatenate(parts_f)
            if len(f) > 1000:
                v, f = decimate_by_clustering(v, f, decimate_cell)
            meshes[link.name] = LinkMesh(v, f)
    return RobotModel(roots[0], joints, meshes, source=os.fspath(p))
