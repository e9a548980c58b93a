"""The simulated articulated hand (``sim_hand``): a right hand generated here, not downloaded.

A palm box (``PALM_SIZE``, 9 x 8 x 2.5 cm) and five fingers of three capsule links each, with
revolute flexion joints (``<finger>_j1`` .. ``_j3``; positive = flexion toward the palmar side).
The thumb's base is turned so that it opposes the four fingers across the palm: it flexes toward
them. Sizes follow an adult hand (phalanx lengths and thicknesses in ``FINGERS``; 1.6-2 cm thick).

The hand's base is floating, moved by six *virtual* position-controlled joints (``hand_x``,
``hand_y``, ``hand_z`` prismatic along the world axes, then ``hand_yaw``, ``hand_pitch``,
``hand_roll`` revolute) on light (50 g) links without geometry (invisible, colliding with nothing),
from a root link fixed to the world. Zero virtual joints put the palm at the world origin facing
down (palmar side toward -z): the simulator's inverse kinematics and arm motors drive the six like
an arm, so the scripted tasks apply unchanged.

Palm frame (the ``palm`` link): x from the wrist toward the knuckles, y toward the thumb, z out of
the palmar side (the approach axis of a grasp). Each phalanx link's frame sits at its joint, with
the phalanx along +x and its palmar pad on +z.

Collision: the palm box and one capsule per phalanx (pybullet collides them exactly). Rendering
uses meshes of the same shapes (``hand_link_meshes``: the OBJ files of the URDF's visuals; a
capsule's 16-gon is within 0.2 mm of the capsule), and the
recorder poses the very same vertices per frame: the stand-in for a hand-mesh estimator's output.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from contactflow.core.atomic import atomic_write_text
from contactflow.data.robot_descriptions import cache_dir

PALM_SIZE = (0.09, 0.08, 0.025)
"""Palm box (length x: wrist to knuckles, width y, thickness z), meters."""
SIDE = "right"
FINGER_NAMES = ("thumb", "index", "middle", "ring", "pinky")
PALM_LINK = "palm"
VIRTUAL_JOINTS = ("hand_x", "hand_y", "hand_z", "hand_yaw", "hand_pitch", "hand_roll")
"""The floating base's position-controlled joints (the "arm" of the embodiment)."""
PALM_MESH_EDGE = 0.008
"""Longest edge of the palm's mesh (m); the phalanx capsules have 16 vertices around (~3.5 mm
apart). MANO's 778 vertices are ~5-8 mm apart."""


@dataclass(frozen=True)
class FingerSpec:
    """One finger.

    Attributes:
        name: ``thumb``, ``index`` ...
        base_xyz: (3,) first joint position in the palm frame, m.
        base_rpy: (3,) rotation of the first joint frame in the palm frame (URDF rpy, rad).
        lengths: (3,) phalanx lengths (proximal, middle, distal), m.
        radius: capsule radius (half the finger thickness), m.
        open_q: (3,) joint positions of the open hand, rad.
        closed_q: (3,) joint positions of the closed hand (nothing grasped), rad.
    """

    name: str
    base_xyz: tuple[float, float, float]
    base_rpy: tuple[float, float, float]
    lengths: tuple[float, float, float]
    radius: float
    open_q: tuple[float, float, float]
    closed_q: tuple[float, float, float]


_KNUCKLE_X = PALM_SIZE[0] / 2
_FINGER_OPEN = (1.1, 0.35, 0.2)
_FINGER_CLOSED = (1.75, 1.3, 0.9)
# the thumb's first joint frame: its x axis along the palm's z (out of the palmar side), its z
# axis along the palm's x (toward the fingers), so flexion turns it toward the four fingers
_THUMB_RPY = (np.pi, -np.pi / 2, 0.0)
FINGERS = (
    FingerSpec("thumb", (-0.030, 0.018, 0.004), _THUMB_RPY, (0.040, 0.030, 0.025), 0.010,
               (-0.35, 0.25, 0.15), (0.45, 0.6, 0.5)),
    FingerSpec("index", (_KNUCKLE_X, 0.027, 0.0), (0.0, 0.0, 0.0), (0.045, 0.026, 0.022), 0.0090,
               _FINGER_OPEN, _FINGER_CLOSED),
    FingerSpec("middle", (_KNUCKLE_X, 0.009, 0.0), (0.0, 0.0, 0.0), (0.049, 0.029, 0.023), 0.0095,
               _FINGER_OPEN, _FINGER_CLOSED),
    FingerSpec("ring", (_KNUCKLE_X, -0.009, 0.0), (0.0, 0.0, 0.0), (0.046, 0.027, 0.022), 0.0088,
               _FINGER_OPEN, _FINGER_CLOSED),
    FingerSpec("pinky", (_KNUCKLE_X, -0.027, 0.0), (0.0, 0.0, 0.0), (0.036, 0.021, 0.020), 0.0080,
               _FINGER_OPEN, _FINGER_CLOSED),
)
FLEX_AXIS = (0.0, -1.0, 0.0)
"""Flexion axis in a joint frame: a positive angle turns the phalanx (+x) toward its pad (+z)."""


def phalanx_link(finger: str, k: int) -> str:
    """Link name of phalanx ``k`` (0 proximal .. 2 distal) of ``finger``."""
    return f"{finger}_{('proximal', 'middle', 'distal')[k]}"


def finger_joint(finger: str, k: int) -> str:
    return f"{finger}_j{k + 1}"


def opening_joints() -> tuple[str, ...]:
    """Every finger joint, thumb first (the embodiment's opening joints)."""
    return tuple(finger_joint(f.name, k) for f in FINGERS for k in range(3))


def open_positions() -> tuple[float, ...]:
    return tuple(float(q) for f in FINGERS for q in f.open_q)


def closed_positions() -> tuple[float, ...]:
    return tuple(float(q) for f in FINGERS for q in f.closed_q)


def finger_links() -> tuple[tuple[str, ...], ...]:
    """Per agent, its links: the five fingers' phalanges (distal first), then the palm."""
    return tuple(tuple(phalanx_link(f.name, k) for k in (2, 1, 0)) for f in FINGERS) + ((PALM_LINK,),)


def agent_labels() -> tuple[str, ...]:
    """``hand/right/thumb`` ... ``hand/right/pinky``, ``hand/right/palm`` (as the human pipeline's)."""
    return tuple(f"hand/{SIDE}/{n}" for n in FINGER_NAMES) + (f"hand/{SIDE}/palm",)


@dataclass(frozen=True)
class LinkMesh:
    """A link's rendering mesh in its URDF link frame.

    Attributes:
        vertices: (V, 3) meters.
        faces: (F, 3) int.
        part: index into ``agent_labels()`` (finger 0..4, palm 5).
        pad: (V,) bool, the vertices of the palmar pad (the +z half of a middle or distal phalanx);
            all False on the palm and the proximal phalanges.
    """

    vertices: np.ndarray
    faces: np.ndarray
    part: int
    pad: np.ndarray


def _capsule(length: float, radius: float):
    import trimesh

    m = trimesh.creation.capsule(height=max(length - 2 * radius, 1e-4), radius=radius, count=[16, 8])
    # along +x from the joint (0) to the phalanx's end (length)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    m.apply_translation([length / 2, 0.0, 0.0])
    return m


@lru_cache(maxsize=1)
def hand_link_meshes() -> dict[str, LinkMesh]:
    """Link name -> its mesh (the URDF's visuals, and what the recorder poses per frame)."""
    import trimesh

    out = {}
    box = trimesh.creation.box(PALM_SIZE)
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=PALM_MESH_EDGE)
    out[PALM_LINK] = LinkMesh(np.asarray(v, np.float64), np.asarray(f, np.int64), len(FINGERS),
                              np.zeros(len(v), bool))
    for i, fs in enumerate(FINGERS):
        for k in range(3):
            m = _capsule(fs.lengths[k], fs.radius)
            v = np.asarray(m.vertices, np.float64)
            pad = (v[:, 2] > 1e-9) & (k > 0)  # palmar halves of the middle and distal phalanges
            out[phalanx_link(fs.name, k)] = LinkMesh(v, np.asarray(m.faces, np.int64), i, pad)
    return out


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def _inertial(link: ET.Element, mass: float, inertia: float) -> None:
    el = ET.SubElement(link, "inertial")
    ET.SubElement(el, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(el, "mass", value=f"{mass:g}")
    ET.SubElement(el, "inertia", ixx=f"{inertia:g}", ixy="0", ixz="0", iyy=f"{inertia:g}", iyz="0",
                  izz=f"{inertia:g}")


def _joint(robot, name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=(1, 0, 0), limit=None):
    j = ET.SubElement(robot, "joint", name=name, type=kind)
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)
    ET.SubElement(j, "origin", xyz=_fmt(xyz), rpy=_fmt(rpy))
    if kind != "fixed":
        ET.SubElement(j, "axis", xyz=_fmt(axis))
        lo, hi = limit
        ET.SubElement(j, "limit", lower=f"{lo:g}", upper=f"{hi:g}", effort="300", velocity="5")
        ET.SubElement(j, "dynamics", damping="0.01", friction="0")


def sim_hand_urdf(mesh_dir: str | Path) -> str:
    """URDF text of the hand; the visual meshes are ``<mesh_dir>/<link>.obj``."""
    robot = ET.Element("robot", name="contactflow_sim_hand")
    link = ET.SubElement(robot, "link", name="hand_root")
    _inertial(link, 0.0, 0.0)
    parent = "hand_root"
    for name, kind, axis in (("hand_x", "prismatic", (1, 0, 0)), ("hand_y", "prismatic", (0, 1, 0)),
                             ("hand_z", "prismatic", (0, 0, 1)), ("hand_yaw", "revolute", (0, 0, 1)),
                             ("hand_pitch", "revolute", (0, 1, 0)), ("hand_roll", "revolute", (1, 0, 0))):
        child = f"{name}_link"
        _inertial(ET.SubElement(robot, "link", name=child), 0.05, 1e-5)
        limit = (-2.0, 2.0) if kind == "prismatic" else (-3.0 * np.pi, 3.0 * np.pi)
        _joint(robot, name, kind, parent, child, axis=axis, limit=limit)
        parent = child

    def add_link(name: str, mass: float, collision: ET.Element) -> None:
        el = ET.SubElement(robot, "link", name=name)
        _inertial(el, mass, 2e-5 if name == PALM_LINK else 2e-6)
        vis = ET.SubElement(el, "visual")
        ET.SubElement(vis, "origin", xyz="0 0 0", rpy="0 0 0")
        ET.SubElement(ET.SubElement(vis, "geometry"), "mesh", filename=str(Path(mesh_dir) / f"{name}.obj"))
        ET.SubElement(ET.SubElement(vis, "material", name="skin"), "color", rgba="0.87 0.68 0.55 1")
        el.append(collision)

    col = ET.Element("collision")
    ET.SubElement(col, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(ET.SubElement(col, "geometry"), "box", size=_fmt(PALM_SIZE))
    add_link(PALM_LINK, 0.3, col)
    # palm down: zero virtual joints turn the palm's z (palmar side) to world -z
    _joint(robot, "palm_mount", "fixed", parent, PALM_LINK, rpy=(np.pi, 0.0, 0.0))
    for fs in FINGERS:
        prev = PALM_LINK
        for k in range(3):
            name = phalanx_link(fs.name, k)
            col = ET.Element("collision")
            cyl = max(fs.lengths[k] - 2 * fs.radius, 1e-4)
            # a URDF capsule lies along its z axis, centred: turn it onto +x, from 0 to the length
            ET.SubElement(col, "origin", xyz=_fmt((fs.lengths[k] / 2, 0, 0)), rpy=_fmt((0, np.pi / 2, 0)))
            ET.SubElement(ET.SubElement(col, "geometry"), "capsule", radius=f"{fs.radius:.9g}", length=f"{cyl:.9g}")
            add_link(name, 0.02, col)
            xyz = fs.base_xyz if k == 0 else (fs.lengths[k - 1], 0.0, 0.0)
            rpy = fs.base_rpy if k == 0 else (0.0, 0.0, 0.0)
            lo = min(fs.open_q[k], fs.closed_q[k]) - 0.3
            _joint(robot, finger_joint(fs.name, k), "revolute", prev, name, xyz, rpy, FLEX_AXIS, (lo, 2.0))
            prev = name
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def _obj_text(mesh: LinkMesh) -> str:
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    return "\n".join(lines) + "\n"


def sim_hand_description() -> str:
    """Path of the generated hand URDF (with its OBJ meshes; written once per content into
    ``cache_dir()/sim_hand-<digest>/``)."""
    meshes = hand_link_meshes()
    objs = {name: _obj_text(m) for name, m in meshes.items()}
    digest = hashlib.sha256((sim_hand_urdf("MESH_DIR") + "".join(objs[k] for k in sorted(objs))).encode()
                            ).hexdigest()[:12]
    folder = cache_dir() / f"sim_hand-{digest}"
    path = folder / "sim_hand.urdf"
    if not path.is_file():
        for name, text in objs.items():
            atomic_write_text(folder / f"{name}.obj", text)
        atomic_write_text(path, sim_hand_urdf(folder))
    return str(path)
