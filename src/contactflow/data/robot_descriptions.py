"""Robot descriptions built here: DROID's Franka Panda with a Robotiq 2F-85 (published dimensions),
and AgiBot World's G1 gripper (assumed dimensions, at the end of this docstring).

Nothing is downloaded. The arm is ``pybullet_data``'s ``franka_panda/panda.urdf`` up to the
``panda_link8`` flange (its meshes, referenced by absolute path); the Franka hand is replaced by a
Robotiq 2F-85 made of boxes, whose kinematics are the 2F-85's four-bar linkage with the joint
positions of the public 2F-85 descriptions (ROS-Industrial ``robotiq_2f_85_gripper_visualization``
``robotiq_arg2f_85_model.urdf``; the same numbers are in MuJoCo Menagerie's ``robotiq_2f85``):

- driver (``finger_joint``) pivot at ``(0, +-0.0306011, 0.054904)`` m in the gripper base frame,
  0 (open) .. 0.8 rad (closed);
- the driver bar ends at ``(0, 0.0376, 0.043)`` from its pivot (outer finger joint
  ``(0, 0.0315, -0.0041)`` + inner finger joint ``(0, 0.0061, 0.0471)``), where the inner finger
  turns by ``-finger_joint`` (the parallelogram keeps the pad parallel to the closing plane);
- the pad centre sits at ``(0, -0.0220203, 0.03242)`` in the inner finger frame;
- the follower (``*_inner_knuckle``) pivot at ``(0, +-0.0127, 0.06142)``, drawn, not used for the TCP.

Two numbers are derived, not taken: the pad thickness, chosen so that the open gap between the
pads is the 2F-85's 85 mm stroke (Robotiq 2F-85 datasheet), gives 7.4 mm, and with it the pads
touch at ``finger_joint`` = 0.804 rad, which agrees with the descriptions' 0.8 rad limit; the
closed pad centres are then 0.1442 m above the base (Menagerie's ``pinch`` site: 0.145 m). The
coupling between the Franka flange and the gripper base is the rest of the 0.1493 m TCP offset
DROID-style setups report (``contactflow.data.readers.droid.ROBOTIQ_2F85_TCP_OFFSET``), 5.1 mm.
The mounting angle about the flange axis is not published by DROID; the gripper is turned like
the Franka hand (-45 degrees about z, fingers closing along the hand's y axis): an assumption.
Housing and finger bodies are approximate boxes (for rendering the robot mask, not contact).

AgiBot G1 gripper (``agibot_g1``, a gripper-only embodiment posed by the recorded end flange,
``EmbodimentSpec.driven_by = "ee_pose"``). AgiBot publishes no description of the G1 / A2D or of
its OmniPicker gripper (an adaptive gripper with one actuator), so everything here is ASSUMED:

- a parallel two-finger gripper with prismatic fingers (the real one is a linkage);
- stroke 120 mm (``AGIBOT_G1_STROKE``): the 0 .. 120 range of ``state/effector/position`` read as
  millimeters, with 0 open and 120 closed (the AgiBot reader's default ``gripper_closed_at="max"``;
  pad gap = (1 - value / 120) * 120 mm);
- the housing (``AGIBOT_G1_HOUSING``, 60 x 160 x 70 mm) sits on the flange, gripper base = flange
  frame, z from the flange toward the fingers, fingers closing along the flange y axis, no
  rotation about z (the mounting angle is not published);
- fingers 25 x 12 x 50 mm boxes (``AGIBOT_G1_FINGER``) below the housing; their inner faces are
  the pads, at y = +-q with q = 0 (closed) .. 0.060 m (open) per finger;
- TCP at the pad centres, 0.095 m along the flange z axis (``AGIBOT_G1_FLANGE_TCP``).
"""

from __future__ import annotations

import hashlib
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from contactflow.core.atomic import atomic_write_text
from contactflow.core.errors import FileFormatError

ROBOTIQ_2F85_STROKE = 0.085
"""Finger opening of the 2F-85 when fully open, meters (Robotiq 2F-85 datasheet)."""

DRIVER_PIVOT = (0.0306011, 0.054904)
"""(y, z) of the left driver pivot in the gripper base frame (right: y mirrored), meters."""
DRIVER_BAR = (0.0376, 0.043)
"""(y, z) from the driver pivot to the inner finger joint, in the driver frame (0.0315 + 0.0061,
-0.0041 + 0.0471), meters."""
PAD_OFFSET = (-0.0220203, 0.03242)
"""(y, z) of the pad centre in the inner finger frame, meters."""
FOLLOWER_PIVOT = (0.0127, 0.06142)
"""(y, z) of the left follower (inner knuckle) pivot in the base frame, meters."""
PAD_SIZE_XZ = (0.022, 0.0375)
"""Pad width (x) and length (z), meters (approximate: 2F-85 drawings)."""
MOUNT_YAW = -math.pi / 4
"""Gripper base about the flange z axis (like the Franka hand): an assumption, see the module doc."""
FLANGE_TCP = 0.1493
"""TCP of a Robotiq 2F-85 along the Franka flange z axis, meters: the robot control stack's (RCS)
``GRIPPER_TCP_OFFSETS["Robotiq2F85"]``, the value DROID-style setups report (DROID publishes none;
``readers.droid.ROBOTIQ_2F85_TCP_OFFSET`` and docs/readers.md)."""


def pad_half_thickness() -> float:
    """Half the pad thickness that makes the open gap the 85 mm stroke."""
    y_open = DRIVER_PIVOT[0] + DRIVER_BAR[0] + PAD_OFFSET[0]
    return y_open - ROBOTIQ_2F85_STROKE / 2


def pad_centre(theta) -> tuple[np.ndarray, np.ndarray]:
    """(y, z) of the left pad centre in the base frame at ``finger_joint`` = theta (rad)."""
    t = np.asarray(theta, np.float64)
    by, bz = DRIVER_BAR
    y = DRIVER_PIVOT[0] + by * np.cos(t) - bz * np.sin(t) + PAD_OFFSET[0]
    z = DRIVER_PIVOT[1] + by * np.sin(t) + bz * np.cos(t) + PAD_OFFSET[1]
    return y, z


def gap_at(theta) -> np.ndarray:
    """Gap between the two pads (m) at ``finger_joint`` = theta (rad)."""
    y, _ = pad_centre(theta)
    return 2.0 * (y - pad_half_thickness())


def closed_angle() -> float:
    """``finger_joint`` (rad) at which the pads touch."""
    by, bz = DRIVER_BAR
    c = -(DRIVER_PIVOT[0] + PAD_OFFSET[0] - pad_half_thickness())  # by cos t - bz sin t = c
    r, phi = math.hypot(by, bz), math.atan2(bz, by)
    return math.acos(c / r) - phi


def coupling_length() -> float:
    """Flange -> gripper base distance (m) that puts the closed pad centres at ``FLANGE_TCP``."""
    return FLANGE_TCP - float(pad_centre(closed_angle())[1])


def state_curve(samples: int = 21) -> tuple[tuple[float, float], ...]:
    """(gripper_state, finger_joint) pairs, gripper_state = 1 - gap / 85 mm (DROID's gripper_position)."""
    theta = np.linspace(0.0, closed_angle(), 401)
    state = 1.0 - gap_at(theta) / ROBOTIQ_2F85_STROKE
    s = np.linspace(0.0, 1.0, samples)
    return tuple((float(a), float(b)) for a, b in zip(s, np.interp(s, state, theta)))


def _box(parent: ET.Element, size, xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> None:
    for kind in ("visual", "collision"):
        el = ET.SubElement(parent, kind)
        ET.SubElement(el, "origin", xyz=" ".join(f"{v:.6g}" for v in xyz), rpy=" ".join(f"{v:.6g}" for v in rpy))
        g = ET.SubElement(el, "geometry")
        ET.SubElement(g, "box", size=" ".join(f"{v:.6g}" for v in size))


def _link(robot: ET.Element, name: str) -> ET.Element:
    link = ET.SubElement(robot, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "mass", value="0.05")
    ET.SubElement(inertial, "inertia", ixx="1e-5", ixy="0", ixz="0", iyy="1e-5", iyz="0", izz="1e-5")
    return link


def _joint(robot: ET.Element, name: str, kind: str, parent: str, child: str, xyz, rpy=(0.0, 0.0, 0.0),
           axis=(1.0, 0.0, 0.0), limit=(0.0, 0.8), mimic: tuple[str, float] | None = None) -> None:
    j = ET.SubElement(robot, "joint", name=name, type=kind)
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)
    ET.SubElement(j, "origin", xyz=" ".join(f"{v:.9g}" for v in xyz), rpy=" ".join(f"{v:.9g}" for v in rpy))
    if kind != "fixed":
        ET.SubElement(j, "axis", xyz=" ".join(f"{v:g}" for v in axis))
        ET.SubElement(j, "limit", lower=f"{limit[0]:g}", upper=f"{limit[1]:g}", effort="10", velocity="2")
    if mimic is not None:
        ET.SubElement(j, "mimic", joint=mimic[0], multiplier=f"{mimic[1]:g}", offset="0")


def _add_robotiq(robot: ET.Element, flange: str) -> None:
    base = "robotiq_arg2f_base_link"
    link = _link(robot, base)
    _box(link, (0.075, 0.075, 0.02), (0.0, 0.0, 0.01))          # coupling plate
    _box(link, (0.045, 0.095, 0.045), (0.0, 0.0, 0.0425))        # housing
    _joint(robot, "robotiq_coupling_joint", "fixed", flange, base, (0.0, 0.0, coupling_length()),
           (0.0, 0.0, MOUNT_YAW))
    bar_len = math.hypot(*DRIVER_BAR)
    bar_rpy = (-math.atan2(DRIVER_BAR[0], DRIVER_BAR[1]), 0.0, 0.0)
    mid = (0.0, DRIVER_BAR[0] / 2, DRIVER_BAR[1] / 2)
    half_t = pad_half_thickness()
    for side, yaw, driver in (("left", 0.0, "finger_joint"), ("right", math.pi, "right_outer_knuckle_joint")):
        knuckle, inner, pad, follower = (f"{side}_outer_knuckle", f"{side}_inner_finger", f"{side}_inner_finger_pad",
                                         f"{side}_inner_knuckle")
        _box(_link(robot, knuckle), (0.02, 0.008, bar_len), mid, bar_rpy)
        sign = 1.0 if side == "left" else -1.0
        _joint(robot, driver, "revolute", base, knuckle, (0.0, sign * DRIVER_PIVOT[0], DRIVER_PIVOT[1]), (0, 0, yaw),
               limit=(0.0, 0.8), mimic=None if side == "left" else ("finger_joint", 1.0))
        # the inner finger from the bar's end down to the pad (approximate box), pad at PAD_OFFSET
        _box(_link(robot, inner), (0.02, 0.008, 0.045), (0.0, PAD_OFFSET[0] / 2 - 0.004, 0.018))
        _joint(robot, f"{side}_inner_finger_joint", "revolute", knuckle, inner, (0.0, *DRIVER_BAR),
               limit=(-0.8757, 0.8757), mimic=("finger_joint", -1.0))
        _box(_link(robot, pad), (PAD_SIZE_XZ[0], 2 * half_t, PAD_SIZE_XZ[1]))
        _joint(robot, f"{side}_inner_finger_pad_joint", "fixed", inner, pad, (0.0, *PAD_OFFSET))
        _box(_link(robot, follower), (0.02, 0.008, bar_len), mid, bar_rpy)
        _joint(robot, f"{side}_inner_knuckle_joint", "revolute", base, follower,
               (0.0, sign * FOLLOWER_PIVOT[0], FOLLOWER_PIVOT[1]), (0, 0, yaw), limit=(0.0, 0.8757),
               mimic=("finger_joint", 1.0))


def franka_robotiq_2f85_urdf(panda_urdf: str | Path) -> str:
    """URDF text: the arm of ``panda_urdf`` (pybullet_data's Franka) up to ``panda_link8``, mesh paths
    made absolute, with the 2F-85 above instead of the Franka hand."""
    panda_urdf = Path(panda_urdf)
    try:
        root = ET.parse(panda_urdf).getroot()
    except (ET.ParseError, OSError) as exc:
        raise FileFormatError(panda_urdf, f"cannot parse the Franka description: {exc}") from exc
    arm_links = {f"panda_link{i}" for i in range(9)}
    for el in list(root):
        if el.tag == "link" and el.get("name") not in arm_links:
            root.remove(el)
        elif el.tag == "joint" and el.find("child") is not None and el.find("child").get("link") not in arm_links:
            root.remove(el)
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        for prefix in ("package://", "file://"):
            if name.startswith(prefix):
                name = name[len(prefix):]
        mesh.set("filename", str((panda_urdf.parent / name).resolve()))
    if root.find("link[@name='panda_link8']") is None:
        raise FileFormatError(panda_urdf, "no panda_link8 flange link")
    root.set("name", "droid_panda_robotiq")
    _add_robotiq(root, "panda_link8")
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def cache_dir() -> Path:
    """``$CONTACTFLOW_CACHE/robots`` (default ``~/.cache/contactflow/robots``)."""
    return Path(os.environ.get("CONTACTFLOW_CACHE", Path.home() / ".cache" / "contactflow")).expanduser() / "robots"


def droid_panda_robotiq_description() -> str:
    """Path of the generated DROID Franka + Robotiq 2F-85 URDF (written once per content)."""
    import pybullet_data

    panda = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    text = franka_robotiq_2f85_urdf(panda)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = cache_dir() / f"droid_panda_robotiq-{digest}.urdf"
    if not path.is_file():
        atomic_write_text(path, text)
    return str(path)


# ---------------------------------------------------------------------------------------- AgiBot G1 gripper
# AgiBot World's G1 (A2D) records the end flange of each arm (``state/end/*``) and the gripper as
# ``state/effector/position`` 0 .. 120; no description of its gripper (AgiBot's OmniPicker, an
# adaptive single-actuator gripper) is public. The gripper below is a parallel two-finger gripper
# made of boxes, every dimension an assumption (docs/readers.md "AgiBot World"):
AGIBOT_G1_STROKE = 0.120
"""Gap between the finger pads when fully open, meters: the release's 0 .. 120 effector range read
as millimeters of opening (a third-party translation of the dataset card calls the field the
gripper's opening range in mm), an assumption."""
AGIBOT_G1_HOUSING = (0.06, 0.16, 0.07)
"""Housing box (x, y, z) on the flange, meters; y is the closing axis (assumed)."""
AGIBOT_G1_FINGER = (0.025, 0.012, 0.05)
"""Finger box (width x, thickness y, length z), meters (assumed); each pad's inner face moves
from y = +-0.060 (open) to 0 (closed)."""
AGIBOT_G1_FLANGE_TCP = AGIBOT_G1_HOUSING[2] + AGIBOT_G1_FINGER[2] / 2
"""Flange -> TCP along the flange z axis, meters: the pad centres (0.095 m), an assumption."""


def agibot_g1_gripper_urdf() -> str:
    """URDF text of the assumed G1 parallel gripper: ``g1_gripper_base`` at the flange (z toward
    the fingers, fingers closing along y), prismatic ``left_finger_joint`` / ``right_finger_joint``
    (0 closed .. 0.060 m open each, the pad's inner face at y = +-q)."""
    robot = ET.Element("robot", name="agibot_g1_gripper")
    base = "g1_gripper_base"
    hx, hy, hz = AGIBOT_G1_HOUSING
    _box(_link(robot, base), (hx, hy, hz), (0.0, 0.0, hz / 2))
    fx, fy, fz = AGIBOT_G1_FINGER
    half = AGIBOT_G1_STROKE / 2
    for side, sign in (("left", 1.0), ("right", -1.0)):
        link = f"{side}_finger"
        _box(_link(robot, link), (fx, fy, fz), (0.0, sign * fy / 2, fz / 2))
        _joint(robot, f"{side}_finger_joint", "prismatic", base, link, (0.0, 0.0, hz), axis=(0.0, sign, 0.0),
               limit=(0.0, half))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def agibot_g1_gripper_description() -> str:
    """Path of the generated G1 gripper URDF (written once per content into ``cache_dir()``)."""
    text = agibot_g1_gripper_urdf()
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = cache_dir() / f"agibot_g1_gripper-{digest}.urdf"
    if not path.is_file():
        atomic_write_text(path, text)
    return str(path)
