"""Embodiments described by data: robot description file, finger links, opening joint, TCP.

Extraction (URDF rendering, front/back finger contact) and the simulator read these; a new
gripper is a new entry here, not a new code path. Every number below was measured in pybullet
3.2.7 on the ``pybullet_data`` models (see ``docs/sim.md``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from contactflow.core.errors import ValidationError


@dataclass(frozen=True)
class GripperSpec:
    """A parallel (or multi-finger) gripper.

    Attributes:
        finger_links: link names of the fingers (the pad link of each), in agent-label order.
        finger_labels: agent labels of the fingers, e.g. ``("gripper/left_finger", ...)``.
        opening_joints: joints that open/close the gripper (driven).
        open_width: gap between the finger pads in meters when fully open.
        closing_threshold: gripper_state above which the gripper counts as closed (0 open .. 1).
        tcp_link: link whose frame carries the tool center point.
        tcp_offset: (3,) TCP position in ``tcp_link``'s frame, meters (zero: the link origin).
        open_positions: position of each opening joint when open (rad or m).
        closed_positions: position of each opening joint when fully closed (nothing grasped).
        held_joints: ``(joint, position)`` pairs of further gripper joints held at a fixed position
            (e.g. the WSG50 finger tips).
        finger_contact_links: per finger, every link that belongs to that finger (contacts on any
            of them count as that finger's); empty = just ``finger_links[i]``.
        grip_force: force (N) or torque (N m) per opening joint when closing normally.
        closing_axis: (3,) unit axis in the TCP frame along which the fingers close.
        approach_axis: (3,) unit axis in the TCP frame that points from the hand toward the object.
    """

    finger_links: tuple[str, ...]
    finger_labels: tuple[str, ...]
    opening_joints: tuple[str, ...]
    open_width: float
    closing_threshold: float
    tcp_link: str
    tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    open_positions: tuple[float, ...] = ()
    closed_positions: tuple[float, ...] = ()
    held_joints: tuple[tuple[str, float], ...] = ()
    finger_contact_links: tuple[tuple[str, ...], ...] = ()
    grip_force: float = 40.0
    closing_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    approach_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def links_of_finger(self, i: int) -> tuple[str, ...]:
        """All link names that belong to finger ``i``."""
        if self.finger_contact_links:
            return tuple(self.finger_contact_links[i])
        return (self.finger_links[i],)

    def state_from_positions(self, positions) -> float:
        """Normalized gripper state (0 open .. 1 closed) from the opening joints' positions."""
        if not self.open_positions or not self.closed_positions:
            return 0.0
        fractions = [(q - o) / (c - o) for q, o, c in zip(positions, self.open_positions, self.closed_positions)
                     if c != o]
        value = sum(fractions) / max(len(fractions), 1)
        return float(min(max(value, 0.0), 1.0))

    def positions_for_state(self, state: float) -> tuple[float, ...]:
        """Opening-joint targets for a commanded state (0 open .. 1 closed)."""
        s = float(min(max(state, 0.0), 1.0))
        return tuple(o + s * (c - o) for o, c in zip(self.open_positions, self.closed_positions))


@dataclass(frozen=True)
class EmbodimentSpec:
    """A robot arm with its gripper.

    Attributes:
        name: registry key (``"panda"``, ``"kuka_wsg50"``).
        description_file: URDF/SDF path, relative to ``pybullet_data`` when ``in_pybullet_data``.
        in_pybullet_data: whether ``description_file`` is relative to ``pybullet_data.getDataPath()``.
        arm_joints: the arm's joint names in order (the ones inverse kinematics drives).
        gripper: the gripper description.
        extra: free-form, JSON-serializable settings: ``home`` (joint name -> position),
            ``base_position`` (xyz of the base in the world), ``arm_force`` (N m per joint),
            ``position_gain`` (joint position-control gain), ``workspace_x_shift`` (m the
            simulator's placement ranges move forward, for arms that cannot reach close to the base).
    """

    name: str
    description_file: str
    in_pybullet_data: bool
    arm_joints: tuple[str, ...]
    gripper: GripperSpec
    extra: dict = field(default_factory=dict)

    def resolve_path(self) -> str:
        """Absolute path of the description file."""
        if not self.in_pybullet_data:
            return self.description_file

        import pybullet_data

        return os.path.join(pybullet_data.getDataPath(), self.description_file)

    @property
    def is_sdf(self) -> bool:
        return self.description_file.lower().endswith(".sdf")


EMBODIMENTS: dict[str, EmbodimentSpec] = {}
"""Registry of known embodiments; filled below and by ``register_embodiment``."""


def register_embodiment(spec: EmbodimentSpec) -> EmbodimentSpec:
    """Add (or replace) an embodiment in the registry and return it."""
    EMBODIMENTS[spec.name] = spec
    return spec


def get_embodiment(name: str) -> EmbodimentSpec:
    """The registered embodiment called ``name`` (ValidationError listing the known ones)."""
    if name not in EMBODIMENTS:
        raise ValidationError("embodiment", f"one of {sorted(EMBODIMENTS)}", repr(name))
    return EMBODIMENTS[name]


# Franka Emika Panda with its parallel hand. Joints 0-6 arm, 9/10 prismatic fingers
# (0 .. 0.04 m each, so the pad gap is their sum), link 11 ``panda_grasptarget`` between the pads.
PANDA = register_embodiment(EmbodimentSpec(
    name="panda",
    description_file="franka_panda/panda.urdf",
    in_pybullet_data=True,
    arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
    gripper=GripperSpec(
        finger_links=("panda_leftfinger", "panda_rightfinger"),
        finger_labels=("gripper/left_finger", "gripper/right_finger"),
        opening_joints=("panda_finger_joint1", "panda_finger_joint2"),
        open_width=0.08,
        closing_threshold=0.1,
        tcp_link="panda_grasptarget",
        open_positions=(0.04, 0.04),
        closed_positions=(0.0, 0.0),
        grip_force=40.0,
        closing_axis=(0.0, 1.0, 0.0),
        approach_axis=(0.0, 0.0, 1.0),
    ),
    extra={
        "home": {"panda_joint1": 0.0, "panda_joint2": -0.5, "panda_joint3": 0.0, "panda_joint4": -2.2,
                 "panda_joint5": 0.0, "panda_joint6": 1.7, "panda_joint7": 0.785},
        "base_position": [0.0, 0.0, 0.0],
        "arm_force": 240.0,
        "position_gain": 0.3,
    },
))

# KUKA LBR iiwa 7 with a Schunk WSG50 (pybullet's kuka_with_gripper2.sdf). The fingers are
# revolute (base_left/right_finger_joint, open at -/+0.3 rad: pad gap 0.107 m; 0 rad: 0.007 m);
# the finger tips are revolute too and held at 0. The gripper's base_link z axis points from the
# flange toward the fingers; the TCP (midpoint between the pads) sits 0.21 m along it.
KUKA_WSG50 = register_embodiment(EmbodimentSpec(
    name="kuka_wsg50",
    description_file="kuka_iiwa/kuka_with_gripper2.sdf",
    in_pybullet_data=True,
    arm_joints=tuple(f"J{i}" for i in range(7)) + ("gripper_to_arm",),
    gripper=GripperSpec(
        finger_links=("left_finger_tip", "right_finger_tip"),
        finger_labels=("gripper/left_finger", "gripper/right_finger"),
        opening_joints=("base_left_finger_joint", "base_right_finger_joint"),
        open_width=0.107,
        closing_threshold=0.1,
        tcp_link="base_link",
        tcp_offset=(0.0, 0.0216, 0.21),
        open_positions=(-0.3, 0.3),
        closed_positions=(0.0, 0.0),
        held_joints=(("left_base_tip_joint", 0.0), ("right_base_tip_joint", 0.0)),
        finger_contact_links=(("left_finger", "left_finger_base", "left_finger_tip"),
                              ("right_finger", "right_finger_base", "right_finger_tip")),
        grip_force=12.0,
        closing_axis=(1.0, 0.0, 0.0),
        approach_axis=(0.0, 0.0, 1.0),
    ),
    extra={
        "home": {"J0": 0.0, "J1": 0.41, "J2": 0.0, "J3": -1.59, "J4": 0.0, "J5": 1.14, "J6": 0.0,
                 "gripper_to_arm": 0.0},
        "base_position": [-0.1, 0.0, 0.0],
        "arm_force": 300.0,
        "position_gain": 0.3,
        "workspace_x_shift": 0.1,
    },
))

